//! Fast CPU kernels on raw `f32` slices (row-major), shared by the models.
//!
//! candle's stock CPU ops are slow for the shapes facecast runs (see docs/wav2vec2.md §9), so the
//! hot paths call these directly.
//! Every kernel has a portable body; the element-wise ones are compiled a second
//! time with AVX2/FMA or AVX-512 enabled and picked at run time, because the crate
//! is built for the x86-64 baseline (SSE2) and must stay portable.

pub mod act;
pub mod amx;
pub mod gemm;
pub(crate) mod norm;
pub mod normal;
pub mod packed;
/// Used by the training crate's custom ops too.
pub mod tensor;
#[cfg(test)]
pub(crate) mod test_values;

pub use gemm::{default_thread_count, set_thread_count, sgemm, sgemm_serial, MatMut, MatRef};

#[cfg(feature = "openblas")]
pub use gemm::set_blas_enabled;

/// Sets `RAYON_NUM_THREADS` to the count candle would find (unless already set), for candle's
/// own matmuls and convolutions, which look the count up on every call: without the variable
/// (and without `CANDLE_CPU_MASK`), candle 0.11 on Linux re-reads `/proc/cpuinfo` each time
/// (`num_cpus::get_physical`), thousands of reads per second. Inference needs none of this (its
/// multiplies run on [`sgemm`], which looks the count up once or takes [`set_thread_count`]'s);
/// the CLI calls it for training, which runs on candle's ops, and it sizes rayon's pool to the
/// same count.
///
/// Call first thing in `main`, before any other thread exists: changing the environment is not
/// thread-safe (so a plugin inside a host never calls it; it uses [`set_thread_count`]).
pub fn pin_thread_count() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        std::env::set_var("RAYON_NUM_THREADS", default_thread_count().to_string());
    }
}
