//! facecast-runtime: the engine behind the `facecast` command and the plugin.
//!
//! One folder per stage of the data flow (see DESIGN.md): `models/` (one model to a file),
//! `diffusion/` (schedules and samplers).

pub mod audio;
pub mod diffusion;
pub mod engine;
pub mod error;
pub mod kernels;
pub mod models;
pub mod rig;
pub mod sink;
pub mod synth;
pub mod train;

pub use error::{Error, Result};
