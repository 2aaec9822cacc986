//! `y[T, out] = x[T, in] · Wᵀ + b` for a fixed weight, with W packed once at load time.
//!
//! The transformer's linears run on few rows (a window is 30–100 frames) against large weights,
//! where a general GEMM spends its time packing and runs AVX2 kernels (the `gemm` crate has no
//! AVX-512 path on stable Rust). Here W is stored in panels of 32 output columns, `k`-major, so an
//! AVX-512 micro-kernel streams a panel from cache while up to 12 rows of x are broadcast against
//! it (24 accumulators), no packing per call. Panels are split across threads. Each output is one FMA
//! chain over `k` in order, as a plain dot product.
//!
//! Without AVX-512 at run time the weight stays in PyTorch layout and the general [`sgemm`] runs.

use std::sync::atomic::{AtomicBool, Ordering};

use rayon::prelude::*;

use super::amx::{self, Bf16Weights};
use super::gemm::{sgemm, MatMut, MatRef};
use super::norm::add_bias_rows;

/// Output columns per panel (two 16-lane registers).
const PANEL: usize = 32;
/// Most rows of x per micro-kernel call (24 accumulators + 2 weight registers + 1 broadcast
/// of the 32 AVX-512 registers).
const ROWS: usize = 12;

enum Weights {
    /// `[out, in]`, row-major (PyTorch layout).
    Plain(Vec<f32>),
    /// `ceil(out / 32)` panels of `[in, 32]`, the last one zero-padded.
    Panels(Vec<f32>),
    /// Rounded to bfloat16 for AMX tiles (opt-in: [`PackedLinear::use_bf16`]).
    Bf16(Bf16Weights),
}

/// A linear layer `y = x·wᵀ + b` whose weight is packed once for the fastest kernel this CPU has
/// (AVX-512 panels, optionally AMX bf16 tiles; plain row-major otherwise).
pub struct PackedLinear {
    inp: usize,
    out: usize,
    w: Weights,
    b: Vec<f32>,
}

impl PackedLinear {
    /// `w`: `[out, inp]` row-major, `b`: `[out]`.
    ///
    /// # Panics
    /// On inconsistent lengths (a loader bug, never user data: shapes are checked on load).
    pub fn new(w: Vec<f32>, b: Vec<f32>, inp: usize, out: usize) -> Self {
        assert_eq!(w.len(), inp * out, "PackedLinear: weight length");
        assert_eq!(b.len(), out, "PackedLinear: bias length");
        let w = if avx512() {
            Weights::Panels(pack(&w, inp, out))
        } else {
            Weights::Plain(w)
        };
        Self { inp, out, w, b }
    }

    pub(crate) fn inp(&self) -> usize {
        self.inp
    }

    pub(crate) fn out(&self) -> usize {
        self.out
    }

    /// Rounds the weight to bfloat16 and runs this linear on AMX tiles from now on (x rounded too,
    /// sums in f32), where the CPU and OS allow it; returns whether it did. One way: the f32
    /// weight is not kept.
    pub fn use_bf16(&mut self) -> bool {
        if !amx::available() {
            return false;
        }
        let w = match &self.w {
            Weights::Plain(w) => w.clone(),
            Weights::Panels(p) => unpack(p, self.inp, self.out),
            Weights::Bf16(_) => return true,
        };
        self.w = Weights::Bf16(Bf16Weights::pack(&w, self.inp, self.out));
        true
    }

    /// Whether the weight is held in bfloat16.
    pub fn is_bf16(&self) -> bool {
        matches!(self.w, Weights::Bf16(_))
    }

    /// `x`: `[t, inp]` → `[t, out]`.
    pub fn forward(&self, x: &[f32], t: usize) -> Vec<f32> {
        let mut y = vec![0f32; t * self.out];
        self.forward_into(x, t, &mut y);
        y
    }

    /// As [`forward`](Self::forward), into `y` (`[t, out]`, overwritten).
    pub fn forward_into(&self, x: &[f32], t: usize, y: &mut [f32]) {
        self.forward_strided(x, t, self.inp, y)
    }

