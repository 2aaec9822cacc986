//! Silence with a noise floor: how far the jaw opens where nobody speaks, offline and streamed.
//!
//! A microphone never gives digital silence. Two signals per noise level, both pink noise at
//! `L` dBFS RMS (a fixed seed) throughout:
//! - noise only, [`NOISE_ONLY_S`] seconds;
//! - [`LEAD_S`] of noise, a clip with the noise under it, then [`TAIL_S`] of noise: a stream's
//!   start, and the noise after speech as the running statistics fill with it.
//!
//! On the split's first [`CLIPS`] clips (each its own noise), pooled per segment: jawOpen's mean
//! and the share of frames with the lips closed (lip gap below the threshold), `facecast render`
//! against `facecast stream --fast`.

use std::path::{Path, PathBuf};

use anyhow::Result;
use facecast_protocol::clock::FPS;
use serde_json::{json, Value};

use super::{facecast_with, load, EvalArgs, Target};
use crate::corpus::audio::{read_wav_mono, write_wav};
use facecast_engine::audio::pink_noise;

const SAMPLE_RATE: u32 = 16_000;
/// Noise before the speech, seconds.
const LEAD_S: f64 = 2.0;
/// Noise after the speech, seconds: long enough for "after 30 s of noise".
const TAIL_S: f64 = 40.0;
/// The noise-only signal, seconds.
const NOISE_ONLY_S: f64 = 10.0;
/// Clips the test is run on (the split's first).
const CLIPS: usize = 3;
/// Frames after the speech's end left out of the tail's figures: the last phoneme's release.
const RELEASE_S: f64 = 1.0;

/// Pink noise at `dbfs` RMS.
fn pink(n: usize, dbfs: f64, seed: u64) -> Vec<f64> {
    let g = 10f64.powf(dbfs / 20.0);
    pink_noise(n, seed)
        .iter()
        .map(|v| f64::from(*v) * g)
        .collect()
}

/// A time span of a signal and its name in the report.
struct Segment {
    name: &'static str,
    from_s: f64,
    to_s: f64,
}

/// Writes the two signals for one level; returns them with their segments.
fn signals(
    speech: &[f32],
    dbfs: f64,
    clip: usize,
    dir: &Path,
) -> Result<Vec<(&'static str, PathBuf, Vec<Segment>)>> {
    let sr = f64::from(SAMPLE_RATE);
    let seed = (clip as u64) << 32 ^ dbfs.to_bits();
    let only = pink((NOISE_ONLY_S * sr) as usize, dbfs, seed);
    let lead = (LEAD_S * sr) as usize;
    let mut mixed = pink(lead + speech.len() + (TAIL_S * sr) as usize, dbfs, !seed);
    for (m, s) in mixed[lead..].iter_mut().zip(speech) {
        *m += f64::from(*s);
    }
    let end = LEAD_S + speech.len() as f64 / sr;
    let mut out = Vec::new();
    for (name, x, segments) in [
        (
            "noise_only",
            only,
            vec![Segment {
                name: "all",
                from_s: 0.0,
                to_s: NOISE_ONLY_S,
            }],
        ),
        (
            "noise_speech_noise",
            mixed,
            vec![
                Segment {
                    name: "before_speech",
                    from_s: 0.0,
                    to_s: LEAD_S - 0.1,
                },
                Segment {
                    name: "speech",
                    from_s: LEAD_S,
                    to_s: end,
                },
                Segment {
                    name: "after_speech_1_10s",
                    from_s: end + RELEASE_S,
                    to_s: end + 10.0,
                },
                Segment {
                    name: "after_speech_10_30s",
                    from_s: end + 10.0,
                    to_s: end + 30.0,
                },
                Segment {
                    name: "after_speech_30_40s",
                    from_s: end + 30.0,
                    to_s: end + TAIL_S,
                },
            ],
        ),
    ] {
        let path = dir.join(format!("{name}{dbfs}-{clip}.wav"));
        let x: Vec<f32> = x.iter().map(|v| v.clamp(-1.0, 1.0) as f32).collect();
        write_wav(&path, &x, SAMPLE_RATE)?;
        out.push((name, path, segments));
    }
    Ok(out)
}

/// jawOpen sum, closed frames and frames per segment, pooled over animations.
#[derive(Default, Clone, Copy)]
struct Pool {
    jaw: f64,
    closed: usize,
    frames: usize,
}

