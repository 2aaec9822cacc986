//! 3DiFACE face motion denoiser (`unet_w_cond_mask`): predicts the clean per-vertex displacement
//! x0 from a noisy one, the diffusion step and audio features.
//!
//! Layer order, the row-major audio reshape and the key names: see docs/3diface.md §2 and §5;
//! parity is proven by tests/face_parity.rs.

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde::{Deserialize, Serialize};

use super::wav2vec2::{Wav2Vec2Config, Wav2Vec2Model};

use super::unet_blocks::{
    check_btc, check_frames, infer_levels, level_widths, Activation, FrameLinear, Infusion, Levels,
    Mismatches, NormKind, PaddingMode, ResampleBlock, TimeEmbedding, WeightMap,
};
use crate::{Error, Result};

/// Constructor arguments of the official face model (their names, as in `args.yml`).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct FaceUnetConfig {
    /// Input displacement channels (15069 = 5023·3 for the official model).
    pub in_channel: usize,
    /// Output channels (equal to `in_channel` in the official model).
    pub out_channel: usize,
    /// Base width `ch` (also the audio feature width).
    pub ch: usize,
    /// Channel multipliers; must be `[1, 2, 4, …]` because of the row-major audio reshape.
    pub ch_multi: Vec<usize>,
    /// `None` = no activation layer.
    pub activation: Option<Activation>,
    /// Normalisation after each infusion's activation; `None` = none (the official models).
    pub norm: Option<NormKind>,
    /// Padding of every k=3 convolution.
    pub padding_type: PaddingMode,
    /// Length of the style one-hot.
    pub num_identity_classes: usize,
    /// Input width of `audio_feature_map` (768 for wav2vec2-base).
    pub audio_dim: usize,
    /// facecast's extension, not in the official models: the style one-hot also enters at the
    /// input, `encoder.style_embed` (Linear classes → ch, no bias) added with the time
    /// embedding. The official style map is added just before the affine output layer, so a
    /// style can only offset the output; from the input it can change how far the mouth moves.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub style_input: bool,
    /// facecast's extension, not in the official models: the audio given to a level at 1/f of
    /// the frame rate stacks the f frames each of its steps covers (channel `c·f + j` at step τ
    /// is frame `f·τ + j`). The official row-major reshape instead gives step τ frames
    /// `τ + j·T/f`, so its output depends on the window length T; aligned, it does not (away
    /// from the window's edges), and windows of any length see the audio they were trained on.
    /// The tensors are the same either way: only the manifest tells.
    #[serde(default, skip_serializing_if = "std::ops::Not::not")]
    pub aligned_audio: bool,
    /// facecast's extension, not in the official models: when non-zero, the audio enters as
    /// phoneme posteriors. `audio_posterior` (Linear audio_dim → this many classes, the frozen
    /// encoder's phoneme head) and a softmax come before `audio_feature_map`, which then reads
    /// the class probabilities: what the encoder recognises, without the rest of its hidden
    /// state, which shifts with the speaker.
    #[serde(default, skip_serializing_if = "is_zero")]
    pub posterior_classes: usize,
}

fn is_zero(n: &usize) -> bool {
    *n == 0
}

impl FaceUnetConfig {
    pub(crate) fn levels(&self) -> usize {
        self.ch_multi.len() - 1
    }

    /// Input width of `audio_feature_map`: the posterior classes when the audio enters as
    /// posteriors, else the hidden width.
    pub fn audio_map_input(&self) -> usize {
        match self.posterior_classes {
            0 => self.audio_dim,
            k => k,
        }
    }

