//! facecast-model: the networks and the arithmetic behind them.
//!
//! [`kernels`] (CPU kernels chosen by CPU feature at run time), [`models`] (Wav2Vec2 and the
//! 3DiFACE face and head U-Nets, one model to a file, and checkpoint import), [`diffusion`]
//! (schedules and samplers) and [`synth`] (the holistic pipeline over one window, the offline
//! renderer, and the streaming synth that implements the engine's
//! [`facecast_engine::WindowModel`]). `docs/3diface.md` and `docs/wav2vec2.md` describe what the
//! code relies on.

#![warn(missing_docs)]

pub mod diffusion;
mod error;
pub mod kernels;
pub mod models;
pub mod synth;

pub use error::{Error, Result};
