//! Single-precision matrix multiply on strided slices.
//!
//! Backends: the `gemm` crate (pure Rust, what candle uses; handles any strides,
//! including overlapping rows, which turns stride-1 and strided convolutions into a
//! single multiply without an im2col copy) and, with the `openblas` feature, the system
//! OpenBLAS `cblas_sgemm` for the layouts BLAS accepts.

use std::sync::atomic::{AtomicUsize, Ordering};
use std::sync::OnceLock;

/// A read-only matrix view: element (i, j) is `data[offset + i*rs + j*cs]`.
#[derive(Clone, Copy, Debug)]
pub struct MatRef<'a> {
    pub(crate) data: &'a [f32],
    pub(crate) offset: usize,
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) rs: usize,
    pub(crate) cs: usize,
}

/// A mutable row-major matrix view with row stride `rs` (columns are contiguous).
#[derive(Debug)]
pub struct MatMut<'a> {
    pub(crate) data: &'a mut [f32],
    pub(crate) offset: usize,
    pub(crate) rows: usize,
    pub(crate) cols: usize,
    pub(crate) rs: usize,
}

impl<'a> MatRef<'a> {
    /// A contiguous row-major matrix.
    pub fn new(data: &'a [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            offset: 0,
            rows,
            cols,
            rs: cols,
            cs: 1,
        }
    }
    /// General strided view.
    pub fn strided(
        data: &'a [f32],
        offset: usize,
        rows: usize,
        cols: usize,
        rs: usize,
        cs: usize,
    ) -> Self {
        Self {
            data,
            offset,
            rows,
            cols,
            rs,
            cs,
        }
    }
    /// The transpose, without copying.
    pub fn t(self) -> Self {
        Self {
            rows: self.cols,
            cols: self.rows,
            rs: self.cs,
            cs: self.rs,
            ..self
        }
    }
    fn last_index(&self) -> usize {
        if self.rows == 0 || self.cols == 0 {
            return self.offset;
        }
        self.offset + (self.rows - 1) * self.rs + (self.cols - 1) * self.cs
    }
}

impl<'a> MatMut<'a> {
    /// A contiguous row-major matrix.
    pub fn new(data: &'a mut [f32], rows: usize, cols: usize) -> Self {
        Self {
            data,
            offset: 0,
            rows,
            cols,
            rs: cols,
        }
    }
    /// Rows `rs` apart from `offset`, columns contiguous.
    pub fn strided(
        data: &'a mut [f32],
        offset: usize,
        rows: usize,
        cols: usize,
        rs: usize,
    ) -> Self {
        Self {
            data,
            offset,
            rows,
            cols,
            rs,
        }
    }
}

/// `c = a·b` (or `c += a·b` with `accumulate`).
///
/// # Panics
/// On inconsistent shapes or views that reach outside their slices: these are
/// programming errors inside the runtime, never the result of user data.
pub fn sgemm(a: MatRef<'_>, b: MatRef<'_>, c: MatMut<'_>, accumulate: bool) {
    assert_eq!(a.cols, b.rows, "sgemm: inner dimensions differ");
    assert_eq!(a.rows, c.rows, "sgemm: output rows differ");
    assert_eq!(b.cols, c.cols, "sgemm: output columns differ");
    let (m, n, k) = (a.rows, b.cols, a.cols);
    if m == 0 || n == 0 {
        return;
    }
    if k == 0 {
        if !accumulate {
            for i in 0..m {
                c.data[c.offset + i * c.rs..][..n].fill(0.0);
            }
        }
        return;
    }
    assert!(
        a.last_index() < a.data.len(),
        "sgemm: lhs view out of bounds"
    );
    assert!(
        b.last_index() < b.data.len(),
        "sgemm: rhs view out of bounds"
    );
    assert!(c.rs >= n || m == 1, "sgemm: output rows overlap");
    assert!(
        c.offset + (m - 1) * c.rs + n <= c.data.len(),
        "sgemm: output view out of bounds"
    );

    #[cfg(feature = "openblas")]
    let mut c = c;
    #[cfg(feature = "openblas")]
    if blas_enabled() && blas::try_sgemm(&a, &b, &mut c, accumulate) {
        return;
    }
    let threads = if (m * n * k) < 32 * 1024 {
        1
    } else {
        rayon_threads()
    };
    gemm_crate(a, b, c, accumulate, threads);
}

