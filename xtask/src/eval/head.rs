//! Head pose figures: how much of the motion sits on the sampler's bound, the per-axis spread
//! against the targets', the lean (the mean), and a long stream's drift (mean and spread per
//! five minutes, the largest mean over any minute).
//!
//! The bound is the head's x0 clamp, mapped to radians per axis with the bundle's `head_mean`
//! and `head_std`: `mean ± clip_range·std`.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{Context, Result};
use serde_json::{json, Value};

use super::{EvalArgs, Target};
use facecast_protocol::clock::{FPS, SAMPLE_RATE};

/// Frames per minute and per five minutes on the 30 fps clock.
const MINUTE: usize = 60 * FPS as usize;
const FIVE_MINUTES: usize = 5 * MINUTE;

/// A value counts as at a bound when it is within this share of the range's half-width of it.
const NEAR_BOUND: f64 = 0.01;

/// The head's sampler bound and the standardisation it is expressed in.
#[derive(Debug, Clone, PartialEq)]
pub(super) struct HeadRange {
    pub mean: [f64; 3],
    pub std: [f64; 3],
    /// The clamp's half-width in standard deviations; `None`: the head is not clamped.
    pub clip: Option<f64>,
}

impl HeadRange {
    /// Reads `head_mean`, `head_std` and the head manifest's clamp from a bundle; `None` when the
    /// bundle has no head model.
    pub fn of_bundle(holistic: &Path) -> Result<Option<Self>> {
        let read = |p: &Path| -> Result<Value> {
            let text =
                std::fs::read_to_string(p).with_context(|| format!("reading {}", p.display()))?;
            serde_json::from_str(&text).with_context(|| format!("parsing {}", p.display()))
        };
        let b = read(holistic)?;
        let Some(head) = b["head"].as_str() else {
            return Ok(None);
        };
        let axes = |key: &str| -> Result<[f64; 3]> {
            let v: Vec<f64> = b[key]
                .as_array()
                .with_context(|| format!("{}: no `{key}`", holistic.display()))?
                .iter()
                .filter_map(Value::as_f64)
                .collect();
            v.try_into()
                .map_err(|_| anyhow::anyhow!("{}: `{key}` needs 3 numbers", holistic.display()))
        };
        let dir = holistic.parent().unwrap_or(Path::new("."));
        let m = read(&dir.join(head))?;
        let d = &m["diffusion"];
        let clip = match d["clip_denoised"].as_bool() {
            Some(true) => Some(d["clip_range"].as_f64().unwrap_or(1.0)),
            _ => None,
        };
        Ok(Some(Self {
            mean: axes("head_mean")?,
            std: axes("head_std")?,
            clip,
        }))
    }

    /// Whether axis `a`'s value `v` (rad) lies within [`NEAR_BOUND`] of the clamp's bound.
    fn at_bound(&self, a: usize, v: f64) -> bool {
        match self.clip {
            Some(r) => ((v - self.mean[a]) / self.std[a]).abs() >= r * (1.0 - NEAR_BOUND),
            None => false,
        }
    }
}

/// Per-axis mean and standard deviation of neck tracks pooled over all frames.
fn axis_moments(frames: &[[f64; 3]]) -> ([f64; 3], [f64; 3]) {
    let n = frames.len().max(1) as f64;
    let mean: [f64; 3] = std::array::from_fn(|a| frames.iter().map(|f| f[a]).sum::<f64>() / n);
    let std = std::array::from_fn(|a| {
        (frames.iter().map(|f| (f[a] - mean[a]).powi(2)).sum::<f64>() / n).sqrt()
    });
    if frames.is_empty() {
        return ([f64::NAN; 3], [f64::NAN; 3]);
    }
    (mean, std)
}

/// Per-axis standard deviation of neck tracks pooled over all frames (rad).
pub(super) fn axis_std(tracks: &[Vec<[f64; 3]>]) -> [f64; 3] {
    let frames: Vec<[f64; 3]> = tracks.iter().flatten().copied().collect();
    axis_moments(&frames).1
}

/// Share of frames with some axis at the bound; `None` without a bound or frames.
fn share_at_bound(frames: &[[f64; 3]], range: &HeadRange) -> Option<f64> {
    if range.clip.is_none() || frames.is_empty() {
        return None;
    }
    let at = frames
        .iter()
        .filter(|f| (0..3).any(|a| range.at_bound(a, f[a])))
        .count();
    Some(at as f64 / frames.len() as f64)
}

