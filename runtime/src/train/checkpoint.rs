//! Trainable weights of a denoiser (named `Var`s in the checkpoint key layout the loaders read,
//! plus fixed buffers), their seeded initialisation, AdamW with saveable moments, and the
//! safetensors files of a training checkpoint.
//!
//! The optimiser is candle_nn's AdamW update, step for step (tests/train_loop.rs compares them),
//! re-implemented only because candle_nn::AdamW keeps its moments private and a resumed run must
//! continue from the same moments to give the same weights.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::backprop::GradStore;
use candle_core::{DType, Device, Tensor, Var};
use candle_nn::ParamsAdamW;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

use crate::models::face_unet::FaceUnetConfig;
use crate::models::head_unet::HeadUnetConfig;
use crate::models::unet_blocks::{level_widths, matching, NormKind, WeightMap};
use crate::{Error, Result};

/// How a tensor starts.
#[derive(Debug, Clone, Copy)]
enum Init {
    /// torch's default for Linear/Conv: U(−1/√fan_in, 1/√fan_in) for weight and bias.
    Uniform(usize),
    Zeros,
    Ones,
}

/// The weights of one denoiser: trainable `Var`s and fixed buffers (the sinusoidal table).
pub struct ParamSet {
    vars: BTreeMap<String, Var>,
    buffers: BTreeMap<String, Tensor>,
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

const PE_NAME: &str = "encoder.PPE.pe";

impl ParamSet {
    fn from_specs(specs: Specs, ch: usize, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let mut vars = BTreeMap::new();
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
            vars.insert(name, Var::from_tensor(&t)?);
        }
        let pe = Tensor::from_vec(positional_table(steps, ch), (steps, 1, ch), dev)?;
        let mut buffers = BTreeMap::new();
        buffers.insert(PE_NAME.to_string(), pe);
        Ok(Self { vars, buffers })
    }

    /// Fresh face weights; the timestep table covers `steps` diffusion steps.
    pub fn init_face(cfg: &FaceUnetConfig, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        Self::from_specs(face_specs(cfg)?, cfg.ch, steps, seed, dev)
    }

    pub fn init_head(cfg: &HeadUnetConfig, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        Self::from_specs(head_specs(cfg)?, cfg.ch, steps, seed, dev)
    }

    /// Weights read from a checkpoint: tensors under `encoder.`/`decoder.`/`audio_feature_map.`
    /// become trainable except the position tables; the phoneme posterior head
    /// (`audio_posterior.*`) is kept frozen; everything else (an embedded `audio_encoder.*`)
    /// is left out.
    pub fn from_tensors(tensors: &HashMap<String, Tensor>) -> Result<Self> {
        let mut vars = BTreeMap::new();
        let mut buffers = BTreeMap::new();
        for (k, t) in tensors {
            let t = t.to_dtype(DType::F32)?;
            if k.ends_with(".pe") || k.starts_with("audio_posterior.") {
                buffers.insert(k.clone(), t);
            } else if k.starts_with("encoder.")
                || k.starts_with("decoder.")
                || k.starts_with("audio_feature_map.")
            {
                vars.insert(k.clone(), Var::from_tensor(&t)?);
            }
        }
        if vars.is_empty() {
            return Err(Error::Config(
                "the checkpoint has no denoiser tensors".into(),
            ));
        }
        Ok(Self { vars, buffers })
    }

    /// Adds or replaces a frozen tensor (saved and loaded with the weights, never trained).
    pub fn set_buffer(&mut self, name: &str, t: Tensor) {
        self.buffers.insert(name.to_string(), t);
    }

    /// The current values as the loaders' weight map (sharing the variables' storage, so a
    /// model built from it is part of the autograd graph).
    pub fn weights(&self) -> WeightMap {
        let mut m: HashMap<String, Tensor> = self
            .vars
            .iter()
            .map(|(k, v)| (k.clone(), v.as_tensor().clone()))
            .collect();
        for (k, t) in &self.buffers {
            m.insert(k.clone(), t.clone());
        }
        WeightMap::new(m)
    }

    pub fn names(&self) -> impl Iterator<Item = &String> {
        self.vars.keys()
    }

    pub fn var(&self, name: &str) -> Option<&Var> {
        self.vars.get(name)
    }

    /// Variables whose name starts with one of `prefixes` (all of them when empty).
    pub fn select(&self, prefixes: &[&str]) -> Vec<(String, Var)> {
        self.vars
            .iter()
            .filter(|(k, _)| prefixes.is_empty() || prefixes.iter().any(|p| k.starts_with(p)))
            .map(|(k, v)| (k.clone(), v.clone()))
            .collect()
    }

    /// All tensors (variables and buffers), detached copies.
    pub fn snapshot(&self) -> Result<HashMap<String, Tensor>> {
        let mut m = HashMap::new();
        for (k, v) in &self.vars {
            m.insert(k.clone(), v.as_tensor().detach().copy()?);
        }
        for (k, t) in &self.buffers {
            m.insert(k.clone(), t.clone());
        }
        Ok(m)
    }

