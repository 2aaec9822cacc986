//! Training: differentiable model forwards, objectives and loops (candle autograd, AdamW).

pub mod checkpoint;
pub mod dataset;
pub mod diffusion_train;
