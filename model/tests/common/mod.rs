//! Shared by the integration tests of every crate: fixture paths and tensors.
#![allow(dead_code)]

use std::path::{Path, PathBuf};

pub fn data(p: &str) -> PathBuf {
    // One fixture folder for every crate's tests (each crate sits one level below the root).
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("../model/tests/data")
        .join(p)
}

/// The fixture tensors of one safetensors file under tests/data.
pub fn load(p: &str) -> std::collections::HashMap<String, candle_core::Tensor> {
    candle_core::safetensors::load(data(p), &candle_core::Device::Cpu).expect("fixture file")
}

/// Largest absolute difference of two same-shaped tensors.
pub fn max_abs(a: &candle_core::Tensor, b: &candle_core::Tensor) -> f32 {
    assert_eq!(a.dims(), b.dims(), "shape mismatch");
    (a - b)
        .unwrap()
        .abs()
        .unwrap()
        .flatten_all()
        .unwrap()
        .max(0)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap()
}
