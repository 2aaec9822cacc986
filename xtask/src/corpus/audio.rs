//! Audio plumbing for the corpus: WAV in and out (hound), resampling to 16 kHz (rubato), and the
//! prosody features head motion is made from (energy and F0 on the 30 fps frame grid).

use std::path::Path;

use anyhow::{bail, Context, Result};
use facecast_protocol::clock::{FPS, SAMPLE_RATE};
use facecast_protocol::dataset::frames_for_samples;
use rubato::{FftFixedIn, Resampler};

/// Reads a WAV file of any integer or float format as mono f32 in [-1, 1] (channels averaged).
pub fn read_wav_mono(path: &Path) -> Result<(Vec<f32>, u32)> {
    let mut reader =
        hound::WavReader::open(path).with_context(|| format!("opening {}", path.display()))?;
    let spec = reader.spec();
    if spec.channels == 0 {
        bail!("{} has no channels", path.display());
    }
    let interleaved: Vec<f32> = match spec.sample_format {
        hound::SampleFormat::Float => reader
            .samples::<f32>()
            .collect::<std::result::Result<_, _>>()
            .with_context(|| format!("reading {}", path.display()))?,
        hound::SampleFormat::Int => {
            if spec.bits_per_sample == 0 || spec.bits_per_sample > 32 {
                bail!(
                    "{}: {} bits per sample",
                    path.display(),
                    spec.bits_per_sample
                );
            }
            let scale = 1.0 / (1u64 << (spec.bits_per_sample - 1)) as f32;
            reader
                .samples::<i32>()
                .map(|s| s.map(|v| v as f32 * scale))
                .collect::<std::result::Result<_, _>>()
                .with_context(|| format!("reading {}", path.display()))?
        }
    };
    let ch = usize::from(spec.channels);
    let mono = interleaved
        .chunks_exact(ch)
        .map(|c| c.iter().sum::<f32>() / ch as f32)
        .collect();
    Ok((mono, spec.sample_rate))
}

/// Writes 16-bit PCM mono at `sample_rate` (clipped to [-1, 1]).
pub fn write_wav(path: &Path, samples: &[f32], sample_rate: u32) -> Result<()> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(path, spec)
        .with_context(|| format!("creating {}", path.display()))?;
    for &s in samples {
        w.write_sample((s.clamp(-1.0, 1.0) * 32767.0).round() as i16)?;
    }
    w.finalize()
        .with_context(|| format!("finishing {}", path.display()))?;
    Ok(())
}

/// Band-limited resampling (rubato's FFT resampler), delay-compensated so sample times keep
/// their meaning: output length is `round(len · to / from)`.
pub fn resample(input: &[f32], from: u32, to: u32) -> Result<Vec<f32>> {
    if from == 0 || to == 0 {
        bail!("cannot resample from {from} Hz to {to} Hz");
    }
    if from == to {
        return Ok(input.to_vec());
    }
    let expected = (input.len() as f64 * f64::from(to) / f64::from(from)).round() as usize;
    let mut r = FftFixedIn::<f32>::new(from as usize, to as usize, 1024, 2, 1)
        .context("creating resampler")?;
    let delay = r.output_delay();
    let mut out = Vec::with_capacity(expected + delay + 2048);
    let mut pos = 0;
    while pos + r.input_frames_next() <= input.len() {
        let n = r.input_frames_next();
        let o = r.process(&[&input[pos..pos + n]], None)?;
        out.extend_from_slice(&o[0]);
        pos += n;
    }
    if pos < input.len() {
        let o = r.process_partial(Some(&[&input[pos..]]), None)?;
        out.extend_from_slice(&o[0]);
    }
    while out.len() < delay + expected {
        let o = r.process_partial::<&[f32]>(None, None)?;
        if o[0].is_empty() {
            break;
        }
        out.extend_from_slice(&o[0]);
    }
    out.resize(delay + expected, 0.0);
    Ok(out.split_off(delay))
}

/// Per-frame prosody on the 30 fps grid.
#[derive(Clone, Debug)]
pub struct Prosody {
    /// RMS energy in dB (full scale) over a 40 ms window centred on each frame.
    pub energy_db: Vec<f64>,
    /// F0 in Hz where voiced (YIN), `None` where unvoiced or silent.
    pub f0: Vec<Option<f64>>,
}

/// Energy and F0 of a 16 kHz clip at every motion frame.
pub fn prosody(samples: &[f32]) -> Prosody {
    let n = frames_for_samples(samples.len());
    let sr = f64::from(SAMPLE_RATE);
    let half = (0.020 * sr) as usize;
    let mut energy_db = Vec::with_capacity(n);
    let mut f0 = Vec::with_capacity(n);
    let peak_db = {
        let rms = (samples.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>()
            / samples.len().max(1) as f64)
            .sqrt();
        20.0 * rms.max(1e-9).log10()
    };
    for k in 0..n {
        let c = (k as f64 / f64::from(FPS) * sr) as usize;
        let a = c.saturating_sub(half);
        let b = (c + half).min(samples.len());
        let e = if b > a {
            (samples[a..b]
                .iter()
                .map(|&s| f64::from(s).powi(2))
                .sum::<f64>()
                / (b - a) as f64)
                .sqrt()
        } else {
            0.0
        };
        let db = 20.0 * e.max(1e-9).log10();
        energy_db.push(db);
        // Unvoiced if far below the clip's mean level: YIN on near-silence returns noise.
        f0.push(if db > peak_db - 25.0 {
            yin(samples, c)
        } else {
            None
        });
    }
    Prosody { energy_db, f0 }
}

