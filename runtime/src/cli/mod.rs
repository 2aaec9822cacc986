//! The `facecast` subcommands, one file each (shared model options in `model_args`).

pub mod bundle;
pub mod convert;
pub mod model_args;
pub mod monitor;
pub mod plot;
pub mod render;
pub mod retarget;
pub mod stream;
pub mod train;
pub mod train_encoder;
