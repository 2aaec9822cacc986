//! Models, one to a file, each with a `Config` and a loader.

pub mod face_unet;
pub mod head_unet;
pub mod manifest;
mod pickle_check;
pub mod random_unet;
pub mod unet_blocks;
pub mod unet_init;

pub mod wav2vec2;
