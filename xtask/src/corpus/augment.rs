//! Augmented variants of training clips: the same speech (and so the same motion and phoneme
//! timing) with noise at a set level below the speech, in a synthetic room, at another gain, or
//! spoken by a warped voice (vocal-tract-length perturbation). Every variant keeps the clip's
//! length and its direct sound at time 0, so timings still hold.

use rustfft::{num_complex::Complex, FftPlanner};
use serde::{Deserialize, Serialize};

use facecast_protocol::clock::SAMPLE_RATE;

use super::audio::speech_rms;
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
    /// Vocal-tract-length perturbation (VTLP, Jaitly & Hinton 2013): the spectrum's frequency
    /// axis scaled by `alpha` up to a boundary (4.8 kHz × min(1, α) / α) and mapped linearly
    /// from there to Nyquist, phase-vocoder style, so formants and pitch move together and the
    /// duration stays. α > 1 sounds like a shorter vocal tract, α < 1 like a longer one.
    Warp { alpha: f64 },
}

impl Augmentation {
    /// A short tag for file names.
    pub fn tag(&self) -> String {
        match self {
            Augmentation::Noise { snr_db, .. } => format!("noise{snr_db:.0}"),
            Augmentation::Reverb { .. } => "reverb".into(),
            Augmentation::Gain { .. } => "gain".into(),
            Augmentation::Warp { alpha } => format!("warp{:.0}", alpha * 100.0),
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

/// The ranges of α of the voice-warped variants, in order: a longer and a shorter vocal tract,
/// then a much longer and a much shorter one. A corpus with fewer variants has the same first ones.
pub const WARP_RANGES: [(f64, f64); 4] = [(0.85, 0.95), (1.05, 1.2), (0.78, 0.85), (1.2, 1.28)];

/// The voice-warped variants of a training clip (`count` ≤ 4), α drawn from [`WARP_RANGES`].
pub fn warp_plan(count: usize, rng: &mut Rng) -> Vec<Augmentation> {
    WARP_RANGES
        .iter()
        .take(count)
        .map(|&(lo, hi)| Augmentation::Warp {
            alpha: rng.range(lo, hi),
        })
        .collect()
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
        Augmentation::Warp { alpha } => {
            let mut y = warp(x, alpha);
            // Same speech level as the source, so the warp changes the voice only.
            let (have, want) = (speech_rms(&y), speech_rms(x));
            if have > 0.0 {
                let k = (want / have) as f32;
                y.iter_mut().for_each(|s| *s *= k);
            }
            limit(&mut y);
            (y, aug.clone())
        }
    }
}

const WARP_FRAME: usize = 512;
const WARP_HOP: usize = 128;
/// The VTLP boundary frequency for α = 1, in Hz.
const WARP_BOUNDARY_HZ: f64 = 4800.0;

/// For output frequency `g` (Hz), the source frequency whose content lands there under VTLP.
fn warp_source_hz(g: f64, alpha: f64) -> f64 {
    let nyq = f64::from(SAMPLE_RATE) / 2.0;
    let b = WARP_BOUNDARY_HZ * alpha.min(1.0) / alpha;
    if g <= alpha * b {
        g / alpha
    } else {
        nyq - (nyq - g) * (nyq - b) / (nyq - alpha * b)
    }
}

/// Frequency warp by a phase vocoder: for each frame (512 samples, hop 128, Hann), output bin
/// `j` takes the magnitude of the source spectrum at the warped position and the source's
/// instantaneous frequency times the warp, accumulated as phase. With `alpha` = 1 this gives the
/// input back.
fn warp(x: &[f32], alpha: f64) -> Vec<f32> {
    let (n, hop) = (WARP_FRAME, WARP_HOP);
    let bins = n / 2 + 1;
    let window: Vec<f64> = (0..n)
        .map(|i| 0.5 - 0.5 * (2.0 * std::f64::consts::PI * i as f64 / n as f64).cos())
        .collect();
    // Pad so every sample is covered by full frames and frame centres start at sample 0.
    let pad = n / 2;
    let total = x.len() + 2 * pad;
    let frames = (total.saturating_sub(n)).div_ceil(hop) + 1;
    let mut padded = vec![0.0f64; (frames - 1) * hop + n];
    for (i, &v) in x.iter().enumerate() {
        padded[pad + i] = f64::from(v);
    }
    let mut planner = FftPlanner::<f64>::new();
    let fwd = planner.plan_fft_forward(n);
    let inv = planner.plan_fft_inverse(n);
    // Where each output bin reads the source, in fractional bins.
    let hz_per_bin = f64::from(SAMPLE_RATE) / n as f64;
    let source: Vec<f64> = (0..bins)
        .map(|j| warp_source_hz(j as f64 * hz_per_bin, alpha) / hz_per_bin)
        .collect();
    let two_pi = 2.0 * std::f64::consts::PI;
    let mut prev_phase = vec![0.0f64; bins];
    let mut out_phase = vec![0.0f64; bins];
    let mut omega = vec![0.0f64; bins];
    let mut mag = vec![0.0f64; bins];
    let mut y = vec![0.0f64; padded.len()];
    let mut norm = vec![0.0f64; padded.len()];
    let mut buf = vec![Complex::new(0.0, 0.0); n];
    for f in 0..frames {
        let at = f * hop;
        for i in 0..n {
            buf[i] = Complex::new(padded[at + i] * window[i], 0.0);
        }
        fwd.process(&mut buf);
        for k in 0..bins {
            let phase = buf[k].arg();
            mag[k] = buf[k].norm();
            // Instantaneous frequency in radians per sample, from the phase advance.
            let expected = two_pi * k as f64 * hop as f64 / n as f64;
            let dev = phase - prev_phase[k] - expected;
            let dev = dev - two_pi * (dev / two_pi).round();
            omega[k] = (expected + dev) / hop as f64;
            prev_phase[k] = phase;
        }
        for (j, &s) in source.iter().enumerate() {
            let k0 = (s.floor() as usize).min(bins - 1);
            let k1 = (k0 + 1).min(bins - 1);
            let t = (s - k0 as f64).clamp(0.0, 1.0);
            let m = mag[k0] * (1.0 - t) + mag[k1] * t;
            let w = omega[if t < 0.5 { k0 } else { k1 }];
            // The output frequency is the warped source frequency (same map as the bins).
            let w_out = if s > 0.0 { w * j as f64 / s } else { w };
            out_phase[j] = if f == 0 {
                prev_phase[if t < 0.5 { k0 } else { k1 }]
            } else {
                out_phase[j] + w_out * hop as f64
            };
            buf[j] = Complex::from_polar(m, out_phase[j]);
        }
        // A real signal: the upper half mirrors the lower.
        for j in 1..n - bins + 1 {
            buf[n - j] = buf[j].conj();
        }
        buf[0].im = 0.0;
        buf[n / 2].im = 0.0;
        inv.process(&mut buf);
        for i in 0..n {
            y[at + i] += buf[i].re / n as f64 * window[i];
            norm[at + i] += window[i] * window[i];
        }
    }
    (0..x.len())
        .map(|i| {
            let w = norm[pad + i];
            (if w > 1e-9 { y[pad + i] / w } else { 0.0 }) as f32
        })
        .collect()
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

    /// The strongest frequency of `x` in Hz, by a zero-padded FFT.
    fn peak_hz(x: &[f32]) -> f64 {
        let n = (x.len() * 4).next_power_of_two();
        let mut a: Vec<Complex<f64>> = x.iter().map(|&v| Complex::new(f64::from(v), 0.0)).collect();
        a.resize(n, Complex::new(0.0, 0.0));
        FftPlanner::<f64>::new().plan_fft_forward(n).process(&mut a);
        let k = (1..n / 2)
            .max_by(|&i, &j| a[i].norm().total_cmp(&a[j].norm()))
            .unwrap();
        k as f64 * f64::from(SAMPLE_RATE) / n as f64
    }

    fn sine(hz: f64, len: usize) -> Vec<f32> {
        (0..len)
            .map(|i| (0.3 * (2.0 * std::f64::consts::PI * hz * i as f64 / 16000.0).sin()) as f32)
            .collect()
    }

    #[test]
    fn warp_of_one_gives_the_input_back() {
        let x = tone();
        let y = warp(&x, 1.0);
        assert_eq!(y.len(), x.len());
        let err = x
            .iter()
            .zip(&y)
            .fold(0.0f32, |m, (a, b)| m.max((a - b).abs()));
        assert!(err < 1e-6, "max error {err}");
    }

    #[test]
    fn warp_moves_a_tone_by_alpha_below_the_boundary_and_keeps_the_level() {
        let x = sine(440.0, 16000);
        for alpha in [0.85, 0.9, 1.1, 1.2] {
            let mut rng = Rng::new(1);
            let (y, applied) = apply(&x, &Augmentation::Warp { alpha }, &mut rng);
            assert_eq!(applied, Augmentation::Warp { alpha });
            assert_eq!(y.len(), x.len());
            let got = peak_hz(&y[2000..14000]);
            assert!(
                (got - 440.0 * alpha).abs() < 4.0,
                "alpha {alpha}: peak at {got} Hz, expected {}",
                440.0 * alpha
            );
            let level = 20.0 * (speech_rms(&y) / speech_rms(&x)).log10();
            assert!(
                level.abs() < 0.1,
                "alpha {alpha}: level changed by {level} dB"
            );
        }
    }

    #[test]
    fn warp_maps_the_band_above_the_boundary_onto_nyquist() {
        for alpha in [0.85, 1.0, 1.2] {
            // Continuous at the boundary, fixed at 0 and Nyquist, and increasing.
            let b = WARP_BOUNDARY_HZ * f64::min(alpha, 1.0) / alpha;
            assert!((warp_source_hz(alpha * b, alpha) - b).abs() < 1e-9);
            assert_eq!(warp_source_hz(0.0, alpha), 0.0);
            assert!((warp_source_hz(8000.0, alpha) - 8000.0).abs() < 1e-9);
            let mut last = -1.0;
            for g in (0..=80).map(|i| i as f64 * 100.0) {
                let f = warp_source_hz(g, alpha);
                assert!(f > last, "alpha {alpha}: not increasing at {g} Hz");
                last = f;
            }
        }
        // A 6 kHz tone (above the boundary) stays below Nyquist for α = 1.2.
        let y = warp(&sine(6000.0, 16000), 1.2);
        let got = peak_hz(&y[2000..14000]);
        assert!(got > 6000.0 && got < 8000.0, "6 kHz went to {got} Hz");
    }

    #[test]
    fn warp_keeps_the_onset_in_place() {
        let x = tone();
        let y = warp(&x, 1.15);
        // Silence stays silent until one analysis frame before the onset at sample 8000.
        assert!(y[..8000 - WARP_FRAME].iter().all(|s| s.abs() < 1e-6));
        // The envelope's onset (first sample above half the steady level) moves < 2 ms.
        let onset = |v: &[f32]| v.iter().position(|s| s.abs() > 0.15).unwrap();
        let (a, b) = (onset(&x), onset(&y));
        assert!(a.abs_diff(b) < 32, "onset moved from {a} to {b}");
    }

    #[test]
    fn warp_plan_draws_from_its_ranges_and_fewer_variants_are_a_prefix() {
        let alphas = |count| -> Vec<f64> {
            warp_plan(count, &mut Rng::new(9))
                .iter()
                .map(|a| match a {
                    Augmentation::Warp { alpha } => *alpha,
                    other => panic!("{other:?}"),
                })
                .collect()
        };
        let all = alphas(4);
        for (a, (lo, hi)) in all.iter().zip(WARP_RANGES) {
            assert!((lo..hi).contains(a), "{a} outside {lo}–{hi}");
        }
        assert_eq!(alphas(2), all[..2]);
        assert!(alphas(0).is_empty());
        let tag = Augmentation::Warp { alpha: all[1] }.tag();
        assert_eq!(tag, format!("warp{:.0}", all[1] * 100.0));
    }
}
