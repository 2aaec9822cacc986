//! Standard normal samples for the diffusion noise, counter-based and vectorised.
//!
//! The official-size face draws 16 × 15069 normals per diffusion step; drawn one by one from a
//! ChaCha stream through a ziggurat they were the largest single cost of a streaming window after
//! the networks (about 14 % of the CPU time in `perf`). Here sample `i` of a call is a pure
//! function of `(key, i)`: two rounds of a 32-bit integer hash (Wellons' "lowbias32") give two
//! uniforms, and Box–Muller turns each pair into two normals, with branch-free polynomial
//! logarithm, sine and cosine, so the loop vectorises and the values do not depend on the CPU
//! or the instruction set (no fused multiply-adds: Rust never contracts).
//!
//! Accuracy: the logarithm and the sine/cosine polynomials are within 1e-7 of the exact
//! functions; the uniforms have 24 bits, so |z| ≤ √(2·24·ln 2) ≈ 5.77 (the true normal exceeds
//! that with probability 8e-9).

/// Fills `out` with `std`·N(0, 1) samples for `key`.
pub fn fill_normal(out: &mut [f32], key: u64, std: f32) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(out: &mut [f32], key: u64, std: f32) {
            fill(out, key, std)
        }
        #[target_feature(enable = "avx2")]
        unsafe fn avx2(out: &mut [f32], key: u64, std: f32) {
            fill(out, key, std)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was detected on this CPU.
            return unsafe { avx512(out, key, std) };
        }
        if std::arch::is_x86_feature_detected!("avx2") {
            // SAFETY: the feature was detected on this CPU.
            return unsafe { avx2(out, key, std) };
        }
    }
    fill(out, key, std)
}

/// The portable body (also what the tests compare the dispatched versions with).
#[inline(always)]
pub fn fill(out: &mut [f32], key: u64, std: f32) {
    let (k0, k1) = (key as u32, (key >> 32) as u32);
    // Pair p gives out[p] and out[half + p]: two contiguous stores, which vectorise.
    let n = out.len();
    let half = n.div_ceil(2);
    let (a, b) = out.split_at_mut(half);
    for (p, (x, y)) in a.iter_mut().zip(b.iter_mut()).enumerate() {
        let (z0, z1) = pair(p as u32, k0, k1);
        *x = z0 * std;
        *y = z1 * std;
    }
    if half > n - half {
        // An odd length: the last pair's second value has no slot.
        let p = half - 1;
        a[p] = pair(p as u32, k0, k1).0 * std;
    }
}

#[inline(always)]
fn hash32(mut x: u32) -> u32 {
    x ^= x >> 16;
    x = x.wrapping_mul(0x7feb_352d);
    x ^= x >> 15;
    x = x.wrapping_mul(0x846c_a68b);
    x ^= x >> 16;
    x
}

#[inline(always)]
fn uniform_bits(counter: u32, k0: u32, k1: u32) -> u32 {
    hash32(hash32(counter.wrapping_add(k0)) ^ k1)
}

/// Box–Muller on the pair's two uniforms.
#[inline(always)]
fn pair(p: u32, k0: u32, k1: u32) -> (f32, f32) {
    let h1 = uniform_bits(p.wrapping_mul(2), k0, k1);
    let h2 = uniform_bits(p.wrapping_mul(2).wrapping_add(1), k0, k1);
    // u1 in (0, 1], 24 bits.
    let u1 = ((h1 >> 8) + 1) as f32 * (1.0 / 16_777_216.0);
    let r = (-2.0 * ln(u1)).sqrt();
    // The angle 2π·u2: the top two bits pick the quadrant, 22 more the angle within it.
    let quadrant = h2 >> 30;
    let a = ((h2 >> 8) & 0x3f_ffff) as f32 * (std::f32::consts::FRAC_PI_2 / 4_194_304.0);
    let (s, c) = sin_cos_quarter(a);
    let (c, s) = if quadrant & 1 == 1 { (-s, c) } else { (c, s) };
    let (c, s) = if quadrant & 2 == 2 { (-c, -s) } else { (c, s) };
    (r * c, r * s)
}

/// ln(x) for positive normal x: exponent plus an atanh series of the mantissa in [√½, √2).
#[inline(always)]
fn ln(x: f32) -> f32 {
    let bits = x.to_bits();
    let mut e = ((bits >> 23) & 0xff) as i32 - 127;
    let mut m = f32::from_bits((bits & 0x007f_ffff) | 0x3f80_0000);
    let big = m > std::f32::consts::SQRT_2;
    m = if big { m * 0.5 } else { m };
    e += i32::from(big);
    let t = (m - 1.0) / (m + 1.0);
    let t2 = t * t;
    let series = 1.0 + t2 * (1.0 / 3.0 + t2 * (1.0 / 5.0 + t2 * (1.0 / 7.0 + t2 * (1.0 / 9.0))));
    e as f32 * std::f32::consts::LN_2 + 2.0 * t * series
}

