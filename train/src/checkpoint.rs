//! Trainable weights of a denoiser (named `Var`s in the checkpoint key layout the loaders read,
//! plus fixed buffers, initialised by the model crate's `unet_init`), AdamW with saveable moments, and the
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

use crate::{Error, Result};
use facecast_model::models::face_unet::FaceUnetConfig;
use facecast_model::models::head_unet::HeadUnetConfig;
use facecast_model::models::unet_blocks::{matching, WeightMap};
use facecast_model::models::unet_init::UnetInit;

/// The weights of one denoiser: trainable `Var`s and fixed buffers (the sinusoidal table).
pub struct ParamSet {
    vars: BTreeMap<String, Var>,
    buffers: BTreeMap<String, Tensor>,
}

impl ParamSet {
    fn from_init(init: UnetInit) -> Result<Self> {
        let mut vars = BTreeMap::new();
        for (name, t) in init.weights {
            vars.insert(name, Var::from_tensor(&t)?);
        }
        Ok(Self {
            vars,
            buffers: init.buffers,
        })
    }

    /// Fresh face weights; the timestep table covers `steps` diffusion steps.
    pub fn init_face(cfg: &FaceUnetConfig, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        Self::from_init(UnetInit::face(cfg, steps, seed, dev)?)
    }

    /// Fresh head weights; the timestep table covers `steps` diffusion steps.
    pub fn init_head(cfg: &HeadUnetConfig, steps: usize, seed: u64, dev: &Device) -> Result<Self> {
        Self::from_init(UnetInit::head(cfg, steps, seed, dev)?)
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