    /// Rows of x start `ldx` values apart (`ldx < inp` lets rows overlap: a strided
    /// convolution on time-major data is this product, without im2col).
    ///
    /// # Panics
    /// When `x` or `y` is shorter than the shapes say (a caller bug).
    pub fn forward_strided(&self, x: &[f32], t: usize, ldx: usize, y: &mut [f32]) {
        if t == 0 {
            return;
        }
        assert!(
            x.len() >= (t - 1) * ldx + self.inp,
            "PackedLinear: input too short"
        );
        assert!(y.len() >= t * self.out, "PackedLinear: output too short");
        match &self.w {
            Weights::Plain(w) => {
                sgemm(
                    MatRef::strided(x, 0, t, self.inp, ldx, 1),
                    MatRef::new(w, self.out, self.inp).t(),
                    MatMut::new(&mut y[..t * self.out], t, self.out),
                    false,
                );
                add_bias_rows(&mut y[..t * self.out], &self.b);
            }
            Weights::Bf16(w) => w.forward_strided(x, t, ldx, &self.b, y),
            Weights::Panels(p) => {
                #[cfg(target_arch = "x86_64")]
                self.forward_panels(p, x, t, ldx, y);
                #[cfg(not(target_arch = "x86_64"))]
                unreachable!(
                    "panels are only built where AVX-512 was detected: {}",
                    p.len()
                );
            }
        }
    }

    #[cfg(target_arch = "x86_64")]
    fn forward_panels(&self, p: &[f32], x: &[f32], t: usize, ldx: usize, y: &mut [f32]) {
        let n_panels = self.out.div_ceil(PANEL);
        let panel_len = self.inp * PANEL;
        let threads = rayon::current_num_threads().max(1);
        // Small problems are not worth waking the pool.
        let chunks = if t * self.inp * self.out < 1 << 18 {
            1
        } else {
            threads.min(n_panels)
        };
        let per = n_panels.div_ceil(chunks);
        let out = SharedOut(y.as_mut_ptr());
        (0..chunks).into_par_iter().for_each(|c| {
            let out = &out;
            for pi in c * per..((c + 1) * per).min(n_panels) {
                let panel = &p[pi * panel_len..(pi + 1) * panel_len];
                let col0 = pi * PANEL;
                let cols = PANEL.min(self.out - col0);
                // Rows split evenly over the tiles (49 rows: 10+10+10+10+9, not 12·4 + 1): each
                // tile streams the whole panel, so a nearly empty last tile would cost as much.
                let tiles = t.div_ceil(ROWS);
                let (base, extra) = (t / tiles, t % tiles);
                let mut r0 = 0;
                for tile in 0..tiles {
                    let rows = base + usize::from(tile < extra);
                    // SAFETY: AVX-512F was detected when the panels were built; each (row, column)
                    // of `y` is written by exactly one panel, so threads never overlap, and all
                    // indices stay within `t * out` (checked above).
                    unsafe {
                        avx512::tile(
                            panel,
                            &x[r0 * ldx..(r0 + rows - 1) * ldx + self.inp],
                            self.inp,
                            ldx,
                            rows,
                            &self.b[col0..col0 + cols],
                            out.0.add(r0 * self.out + col0),
                            self.out,
                            cols,
                        );
                    }
                    r0 += rows;
                }
            }
        });
    }
}

/// The output pointer shared by the panel threads (they write disjoint columns).
struct SharedOut(*mut f32);
// SAFETY: see `forward_panels`: disjoint writes only.
unsafe impl Sync for SharedOut {}

static PACKING: AtomicBool = AtomicBool::new(true);

/// Whether linears built from now on use the packed AVX-512 path where the CPU has it
/// (on by default; benchmarks turn it off to time the general GEMM in the same run).
pub fn set_packing_enabled(on: bool) {
    PACKING.store(on, Ordering::Relaxed);
}

/// Whether [`PackedLinear::new`] would pack here (AVX-512 present and packing enabled); callers
/// that keep their own copy of a weight use it to skip a second, unpacked one.
pub fn available() -> bool {
    avx512()
}

fn avx512() -> bool {
    if !PACKING.load(Ordering::Relaxed) {
        return false;
    }
    #[cfg(target_arch = "x86_64")]
    {
        std::is_x86_feature_detected!("avx512f")
    }
    #[cfg(not(target_arch = "x86_64"))]
    {
        false
    }
}

/// `[out, inp]` → panels `[inp, 32]`.
fn pack(w: &[f32], inp: usize, out: usize) -> Vec<f32> {
    let n_panels = out.div_ceil(PANEL);
    let mut p = vec![0f32; n_panels * inp * PANEL];
    for o in 0..out {
        let (pi, j) = (o / PANEL, o % PANEL);
        let base = pi * inp * PANEL;
        for (k, &v) in w[o * inp..(o + 1) * inp].iter().enumerate() {
            p[base + k * PANEL + j] = v;
        }
    }
    p
}

