//! Augmented variants of training clips: the same speech (and so the same motion and phoneme
//! timing) with noise at a set level below the speech, in a synthetic room, or at another gain.
//! Every variant keeps the clip's length and its direct sound at time 0, so timings still hold.

use rustfft::{num_complex::Complex, FftPlanner};
use serde::{Deserialize, Serialize};

use super::audio::{speech_rms, SAMPLE_RATE};
use super::rng::Rng;

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Augmentation {
    /// Noise whose RMS is `snr_db` below the speech's (the 3DiFACE noise test uses 36 and 24 dB).
    Noise { snr_db: f64, pink: f64 },
    /// A synthetic room impulse response with reverberation time `rt60_s`, mixed at `wet`.
    Reverb { rt60_s: f64, wet: f64 },
    /// A gain in dB (limited so the peak stays below full scale).
    Gain { db: f64 },
}

impl Augmentation {
    /// A short tag for file names.
    pub fn tag(&self) -> String {
        match self {
            Augmentation::Noise { snr_db, .. } => format!("noise{snr_db:.0}"),
            Augmentation::Reverb { .. } => "reverb".into(),
            Augmentation::Gain { .. } => "gain".into(),
        }
    }
}

/// The variants made of each training clip, with their random parameters.
pub fn plan(rng: &mut Rng) -> Vec<Augmentation> {
    vec![
        Augmentation::Noise {
            snr_db: 36.0,
            pink: rng.range(0.0, 1.0),
        },
        Augmentation::Noise {
            snr_db: 24.0,
            pink: rng.range(0.0, 1.0),
        },
        Augmentation::Reverb {
            rt60_s: rng.range(0.2, 0.7),
            wet: rng.range(0.25, 0.6),
        },
        Augmentation::Gain {
            db: if rng.f64() < 0.5 {
                rng.range(-18.0, -6.0)
            } else {
                rng.range(3.0, 9.0)
            },
        },
    ]
}

/// Applies `aug` to `x`; returns the new samples and the augmentation actually applied (a gain
/// may be reduced to avoid clipping).
pub fn apply(x: &[f32], aug: &Augmentation, rng: &mut Rng) -> (Vec<f32>, Augmentation) {
    match *aug {
        Augmentation::Noise { snr_db, pink } => {
            let noise = coloured_noise(x.len(), pink, rng);
            let target = speech_rms(x) * 10f64.powf(-snr_db / 20.0);
            let have = rms(&noise);
            let k = if have > 0.0 { target / have } else { 0.0 };
            let y = x
                .iter()
                .zip(&noise)
                .map(|(&s, &n)| s + (k * n) as f32)
                .collect();
            (y, aug.clone())
        }
        Augmentation::Reverb { rt60_s, wet } => {
            let ir = room_impulse(rt60_s, rng);
            let tail = convolve(x, &ir);
            let dry_rms = speech_rms(x);
            let wet_rms = speech_rms(&tail);
            let k = if wet_rms > 0.0 {
                dry_rms / wet_rms
            } else {
                0.0
            };
            let mut y: Vec<f32> = x
                .iter()
                .zip(&tail)
                .map(|(&d, &w)| ((1.0 - wet) * f64::from(d) + wet * k * f64::from(w)) as f32)
                .collect();
            limit(&mut y);
            (y, aug.clone())
        }
        Augmentation::Gain { db } => {
            let peak = x.iter().fold(0.0f32, |m, s| m.max(s.abs()));
            let mut g = 10f64.powf(db / 20.0);
            if peak > 0.0 && g * f64::from(peak) > 0.98 {
                g = 0.98 / f64::from(peak);
            }
            let y = x.iter().map(|&s| (f64::from(s) * g) as f32).collect();
            (
                y,
                Augmentation::Gain {
                    db: 20.0 * g.log10(),
                },
            )
        }
    }
}

fn rms(x: &[f64]) -> f64 {
    (x.iter().map(|v| v * v).sum::<f64>() / x.len().max(1) as f64).sqrt()
}

fn limit(y: &mut [f32]) {
    let peak = y.iter().fold(0.0f32, |m, s| m.max(s.abs()));
    if peak > 0.98 {
        let k = 0.98 / peak;
        y.iter_mut().for_each(|s| *s *= k);
    }
}

/// White noise blended with pink noise (Paul Kellet's filter) by `pink` in [0, 1].
fn coloured_noise(n: usize, pink: f64, rng: &mut Rng) -> Vec<f64> {
    let (mut b0, mut b1, mut b2, mut b3, mut b4, mut b5, mut b6) =
        (0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0);
    let mut white = Vec::with_capacity(n);
    let mut pinkv = Vec::with_capacity(n);
    for _ in 0..n {
        let w = rng.normal();
        b0 = 0.99886 * b0 + w * 0.0555179;
        b1 = 0.99332 * b1 + w * 0.0750759;
        b2 = 0.96900 * b2 + w * 0.1538520;
        b3 = 0.86650 * b3 + w * 0.3104856;
        b4 = 0.55000 * b4 + w * 0.5329522;
        b5 = -0.7616 * b5 - w * 0.0168980;
        let p = b0 + b1 + b2 + b3 + b4 + b5 + b6 + w * 0.5362;
        b6 = w * 0.115926;
        white.push(w);
        pinkv.push(p);
    }
    let (rw, rp) = (rms(&white).max(1e-12), rms(&pinkv).max(1e-12));
    white
        .iter()
        .zip(&pinkv)
        .map(|(w, p)| (1.0 - pink) * w / rw + pink * p / rp)
        .collect()
}

