//! `y[T, out] = x[T, in] · Wᵀ + b` on Intel AMX tiles, with W and x rounded to bfloat16 and the
//! products summed in f32: the opt-in reduced-precision path of [`PackedLinear`](super::packed).
//!
//! The transformer's f32 linears run at about 190 GFLOP/s on two cores, most of the AVX-512 peak;
//! an AMX `TDPBF16PS` does a 16×16×32 product per instruction, so the same weights become a
//! memory-bound stream of half the bytes. The price is bfloat16's 8-bit mantissa on both operands
//! (about 2⁻⁹ relative per value); every product and sum stays in f32.
//!
//! Layout: W is packed once into blocks of 16 output columns, each `ceil(in / 32)` tiles of
//! 16 rows × 64 bytes in the VNNI order `TDPBF16PS` reads (row r holds the pairs
//! `W[j][2r], W[j][2r+1]` for the 16 columns j), zero-padded. x is converted per call into rows of
//! `ceil(in / 32) · 32` bfloat16 values, padded to a multiple of 16 rows.
//!
//! Tiles: C accumulators tmm0–tmm4 (up to 80 rows at a time), A alternates tmm5/tmm6 (so a load
//! overlaps the previous product), B is tmm7. Rust never uses tile registers itself, so the
//! separate `asm!` statements below cannot be disturbed by compiled code between them.

use std::sync::OnceLock;

use rayon::prelude::*;

/// Output columns per block (one tile's width in f32).
const COLS: usize = 16;
/// Reduction length per tile (64 bytes of bfloat16).
const KT: usize = 32;
/// Rows per tile.
const ROWS: usize = 16;
/// Row tiles accumulated at once (tmm0–tmm4).
const ROW_TILES: usize = 5;

/// Whether AMX-BF16 runs here: the CPU has it (CPUID.7.0:EDX bits 22 and 24) and Linux granted
/// this process the tile data state (`arch_prctl(ARCH_REQ_XCOMP_PERM, XFEATURE_XTILEDATA)`);
/// asked once per process.
pub fn available() -> bool {
    static OK: OnceLock<bool> = OnceLock::new();
    *OK.get_or_init(detect)
}

#[cfg(all(target_arch = "x86_64", target_os = "linux"))]
fn detect() -> bool {
    if std::arch::x86_64::__cpuid(0).eax < 7 {
        return false;
    }
    let leaf7 = std::arch::x86_64::__cpuid_count(7, 0);
    let (bf16, tile) = ((leaf7.edx >> 22) & 1 == 1, (leaf7.edx >> 24) & 1 == 1);
    if !(bf16 && tile) {
        return false;
    }
    const ARCH_REQ_XCOMP_PERM: libc::c_long = 0x1023;
    const XFEATURE_XTILEDATA: libc::c_long = 18;
    // SAFETY: a plain syscall with integer arguments; it fails cleanly on kernels without AMX.
    unsafe {
        libc::syscall(
            libc::SYS_arch_prctl,
            ARCH_REQ_XCOMP_PERM,
            XFEATURE_XTILEDATA,
        ) == 0
    }
}

#[cfg(not(all(target_arch = "x86_64", target_os = "linux")))]
fn detect() -> bool {
    false
}

/// Round to nearest even bfloat16 (NaN stays NaN).
pub fn to_bf16(v: f32) -> u16 {
    let b = v.to_bits();
    if v.is_nan() {
        return ((b >> 16) | 0x40) as u16;
    }
    ((b + 0x7FFF + ((b >> 16) & 1)) >> 16) as u16
}

/// [`to_bf16`] over a row, branch-free so that it vectorises (x is checked finite upstream;
/// a NaN here would round to a NaN or infinity, never to a finite value).
fn round_row(src: &[f32], dst: &mut [u16]) {
    for (d, &v) in dst.iter_mut().zip(src) {
        let b = v.to_bits();
        *d = ((b + 0x7FFF + ((b >> 16) & 1)) >> 16) as u16;
    }
}

pub(crate) fn from_bf16(h: u16) -> f32 {
    f32::from_bits((h as u32) << 16)
}

/// A weight `[out, inp]` packed for the tile product.
pub struct Bf16Weights {
    inp: usize,
    out: usize,
    kblocks: usize,
    /// `ceil(out / 16)` blocks of `kblocks` tiles of 16 × 32 values.
    data: Vec<u16>,
}

