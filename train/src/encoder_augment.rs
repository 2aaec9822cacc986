//! On-the-fly augmentation for the encoder's pre-training: a random equaliser on each crop's
//! audio (a speaker's and a recording's spectral envelope differ) and time masks on the
//! projected features (wav2vec2's fine-tuning masks, which make the encoder read context).

use rand::Rng;
use rand_chacha::ChaCha8Rng;

use crate::{Error, Result};

/// Settings; all off by default, which leaves training as it was.
#[derive(Clone, Debug, Default, PartialEq)]
pub struct EncoderAugment {
    /// Probability that a crop goes through a random equaliser ([`random_eq`]).
    pub eq_prob: f64,
    /// wav2vec2's `mask_time_prob`: about this share of the frames is masked (before spans
    /// overlap), in spans of `time_mask_len`.
    pub time_mask_prob: f64,
    /// Frames per masked span (`mask_time_length`).
    pub time_mask_len: usize,
}

impl EncoderAugment {
    pub fn validate(&self) -> Result<()> {
        let p = |x: f64| x.is_finite() && (0.0..=1.0).contains(&x);
        if !p(self.eq_prob) || !p(self.time_mask_prob) {
            return Err(Error::InvalidInput(format!(
                "augmentation probabilities must be in 0..=1 (eq {}, time mask {})",
                self.eq_prob, self.time_mask_prob
            )));
        }
        if self.time_mask_prob > 0.0 && self.time_mask_len == 0 {
            return Err(Error::InvalidInput(
                "a time mask needs a span length of at least 1 frame".into(),
            ));
        }
        Ok(())
    }
}

/// A second-order section (RBJ cookbook), normalised so `a0 = 1`.
#[derive(Clone, Copy, Debug)]
struct Biquad {
    b: [f64; 3],
    a: [f64; 2],
}

impl Biquad {
    /// Peaking equaliser: `gain_db` at `f0` Hz, bandwidth set by `q`.
    fn peaking(f0: f64, gain_db: f64, q: f64, sr: f64) -> Self {
        let a = 10f64.powf(gain_db / 40.0);
        let w = 2.0 * std::f64::consts::PI * f0 / sr;
        let alpha = w.sin() / (2.0 * q);
        let c = w.cos();
        let a0 = 1.0 + alpha / a;
        Self {
            b: [
                (1.0 + alpha * a) / a0,
                -2.0 * c / a0,
                (1.0 - alpha * a) / a0,
            ],
            a: [-2.0 * c / a0, (1.0 - alpha / a) / a0],
        }
    }

    /// High shelf (slope 1): `gain_db` above `f0` Hz, a spectral tilt.
    fn high_shelf(f0: f64, gain_db: f64, sr: f64) -> Self {
        let a = 10f64.powf(gain_db / 40.0);
        let w = 2.0 * std::f64::consts::PI * f0 / sr;
        let (s, c) = (w.sin(), w.cos());
        let alpha = s / 2.0 * 2f64.sqrt();
        let k = 2.0 * a.sqrt() * alpha;
        let a0 = (a + 1.0) - (a - 1.0) * c + k;
        Self {
            b: [
                a * ((a + 1.0) + (a - 1.0) * c + k) / a0,
                -2.0 * a * ((a - 1.0) + (a + 1.0) * c) / a0,
                a * ((a + 1.0) + (a - 1.0) * c - k) / a0,
            ],
            a: [
                2.0 * ((a - 1.0) - (a + 1.0) * c) / a0,
                ((a + 1.0) - (a - 1.0) * c - k) / a0,
            ],
        }
    }

    fn run(&self, x: &mut [f32]) {
        let (mut x1, mut x2, mut y1, mut y2) = (0f64, 0f64, 0f64, 0f64);
        for v in x.iter_mut() {
            let x0 = *v as f64;
            let y0 =
                self.b[0] * x0 + self.b[1] * x1 + self.b[2] * x2 - self.a[0] * y1 - self.a[1] * y2;
            (x2, x1, y2, y1) = (x1, x0, y1, y0);
            *v = y0 as f32;
        }
    }
}

/// Three peaking bands (centre log-uniform in 100–6000 Hz, ±9 dB, Q 0.5–2) and a high shelf
/// at 1–4 kHz (±6 dB), applied in place to 16 kHz audio. The crop is normalised afterwards
/// (the processor's per-crop normalisation), so only the spectral shape changes.
pub fn random_eq(x: &mut [f32], rng: &mut ChaCha8Rng) {
    let sr = facecast_protocol::clock::SAMPLE_RATE as f64;
    for _ in 0..3 {
        let f0 = (rng.random_range(100f64.ln()..6000f64.ln())).exp();
        let g = rng.random_range(-9.0..9.0);
        let q = rng.random_range(0.5..2.0);
        Biquad::peaking(f0, g, q, sr).run(x);
    }
    let f0 = rng.random_range(1000.0..4000.0);
    let g = rng.random_range(-6.0..6.0);
    Biquad::high_shelf(f0, g, sr).run(x);
}

