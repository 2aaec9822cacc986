//! Fast CPU kernels on raw `f32` slices (row-major), shared by the models.
//!
//! candle's stock CPU ops are slow for the shapes facecast runs (see
//! `shared/research/wav2vec2-candle.md` §4), so the hot paths call these directly.
//! Every kernel has a portable body; the element-wise ones are compiled a second
//! time with AVX2/FMA or AVX-512 enabled and picked at run time, because the crate
//! is built for the x86-64 baseline (SSE2) and must stay portable.

pub mod act;
pub mod amx;
pub mod gemm;
pub mod norm;
pub mod packed;
pub(crate) mod tensor;

pub use gemm::{sgemm, sgemm_serial, MatMut, MatRef};

#[cfg(feature = "openblas")]
pub use gemm::set_blas_enabled;