    /// Overwrites the variables with tensors of the same names and shapes.
    pub fn assign(&self, tensors: &HashMap<String, Tensor>) -> Result<()> {
        for (k, v) in &self.vars {
            let t = matching(tensors, k, v.dims())?;
            v.set(&t.to_dtype(DType::F32)?)?;
        }
        Ok(())
    }

    pub fn save(&self, path: &Path, extra: &HashMap<String, Tensor>) -> Result<()> {
        let mut m = self.snapshot()?;
        for (k, t) in extra {
            m.insert(k.clone(), t.clone());
        }
        save_tensors(&m, path)
    }
}

pub fn save_tensors(m: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    candle_core::safetensors::save(m, path).map_err(|e| Error::File {
        path: path.to_path_buf(),
        message: format!("cannot write safetensors: {e}"),
    })
}

pub fn load_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    candle_core::safetensors::load(path, &Device::Cpu).map_err(|e| Error::File {
        path: path.to_path_buf(),
        message: format!("cannot read safetensors: {e}"),
    })
}

/// AdamW exactly as `candle_nn::AdamW::step`, with moments that can be saved and restored.
pub struct AdamW {
    params: ParamsAdamW,
    step_t: usize,
    vars: Vec<(String, Var, Var, Var)>,
}

impl AdamW {
    pub fn new(vars: Vec<(String, Var)>, params: ParamsAdamW) -> Result<Self> {
        let vars = vars
            .into_iter()
            .map(|(n, v)| {
                let m = Var::zeros(v.shape(), v.dtype(), v.device())?;
                let s = Var::zeros(v.shape(), v.dtype(), v.device())?;
                Ok((n, v, m, s))
            })
            .collect::<Result<Vec<_>>>()?;
        Ok(Self {
            params,
            step_t: 0,
            vars,
        })
    }

    pub fn steps_taken(&self) -> usize {
        self.step_t
    }

    pub fn step(&mut self, grads: &GradStore) -> Result<()> {
        self.step_t += 1;
        let p = &self.params;
        let lr_lambda = p.lr * p.weight_decay;
        let scale_m = 1f64 / (1f64 - p.beta1.powi(self.step_t as i32));
        let scale_v = 1f64 / (1f64 - p.beta2.powi(self.step_t as i32));
        for (_, theta, m, v) in &self.vars {
            if let Some(g) = grads.get(theta) {
                let next_m = ((m.as_tensor() * p.beta1)? + (g * (1.0 - p.beta1))?)?;
                let next_v = ((v.as_tensor() * p.beta2)? + (g.sqr()? * (1.0 - p.beta2))?)?;
                let m_hat = (&next_m * scale_m)?;
                let v_hat = (&next_v * scale_v)?;
                let next_theta = (theta.as_tensor() * (1f64 - lr_lambda))?;
                let adjusted = (m_hat / (v_hat.sqrt()? + p.eps)?)?;
                let next_theta = (next_theta - (adjusted * p.lr)?)?;
                m.set(&next_m)?;
                v.set(&next_v)?;
                theta.set(&next_theta)?;
            }
        }
        Ok(())
    }

    pub fn backward_step(&mut self, loss: &Tensor) -> Result<()> {
        let grads = loss.backward()?;
        self.step(&grads)
    }

    /// Moments as `m.NAME` / `v.NAME` and the step count as `step` (f64 scalar).
    pub fn state(&self) -> Result<HashMap<String, Tensor>> {
        let mut out = HashMap::new();
        for (n, _, m, v) in &self.vars {
            out.insert(format!("m.{n}"), m.as_tensor().copy()?);
            out.insert(format!("v.{n}"), v.as_tensor().copy()?);
        }
        out.insert(
            "step".into(),
            Tensor::new(self.step_t as f64, &Device::Cpu)?,
        );
        Ok(out)
    }

    pub fn restore(&mut self, state: &HashMap<String, Tensor>) -> Result<()> {
        for (n, _, m, v) in &self.vars {
            for (pre, var) in [("m", m), ("v", v)] {
                let key = format!("{pre}.{n}");
                let t = state
                    .get(&key)
                    .ok_or_else(|| Error::MissingTensor { name: key.clone() })?;
                if t.dims() != var.dims() {
                    return Err(Error::TensorShape {
                        name: key,
                        expected: var.dims().to_vec(),
                        found: t.dims().to_vec(),
                    });
                }
                var.set(t)?;
            }
        }
        let step = state
            .get("step")
            .ok_or_else(|| Error::MissingTensor {
                name: "step (optimizer state)".into(),
            })?
            .to_scalar::<f64>()?;
        if !(step >= 0.0 && step.fract() == 0.0) {
            return Err(Error::Config(format!(
                "optimizer step {step} is not a count"
            )));
        }
        self.step_t = step as usize;
        Ok(())
    }
}
