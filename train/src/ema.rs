//! Exponential moving average of the trained weights (`facecast train --ema DECAY`), the usual
//! companion of diffusion training: the average of the last ~1/(1−decay) steps' weights samples
//! with less of the optimiser's step-to-step noise than the last weights do.
//!
//! After update n (counting from 0) the average is `d·avg + (1−d)·w` with
//! `d = min(decay, (1 + n) / (10 + n))`, so the first updates follow the weights closely instead of
//! remembering the random initialisation.

use std::collections::HashMap;

use candle_core::Tensor;

use super::checkpoint::ParamSet;
use crate::{Error, Result};
use facecast_model::models::unet_blocks::{matching, WeightMap};

/// A decay is within [0, 1) (0: the average is the last weights; `facecast train` reads 0 as off).
pub fn check_decay(decay: f64, what: &str) -> Result<()> {
    if (0.0..1.0).contains(&decay) {
        Ok(())
    } else {
        Err(Error::InvalidInput(format!(
            "{what} {decay} must be within [0, 1) (0 is off)"
        )))
    }
}

pub struct Ema {
    decay: f64,
    /// The averaged variables, by name (buffers are not averaged: they never change).
    average: HashMap<String, Tensor>,
}

impl Ema {
    /// Starts the average at the parameters' current values.
    pub fn new(params: &ParamSet, decay: f64) -> Result<Self> {
        check_decay(decay, "EMA decay")?;
        let mut average = HashMap::new();
        for (name, v) in params.select(&[]) {
            average.insert(name, v.as_tensor().detach().copy()?);
        }
        Ok(Self { decay, average })
    }

    /// The decay of update `n` (0-based).
    pub fn decay_at(&self, n: usize) -> f64 {
        self.decay.min((1.0 + n as f64) / (10.0 + n as f64))
    }

    /// Folds the parameters' current values in, as update `n` (0-based: the optimiser steps
    /// taken before this one, so a resumed run continues the same sequence).
    pub fn update(&mut self, params: &ParamSet, n: usize) -> Result<()> {
        let d = self.decay_at(n);
        for (name, avg) in self.average.iter_mut() {
            let w = params
                .var(name)
                .ok_or_else(|| Error::MissingTensor { name: name.clone() })?
                .as_tensor()
                .detach();
            *avg = ((&*avg * d)? + (w * (1.0 - d))?)?;
        }
        Ok(())
    }

    /// The averaged variables, for a checkpoint or [`ParamSet::assign`].
    pub fn tensors(&self) -> &HashMap<String, Tensor> {
        &self.average
    }

    /// Replaces the average with a checkpoint's.
    pub fn restore(&mut self, tensors: &HashMap<String, Tensor>) -> Result<()> {
        for (name, avg) in self.average.iter_mut() {
            *avg = matching(tensors, name, avg.dims())?.clone();
        }
        Ok(())
    }

    /// The loaders' weight map of the averaged model: the average in place of the variables,
    /// the parameters' buffers as they are.
    pub fn weights(&self, params: &ParamSet) -> WeightMap {
        let mut m = params.weights().tensors().clone();
        for (k, t) in &self.average {
            m.insert(k.clone(), t.clone());
        }
        WeightMap::new(m)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use candle_core::Device;

    fn params(w: &[f32]) -> ParamSet {
        let mut m = HashMap::new();
        let t = |v: &[f32]| Tensor::from_vec(v.to_vec(), v.len(), &Device::Cpu).unwrap();
        m.insert("encoder.w".to_string(), t(w));
        m.insert("encoder.PPE.pe".to_string(), t(&[5.0]));
        ParamSet::from_tensors(&m).unwrap()
    }

    fn values(t: &Tensor) -> Vec<f32> {
        t.to_vec1::<f32>().unwrap()
    }

    #[test]
    fn the_average_follows_the_warm_up_then_the_decay() {
        let p = params(&[1.0, 2.0]);
        let mut e = Ema::new(&p, 0.5).unwrap();
        let set = |v: &[f32]| {
            let t = Tensor::from_vec(v.to_vec(), v.len(), &Device::Cpu).unwrap();
            p.var("encoder.w").unwrap().set(&t).unwrap();
        };
        // Update 0: d = min(0.5, 1/10) = 0.1.
        set(&[3.0, 4.0]);
        e.update(&p, 0).unwrap();
        let a = values(&e.tensors()["encoder.w"]);
        assert!((a[0] - (0.1 + 0.9 * 3.0)).abs() < 1e-6 && (a[1] - (0.2 + 0.9 * 4.0)).abs() < 1e-6);
        // Update 100: d = min(0.5, 101/110) = 0.5.
        assert_eq!(e.decay_at(100), 0.5);
        set(&[0.0, 0.0]);
        e.update(&p, 100).unwrap();
        let b = values(&e.tensors()["encoder.w"]);
        assert!((b[0] - a[0] * 0.5).abs() < 1e-6 && (b[1] - a[1] * 0.5).abs() < 1e-6);
        // The weight map holds the average and the unchanged buffer; the variables are untouched.
        let w = e.weights(&p);
        assert_eq!(values(&w.tensors()["encoder.w"]), b);
        assert_eq!(values(&w.tensors()["encoder.PPE.pe"]), vec![5.0]);
        assert_eq!(
            values(p.var("encoder.w").unwrap().as_tensor()),
            vec![0.0, 0.0]
        );
    }

    #[test]
    fn bad_decays_and_checkpoints_are_refused() {
        let p = params(&[1.0]);
        for d in [-0.1, 1.0, f64::NAN] {
            assert!(Ema::new(&p, d).is_err(), "{d}");
        }
        let mut e = Ema::new(&p, 0.9).unwrap();
        let mut bad = HashMap::new();
        bad.insert(
            "encoder.w".to_string(),
            Tensor::zeros(2, candle_core::DType::F32, &Device::Cpu).unwrap(),
        );
        assert!(matches!(e.restore(&bad), Err(Error::TensorShape { .. })));
        assert!(matches!(
            e.restore(&HashMap::new()),
            Err(Error::MissingTensor { .. })
        ));
        let mut good = HashMap::new();
        good.insert(
            "encoder.w".to_string(),
            Tensor::from_vec(vec![7.0f32], 1, &Device::Cpu).unwrap(),
        );
        e.restore(&good).unwrap();
        assert_eq!(values(&e.tensors()["encoder.w"]), vec![7.0]);
    }
}