    /// Rejects configurations the official code cannot run.
    pub fn validate(&self) -> Result<()> {
        level_widths(self.ch, &self.ch_multi)?;
        for (i, m) in self.ch_multi.iter().enumerate() {
            // The reshaped audio at level i has ch·2^i channels and the infusion conv expects
            // ch_multi[i]·ch of them; the official code only runs when they agree.
            if *m != 1usize << i {
                return Err(Error::Config(format!(
                    "face ch_multi must be [1, 2, 4, …] (the audio is reshaped to ch·2^level channels), got {:?}",
                    self.ch_multi
                )));
            }
        }
        if self.in_channel == 0 || self.out_channel == 0 || self.audio_dim == 0 {
            return Err(Error::Config(
                "face in_channel, out_channel and audio_dim must be positive".into(),
            ));
        }
        Ok(())
    }

    /// What the tensor shapes reveal: width, levels and their widths, identity classes,
    /// input/output sizes, audio width. Activation and norm kinds cannot be read from shapes.
    pub(crate) fn infer_from_weights(w: &WeightMap) -> Result<InferredFace> {
        let shape = |n: &str| {
            w.shape(n).ok_or_else(|| Error::MissingTensor {
                name: n.to_string(),
            })
        };
        let in_embed = shape("encoder.in_embed.0.weight")?;
        let out_embed = shape("decoder.out_embed.weight")?;
        let style = shape("decoder.style_map.weight")?;
        let map = shape("audio_feature_map.weight")?;
        let posterior = w.shape(POSTERIOR);
        if in_embed.len() != 3
            || out_embed.len() != 2
            || style.len() != 2
            || map.len() != 2
            || posterior.as_ref().is_some_and(|p| p.len() != 2)
        {
            return Err(Error::Config(
                "face checkpoint tensors have unexpected ranks (is this a face model?)".into(),
            ));
        }
        let ch = in_embed[0];
        let (ch_multi, act_present) = infer_levels(w, ch, shape)?;
        let norm_params = w
            .names()
            .any(|n| n.starts_with("encoder.in_infuse.") && !n.starts_with("encoder.in_infuse.0."));
        Ok(InferredFace {
            ch,
            ch_multi,
            in_channel: in_embed[1],
            out_channel: out_embed[0],
            num_identity_classes: style[1],
            audio_dim: posterior.as_ref().map_or(map[1], |p| p[1]),
            activation_present: act_present,
            norm_params_present: norm_params,
            style_input: w.contains(STYLE_EMBED),
            posterior_classes: posterior.map_or(0, |p| p[0]),
        })
    }

    /// Compares a configuration with what the weights reveal; a mismatch is a clear error.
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
            "num_identity_classes",
            self.num_identity_classes,
            inf.num_identity_classes,
        );
        m.check("audio feature width", self.audio_dim, inf.audio_dim);
        if let Some(a) = inf.activation_present {
            m.check("activation present", self.activation.is_some(), a);
        }
        m.check(
            "norm with parameters",
            self.norm.is_some_and(|n| n.has_tensors()),
            inf.norm_params_present,
        );
        m.check(
            "style at the input (style_input)",
            self.style_input,
            inf.style_input,
        );
        m.check(
            "phoneme posterior classes (posterior_classes)",
            self.posterior_classes,
            inf.posterior_classes,
        );
        m.into_result("face")
    }
}

/// Face configuration values read from tensor shapes.
#[derive(Debug, Clone, PartialEq)]
pub(crate) struct InferredFace {
    pub ch: usize,
    pub ch_multi: Vec<usize>,
    pub in_channel: usize,
    pub out_channel: usize,
    pub num_identity_classes: usize,
    pub audio_dim: usize,
    /// `None` when there is no level to tell from.
    pub activation_present: Option<bool>,
    pub norm_params_present: bool,
    pub style_input: bool,
    pub posterior_classes: usize,
}

/// Intermediate tensors (for parity tests): names as in the fixtures.
#[derive(Debug, Default)]
pub struct FaceTrace {
    /// `(B, ch, T)` after the 1×1 input conv and SiLU.
    pub enc_in_embed: Option<Tensor>,
    /// `(B, ch, T)` after the first infusion.
    pub enc_in_infuse: Option<Tensor>,
    /// Bottleneck `(B, C_L, T/2^L)`.
    pub enc_out: Option<Tensor>,
    /// `(B, T, ch)` after the style add (input of `out_embed`).
    pub dec_pre_out: Option<Tensor>,
}