/// Panels back to `[out, inp]`.
fn unpack(p: &[f32], inp: usize, out: usize) -> Vec<f32> {
    let mut w = vec![0f32; inp * out];
    for o in 0..out {
        let base = (o / PANEL) * inp * PANEL + o % PANEL;
        for k in 0..inp {
            w[o * inp + k] = p[base + k * PANEL];
        }
    }
    w
}

#[cfg(target_arch = "x86_64")]
mod avx512 {
    use std::arch::x86_64::*;

    use super::{PANEL, ROWS};

    /// `rows` (≤ 12) rows of x against one panel; writes `cols` (≤ 32) columns of y, plus bias.
    ///
    /// # Safety
    /// AVX-512F must be available; `y` must be valid for `rows` rows of stride `ldy` and `cols`
    /// columns; `x` holds `rows` rows of `k` values `ldx` apart and `panel` `k * 32` values.
    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    pub(super) unsafe fn tile(
        panel: &[f32],
        x: &[f32],
        k: usize,
        ldx: usize,
        rows: usize,
        bias: &[f32],
        y: *mut f32,
        ldy: usize,
        cols: usize,
    ) {
        match rows {
            12 => tile_n::<12>(panel, x, k, ldx, bias, y, ldy, cols),
            11 => tile_n::<11>(panel, x, k, ldx, bias, y, ldy, cols),
            10 => tile_n::<10>(panel, x, k, ldx, bias, y, ldy, cols),
            9 => tile_n::<9>(panel, x, k, ldx, bias, y, ldy, cols),
            8 => tile_n::<8>(panel, x, k, ldx, bias, y, ldy, cols),
            7 => tile_n::<7>(panel, x, k, ldx, bias, y, ldy, cols),
            6 => tile_n::<6>(panel, x, k, ldx, bias, y, ldy, cols),
            5 => tile_n::<5>(panel, x, k, ldx, bias, y, ldy, cols),
            4 => tile_n::<4>(panel, x, k, ldx, bias, y, ldy, cols),
            3 => tile_n::<3>(panel, x, k, ldx, bias, y, ldy, cols),
            2 => tile_n::<2>(panel, x, k, ldx, bias, y, ldy, cols),
            _ => tile_n::<1>(panel, x, k, ldx, bias, y, ldy, cols),
        }
        debug_assert!(rows <= ROWS);
    }

