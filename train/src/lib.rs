//! facecast-train: differentiable model forwards, objectives and loops (candle autograd, AdamW),
//! export of trained models and fine-tuning.

pub mod checkpoint;
pub mod conv_ops;
pub mod dataset;
pub mod dense_ops;
pub mod diffusion_train;
pub mod ema;
pub mod encoder;
pub mod encoder_augment;
pub mod wav2vec2_grad;

pub use facecast_model::{Error, Result};