/// The loaded face denoiser (without the audio encoder, which runs once per clip).
pub struct FaceUnet {
    cfg: FaceUnetConfig,
    in_embed: FrameLinear,
    time: TimeEmbedding,
    in_infuse: Infusion,
    enc_down: Vec<ResampleBlock>,
    enc_infuse: Vec<Infusion>,
    dec_up: Vec<ResampleBlock>,
    dec_infuse: Vec<Infusion>,
    style_map: FrameLinear,
    /// `Some` with [`FaceUnetConfig::style_input`].
    style_embed: Option<FrameLinear>,
    out_embed: FrameLinear,
    /// `Some` with [`FaceUnetConfig::posterior_classes`].
    audio_posterior: Option<FrameLinear>,
    audio_feature_map: FrameLinear,
}

/// Name of the input style embedding ([`FaceUnetConfig::style_input`]).
const STYLE_EMBED: &str = "encoder.style_embed.weight";
/// Name of the phoneme head that makes posteriors ([`FaceUnetConfig::posterior_classes`]).
pub const POSTERIOR: &str = "audio_posterior.weight";
/// Name of the phoneme head's bias.
pub const POSTERIOR_BIAS: &str = "audio_posterior.bias";

impl FaceUnet {
    /// The motion input and output projections (15069 wide on the official model, most of
    /// the denoiser's multiply work at width 64) in bfloat16 on AMX tiles; false without AMX.
    pub fn use_bf16_projections(&mut self) -> bool {
        self.in_embed.use_bf16() & self.out_embed.use_bf16()
    }

