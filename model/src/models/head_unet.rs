//! 3DiFACE head motion denoiser (`in_to_motion_unet_w_audio_cond_with_cond_mask`): predicts the
//! clean standardised head pose (axis-angle, 3 values) from a noisy pose plus guidance flag,
//! the diffusion step and the face model's audio features.
//!
//! Differences from the face model (see docs/3diface.md §3): audio is average-pooled per level
//! (time-aligned), additive U-Net skips (the last one is the input projection taken before the
//! time embedding), optional style, optional final activation.

use candle_core::{Device, Tensor};
use serde::{Deserialize, Serialize};

use super::unet_blocks::{
    apply_act, check_btc, check_frames, infer_levels, level_widths, Activation, FrameLinear,
    Infusion, Levels, Mismatches, NormKind, PaddingMode, ResampleBlock, TimeEmbedding, WeightMap,
};
use crate::{Error, Result};

/// Constructor arguments of the official head model (their names).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct HeadUnetConfig {
    /// 3 pose values + 1 guidance flag in the released models.
    pub in_channel: usize,
    /// Pose values predicted (3: axis-angle).
    pub out_channel: usize,
    /// Width; must equal the face model's audio feature width.
    pub ch: usize,
    /// Any positive multipliers starting with 1 (audio channels stay `ch` at every level).
    pub ch_multi: Vec<usize>,
    /// `None` = no activation layer.
    pub activation: Option<Activation>,
    /// Normalisation after each infusion's activation; `None` = none.
    pub norm: Option<NormKind>,
    /// Padding of every k=3 convolution.
    pub padding_type: PaddingMode,
    /// Add a style map of the identity one-hot (`decoder.style_map`).
    pub use_identity: bool,
    /// Length of the style one-hot (with `use_identity`).
    pub num_identity_classes: usize,
    /// `None`: `out_embed` is a plain Linear; otherwise `Sequential(Linear, act)`.
    #[serde(default)]
    pub final_activation: Option<Activation>,
}

impl HeadUnetConfig {
    pub(crate) fn levels(&self) -> usize {
        self.ch_multi.len() - 1
    }

    pub(crate) fn validate(&self) -> Result<()> {
        level_widths(self.ch, &self.ch_multi)?;
        if self.in_channel == 0 || self.out_channel == 0 {
            return Err(Error::Config(
                "head in_channel and out_channel must be positive".into(),
            ));
        }
        if self.use_identity && self.num_identity_classes == 0 {
            return Err(Error::Config(
                "use_identity needs num_identity_classes > 0".into(),
            ));
        }
        Ok(())
    }

    fn out_prefix(final_act: bool) -> &'static str {
        if final_act {
            "decoder.out_embed.0"
        } else {
            "decoder.out_embed"
        }
    }

    /// What tensor shapes reveal about a head checkpoint.
    pub(crate) fn infer_from_weights(w: &WeightMap) -> Result<InferredHead> {
        let shape = |n: &str| {
            w.shape(n).ok_or_else(|| Error::MissingTensor {
                name: n.to_string(),
            })
        };
        let in_embed = shape("encoder.in_embed.0.weight")?;
        if in_embed.len() != 3 {
            return Err(Error::Config(
                "encoder.in_embed.0.weight is not a Conv1d weight (is this a head model?)".into(),
            ));
        }
        let ch = in_embed[0];
        let (ch_multi, act_present) = infer_levels(w, ch, shape)?;
        let final_act = w.contains("decoder.out_embed.0.weight");
        let out = shape(&format!("{}.weight", Self::out_prefix(final_act)))?;
        let style = w.shape("decoder.style_map.weight");
        let norm_params = w.names().any(|n| {
            n.starts_with("encoder.in_infuse.mle_layer.")
                && !n.starts_with("encoder.in_infuse.mle_layer.0.")
        });
        Ok(InferredHead {
            ch,
            ch_multi,
            in_channel: in_embed[1],
            out_channel: out[0],
            identity_classes: style.map(|s| s[1]),
            final_activation_present: final_act,
            activation_present: act_present,
            norm_params_present: norm_params,
        })
    }

    /// Compares the configuration with what the weights' shapes reveal; a mismatch is an error
    /// naming every field that differs.
    pub fn cross_check(&self, w: &WeightMap) -> Result<()> {
        let inf = Self::infer_from_weights(w)?;
        let mut m = Mismatches::default();
        m.check("ch (width)", self.ch, inf.ch);
        m.check(
            "ch_multi (levels)",
            format!("{:?}", self.ch_multi),
            format!("{:?}", inf.ch_multi),
        );
        m.check("in_channel", self.in_channel, inf.in_channel);
        m.check("out_channel", self.out_channel, inf.out_channel);
        m.check(
            "use_identity",
            self.use_identity,
            inf.identity_classes.is_some(),
        );
        if let (true, Some(n)) = (self.use_identity, inf.identity_classes) {
            m.check("num_identity_classes", self.num_identity_classes, n);
        }
        m.check(
            "final_activation present",
            self.final_activation.is_some(),
            inf.final_activation_present,
        );
        if let Some(a) = inf.activation_present {
            m.check("activation present", self.activation.is_some(), a);
        }
        m.check(
            "norm with parameters",
            self.norm.is_some_and(|n| n.has_tensors()),
            inf.norm_params_present,
        );
        m.into_result("head")
    }
}