/// The head figures of a set of animations against their targets' tracks.
pub(super) fn figures(
    pred: &[Vec<[f64; 3]>],
    target: &[Vec<[f64; 3]>],
    range: Option<&HeadRange>,
) -> Value {
    let p: Vec<[f64; 3]> = pred.iter().flatten().copied().collect();
    let t: Vec<[f64; 3]> = target.iter().flatten().copied().collect();
    let (pm, ps) = axis_moments(&p);
    let (_, ts) = axis_moments(&t);
    let ratio: [f64; 3] = std::array::from_fn(|a| ps[a] / ts[a]);
    json!({
        "neck_std_rad": {"model": ps, "target": ts, "model_over_target": ratio,
            "within_20_percent": ratio.iter().all(|r| (r - 1.0).abs() <= 0.2)},
        "neck_mean_rad": pm,
        "neck_mean_in_target_std": std::array::from_fn::<f64, 3, _>(|a| pm[a] / ts[a]),
        "share_at_bound": range.and_then(|r| share_at_bound(&p, r)),
        "bound_std": range.and_then(|r| r.clip),
    })
}

/// A long stream's drift: per five minutes the per-axis mean and std, the largest |mean| over
/// any whole minute (in units of `target_std`), and the share of frames at the bound.
pub(super) fn drift(frames: &[[f64; 3]], target_std: [f64; 3], range: Option<&HeadRange>) -> Value {
    let blocks: Vec<Value> = frames
        .chunks(FIVE_MINUTES)
        .filter(|c| c.len() >= MINUTE)
        .enumerate()
        .map(|(k, c)| {
            let (m, s) = axis_moments(c);
            json!({"from_minute": 5 * k, "frames": c.len(), "mean_rad": m, "std_rad": s,
                "std_over_target": std::array::from_fn::<f64, 3, _>(|a| s[a] / target_std[a]),
                "share_at_bound": range.and_then(|r| share_at_bound(c, r))})
        })
        .collect();
    let worst_minute = frames
        .chunks_exact(MINUTE)
        .map(|c| {
            let (m, _) = axis_moments(c);
            (0..3)
                .map(|a| (m[a] / target_std[a]).abs())
                .fold(0.0, f64::max)
        })
        .fold(f64::NAN, f64::max);
    json!({
        "minutes": frames.len() as f64 / MINUTE as f64,
        "per_five_minutes": blocks,
        "largest_minute_mean_in_target_std": worst_minute,
        "share_at_bound": range.and_then(|r| share_at_bound(frames, r)),
    })
}

/// Gap between the clips of a long stream, seconds.
const GAP_S: f64 = 0.4;

/// Writes the clips' audio one after another (each followed by [`GAP_S`] of silence), repeated
/// until `minutes` of audio, as a 16 kHz WAV.
fn long_audio(targets: &[Target], minutes: f64, out: &Path) -> Result<()> {
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: SAMPLE_RATE,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(out, spec)
        .with_context(|| format!("creating {}", out.display()))?;
    let want = (minutes * 60.0 * SAMPLE_RATE as f64) as usize;
    let gap = (GAP_S * SAMPLE_RATE as f64) as usize;
    let mut clips = Vec::new();
    for t in targets {
        let (x, rate) = crate::corpus::audio::read_wav_mono(&t.wav)?;
        anyhow::ensure!(
            rate == SAMPLE_RATE,
            "{}: {rate} Hz, the corpus is at {SAMPLE_RATE}",
            t.wav.display()
        );
        clips.push(x);
    }
    let mut written = 0;
    'fill: for x in clips.iter().cycle() {
        for &v in x.iter().chain(std::iter::repeat_n(&0.0, gap)) {
            if written >= want {
                break 'fill;
            }
            w.write_sample((v.clamp(-1.0, 1.0) * 32767.0).round() as i16)?;
            written += 1;
        }
    }
    w.finalize()?;
    Ok(())
}

