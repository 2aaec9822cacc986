//! The training initialisation of the face and head U-Nets in the checkpoint key layout their
//! loaders read: torch's default init for every convolution and linear layer (the head's output
//! layer at zero, as the official head's `final_layer_zero_init`) and the sinusoidal timestep
//! table. Training starts from it; [`super::random_unet`] uses it for official-size test models.

use std::collections::BTreeMap;

use candle_core::{Device, Tensor};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use super::face_unet::FaceUnetConfig;
use super::head_unet::HeadUnetConfig;
use super::unet_blocks::{level_widths, NormKind};
use crate::{Error, Result};

/// How a tensor starts.
#[derive(Debug, Clone, Copy)]
enum Init {
    /// torch's default for Linear/Conv: U(−1/√fan_in, 1/√fan_in) for weight and bias.
    Uniform(usize),
    Zeros,
    Ones,
}

struct Specs(Vec<(String, Vec<usize>, Init)>);

impl Specs {
    fn conv(&mut self, prefix: &str, c_out: usize, c_in: usize, k: usize) {
        let fan = c_in * k;
        self.0.push((
            format!("{prefix}.weight"),
            vec![c_out, c_in, k],
            Init::Uniform(fan),
        ));
        self.0
            .push((format!("{prefix}.bias"), vec![c_out], Init::Uniform(fan)));
    }
    /// ConvTranspose1d weight `[in, out, k]`; torch's fan_in is `out·k` for it.
    fn conv_t(&mut self, prefix: &str, c_in: usize, c_out: usize, k: usize) {
        let fan = c_out * k;
        self.0.push((
            format!("{prefix}.weight"),
            vec![c_in, c_out, k],
            Init::Uniform(fan),
        ));
        self.0
            .push((format!("{prefix}.bias"), vec![c_out], Init::Uniform(fan)));
    }
    fn linear(&mut self, prefix: &str, c_out: usize, c_in: usize, bias: bool, zero: bool) {
        let init = if zero {
            Init::Zeros
        } else {
            Init::Uniform(c_in)
        };
        self.0
            .push((format!("{prefix}.weight"), vec![c_out, c_in], init));
        if bias {
            self.0.push((format!("{prefix}.bias"), vec![c_out], init));
        }
    }
    fn norm(&mut self, prefix: &str, c: usize, norm: Option<NormKind>) -> Result<()> {
        match norm {
            None | Some(NormKind::Instance) | Some(NormKind::InstanceGroupNoAffine) => Ok(()),
            Some(NormKind::Group) | Some(NormKind::Layer) => {
                self.0.push((format!("{prefix}.weight"), vec![c], Init::Ones));
                self.0.push((format!("{prefix}.bias"), vec![c], Init::Zeros));
                Ok(())
            }
            Some(k @ (NormKind::Batch | NormKind::BatchNoAffine)) => Err(Error::Config(format!(
                "training with norm {k:?} is not supported (batch statistics are not tracked); use Group, Layer, instance or None"
            ))),
        }
    }
    /// Encoder down and decoder up levels for widths `w`: `mle_layers.{i}` (conv k2 or
    /// transposed conv k2, then conv k3 at `act_idx`) and the infusion conv at
    /// `infusion_layers.{i}{infusion}.0` with `infusion_in(width)` inputs and its norm.
    fn levels(
        &mut self,
        w: &[usize],
        act_idx: usize,
        infusion: &str,
        infusion_in: impl Fn(usize) -> usize,
        norm: Option<NormKind>,
    ) -> Result<()> {
        let rev: Vec<usize> = w.iter().rev().copied().collect();
        for (side, widths) in [("encoder", w), ("decoder", rev.as_slice())] {
            for i in 0..widths.len() - 1 {
                let (bi, bo) = (widths[i], widths[i + 1]);
                let m = format!("{side}.mle_layers.{i}.mle_layer");
                if side == "encoder" {
                    self.conv(&format!("{m}.0"), bo, bi, 2);
                } else {
                    self.conv_t(&format!("{m}.0"), bi, bo, 2);
                }
                self.conv(&format!("{m}.{act_idx}"), bo, bo, 3);
                let f = format!("{side}.infusion_layers.{i}{infusion}");
                self.conv(&format!("{f}.0"), bo, infusion_in(bo), 3);
                self.norm(&format!("{f}.{act_idx}"), bo, norm)?;
            }
        }
        Ok(())
    }

    fn time(&mut self, ch: usize) {
        self.linear("encoder.embed_timestep.time_embed.0", ch, ch, true, false);
        self.linear("encoder.embed_timestep.time_embed.2", ch, ch, true, false);
    }
}

/// The sinusoidal position table of the timestep embedder (`PositionalEncoding`, MDM layout).
pub fn positional_table(len: usize, ch: usize) -> Vec<f32> {
    let mut pe = vec![0f32; len * ch];
    for pos in 0..len {
        for i in (0..ch).step_by(2) {
            let div = (-(i as f64) * (10000f64).ln() / ch as f64).exp();
            pe[pos * ch + i] = (pos as f64 * div).sin() as f32;
            if i + 1 < ch {
                pe[pos * ch + i + 1] = (pos as f64 * div).cos() as f32;
            }
        }
    }
    pe
}