#[derive(Debug, Clone, PartialEq)]
pub(crate) struct InferredHead {
    pub ch: usize,
    pub ch_multi: Vec<usize>,
    pub in_channel: usize,
    pub out_channel: usize,
    /// `Some(n)` when a style map exists (use_identity).
    pub identity_classes: Option<usize>,
    pub final_activation_present: bool,
    pub activation_present: Option<bool>,
    pub norm_params_present: bool,
}

/// Intermediate tensors for parity tests.
#[derive(Debug, Default)]
pub struct HeadTrace {
    /// Bottleneck `(B, C_L, T/2^L)`.
    pub enc_out: Option<Tensor>,
    /// `(B, T, ch)`, the input of `out_embed`.
    pub dec_pre_out: Option<Tensor>,
}

/// The loaded head denoiser.
pub struct HeadUnet {
    cfg: HeadUnetConfig,
    in_embed: FrameLinear,
    time: TimeEmbedding,
    in_infuse: Infusion,
    enc_down: Vec<ResampleBlock>,
    enc_infuse: Vec<Infusion>,
    dec_up: Vec<ResampleBlock>,
    dec_infuse: Vec<Infusion>,
    style_map: Option<FrameLinear>,
    out_embed: FrameLinear,
}

impl HeadUnet {
    /// Builds the model from `w` (official key names). Errors on an invalid configuration or a
    /// missing or misshapen tensor.
    pub fn load(cfg: &HeadUnetConfig, w: &WeightMap, dev: &Device) -> Result<Self> {
        cfg.validate()?;
        let ch = cfg.ch;
        let widths = level_widths(ch, &cfg.ch_multi)?;
        let act = cfg.activation;
        let pad = cfg.padding_type;
        let in_embed = FrameLinear::load_conv1x1("encoder.in_embed.0", cfg.in_channel, ch, w, dev)?;
        let time = TimeEmbedding::load(ch, w, dev)?;
        let in_infuse = Infusion::load(
            "encoder.in_infuse.mle_layer",
            2 * ch,
            ch,
            act,
            cfg.norm,
            pad,
            w,
            dev,
        )?;
        let Levels {
            enc_down,
            enc_infuse,
            dec_up,
            dec_infuse,
        } = Levels::load(
            &widths,
            ".mle_layer",
            |c| c + ch,
            act,
            cfg.norm,
            pad,
            w,
            dev,
        )?;
        let style_map = FrameLinear::load_style(
            cfg.use_identity,
            "decoder.style_map",
            cfg.num_identity_classes,
            ch,
            w,
            dev,
        )?;
        let out_embed = FrameLinear::load(
            HeadUnetConfig::out_prefix(cfg.final_activation.is_some()),
            ch,
            cfg.out_channel,
            true,
            w,
            dev,
        )?;
        w.ensure_all_used(&["encoder.", "decoder."])?;
        Ok(Self {
            cfg: cfg.clone(),
            in_embed,
            time,
            in_infuse,
            enc_down,
            enc_infuse,
            dec_up,
            dec_infuse,
            style_map,
            out_embed,
        })
    }

    /// The configuration it was loaded with.
    pub fn config(&self) -> &HeadUnetConfig {
        &self.cfg
    }

    /// Number of diffusion steps the positional table can index.
    pub fn max_timesteps(&self) -> usize {
        self.time.max_timesteps()
    }