/// Like [`sgemm`] but on the calling thread only (the `gemm` crate, no BLAS): for
/// multiplies that are themselves run in parallel (attention heads, conv groups).
pub fn sgemm_serial(a: MatRef<'_>, b: MatRef<'_>, c: MatMut<'_>, accumulate: bool) {
    assert_eq!(a.cols, b.rows, "sgemm: inner dimensions differ");
    assert_eq!(a.rows, c.rows, "sgemm: output rows differ");
    assert_eq!(b.cols, c.cols, "sgemm: output columns differ");
    if a.rows == 0 || b.cols == 0 || a.cols == 0 {
        return sgemm(a, b, c, accumulate);
    }
    assert!(
        a.last_index() < a.data.len(),
        "sgemm: lhs view out of bounds"
    );
    assert!(
        b.last_index() < b.data.len(),
        "sgemm: rhs view out of bounds"
    );
    assert!(c.rs >= c.cols || c.rows == 1, "sgemm: output rows overlap");
    assert!(
        c.offset + (c.rows - 1) * c.rs + c.cols <= c.data.len(),
        "sgemm: output view out of bounds"
    );
    gemm_crate(a, b, c, accumulate, 1);
}

#[cfg(feature = "openblas")]
static BLAS_ON: std::sync::atomic::AtomicBool = std::sync::atomic::AtomicBool::new(true);

/// Turns the OpenBLAS path off or on at run time (benchmarks compare both in one run).
#[cfg(feature = "openblas")]
pub fn set_blas_enabled(on: bool) {
    BLAS_ON.store(on, std::sync::atomic::Ordering::Relaxed);
}

#[cfg(feature = "openblas")]
fn blas_enabled() -> bool {
    BLAS_ON.load(std::sync::atomic::Ordering::Relaxed)
}

/// The `gemm` crate path; bounds were checked by the callers.
fn gemm_crate(a: MatRef<'_>, b: MatRef<'_>, c: MatMut<'_>, accumulate: bool, threads: usize) {
    let (m, n, k) = (a.rows, b.cols, a.cols);
    let par = if threads > 1 {
        gemm::Parallelism::Rayon(threads)
    } else {
        gemm::Parallelism::None
    };
    // SAFETY: every index reached by the views was bounds-checked above; the output
    // rows do not overlap each other nor the inputs (distinct borrows).
    unsafe {
        gemm::gemm(
            m,
            n,
            k,
            c.data.as_mut_ptr().add(c.offset),
            1,
            c.rs as isize,
            accumulate,
            a.data.as_ptr().add(a.offset),
            a.cs as isize,
            a.rs as isize,
            b.data.as_ptr().add(b.offset),
            b.cs as isize,
            b.rs as isize,
            1.0,
            1.0,
            false,
            false,
            false,
            par,
        );
    }
}

/// The count [`set_thread_count`] fixed; 0 until then.
static THREADS: AtomicUsize = AtomicUsize::new(0);

/// Splits the large multiplies across `n` threads from now on, for the whole process, without
/// touching the environment: a plugin inside a host fixes the count this way (the CLI sets
/// `RAYON_NUM_THREADS` instead, see [`super::pin_thread_count`]).
pub fn set_thread_count(n: usize) {
    THREADS.store(n.max(1), Ordering::Relaxed);
}

/// What candle would use: `RAYON_NUM_THREADS`, else (Linux) the physical cores counted from
/// `/proc/cpuinfo`. A lookup each call, so callers keep the result.
pub fn default_thread_count() -> usize {
    candle_core::utils::get_num_threads()
}