/// A room-like impulse response: the direct sound at 0, a few early reflections in the first
/// 5–40 ms, and an exponentially decaying, slightly low-passed noise tail (−60 dB at `rt60_s`).
fn room_impulse(rt60_s: f64, rng: &mut Rng) -> Vec<f32> {
    let sr = f64::from(SAMPLE_RATE);
    let len = (rt60_s * sr) as usize + 1;
    let mut ir = vec![0.0f64; len];
    ir[0] = 1.0;
    for _ in 0..6 {
        let t = rng.range(0.005, 0.040);
        let i = ((t * sr) as usize).min(len - 1);
        ir[i] += rng.range(0.2, 0.6) * if rng.f64() < 0.5 { -1.0 } else { 1.0 };
    }
    let decay = 6.907755 / (rt60_s * sr); // ln(1000): −60 dB at rt60
    let mut lp = 0.0;
    for (i, v) in ir.iter_mut().enumerate().skip((0.005 * sr) as usize) {
        lp = 0.6 * lp + 0.4 * rng.normal();
        *v += 0.5 * lp * (-decay * i as f64).exp();
    }
    ir.into_iter().map(|v| v as f32).collect()
}

/// Linear convolution of `x` with `h` by FFT, truncated to `x.len()`.
fn convolve(x: &[f32], h: &[f32]) -> Vec<f32> {
    let n = (x.len() + h.len()).next_power_of_two();
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(n);
    let inv = planner.plan_fft_inverse(n);
    let mut a: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(f64::from(v), 0.0)).collect();
    a.resize(n, Complex::new(0.0, 0.0));
    let mut b: Vec<Complex<f64>> = h.iter().map(|&v| Complex::new(f64::from(v), 0.0)).collect();
    b.resize(n, Complex::new(0.0, 0.0));
    fwd.process(&mut a);
    fwd.process(&mut b);
    for (p, q) in a.iter_mut().zip(&b) {
        *p *= q;
    }
    inv.process(&mut a);
    a.iter()
        .take(x.len())
        .map(|c| (c.re / n as f64) as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tone() -> Vec<f32> {
        let mut x = vec![0.0f32; 8000];
        x.extend((0..16000).map(|i| (0.3 * (i as f64 * 0.05).sin()) as f32));
        x
    }

    #[test]
    fn noise_is_at_the_requested_level_below_the_speech() {
        let x = tone();
        for snr in [36.0, 24.0] {
            let mut rng = Rng::new(3);
            let (y, _) = apply(
                &x,
                &Augmentation::Noise {
                    snr_db: snr,
                    pink: 0.5,
                },
                &mut rng,
            );
            assert_eq!(y.len(), x.len());
            let noise: Vec<f64> = y.iter().zip(&x).map(|(a, b)| f64::from(a - b)).collect();
            let measured = 20.0 * (speech_rms(&x) / rms(&noise)).log10();
            assert!((measured - snr).abs() < 0.2, "snr {measured} vs {snr}");
        }
    }

    #[test]
    fn convolution_matches_direct_sum() {
        let x = [1.0f32, 2.0, -1.0, 0.5];
        let h = [0.5f32, 0.0, 0.25];
        let y = convolve(&x, &h);
        let want = [0.5f32, 1.0, -0.25, 0.75];
        for (a, b) in y.iter().zip(want) {
            assert!((a - b).abs() < 1e-6, "{a} vs {b}");
        }
    }

    #[test]
    fn reverb_keeps_onset_and_adds_a_tail() {
        let x = tone();
        let mut rng = Rng::new(5);
        let (y, _) = apply(
            &x,
            &Augmentation::Reverb {
                rt60_s: 0.5,
                wet: 0.5,
            },
            &mut rng,
        );
        assert_eq!(y.len(), x.len());
        // Silence before the onset stays silent (no pre-echo, no delay of the direct sound).
        assert!(y[..8000].iter().all(|s| s.abs() < 1e-6));
        assert!(y[8000..8100].iter().any(|&s| s.abs() > 0.01));
        assert!(y.iter().all(|s| s.abs() <= 0.98 + 1e-6));
        assert!(y.iter().zip(&x).any(|(a, b)| (a - b).abs() > 0.01));
    }

    #[test]
    fn gain_is_limited_below_full_scale() {
        let x = tone();
        let mut rng = Rng::new(1);
        let (y, applied) = apply(&x, &Augmentation::Gain { db: 12.0 }, &mut rng);
        let peak = y.iter().fold(0.0f32, |m, s| m.max(s.abs()));
        assert!(peak <= 0.98 + 1e-6);
        let Augmentation::Gain { db } = applied else {
            panic!()
        };
        assert!(db < 12.0 && db > 9.0, "{db}");
        let (z, _) = apply(&x, &Augmentation::Gain { db: -6.0 }, &mut rng);
        assert!((z[9000] / x[9000] - 0.501).abs() < 0.01);
    }
}