impl Bf16Weights {
    /// `w`: `[out, inp]` row-major.
    pub fn pack(w: &[f32], inp: usize, out: usize) -> Self {
        assert_eq!(w.len(), inp * out, "Bf16Weights: weight length");
        let kblocks = inp.div_ceil(KT);
        let nblocks = out.div_ceil(COLS);
        let mut data = vec![0u16; nblocks * kblocks * ROWS * KT];
        for o in 0..out {
            let (n, j) = (o / COLS, o % COLS);
            for (k, &v) in w[o * inp..(o + 1) * inp].iter().enumerate() {
                let (kb, kk) = (k / KT, k % KT);
                let (r, e) = (kk / 2, kk % 2);
                data[((n * kblocks + kb) * ROWS + r) * KT + 2 * j + e] = to_bf16(v);
            }
        }
        Self {
            inp,
            out,
            kblocks,
            data,
        }
    }

    /// The weight back as `[out, inp]` f32 (its bfloat16 values).
    pub fn unpack(&self) -> Vec<f32> {
        let mut w = vec![0f32; self.out * self.inp];
        for o in 0..self.out {
            let (n, j) = (o / COLS, o % COLS);
            for k in 0..self.inp {
                let (kb, kk) = (k / KT, k % KT);
                let (r, e) = (kk / 2, kk % 2);
                w[o * self.inp + k] =
                    from_bf16(self.data[((n * self.kblocks + kb) * ROWS + r) * KT + 2 * j + e]);
            }
        }
        w
    }

    /// `y[r, ·] = x[r·ldx .. r·ldx + inp] · Wᵀ + b` for `t` rows; `y` row stride `out`.
    ///
    /// # Panics
    /// When AMX is not [`available`], or on slices shorter than the shapes say (caller bugs).
    pub fn forward_strided(&self, x: &[f32], t: usize, ldx: usize, b: &[f32], y: &mut [f32]) {
        self.forward_impl(x, t, ldx, b, y, true)
    }

    /// As [`forward_strided`](Self::forward_strided) on the calling thread only (for callers
    /// that already run one product per thread).
    pub fn forward_strided_serial(
        &self,
        x: &[f32],
        t: usize,
        ldx: usize,
        b: &[f32],
        y: &mut [f32],
    ) {
        self.forward_impl(x, t, ldx, b, y, false)
    }

    fn forward_impl(
        &self,
        x: &[f32],
        t: usize,
        ldx: usize,
        b: &[f32],
        y: &mut [f32],
        parallel: bool,
    ) {
        assert!(
            available(),
            "AMX tile product called where AMX is unavailable"
        );
        if t == 0 {
            return;
        }
        assert!(x.len() >= (t - 1) * ldx + self.inp, "AMX: input too short");
        assert!(y.len() >= t * self.out, "AMX: output too short");
        assert_eq!(b.len(), self.out, "AMX: bias length");
        // One spare cache line per row: rows a multiple of 2 KB apart (k = 3072) would fall
        // into two L1 sets, and a 16-row tile load would evict itself.
        let lda = (self.kblocks + 1) * KT;
        let t_pad = t.div_ceil(ROWS) * ROWS;
        let mut xa = vec![0u16; t_pad * lda];
        let round_tile = |(tile, rows): (usize, &mut [u16])| {
            for (i, row) in rows.chunks_mut(lda).enumerate() {
                let r = tile * ROWS + i;
                if r < t {
                    round_row(&x[r * ldx..r * ldx + self.inp], &mut row[..self.inp]);
                }
            }
        };
        if parallel {
            xa.par_chunks_mut(lda * ROWS)
                .enumerate()
                .for_each(round_tile);
        } else {
            xa.chunks_mut(lda * ROWS).enumerate().for_each(round_tile);
        }
        let nblocks = self.out.div_ceil(COLS);
        let threads = rayon::current_num_threads().max(1);
        let chunks = if !parallel || t * self.inp * self.out < 1 << 18 {
            1
        } else {
            threads.min(nblocks)
        };
        let per = nblocks.div_ceil(chunks);
        let out = SharedOut(y.as_mut_ptr());
        let block_len = self.kblocks * ROWS * KT;
        (0..chunks).into_par_iter().for_each(|c| {
            let out = &out;
            let mut acc = Acc([0f32; ROW_TILES * ROWS * COLS]);
            // SAFETY: AMX was granted to this process (checked above); the configuration names
            // only tiles of 16 rows × 64 bytes, which every load and store below matches.
            unsafe { tiles::configure() };
            for n in c * per..((c + 1) * per).min(nblocks) {
                let wb = &self.data[n * block_len..(n + 1) * block_len];
                let col0 = n * COLS;
                let cols = COLS.min(self.out - col0);
                let mut tile0 = 0;
                while tile0 * ROWS < t {
                    let tiles_here = ROW_TILES.min(t_pad / ROWS - tile0);
                    let a = &xa[tile0 * ROWS * lda..(tile0 + tiles_here) * ROWS * lda];
                    // SAFETY: `a` holds `tiles_here` × 16 rows of `lda` values and `wb`
                    // `kblocks` tiles; `acc` holds 5 tiles; all pointers stay inside them.
                    unsafe {
                        tiles::product(
                            tiles_here,
                            a.as_ptr(),
                            lda * 2,
                            wb.as_ptr(),
                            self.kblocks,
                            acc.0.as_mut_ptr(),
                        )
                    };
                    for i in 0..(tiles_here * ROWS).min(t - tile0 * ROWS) {
                        let r = tile0 * ROWS + i;
                        let src = &acc.0[i * COLS..i * COLS + cols];
                        // SAFETY: row r < t and columns col0..col0+cols < out belong to this
                        // block only, so threads write disjoint elements of y.
                        unsafe {
                            let dst = out.0.add(r * self.out + col0);
                            for (j, &v) in src.iter().enumerate() {
                                *dst.add(j) = v + b[col0 + j];
                            }
                        }
                    }
                    tile0 += tiles_here;
                }
            }
            // SAFETY: ends this thread's tile use (configured above).
            unsafe { tiles::release() };
        });
    }
}