/// Adds one animation's frames to each segment's pool.
fn score(rec: &Path, segments: &[Segment], closed_below: f32, pools: &mut [Pool]) -> Result<()> {
    let (layout, rows) = load(rec)?;
    let ch = super::arkit_channels(&layout)?;
    for (s, p) in segments.iter().zip(pools.iter_mut()) {
        for (k, r) in rows.iter().enumerate() {
            let t = k as f64 / f64::from(FPS);
            if t >= s.from_s && t < s.to_s {
                p.jaw += f64::from(r[ch.jaw_open]);
                p.closed += usize::from(ch.gap(r) < closed_below);
                p.frames += 1;
            }
        }
    }
    Ok(())
}

/// One signal over every clip: its segments (the same for each clip), pooled offline and
/// streamed.
type Pooled = (&'static str, Vec<Segment>, Vec<Pool>, Vec<Pool>);

fn report(segments: &[Segment], pools: &[Pool]) -> Value {
    let mut v = serde_json::Map::new();
    for (s, p) in segments.iter().zip(pools) {
        let n = p.frames.max(1) as f64;
        v.insert(
            s.name.into(),
            json!({"from_s": s.from_s, "to_s": s.to_s, "frames": p.frames, "jaw_open_mean": p.jaw / n, "closed_share": p.closed as f64 / n}),
        );
    }
    Value::Object(v)
}

/// The noise test at each of `a.noise_dbfs`, on the first [`CLIPS`] targets' audio.
pub(super) fn noise_test(a: &EvalArgs, targets: &[Target], dir: &Path) -> Result<Value> {
    let targets = &targets[..targets.len().min(CLIPS)];
    let dir = dir.join("noise");
    std::fs::create_dir_all(&dir)?;
    let mut speech = Vec::new();
    for t in targets {
        let (x, rate) = read_wav_mono(&t.wav)?;
        anyhow::ensure!(
            rate == SAMPLE_RATE,
            "{}: {rate} Hz, the dataset is at {SAMPLE_RATE}",
            t.wav.display()
        );
        speech.push(x);
    }
    let mut levels = Vec::new();
    for &dbfs in &a.noise_dbfs {
        let mut by_signal: Vec<Pooled> = Vec::new();
        for (i, (t, x)) in targets.iter().zip(&speech).enumerate() {
            for (j, (name, wav, segments)) in signals(x, dbfs, i, &dir)?.into_iter().enumerate() {
                let off = wav.with_extension("offline.json");
                let st = wav.with_extension("stream.json");
                let mut render = facecast_with(a, "render", &wav, t, a.guidance);
                render.arg("--out").arg(&off).args(["--steps", &a.steps]);
                super::run_facecast(a, render, "render", name)?;
                let mut stream = facecast_with(a, "stream", &wav, t, a.guidance);
                stream
                    .args(["--fast", "--quiet", "--preset", &a.stream_preset])
                    .arg("--record")
                    .arg(&st);
                super::run_facecast(a, stream, "stream", name)?;
                if by_signal.len() <= j {
                    let empty = vec![Pool::default(); segments.len()];
                    by_signal.push((name, Vec::new(), empty.clone(), empty));
                }
                let entry = &mut by_signal[j];
                score(&off, &segments, a.closed_below, &mut entry.2)?;
                score(&st, &segments, a.closed_below, &mut entry.3)?;
                // The segments' names and order are the same for every clip; keep one set.
                entry.1 = segments;
            }
        }
        let signals: serde_json::Map<String, Value> = by_signal
            .iter()
            .map(|(name, segments, off, st)| {
                (
                    name.to_string(),
                    json!({"offline": report(segments, off), "streaming": report(segments, st)}),
                )
            })
            .collect();
        levels.push(json!({"noise_dbfs": dbfs, "signals": signals}));
    }
    let ids: Vec<&str> = targets.iter().map(|t| t.id.as_str()).collect();
    Ok(json!({
        "definition": format!("pink noise at the level throughout (RMS, dBFS); noise_speech_noise: {LEAD_S} s of noise, a clip with the noise under it, {TAIL_S} s of noise (the tail's first {RELEASE_S} s after the speech left out); jaw_open_mean and closed_share (lip gap < {}) per segment, pooled over the clips; streaming at --stream-preset {}", a.closed_below, a.stream_preset),
        "clips": ids,
        "levels": levels,
    }))
}