/// Streams `--long-stream-minutes` of the split's clips back to back through the engine and
/// measures its drift; the recording and its audio stay in `dir`.
pub(super) fn long_stream(
    a: &EvalArgs,
    targets: &[Target],
    target_std: [f64; 3],
    range: Option<&HeadRange>,
    dir: &Path,
) -> Result<Value> {
    let wav = dir.join("long-stream.wav");
    let rec: PathBuf = dir.join("long-stream.json");
    long_audio(targets, a.long_stream_minutes, &wav)?;
    let started = std::time::Instant::now();
    // The bundle's own style: the clips' styles change from clip to clip, a stream's does not.
    let mut cmd = Command::new(&a.facecast);
    cmd.arg("stream")
        .arg(&wav)
        .arg("--model")
        .arg(&a.model)
        .arg("--seed")
        .arg(a.seed.to_string())
        .args(["--fast", "--quiet", "--preset", &a.stream_preset])
        .arg("--record")
        .arg(&rec);
    let o = cmd
        .output()
        .with_context(|| format!("running {}", a.facecast.display()))?;
    anyhow::ensure!(
        o.status.success(),
        "the long stream failed: {}",
        String::from_utf8_lossy(&o.stderr)
    );
    let (layout, rows) = super::load(&rec)?;
    let neck = super::neck_track(&layout, &rows).context("the long stream")?;
    let mut v = drift(&neck, target_std, range);
    v["preset"] = json!(a.stream_preset);
    v["audio"] = json!(format!(
        "the split's clips back to back, {GAP_S} s apart, repeated"
    ));
    v["seconds"] = json!(started.elapsed().as_secs_f64());
    Ok(v)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn range() -> HeadRange {
        HeadRange {
            mean: [0.0, 0.1, 0.0],
            std: [0.1, 0.1, 0.2],
            clip: Some(2.0),
        }
    }

    #[test]
    fn a_frame_is_at_the_bound_within_one_percent_of_it_on_any_axis() {
        let r = range();
        // Bounds: x ±0.2, y 0.1 ± 0.2, z ±0.4.
        assert!(r.at_bound(0, 0.199));
        assert!(!r.at_bound(0, 0.197));
        assert!(r.at_bound(1, -0.0985));
        assert!(!r.at_bound(1, 0.29));
        assert!(r.at_bound(2, -0.4));
        let frames = [
            [0.0, 0.1, 0.0],
            [0.2, 0.1, 0.0],
            [0.0, 0.1, 0.399],
            [0.1; 3],
        ];
        assert_eq!(share_at_bound(&frames, &r), Some(0.5));
        let free = HeadRange { clip: None, ..r };
        assert_eq!(share_at_bound(&frames, &free), None);
    }

    #[test]
    fn figures_compare_each_axis_with_the_targets() {
        // The first frame's x is on the bound (2 std of 0.1 rad).
        let pred = vec![vec![[0.2, 0.0, 0.0], [-0.1, 0.2, 0.0]]];
        let target = vec![vec![[0.2, 0.0, 0.1], [-0.2, 0.1, -0.1]]];
        let f = figures(&pred, &target, Some(&range()));
        let ratio: Vec<f64> =
            serde_json::from_value(f["neck_std_rad"]["model_over_target"].clone()).unwrap();
        assert!((ratio[0] - 0.75).abs() < 1e-12 && (ratio[1] - 2.0).abs() < 1e-12);
        assert_eq!(ratio[2], 0.0);
        assert_eq!(f["neck_std_rad"]["within_20_percent"], false);
        assert!((f["neck_mean_rad"][0].as_f64().unwrap() - 0.05).abs() < 1e-12);
        assert!((f["neck_mean_rad"][1].as_f64().unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(f["share_at_bound"], 0.5);
    }

    #[test]
    fn drift_reports_each_five_minutes_and_the_worst_minute() {
        // 11 minutes: the 7th minute leans by one target std on y, the rest is centred.
        let frames: Vec<[f64; 3]> = (0..11 * MINUTE)
            .map(|i| {
                let s = if i % 2 == 0 { 0.1 } else { -0.1 };
                let lean = if (6 * MINUTE..7 * MINUTE).contains(&i) {
                    0.1
                } else {
                    0.0
                };
                [s, s + lean, 0.0]
            })
            .collect();
        let d = drift(&frames, [0.1, 0.1, 0.1], None);
        let blocks = d["per_five_minutes"].as_array().unwrap();
        // The last block has one minute: still reported.
        assert_eq!(blocks.len(), 3);
        assert_eq!(blocks[1]["from_minute"], 5);
        assert!((blocks[0]["std_rad"][0].as_f64().unwrap() - 0.1).abs() < 1e-12);
        assert!((blocks[1]["mean_rad"][1].as_f64().unwrap() - 0.02).abs() < 1e-12);
        assert!((d["largest_minute_mean_in_target_std"].as_f64().unwrap() - 1.0).abs() < 1e-9);
        assert!((d["minutes"].as_f64().unwrap() - 11.0).abs() < 1e-12);
    }

    #[test]
    fn the_bound_comes_from_the_bundle_and_its_head_manifest() {
        let dir = std::env::temp_dir().join(format!("facecast-head-range-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("head")).unwrap();
        let b = dir.join("holistic.json");
        std::fs::write(
            &b,
            r#"{"head":"head/manifest.json","head_mean":[0,0.1,0],"head_std":[0.1,0.1,0.2]}"#,
        )
        .unwrap();
        let m = dir.join("head/manifest.json");
        std::fs::write(
            &m,
            r#"{"diffusion":{"clip_denoised":true,"clip_range":2.0}}"#,
        )
        .unwrap();
        assert_eq!(HeadRange::of_bundle(&b).unwrap(), Some(range()));
        std::fs::write(&m, r#"{"diffusion":{"clip_denoised":true}}"#).unwrap();
        assert_eq!(HeadRange::of_bundle(&b).unwrap().unwrap().clip, Some(1.0));
        std::fs::write(&m, r#"{"diffusion":{"clip_denoised":false}}"#).unwrap();
        assert_eq!(HeadRange::of_bundle(&b).unwrap().unwrap().clip, None);
        std::fs::write(&b, r#"{"face":"face/manifest.json"}"#).unwrap();
        assert_eq!(HeadRange::of_bundle(&b).unwrap(), None);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