#[repr(C, align(64))]
struct Acc([f32; ROW_TILES * ROWS * COLS]);

/// The output pointer shared by the column-block threads (they write disjoint columns).
struct SharedOut(*mut f32);
// SAFETY: see `forward_strided`: disjoint writes only.
unsafe impl Sync for SharedOut {}

#[cfg(target_arch = "x86_64")]
mod tiles {
    use std::arch::asm;
    use std::arch::x86_64::{_mm_prefetch, _MM_HINT_T0};

    use super::{COLS, KT, ROWS};

    /// B tiles (1 KB each) fetched ahead of their use.
    const PREFETCH: usize = 8;

    #[repr(C, align(64))]
    struct Config([u8; 64]);

    /// Palette 1, all eight tiles 16 rows × 64 bytes.
    ///
    /// # Safety
    /// AMX must be enabled for the process.
    pub(super) unsafe fn configure() {
        let mut cfg = Config([0; 64]);
        cfg.0[0] = 1;
        for t in 0..8 {
            cfg.0[16 + 2 * t] = (KT * 2) as u8;
            cfg.0[48 + t] = ROWS as u8;
        }
        asm!("ldtilecfg [{}]", in(reg) cfg.0.as_ptr(), options(nostack, readonly));
    }

    /// # Safety
    /// After [`configure`] on this thread.
    pub(super) unsafe fn release() {
        asm!("tilerelease", options(nostack, nomem));
    }

    macro_rules! load {
        ($t:literal, $p:expr, $stride:expr) => {
            asm!(concat!("tileloadd tmm", $t, ", [{p} + {s}*1]"), p = in(reg) $p, s = in(reg) $stride, options(nostack, readonly))
        };
    }
    macro_rules! dot {
        ($c:literal, $a:literal) => {
            asm!(
                concat!("tdpbf16ps tmm", $c, ", tmm", $a, ", tmm7"),
                options(nostack, nomem)
            )
        };
    }
    macro_rules! store {
        ($t:literal, $p:expr) => {
            asm!(concat!("tilestored [{p} + {s}*1], tmm", $t), p = in(reg) $p, s = in(reg) COLS * 4, options(nostack))
        };
    }