/// (sin a, cos a) for a in [0, π/2] by Taylor polynomials (error below 6e-8).
#[inline(always)]
fn sin_cos_quarter(a: f32) -> (f32, f32) {
    let a2 = a * a;
    let s = a
        * (1.0
            + a2 * (-1.0 / 6.0
                + a2 * (1.0 / 120.0
                    + a2 * (-1.0 / 5040.0 + a2 * (1.0 / 362_880.0 + a2 * (-1.0 / 39_916_800.0))))));
    let c = 1.0
        + a2 * (-0.5
            + a2 * (1.0 / 24.0
                + a2 * (-1.0 / 720.0
                    + a2 * (1.0 / 40_320.0
                        + a2 * (-1.0 / 3_628_800.0 + a2 * (1.0 / 479_001_600.0))))));
    (s, c)
}

#[cfg(test)]
mod tests {
    use super::*;

    /// Φ(x) through erf by Abramowitz–Stegun 7.1.26 (|error| < 1.5e-7).
    fn normal_cdf(x: f64) -> f64 {
        let z = x.abs() / std::f64::consts::SQRT_2;
        let t = 1.0 / (1.0 + 0.327_591_1 * z);
        let poly = t
            * (0.254_829_592
                + t * (-0.284_496_736
                    + t * (1.421_413_741 + t * (-1.453_152_027 + t * 1.061_405_429))));
        let erf = 1.0 - poly * (-z * z).exp();
        0.5 * (1.0 + if x < 0.0 { -erf } else { erf })
    }

    #[test]
    fn helper_functions_are_accurate() {
        for i in 1..2000 {
            let x = i as f32 / 1000.0 * 0.999 + 1e-6;
            let want = (x as f64).ln();
            // f32 rounding of the result itself is 6e-8 relative.
            assert!(
                (ln(x) as f64 - want).abs() < 2e-7 * want.abs().max(1.0),
                "ln {x}"
            );
            let a = x * std::f32::consts::FRAC_PI_2 / 2.0;
            let (s, c) = sin_cos_quarter(a);
            assert!((s as f64 - (a as f64).sin()).abs() < 2e-7, "sin {a}");
            assert!((c as f64 - (a as f64).cos()).abs() < 2e-7, "cos {a}");
        }
        assert!((ln(1.0 / 16_777_216.0) as f64 + 24.0 * std::f64::consts::LN_2).abs() < 1e-5);
    }

    #[test]
    fn samples_are_standard_normal() {
        let n = 1_000_001; // odd, to cover the tail slot
        let mut v = vec![0f32; n];
        fill_normal(&mut v, 0x1234_5678_9abc_def0, 1.0);
        let m = v.iter().map(|&x| x as f64).sum::<f64>() / n as f64;
        let var = v.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / n as f64;
        let kurt = v.iter().map(|&x| (x as f64 - m).powi(4)).sum::<f64>() / n as f64 / (var * var);
        assert!(m.abs() < 3e-3, "mean {m}");
        assert!((var - 1.0).abs() < 5e-3, "variance {var}");
        assert!((kurt - 3.0).abs() < 3e-2, "kurtosis {kurt}");
        let tail = v.iter().filter(|x| x.abs() > 3.0).count() as f64 / n as f64;
        assert!((tail - 0.0027).abs() < 3e-4, "P(|z| > 3) = {tail}");
        // Kolmogorov–Smirnov distance to Φ (critical value at α = 0.01: 1.63/√n = 1.6e-3).
        let mut s = v.clone();
        s.sort_by(f32::total_cmp);
        let ks = s
            .iter()
            .enumerate()
            .map(|(i, &x)| {
                let f = normal_cdf(x as f64);
                (f - i as f64 / n as f64)
                    .abs()
                    .max((f - (i + 1) as f64 / n as f64).abs())
            })
            .fold(0.0, f64::max);
        assert!(ks < 1.6e-3, "KS distance {ks}");
        // Neighbours and the two halves of each pair are uncorrelated.
        let half = n.div_ceil(2);
        let c = |a: &[f32], b: &[f32]| {
            a.iter().zip(b).map(|(x, y)| (x * y) as f64).sum::<f64>() / a.len() as f64
        };
        assert!(
            c(&v[..half - 1], &v[1..half]).abs() < 5e-3,
            "lag-1 correlation"
        );
        assert!(
            c(&v[..n - half], &v[half..]).abs() < 5e-3,
            "pair correlation"
        );
    }

    #[test]
    fn keyed_scaled_and_the_same_on_every_instruction_set() {
        let n = 4099;
        let (mut a, mut b, mut c) = (vec![0f32; n], vec![0f32; n], vec![0f32; n]);
        fill_normal(&mut a, 7, 0.5);
        fill(&mut b, 7, 0.5); // the portable body
        fill_normal(&mut c, 8, 0.5);
        assert_eq!(a, b, "dispatched and portable bodies differ");
        assert_ne!(a, c, "another key, other samples");
        let mut d = vec![0f32; n];
        fill_normal(&mut d, 7, 1.0);
        assert!(a.iter().zip(&d).all(|(x, y)| *x == 0.5 * y));
    }
}