    /// Loads every denoiser tensor with its expected shape; tensors under `encoder.`/`decoder.`/
    /// `audio_feature_map.` that the configuration does not explain are an error (strict load).
    pub fn load(cfg: &FaceUnetConfig, w: &WeightMap, dev: &Device) -> Result<Self> {
        cfg.validate()?;
        let ch = cfg.ch;
        let widths = level_widths(ch, &cfg.ch_multi)?;
        let act = cfg.activation;
        let pad = cfg.padding_type;
        let in_embed = FrameLinear::load_conv1x1("encoder.in_embed.0", cfg.in_channel, ch, w, dev)?;
        let time = TimeEmbedding::load(ch, w, dev)?;
        let in_infuse =
            Infusion::load("encoder.in_infuse", 2 * ch, ch, act, cfg.norm, pad, w, dev)?;
        let Levels {
            enc_down,
            enc_infuse,
            dec_up,
            dec_infuse,
        } = Levels::load(&widths, "", |c| 2 * c, act, cfg.norm, pad, w, dev)?;
        let style_map = FrameLinear::load(
            "decoder.style_map",
            cfg.num_identity_classes,
            ch,
            false,
            w,
            dev,
        )?;
        let style_embed = FrameLinear::load_style(
            cfg.style_input,
            "encoder.style_embed",
            cfg.num_identity_classes,
            ch,
            w,
            dev,
        )?;
        let out_embed = FrameLinear::load("decoder.out_embed", ch, cfg.out_channel, true, w, dev)?;
        let audio_posterior = match cfg.posterior_classes {
            0 => None,
            k => Some(FrameLinear::load(
                "audio_posterior",
                cfg.audio_dim,
                k,
                true,
                w,
                dev,
            )?),
        };
        let audio_feature_map =
            FrameLinear::load("audio_feature_map", cfg.audio_map_input(), ch, true, w, dev)?;
        w.ensure_all_used(&[
            "encoder.",
            "decoder.",
            "audio_feature_map.",
            "audio_posterior.",
        ])?;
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
            style_embed,
            out_embed,
            audio_posterior,
            audio_feature_map,
        })
    }

    pub(crate) fn config(&self) -> &FaceUnetConfig {
        &self.cfg
    }

    /// Number of diffusion steps the positional table can index.
    pub fn max_timesteps(&self) -> usize {
        self.time.max_timesteps()
    }

    /// `audio_feature_map`: wav2vec2 hidden states `(B, T, audio_dim)` → denoiser features
    /// `(B, T, ch)`, through the phoneme posteriors when the model has them.
    pub fn map_audio(&self, hidden: &Tensor) -> Result<Tensor> {
        self.map_audio_tempered(hidden, None)
    }

    /// [`Self::map_audio`] with the posterior logits of batch item `b` multiplied by
    /// `inv_tau[b]` (`(B, 1, 1)`, i.e. divided by a temperature τ) before the softmax. Training
    /// uses it so the face also learns from less certain posteriors; `None` is `map_audio`.
    pub fn map_audio_tempered(&self, hidden: &Tensor, inv_tau: Option<&Tensor>) -> Result<Tensor> {
        check_btc(
            "wav2vec2 hidden states",
            hidden,
            None,
            None,
            self.cfg.audio_dim,
        )?;
        match (&self.audio_posterior, inv_tau) {
            (None, None) => self.audio_feature_map.forward(hidden),
            (None, Some(_)) => Err(Error::Config(
                "posterior tempering needs a face that reads phoneme posteriors (posterior_classes)"
                    .into(),
            )),
            (Some(head), inv_tau) => {
                let mut logits = head.forward(hidden)?;
                if let Some(s) = inv_tau {
                    logits = logits.broadcast_mul(s)?;
                }
                let p = candle_nn::ops::softmax(&logits, candle_core::D::Minus1)?;
                self.audio_feature_map.forward(&p)
            }
        }
    }

    /// The checkpoint's own wav2vec2 (`audio_encoder.*`, fine-tuned with the face model, which is
    /// why the authors use it rather than the stock weights). `cfg` is its architecture
    /// (`Wav2Vec2Config::base()` for the released models); its width must match `audio_dim`.
    pub fn load_audio_encoder(
        &self,
        w: &WeightMap,
        cfg: &Wav2Vec2Config,
        dev: &Device,
    ) -> Result<Wav2Vec2Model> {
        if cfg.hidden_size != self.cfg.audio_dim {
            return Err(Error::Config(format!(
                "wav2vec2 hidden size {} does not match the face model's audio_feature_map input {}",
                cfg.hidden_size, self.cfg.audio_dim
            )));
        }
        let prefix = "audio_encoder.";
        let tensors: HashMap<String, Tensor> = w
            .tensors()
            .iter()
            .filter_map(|(k, t)| k.strip_prefix(prefix).map(|s| (s.to_string(), t.clone())))
            .collect();
        if tensors.is_empty() {
            return Err(Error::MissingTensor {
                name: "audio_encoder.* (this face checkpoint has no embedded wav2vec2)".into(),
            });
        }
        Wav2Vec2Model::load(VarBuilder::from_tensors(tensors, DType::F32, dev), cfg)
    }

    /// Audio → denoiser features, as the authors' `encode_audio`: wav2vec2 in 3DiFACE order
    /// (CNN, interpolation to `frames`, projection, transformer), then `audio_feature_map`.
    /// `audio`: `(B, samples)` processor-normalised 16 kHz. Deterministic: compute once per clip.
    pub fn encode_audio(
        &self,
        w2v: &Wav2Vec2Model,
        audio: &Tensor,
        frames: usize,
    ) -> Result<Tensor> {
        let out = w2v.forward_3diface(audio, frames)?;
        self.map_audio(&out.last_hidden_state.to_device(self.out_embed_device())?)
    }

    fn out_embed_device(&self) -> &Device {
        self.audio_feature_map.device()
    }

    /// x0 prediction. `x_t`: `(B, T, in_channel)`, `t`: one step index per batch item,
    /// `audio_feat`: `(B, T, ch)` (zeros for the unconditional branch), `one_hot`: `(B, classes)`.
    pub fn forward(
        &self,
        x_t: &Tensor,
        t: &[usize],
        audio_feat: &Tensor,
        one_hot: &Tensor,
    ) -> Result<Tensor> {
        self.out_embed
            .forward(&self.hidden_impl(x_t, 1, t, audio_feat, one_hot, None)?)
    }

    /// As [`forward`](Self::forward), also returning the intermediate tensors.
    pub fn forward_traced(
        &self,
        x_t: &Tensor,
        t: &[usize],
        audio_feat: &Tensor,
        one_hot: &Tensor,
    ) -> Result<(Tensor, FaceTrace)> {
        let mut trace = FaceTrace::default();
        let hidden = self.hidden_impl(x_t, 1, t, audio_feat, one_hot, Some(&mut trace))?;
        let out = self.out_embed.forward(&hidden)?;
        Ok((out, trace))
    }

    /// Classifier-free guidance as the authors' wrapper: cond and uncond (audio features zeroed)
    /// evaluated as one batch of 2, result `uncond + scale·(cond − uncond)`.
    /// Inputs have batch 1. Returns `(cond, uncond, guided)`.
    pub fn forward_cfg(
        &self,
        x_t: &Tensor,
        t: usize,
        audio_feat: &Tensor,
        one_hot: &Tensor,
        scale: f64,
    ) -> Result<(Tensor, Tensor, Tensor)> {
        let out = self
            .out_embed
            .forward(&self.cfg_hidden(x_t, t, audio_feat, one_hot)?)?;
        // In f32 and in the wrapper's order: uncond + scale·(cond − uncond), one pass.
        let v = out.flatten_all()?.to_vec1::<f32>()?;
        let (c, u) = v.split_at(v.len() / 2);
        let s = scale as f32;
        let g: Vec<f32> = c.iter().zip(u).map(|(&c, &u)| u + s * (c - u)).collect();
        let shape = x_t.dims();
        let dev = x_t.device();
        Ok((
            Tensor::from_slice(c, shape, dev)?,
            Tensor::from_slice(u, shape, dev)?,
            Tensor::from_vec(g, shape, dev)?,
        ))
    }

    /// The guided x0 of [`forward_cfg`](Self::forward_cfg) alone, for sampling. The output
    /// projection is affine, so `uncond + scale·(cond − uncond)` is taken on the `ch`-wide hidden
    /// state before it: one projection instead of two and no pass over the two full outputs.
    /// Equal to `forward_cfg(..).2` up to f32 rounding (the order of the sums differs).
    pub fn forward_guided(
        &self,
        x_t: &Tensor,
        t: usize,
        audio_feat: &Tensor,
        one_hot: &Tensor,
        scale: f64,
    ) -> Result<Tensor> {
        let h = self.cfg_hidden(x_t, t, audio_feat, one_hot)?;
        let (c, u) = (h.narrow(0, 0, 1)?, h.narrow(0, 1, 1)?);
        let g = (&u + ((c - &u)? * scale)?)?;
        self.out_embed.forward(&g)
    }

    /// Hidden states `(2, T, ch)` of the conditional and the unconditional (audio zeroed) branch
    /// for a batch-1 input.
    fn cfg_hidden(
        &self,
        x_t: &Tensor,
        t: usize,
        audio_feat: &Tensor,
        one_hot: &Tensor,
    ) -> Result<Tensor> {
        let (b, frames) = check_btc("x_t", x_t, Some(1), None, self.cfg.in_channel)?;
        check_btc(
            "audio features",
            audio_feat,
            Some(b),
            Some(frames),
            self.cfg.ch,
        )?;
        let a2 = Tensor::cat(&[audio_feat, &audio_feat.zeros_like()?], 0)?;
        let o2 = Tensor::cat(&[one_hot, one_hot], 0)?;
        // Both branches see the same x_t, so its 1×1 input projection (the largest layer with
        // the output projection) is computed once and shared by the batch of 2.
        self.hidden_impl(x_t, 2, &[t, t], &a2, &o2, None)
    }

    /// The full-rate audio `(B, ch, T)` as a level with `cur_t` steps sees it: `(B, ch·T/cur_t,
    /// cur_t)`, row-major (official) or frame-aligned ([`FaceUnetConfig::aligned_audio`]).
    fn level_audio(&self, audio: &Tensor, cur_t: usize) -> Result<Tensor> {
        let (b, c, frames) = audio.dims3()?;
        if !self.cfg.aligned_audio {
            return Ok(audio.reshape((b, (), cur_t))?);
        }
        let f = frames / cur_t;
        Ok(audio
            .reshape((b, c, cur_t, f))?
            .transpose(2, 3)?
            .contiguous()?
            .reshape((b, c * f, cur_t))?)
    }

    /// Everything before the output projection: `(B, T, ch)`. `x_t` has batch `B / repeat`;
    /// each of its items is used for `repeat` consecutive batch items of the other inputs.
    fn hidden_impl(
        &self,
        x_t: &Tensor,
        repeat: usize,
        t: &[usize],
        audio_feat: &Tensor,
        one_hot: &Tensor,
        mut trace: Option<&mut FaceTrace>,
    ) -> Result<Tensor> {
        let cfg = &self.cfg;
        let (b0, frames) = check_btc("x_t", x_t, None, None, cfg.in_channel)?;
        let b = b0 * repeat;
        check_btc("audio features", audio_feat, Some(b), Some(frames), cfg.ch)?;
        check_frames(frames, cfg.levels())?;
        if t.len() != b {
            return Err(Error::InvalidInput(format!(
                "{} timesteps given for a batch of {b}",
                t.len()
            )));
        }
        if one_hot.dims() != [b, cfg.num_identity_classes] {
            return Err(Error::InvalidInput(format!(
                "identity one-hot has shape {:?}, expected ({b}, {})",
                one_hot.dims(),
                cfg.num_identity_classes
            )));
        }
        // Audio stays channels-first and contiguous: the level reshapes are row-major views of it.
        let audio = audio_feat.transpose(1, 2)?.contiguous()?;
        let x = self
            .in_embed
            .forward(x_t)?
            .transpose(1, 2)?
            .contiguous()?
            .silu()?;
        let x = if repeat > 1 {
            let (_, c, _) = x.dims3()?;
            x.unsqueeze(1)?
                .broadcast_as((b0, repeat, c, frames))?
                .reshape((b, c, frames))?
        } else {
            x
        };
        if let Some(tr) = trace.as_deref_mut() {
            tr.enc_in_embed = Some(x.clone());
        }
        let x = x.broadcast_add(&self.time.forward(t)?)?;
        let x = match &self.style_embed {
            // (B, 1, ch) → (B, ch, 1), broadcast over the frames.
            Some(e) => x.broadcast_add(&e.forward(&one_hot.unsqueeze(1)?)?.transpose(1, 2)?)?,
            None => x,
        };
        let mut x = self.in_infuse.forward(&x, &audio)?;
        if let Some(tr) = trace.as_deref_mut() {
            tr.enc_in_infuse = Some(x.clone());
        }
        let mut cur_t = frames;
        for (down, inf) in self.enc_down.iter().zip(&self.enc_infuse) {
            x = down.forward(&x)?;
            cur_t /= 2;
            x = inf.forward(&x, &self.level_audio(&audio, cur_t)?)?;
        }
        if let Some(tr) = trace.as_deref_mut() {
            tr.enc_out = Some(x.clone());
        }
        for (up, inf) in self.dec_up.iter().zip(&self.dec_infuse) {
            x = up.forward(&x)?;
            cur_t *= 2;
            x = inf.forward(&x, &self.level_audio(&audio, cur_t)?)?;
        }
        let style = self.style_map.forward(&one_hot.unsqueeze(1)?)?; // (B, 1, ch)
        let x = x.transpose(1, 2)?.broadcast_add(&style)?.contiguous()?;
        if let Some(tr) = trace {
            tr.dec_pre_out = Some(x.clone());
        }
        Ok(x)
    }
}