    /// x0 prediction. `x_t`: `(B, T, in_channel)` (pose + flag), `audio_feat`: `(B, T, ch)` (zeros
    /// for the unconditional branch), `one_hot`: `(B, classes)`, only used with `use_identity`.
    pub fn forward(
        &self,
        x_t: &Tensor,
        t: &[usize],
        audio_feat: &Tensor,
        one_hot: Option<&Tensor>,
    ) -> Result<Tensor> {
        self.forward_impl(x_t, t, audio_feat, one_hot, None)
    }

    /// [`Self::forward`], also returning intermediate tensors (for parity tests).
    pub fn forward_traced(
        &self,
        x_t: &Tensor,
        t: &[usize],
        audio_feat: &Tensor,
        one_hot: Option<&Tensor>,
    ) -> Result<(Tensor, HeadTrace)> {
        let mut trace = HeadTrace::default();
        let out = self.forward_impl(x_t, t, audio_feat, one_hot, Some(&mut trace))?;
        Ok((out, trace))
    }

    fn forward_impl(
        &self,
        x_t: &Tensor,
        t: &[usize],
        audio_feat: &Tensor,
        one_hot: Option<&Tensor>,
        mut trace: Option<&mut HeadTrace>,
    ) -> Result<Tensor> {
        let cfg = &self.cfg;
        let (b, frames) = check_btc("x_t", x_t, None, None, cfg.in_channel)?;
        check_btc("audio features", audio_feat, Some(b), Some(frames), cfg.ch)?;
        check_frames(frames, cfg.levels())?;
        if t.len() != b {
            return Err(Error::InvalidInput(format!(
                "{} timesteps given for a batch of {b}",
                t.len()
            )));
        }
        let mut a = audio_feat.transpose(1, 2)?.contiguous()?;
        let x = self
            .in_embed
            .forward(x_t)?
            .transpose(1, 2)?
            .contiguous()?
            .silu()?;
        // The outermost skip is the input projection before the time embedding is added.
        let mut skips = vec![x.clone()];
        let x = x.broadcast_add(&self.time.forward(t)?)?;
        let mut x = self.in_infuse.forward(&x, &a)?;
        let mut audios = vec![a.clone()];
        for (down, inf) in self.enc_down.iter().zip(&self.enc_infuse) {
            x = down.forward(&x)?;
            a = a.avg_pool1d(2)?;
            x = inf.forward(&x, &a)?;
            skips.push(x.clone());
            audios.push(a.clone());
        }
        if let Some(tr) = trace.as_deref_mut() {
            tr.enc_out = Some(x.clone());
        }
        skips.pop();
        audios.pop();
        for (up, inf) in self.dec_up.iter().zip(&self.dec_infuse) {
            x = up.forward(&x)?;
            let a = audios
                .pop()
                .ok_or_else(|| Error::Config("head U-Net level bookkeeping".into()))?;
            x = inf.forward(&x, &a)?;
            let s = skips
                .pop()
                .ok_or_else(|| Error::Config("head U-Net level bookkeeping".into()))?;
            x = (x + s)?;
        }
        let mut x = x.transpose(1, 2)?.contiguous()?;
        if let Some(style) = &self.style_map {
            let oh = one_hot.ok_or_else(|| {
                Error::InvalidInput(
                    "this head model uses an identity one-hot; none was given".into(),
                )
            })?;
            if oh.dims() != [b, cfg.num_identity_classes] {
                return Err(Error::InvalidInput(format!(
                    "identity one-hot has shape {:?}, expected ({b}, {})",
                    oh.dims(),
                    cfg.num_identity_classes
                )));
            }
            x = x.broadcast_add(&style.forward(&oh.unsqueeze(1)?)?)?;
        }
        if let Some(tr) = trace {
            tr.dec_pre_out = Some(x.clone());
        }
        apply_act(cfg.final_activation, self.out_embed.forward(&x)?)
    }
}

/// `AvgPool1d(2, 2)` on `(B, C, T)`.
trait AvgPool1d {
    fn avg_pool1d(&self, k: usize) -> Result<Tensor>;
}

impl AvgPool1d for Tensor {
    fn avg_pool1d(&self, k: usize) -> Result<Tensor> {
        let (b, c, t) = self.dims3()?;
        let n = t / k;
        Ok(self.narrow(2, 0, n * k)?.reshape((b, c, n, k))?.mean(3)?)
    }
}
