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

pub use gemm::{sgemm, sgemm_serial, MatMut, MatRef};

#[cfg(feature = "openblas")]
pub use gemm::set_blas_enabled;

/// Fixes the thread count candle reads on every matmul and conv. Without `RAYON_NUM_THREADS`
/// (and without `CANDLE_CPU_MASK`), candle 0.11 on Linux counts physical cores by re-reading
/// `/proc/cpuinfo` on each call (`num_cpus::get_physical`): thousands of reads per second of
/// streaming, about a tenth of the official-size model's time in `perf`. Setting the variable to
/// the count candle would find removes the reads and changes nothing else.
///
/// Call first thing in `main`, before any other thread exists: changing the environment is not
/// thread-safe (so a plugin inside a host never calls it).
pub fn pin_thread_count() {
    if std::env::var_os("RAYON_NUM_THREADS").is_none() {
        let n = candle_core::utils::get_num_threads();
        std::env::set_var("RAYON_NUM_THREADS", n.to_string());
    }
}
