//! Models, one to a file, each with a `Config` and a loader.

pub mod wav2vec2;
