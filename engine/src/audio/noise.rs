//! Pink noise: a microphone's noise floor for the statistics' floors and for tests of silence.

/// `n` samples of pink noise (−3 dB per octave), zero mean and unit RMS, the same for the same
/// `seed`: Gaussian white noise (xorshift64* through Box–Muller) through Paul Kellet's three-pole
/// filter, within ±0.5 dB of pink from 9 Hz to the Nyquist frequency at 44.1 kHz.
pub fn pink_noise(n: usize, seed: u64) -> Vec<f32> {
    let mut state = (seed ^ 0x9E37_79B9_7F4A_7C15).max(1);
    let mut uniform = || {
        state ^= state >> 12;
        state ^= state << 25;
        state ^= state >> 27;
        ((state.wrapping_mul(0x2545_F491_4F6C_DD1D) >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    };
    let (mut b0, mut b1, mut b2) = (0.0, 0.0, 0.0);
    let x: Vec<f64> = (0..n)
        .map(|_| {
            let w = (-2.0 * uniform().ln()).sqrt() * (std::f64::consts::TAU * uniform()).cos();
            b0 = 0.99765 * b0 + w * 0.099_046;
            b1 = 0.963 * b1 + w * 0.296_516_4;
            b2 = 0.57 * b2 + w * 1.052_691_3;
            b0 + b1 + b2 + w * 0.1848
        })
        .collect();
    let mean = x.iter().sum::<f64>() / n.max(1) as f64;
    let rms = (x.iter().map(|v| (v - mean).powi(2)).sum::<f64>() / n.max(1) as f64).sqrt();
    x.iter()
        .map(|v| ((v - mean) / rms.max(1e-30)) as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pink_noise_is_unit_rms_reproducible_and_weighted_low() {
        let x = pink_noise(160_000, 1);
        let n = x.len() as f64;
        let mean = x.iter().map(|v| *v as f64).sum::<f64>() / n;
        let rms = (x.iter().map(|v| (v * v) as f64).sum::<f64>() / n).sqrt();
        assert!(
            mean.abs() < 1e-6 && (rms - 1.0).abs() < 1e-5,
            "{mean} {rms}"
        );
        assert_eq!(pink_noise(100, 1), pink_noise(100, 1));
        assert_ne!(pink_noise(100, 1), pink_noise(100, 2));
        // First differences keep white noise's high half (power 2 per unit); pink has far less
        // power up there.
        let d = x
            .windows(2)
            .map(|w| ((w[1] - w[0]) as f64).powi(2))
            .sum::<f64>()
            / x.len() as f64;
        assert!(d < 0.5, "{d}");
    }
}