fn face_specs(cfg: &FaceUnetConfig) -> Result<Specs> {
    cfg.validate()?;
    let ch = cfg.ch;
    let w = level_widths(ch, &cfg.ch_multi)?;
    let act_idx = if cfg.activation.is_some() { 2 } else { 1 };
    let mut s = Specs(Vec::new());
    s.conv("encoder.in_embed.0", ch, cfg.in_channel, 1);
    s.time(ch);
    s.conv("encoder.in_infuse.0", ch, 2 * ch, 3);
    s.norm(&format!("encoder.in_infuse.{act_idx}"), ch, cfg.norm)?;
    // The face's infusion concatenates audio of the level's own width.
    s.levels(&w, act_idx, "", |c| 2 * c, cfg.norm)?;
    s.linear(
        "decoder.style_map",
        ch,
        cfg.num_identity_classes,
        false,
        false,
    );
    if cfg.style_input {
        s.linear(
            "encoder.style_embed",
            ch,
            cfg.num_identity_classes,
            false,
            false,
        );
    }
    s.linear("decoder.out_embed", cfg.out_channel, ch, true, false);
    // With posteriors the map reads the class probabilities; the posterior head itself is the
    // frozen encoder's, set as a buffer (`ParamSet::set_buffer`), not trained.
    s.linear("audio_feature_map", ch, cfg.audio_map_input(), true, false);
    Ok(s)
}

fn head_specs(cfg: &HeadUnetConfig) -> Result<Specs> {
    cfg.validate()?;
    let ch = cfg.ch;
    let w = level_widths(ch, &cfg.ch_multi)?;
    let act_idx = if cfg.activation.is_some() { 2 } else { 1 };
    let mut s = Specs(Vec::new());
    s.conv("encoder.in_embed.0", ch, cfg.in_channel, 1);
    s.time(ch);
    s.conv("encoder.in_infuse.mle_layer.0", ch, 2 * ch, 3);
    s.norm(
        &format!("encoder.in_infuse.mle_layer.{act_idx}"),
        ch,
        cfg.norm,
    )?;
    // The head's audio stays `ch` wide at every level.
    s.levels(&w, act_idx, ".mle_layer", |c| c + ch, cfg.norm)?;
    if cfg.use_identity {
        s.linear(
            "decoder.style_map",
            ch,
            cfg.num_identity_classes,
            false,
            false,
        );
    }
    let out = if cfg.final_activation.is_some() {
        "decoder.out_embed.0"
    } else {
        "decoder.out_embed"
    };
    // final_layer_zero_init=True in the official head model.
    s.linear(out, cfg.out_channel, ch, true, true);
    Ok(s)
}

/// Name of the timestep embedder's position table in a checkpoint.
pub const PE_NAME: &str = "encoder.PPE.pe";

/// Fresh weights of one U-Net: the trainable tensors and the fixed buffers (the timestep table).
pub struct UnetInit {
    /// Trainable tensors by checkpoint name.
    pub weights: BTreeMap<String, Tensor>,
    /// Fixed tensors by checkpoint name.
    pub buffers: BTreeMap<String, Tensor>,
}

impl UnetInit {
    fn from_specs(specs: Specs, ch: usize, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut weights = BTreeMap::new();
        for (name, shape, init) in specs.0 {
            let n: usize = shape.iter().product();
            let v: Vec<f32> = match init {
                Init::Zeros => vec![0.0; n],
                Init::Ones => vec![1.0; n],
                Init::Uniform(fan) => {
                    let b = 1.0 / (fan.max(1) as f32).sqrt();
                    (0..n).map(|_| rng.random_range(-b..b)).collect()
                }
            };
            let t = Tensor::from_vec(v, shape.as_slice(), dev)?;
            weights.insert(name, t);
        }
        let pe = Tensor::from_vec(positional_table(steps, ch), (steps, 1, ch), dev)?;
        let mut buffers = BTreeMap::new();
        buffers.insert(PE_NAME.to_string(), pe);
        Ok(Self { weights, buffers })
    }

    /// A face U-Net for `cfg`, seeded; the timestep table covers `steps` diffusion steps.
    pub fn face(cfg: &FaceUnetConfig, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        Self::from_specs(face_specs(cfg)?, cfg.ch, steps, seed, dev)
    }

    /// A head U-Net for `cfg`, seeded; the timestep table covers `steps` diffusion steps.
    pub fn head(cfg: &HeadUnetConfig, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        Self::from_specs(head_specs(cfg)?, cfg.ch, steps, seed, dev)
    }

    /// Every tensor, weights and buffers, by name.
    pub fn into_tensors(self) -> std::collections::HashMap<String, Tensor> {
        self.weights.into_iter().chain(self.buffers).collect()
    }
}