/// The count [`set_thread_count`] fixed, else [`default_thread_count`], looked up once.
fn rayon_threads() -> usize {
    match THREADS.load(Ordering::Relaxed) {
        0 => {
            static DEFAULT: OnceLock<usize> = OnceLock::new();
            *DEFAULT.get_or_init(default_thread_count)
        }
        n => n,
    }
}

#[cfg(feature = "openblas")]
mod blas {
    use super::{MatMut, MatRef};

    const ROW_MAJOR: i32 = 101;
    const NO_TRANS: i32 = 111;
    const TRANS: i32 = 112;

    #[link(name = "openblas")]
    extern "C" {
        #[allow(clippy::too_many_arguments)]
        fn cblas_sgemm(
            order: i32,
            transa: i32,
            transb: i32,
            m: i32,
            n: i32,
            k: i32,
            alpha: f32,
            a: *const f32,
            lda: i32,
            b: *const f32,
            ldb: i32,
            beta: f32,
            c: *mut f32,
            ldc: i32,
        );
    }

    /// BLAS needs one unit stride per operand and a leading dimension covering the row;
    /// other layouts (overlapping rows of the convolutions) go to the `gemm` crate.
    fn layout(m: &MatRef<'_>) -> Option<(i32, usize)> {
        if m.cs == 1 && m.rs >= m.cols.max(1) {
            Some((NO_TRANS, m.rs))
        } else if m.rs == 1 && m.cs >= m.rows.max(1) {
            Some((TRANS, m.cs))
        } else if m.rows == 1 && m.cs == 1 {
            Some((NO_TRANS, m.cols))
        } else if m.cols == 1 && m.rs == 1 {
            Some((TRANS, m.rows))
        } else {
            None
        }
    }

    extern "C" {
        fn openblas_set_num_threads(n: i32);
    }

    /// Raw pointers that may cross to a rayon worker: the parts of one multiply read shared
    /// inputs and write disjoint output blocks.
    #[derive(Clone, Copy)]
    struct SendPtr<T>(T);
    // SAFETY: see the type's doc; the pointers outlive the rayon scope that uses them.
    unsafe impl<T> Send for SendPtr<T> {}
    unsafe impl<T> Sync for SendPtr<T> {}

    static INIT: std::sync::Once = std::sync::Once::new();