    /// `acc[i·16 .. i·16 + 16, 0..16] = A_i · B` for the `n` (1–5) row tiles A_i of `a`
    /// (rows `lda_bytes` apart) against one column block `b` of `kblocks` VNNI tiles.
    ///
    /// # Safety
    /// After [`configure`]; `a` valid for `n·16` rows of `lda_bytes`, `b` for `kblocks` tiles of
    /// 1024 bytes, `acc` for `n·256` f32 values.
    pub(super) unsafe fn product(
        n: usize,
        a: *const u16,
        lda_bytes: usize,
        b: *const u16,
        kblocks: usize,
        acc: *mut f32,
    ) {
        asm!(
            "tilezero tmm0",
            "tilezero tmm1",
            "tilezero tmm2",
            "tilezero tmm3",
            "tilezero tmm4",
            options(nostack, nomem)
        );
        let row_tile = ROWS * lda_bytes / 2; // u16 elements between row tiles
        for kb in 0..kblocks {
            let bp = b.add(kb * ROWS * KT);
            let ap = a.add(kb * KT);
            // The weight streams from memory once per call: without a prefetch each B tile
            // load waited for DRAM (perf: the kernel stalled on the tile load after it). Ahead
            // by PREFETCH tiles; past the block this is the next block's start (and a prefetch
            // beyond the allocation is harmless: it never faults).
            let ahead = bp.wrapping_add(PREFETCH * ROWS * KT) as *const i8;
            for line in 0..ROWS {
                _mm_prefetch::<_MM_HINT_T0>(ahead.wrapping_add(line * 64));
            }
            load!(7, bp, KT * 2);
            load!(5, ap, lda_bytes);
            dot!(0, 5);
            if n > 1 {
                load!(6, ap.add(row_tile), lda_bytes);
                dot!(1, 6);
            }
            if n > 2 {
                load!(5, ap.add(2 * row_tile), lda_bytes);
                dot!(2, 5);
            }
            if n > 3 {
                load!(6, ap.add(3 * row_tile), lda_bytes);
                dot!(3, 6);
            }
            if n > 4 {
                load!(5, ap.add(4 * row_tile), lda_bytes);
                dot!(4, 5);
            }
        }
        let tile = ROWS * COLS;
        store!(0, acc);
        if n > 1 {
            store!(1, acc.add(tile));
        }
        if n > 2 {
            store!(2, acc.add(2 * tile));
        }
        if n > 3 {
            store!(3, acc.add(3 * tile));
        }
        if n > 4 {
            store!(4, acc.add(4 * tile));
        }
    }
}

#[cfg(not(target_arch = "x86_64"))]
mod tiles {
    pub(super) unsafe fn configure() {
        unreachable!("AMX is never detected off x86-64")
    }
    pub(super) unsafe fn release() {}
    pub(super) unsafe fn product(
        _: usize,
        _: *const u16,
        _: usize,
        _: *const u16,
        _: usize,
        _: *mut f32,
    ) {
        unreachable!("AMX is never detected off x86-64")
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_values::lcg;

    #[test]
    fn bf16_rounding_is_nearest_even() {
        assert_eq!(to_bf16(1.0), 0x3F80);
        // 1 + 2⁻⁸ is halfway between two bfloat16 values: ties go to the even one (1.0).
        assert_eq!(to_bf16(1.0 + 1.0 / 256.0), 0x3F80);
        assert_eq!(to_bf16(1.0 + 3.0 / 256.0), 0x3F82);
        assert_eq!(from_bf16(to_bf16(-2.5)), -2.5);
        assert!(from_bf16(to_bf16(f32::NAN)).is_nan());
        assert_eq!(from_bf16(to_bf16(f32::INFINITY)), f32::INFINITY);
    }

    #[test]
    fn pack_round_trips_the_rounded_weight() {
        let (inp, out) = (45, 37);
        let w = lcg(inp * out, 5);
        let p = Bf16Weights::pack(&w, inp, out);
        let back = p.unpack();
        for (a, b) in w.iter().zip(&back) {
            assert_eq!(from_bf16(to_bf16(*a)), *b);
        }
    }

    /// Against an f64 product of the bfloat16-rounded operands: the tiles add only f32
    /// summation error.
    #[test]
    fn tile_product_matches_the_rounded_reference() {
        if !available() {
            eprintln!("AMX-BF16 not available on this CPU: tile product not exercised");
            return;
        }
        for &(t, inp, out, ldx) in &[
            (1, 5, 1, 5),
            (7, 33, 31, 33),
            (16, 64, 16, 64),
            (17, 100, 70, 100),
            (46, 768, 96, 768),
            (81, 64, 40, 64),
            (200, 96, 33, 96),
            (11, 6, 40, 2), // overlapping rows: a strided convolution
            (3, 3072, 40, 3072),
        ] {
            let x = lcg((t - 1) * ldx + inp, 1 + t as u32);
            let w = lcg(inp * out, 7 + out as u32);
            let b = lcg(out, 3);
            let p = Bf16Weights::pack(&w, inp, out);
            let mut y = vec![f32::NAN; t * out];
            p.forward_strided(&x, t, ldx, &b, &mut y);
            let mut worst = 0f64;
            for r in 0..t {
                for o in 0..out {
                    let mut s = b[o] as f64;
                    for k in 0..inp {
                        s += from_bf16(to_bf16(x[r * ldx + k])) as f64
                            * from_bf16(to_bf16(w[o * inp + k])) as f64;
                    }
                    worst = worst.max((y[r * out + o] as f64 - s).abs());
                }
            }
            assert!(
                worst < 1e-5 * (inp as f64).sqrt(),
                "t={t} in={inp} out={out}: max error {worst:e}"
            );
        }
    }
}