/// `[batch · frames]` keep flags (1 kept, 0 masked) with wav2vec2's span sampling: per row
/// `⌊prob · frames / len + u⌋` spans (u uniform in 0..1, at most `frames / len`) of `len`
/// frames, starting anywhere they fit; spans may overlap.
pub fn time_mask(
    batch: usize,
    frames: usize,
    prob: f64,
    len: usize,
    rng: &mut ChaCha8Rng,
) -> Vec<f32> {
    let mut keep = vec![1f32; batch * frames];
    if prob <= 0.0 || len == 0 || frames < len {
        return keep;
    }
    for row in keep.chunks_mut(frames) {
        let u: f64 = rng.random();
        let spans = ((prob * frames as f64 / len as f64 + u) as usize).min(frames / len);
        for _ in 0..spans {
            let s = rng.random_range(0..=frames - len);
            row[s..s + len].fill(0.0);
        }
    }
    keep
}

#[cfg(test)]
mod tests {
    use super::*;
    use rand::SeedableRng;

    /// Gain of a filter at `f` Hz, measured on a steady sine.
    fn gain_at(f: f64, filt: impl Fn(&mut [f32])) -> f64 {
        let sr = 16000.0;
        let n = 16000;
        let mut x: Vec<f32> = (0..n)
            .map(|i| (2.0 * std::f64::consts::PI * f * i as f64 / sr).sin() as f32)
            .collect();
        filt(&mut x);
        let rms = |v: &[f32]| {
            (v.iter().map(|x| (*x as f64).powi(2)).sum::<f64>() / v.len() as f64).sqrt()
        };
        // Skip the first quarter second (the filter's transient).
        rms(&x[4000..]) / std::f64::consts::FRAC_1_SQRT_2
    }

    #[test]
    fn peaking_band_and_shelf_have_their_gains() {
        let db = |g: f64| 20.0 * g.log10();
        let peak = Biquad::peaking(1000.0, 6.0, 1.0, 16000.0);
        assert!((db(gain_at(1000.0, |x| peak.run(x))) - 6.0).abs() < 0.1);
        assert!(db(gain_at(100.0, |x| peak.run(x))).abs() < 0.3);
        assert!(db(gain_at(6000.0, |x| peak.run(x))).abs() < 0.6);
        let shelf = Biquad::high_shelf(2000.0, -6.0, 16000.0);
        assert!((db(gain_at(6000.0, |x| shelf.run(x))) + 6.0).abs() < 0.5);
        assert!(db(gain_at(100.0, |x| shelf.run(x))).abs() < 0.2);
    }

    #[test]
    fn random_eq_changes_the_spectrum_and_stays_finite() {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut x: Vec<f32> = (0..8000)
            .map(|i| ((i * 7919 % 997) as f32 / 997.0) - 0.5)
            .collect();
        let before = x.clone();
        random_eq(&mut x, &mut rng);
        assert!(x.iter().all(|v| v.is_finite()));
        assert!(x.iter().zip(&before).any(|(a, b)| (a - b).abs() > 1e-3));
        // Another draw, another filter.
        let mut y = before.clone();
        random_eq(&mut y, &mut rng);
        assert!(x.iter().zip(&y).any(|(a, b)| (a - b).abs() > 1e-3));
    }

    #[test]
    fn time_masks_have_the_expected_share_and_span_length() {
        let mut rng = ChaCha8Rng::seed_from_u64(2);
        let (b, t) = (2000, 80);
        let keep = time_mask(b, t, 0.05, 10, &mut rng);
        let masked = keep.iter().filter(|&&k| k == 0.0).count() as f64 / (b * t) as f64;
        // 0.4 spans of 10 frames per 80-frame row on average: 5 % before overlaps.
        assert!((0.04..0.055).contains(&masked), "{masked}");
        // Every masked run is a multiple of whole spans long (overlaps join them).
        for row in keep.chunks(t) {
            let mut run = 0;
            for &k in row.iter().chain([1.0].iter()) {
                if k == 0.0 {
                    run += 1;
                } else {
                    assert!(run == 0 || run >= 10, "a masked run of {run} frames");
                    run = 0;
                }
            }
        }
        assert!(time_mask(3, 8, 0.5, 10, &mut rng).iter().all(|&k| k == 1.0));
        assert!(time_mask(3, 80, 0.0, 10, &mut rng)
            .iter()
            .all(|&k| k == 1.0));
        let bad = EncoderAugment {
            time_mask_prob: 0.1,
            time_mask_len: 0,
            ..Default::default()
        };
        assert!(bad.validate().is_err());
        let bad = EncoderAugment {
            eq_prob: 1.5,
            ..Default::default()
        };
        assert!(bad.validate().unwrap_err().to_string().contains("0..=1"));
    }
}