    pub(super) fn try_sgemm(
        a: &MatRef<'_>,
        b: &MatRef<'_>,
        c: &mut MatMut<'_>,
        accumulate: bool,
    ) -> bool {
        let (Some((ta, lda)), Some((tb, ldb))) = (layout(a), layout(b)) else {
            return false;
        };
        let (m, n, k) = (a.rows, b.cols, a.cols);
        if [m, n, k, lda, ldb, c.rs]
            .iter()
            .any(|&v| v > i32::MAX as usize)
        {
            return false;
        }
        // One thread pool only: OpenBLAS runs single-threaded and large multiplies are
        // split across the rayon workers (OpenBLAS's own idle threads spin and would
        // compete with rayon for the two cores).
        // SAFETY: plain setter, called once before any multiply.
        INIT.call_once(|| unsafe { openblas_set_num_threads(1) });
        let ldc = c.rs.max(n);
        let pa = SendPtr(unsafe { a.data.as_ptr().add(a.offset) });
        let pb = SendPtr(unsafe { b.data.as_ptr().add(b.offset) });
        let pc = SendPtr(unsafe { c.data.as_mut_ptr().add(c.offset) });
        // Moving to row m0 of a / column n0 of b.
        let (a_step, b_step) = (a.rs, b.cs);
        let beta = if accumulate { 1.0 } else { 0.0 };
        // SAFETY: the sub-blocks lie inside the views the caller bounds-checked.
        let call = move |m0: usize, m1: usize, n0: usize, n1: usize| unsafe {
            let (pa, pb, pc) = (pa, pb, pc);
            cblas_sgemm(
                ROW_MAJOR,
                ta,
                tb,
                (m1 - m0) as i32,
                (n1 - n0) as i32,
                k as i32,
                1.0,
                pa.0.add(m0 * a_step),
                lda as i32,
                pb.0.add(n0 * b_step),
                ldb as i32,
                beta,
                pc.0.add(m0 * ldc + n0),
                ldc as i32,
            );
        };
        let threads = super::rayon_threads();
        if threads < 2 || m * n * k < (1 << 20) {
            call(0, m, 0, n);
        } else if n >= 64 * threads || n >= m {
            let chunk = n.div_ceil(threads).next_multiple_of(16);
            rayon::scope(|s| {
                for n0 in (0..n).step_by(chunk) {
                    s.spawn(move |_| call(0, m, n0, (n0 + chunk).min(n)));
                }
            });
        } else {
            let chunk = m.div_ceil(threads);
            rayon::scope(|s| {
                for m0 in (0..m).step_by(chunk) {
                    s.spawn(move |_| call(m0, (m0 + chunk).min(m), 0, n));
                }
            });
        }
        true
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn naive(a: &MatRef<'_>, b: &MatRef<'_>) -> Vec<f32> {
        let mut out = vec![0f32; a.rows * b.cols];
        for i in 0..a.rows {
            for j in 0..b.cols {
                let mut s = 0f64;
                for p in 0..a.cols {
                    s += a.data[a.offset + i * a.rs + p * a.cs] as f64
                        * b.data[b.offset + p * b.rs + j * b.cs] as f64;
                }
                out[i * b.cols + j] = s as f32;
            }
        }
        out
    }

    /// Large enough for the threaded paths (the OpenBLAS build splits by columns or rows).
    #[test]
    fn large_multiplies_match_naive() {
        let data: Vec<f32> = (0..200_000)
            .map(|i| ((i * 31 % 113) as f32 - 56.0) / 60.0)
            .collect();
        for (m, k, n) in [(130, 300, 70), (20, 200, 600), (300, 64, 300)] {
            let a = MatRef::new(&data, m, k);
            let b = MatRef::strided(&data, 11, k, n, 1, k);
            let want = naive(&a, &b);
            let mut c = vec![0f32; m * n];
            sgemm(a, b, MatMut::new(&mut c, m, n), false);
            for (x, y) in c.iter().zip(&want) {
                assert!(
                    (x - y).abs() < 1e-3 * (1.0 + y.abs()),
                    "{m}x{k}x{n}: {x} vs {y}"
                );
            }
        }
    }

    #[test]
    fn strided_and_transposed_views_match_naive() {
        let data: Vec<f32> = (0..4000)
            .map(|i| ((i * 37 % 101) as f32 - 50.0) / 50.0)
            .collect();
        // Overlapping rows (conv layout), a transposed rhs, and accumulate.
        let a = MatRef::strided(&data, 3, 17, 12, 4, 1);
        let b = MatRef::strided(&data, 100, 12, 9, 1, 12);
        let want = naive(&a, &b);
        let mut c = vec![1f32; 17 * 9];
        sgemm(a, b, MatMut::new(&mut c, 17, 9), false);
        for (x, y) in c.iter().zip(&want) {
            assert!((x - y).abs() < 1e-4, "{x} vs {y}");
        }
        sgemm(a, b, MatMut::new(&mut c, 17, 9), true);
        for (x, y) in c.iter().zip(&want) {
            assert!((x - 2.0 * y).abs() < 2e-4);
        }
        // Plain contiguous layout, large enough to go through the threaded path.
        let a = MatRef::new(&data, 40, 50);
        let b = MatRef::strided(&data, 7, 50, 60, 60, 1);
        let want = naive(&a, &b);
        let mut c = vec![0f32; 40 * 60];
        sgemm(a, b, MatMut::new(&mut c, 40, 60), false);
        for (x, y) in c.iter().zip(&want) {
            assert!((x - y).abs() < 1e-3);
        }
    }
}