/// YIN pitch estimate (de Cheveigné & Kawahara 2002) around sample `centre`, 60–450 Hz.
fn yin(x: &[f32], centre: usize) -> Option<f64> {
    let sr = f64::from(SAMPLE_RATE);
    let w = 480usize;
    let tau_min = (sr / 450.0) as usize;
    let tau_max = (sr / 60.0) as usize;
    let start = centre.checked_sub(w / 2)?;
    if start + w + tau_max > x.len() {
        return None;
    }
    let mut d = vec![0.0f64; tau_max + 1];
    for (tau, dv) in d.iter_mut().enumerate().skip(1) {
        let mut s = 0.0;
        for j in start..start + w {
            let diff = f64::from(x[j]) - f64::from(x[j + tau]);
            s += diff * diff;
        }
        *dv = s;
    }
    let mut running = 0.0;
    let mut cmnd = vec![1.0f64; tau_max + 1];
    for tau in 1..=tau_max {
        running += d[tau];
        cmnd[tau] = if running > 0.0 {
            d[tau] * tau as f64 / running
        } else {
            1.0
        };
    }
    let mut tau = tau_min;
    while tau < tau_max {
        if cmnd[tau] < 0.15 {
            while tau + 1 < tau_max && cmnd[tau + 1] < cmnd[tau] {
                tau += 1;
            }
            // Parabolic interpolation around the dip for sub-sample period.
            let (a, b, c) = (cmnd[tau - 1], cmnd[tau], cmnd[tau + 1]);
            let denom = a - 2.0 * b + c;
            let shift = if denom.abs() > 1e-12 {
                0.5 * (a - c) / denom
            } else {
                0.0
            };
            return Some(sr / (tau as f64 + shift.clamp(-1.0, 1.0)));
        }
        tau += 1;
    }
    None
}

/// RMS over the samples whose 20 ms neighbourhood is within 30 dB of the loudest one: the
/// level of the speech itself, not of the pauses around it.
pub fn speech_rms(x: &[f32]) -> f64 {
    let block = (SAMPLE_RATE / 50) as usize;
    let blocks: Vec<f64> = x
        .chunks(block)
        .map(|c| c.iter().map(|&s| f64::from(s).powi(2)).sum::<f64>() / c.len() as f64)
        .collect();
    let max = blocks.iter().cloned().fold(0.0, f64::max);
    let active: Vec<f64> = blocks
        .into_iter()
        .filter(|&p| p > max * 1e-3 && p > 0.0)
        .collect();
    if active.is_empty() {
        return 0.0;
    }
    (active.iter().sum::<f64>() / active.len() as f64).sqrt()
}

#[cfg(test)]
mod tests {
    use super::*;

    fn sine(freq: f64, sr: u32, secs: f64) -> Vec<f32> {
        let n = (secs * f64::from(sr)) as usize;
        (0..n)
            .map(|i| (0.5 * (std::f64::consts::TAU * freq * i as f64 / f64::from(sr)).sin()) as f32)
            .collect()
    }

    #[test]
    fn resampling_keeps_length_frequency_and_timing() {
        let x = sine(220.0, 22050, 1.0);
        let y = resample(&x, 22050, 16000).unwrap();
        assert_eq!(y.len(), 16000);
        // Zero crossings of the resampled sine stay where the 220 Hz sine has them: the
        // resampler's delay has been removed.
        let p = prosody(&y);
        let voiced: Vec<f64> = p.f0.iter().flatten().cloned().collect();
        assert!(voiced.len() > 20);
        for f in &voiced {
            assert!((f - 220.0).abs() < 2.0, "f0 {f}");
        }
        let mut crossings = 0;
        for i in 1000..15000 {
            if y[i - 1] <= 0.0 && y[i] > 0.0 {
                let t = i as f64 / 16000.0;
                let phase = (t * 220.0).fract();
                assert!(!(0.02..=0.98).contains(&phase), "crossing at phase {phase}");
                crossings += 1;
            }
        }
        assert!(crossings > 190);
    }

    #[test]
    fn frame_grid_covers_the_audio() {
        assert_eq!(frames_for_samples(0), 0);
        assert_eq!(frames_for_samples(1), 1);
        assert_eq!(frames_for_samples(16000), 30);
        assert_eq!(frames_for_samples(16001), 31);
    }

    #[test]
    fn wav_round_trip() {
        let dir = std::env::temp_dir().join(format!("facecast-corpus-wav-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let path = dir.join("a.wav");
        let x = sine(440.0, 16000, 0.1);
        write_wav(&path, &x, 16000).unwrap();
        let (y, sr) = read_wav_mono(&path).unwrap();
        assert_eq!(sr, 16000);
        assert_eq!(y.len(), x.len());
        assert!(x.iter().zip(&y).all(|(a, b)| (a - b).abs() < 1e-4));
        std::fs::remove_dir_all(&dir).unwrap();
        assert!(read_wav_mono(&dir.join("missing.wav")).is_err());
    }

    #[test]
    fn speech_rms_ignores_silence() {
        let mut x = vec![0.0f32; 16000];
        x.extend(sine(300.0, 16000, 0.5));
        let r = speech_rms(&x);
        assert!((r - 0.5 / 2f64.sqrt()).abs() < 0.01, "{r}");
    }
}