    #[target_feature(enable = "avx512f")]
    #[allow(clippy::too_many_arguments)]
    unsafe fn tile_n<const R: usize>(
        panel: &[f32],
        x: &[f32],
        k: usize,
        ldx: usize,
        bias: &[f32],
        y: *mut f32,
        ldy: usize,
        cols: usize,
    ) {
        debug_assert!(panel.len() >= k * PANEL && x.len() >= (R - 1) * ldx + k);
        let pp = panel.as_ptr();
        let xp = x.as_ptr();
        let mut acc = [[_mm512_setzero_ps(); 2]; R];
        for kk in 0..k {
            let w0 = _mm512_loadu_ps(pp.add(kk * PANEL));
            let w1 = _mm512_loadu_ps(pp.add(kk * PANEL + 16));
            for (r, a) in acc.iter_mut().enumerate() {
                let xv = _mm512_set1_ps(*xp.add(r * ldx + kk));
                a[0] = _mm512_fmadd_ps(xv, w0, a[0]);
                a[1] = _mm512_fmadd_ps(xv, w1, a[1]);
            }
        }
        // Masks for a partial last panel; the bias is read under the same mask.
        let m0: __mmask16 = if cols >= 16 {
            0xFFFF
        } else {
            ((1u32 << cols) - 1) as u16
        };
        let m1: __mmask16 = if cols >= 32 {
            0xFFFF
        } else if cols > 16 {
            ((1u32 << (cols - 16)) - 1) as u16
        } else {
            0
        };
        let bp = bias.as_ptr();
        let b0 = _mm512_maskz_loadu_ps(m0, bp);
        let b1 = _mm512_maskz_loadu_ps(m1, bp.add(16.min(cols)));
        for (r, a) in acc.iter().enumerate() {
            let row = y.add(r * ldy);
            _mm512_mask_storeu_ps(row, m0, _mm512_add_ps(a[0], b0));
            if m1 != 0 {
                _mm512_mask_storeu_ps(row.add(16), m1, _mm512_add_ps(a[1], b1));
            }
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_values::lcg;

    /// f64 reference.
    fn reference(x: &[f32], w: &[f32], b: &[f32], t: usize, inp: usize, out: usize) -> Vec<f64> {
        let mut y = vec![0f64; t * out];
        for r in 0..t {
            for o in 0..out {
                let mut s = b[o] as f64;
                for k in 0..inp {
                    s += x[r * inp + k] as f64 * w[o * inp + k] as f64;
                }
                y[r * out + o] = s;
            }
        }
        y
    }

    #[test]
    fn matches_a_f64_reference_on_ragged_shapes() {
        // Row counts around the 12-row tile, columns around the 32-column panel, both paths.
        for &(t, inp, out) in &[
            (1, 5, 1),
            (7, 33, 31),
            (13, 21, 35),
            (25, 40, 64),
            (8, 64, 32),
            (9, 16, 33),
            (17, 100, 70),
            (50, 768, 96),
            (3, 3072, 40),
        ] {
            let x = lcg(t * inp, 1 + t as u32);
            let w = lcg(inp * out, 7 + out as u32);
            let b = lcg(out, 3);
            let want = reference(&x, &w, &b, t, inp, out);
            let l = PackedLinear::new(w.clone(), b.clone(), inp, out);
            let got = l.forward(&x, t);
            let worst = got
                .iter()
                .zip(&want)
                .map(|(&g, &r)| (g as f64 - r).abs())
                .fold(0.0, f64::max);
            assert!(
                worst < 1e-5 * (inp as f64).sqrt(),
                "t={t} in={inp} out={out}: max error {worst:e}"
            );
            // The plain path, for machines without AVX-512.
            let plain = PackedLinear {
                inp,
                out,
                w: Weights::Plain(w),
                b,
            };
            let got2 = plain.forward(&x, t);
            let worst2 = got2
                .iter()
                .zip(&want)
                .map(|(&g, &r)| (g as f64 - r).abs())
                .fold(0.0, f64::max);
            assert!(worst2 < 1e-5 * (inp as f64).sqrt(), "plain: {worst2:e}");
        }
    }

    #[test]
    fn bf16_weights_stay_within_bfloat16_rounding_of_f32() {
        let (t, inp, out) = (46, 768, 100);
        let x = lcg(t * inp, 21);
        let w = lcg(inp * out, 22);
        let b = lcg(out, 23);
        let want = reference(&x, &w, &b, t, inp, out);
        let mut l = PackedLinear::new(w, b, inp, out);
        if !l.use_bf16() {
            eprintln!("AMX-BF16 not available on this CPU: bf16 path not exercised");
            return;
        }
        assert!(l.is_bf16());
        let got = l.forward(&x, t);
        // Each of the 768 products carries up to 2·2⁻⁹ relative error, with random signs.
        let rms = (want.iter().map(|v| v * v).sum::<f64>() / want.len() as f64).sqrt();
        let worst = got
            .iter()
            .zip(&want)
            .map(|(&g, &r)| (g as f64 - r).abs())
            .fold(0.0, f64::max);
        assert!(
            worst < 2e-2 * rms,
            "max error {worst:e} against rms {rms:e}"
        );
        assert!(worst > 0.0, "bfloat16 rounding should show");
    }

    #[test]
    fn overlapping_rows_are_a_strided_convolution() {
        // Rows 2 apart, 6 wide: a kernel-3 (2 channels) stride-1 conv on time-major data.
        let (t, inp, out, ldx) = (11, 6, 40, 2);
        let x = lcg((t - 1) * ldx + inp, 9);
        let w = lcg(inp * out, 10);
        let b = lcg(out, 11);
        let im2col: Vec<f32> = (0..t)
            .flat_map(|r| x[r * ldx..r * ldx + inp].to_vec())
            .collect();
        let want = reference(&im2col, &w, &b, t, inp, out);
        let l = PackedLinear::new(w, b, inp, out);
        let mut y = vec![0f32; t * out];
        l.forward_strided(&x, t, ldx, &mut y);
        let worst = y
            .iter()
            .zip(&want)
            .map(|(&g, &r)| (g as f64 - r).abs())
            .fold(0.0, f64::max);
        assert!(worst < 1e-5, "max error {worst:e}");
    }

    #[test]
    fn writes_only_its_rows_and_columns() {
        let (t, inp, out) = (5, 20, 45);
        let l = PackedLinear::new(lcg(inp * out, 2), lcg(out, 4), inp, out);
        let mut y = vec![f32::NAN; t * out + 7];
        l.forward_into(&lcg(t * inp, 5), t, &mut y);
        assert!(y[..t * out].iter().all(|v| v.is_finite()));
        assert!(
            y[t * out..].iter().all(|v| v.is_nan()),
            "wrote past the output"
        );
    }
}
