//! `cargo xtask eval`: quality of a trained model on a dataset split, from animations rendered by
//! the `facecast` binary (`facecast render`, i.e. `Holistic` + `render`).
//!
//! - jawOpen: Pearson correlation of the rendered jawOpen with the target over all frames of the
//!   split, next to an energy baseline (per-frame speech RMS → jawOpen, least-squares line fitted
//!   on the train split, applied to the split).
//! - Lip closure on p/b/m: a bilabial phoneme counts as closed when some frame within ±1 frame of
//!   its interval has a lip gap below the threshold, the gap being DATASET.md's
//!   `max(0, jawOpen − mouthClose) + ½·mean(mouthLowerDown) + ½·mean(mouthUpperUp)`.
//!   Reported for the rendered animation and for the targets themselves (a sanity check), plus
//!   the share of other frames the animation closes (a model that always closes would score 1).

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_protocol::{GroupKind, Layout, Recording, ARKIT_NAMES};
use serde_json::Value;

#[derive(Args, Debug)]
pub struct EvalArgs {
    /// The model's holistic.json.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset folder (DATASET.md).
    #[arg(long)]
    pub data: PathBuf,
    /// Split to evaluate.
    #[arg(long, default_value = "test")]
    pub split: String,
    /// Diffusion steps passed to `facecast render --steps`.
    #[arg(long, default_value = "50")]
    pub steps: String,
    /// Guidance scale passed to `facecast render --guidance` (default: the bundle's).
    #[arg(long)]
    pub guidance: Option<f64>,
    /// Evaluate at most N clips (0 = all).
    #[arg(long, default_value_t = 0)]
    pub max_clips: usize,
    /// Lip-gap threshold for "closed".
    #[arg(long, default_value_t = 0.05)]
    pub closed_below: f32,
    /// The facecast binary.
    #[arg(long, default_value = "target/release/facecast")]
    pub facecast: PathBuf,
    /// Where to write the rendered animations and report.json.
    #[arg(long, short)]
    pub out: PathBuf,
}

struct Channels {
    jaw_open: usize,
    close: usize,
    lower: [usize; 2],
    upper: [usize; 2],
}

fn arkit_channels(layout: &Layout) -> Result<Channels> {
    let r = layout
        .range(GroupKind::Arkit)
        .context("the layout has no arkit group")?;
    let idx = |n: &str| -> Result<usize> {
        let i = ARKIT_NAMES
            .iter()
            .position(|x| *x == n)
            .with_context(|| format!("no ARKit channel {n}"))?;
        Ok(r.start + i)
    };
    Ok(Channels {
        jaw_open: idx("jawOpen")?,
        close: idx("mouthClose")?,
        lower: [idx("mouthLowerDownLeft")?, idx("mouthLowerDownRight")?],
        upper: [idx("mouthUpperUpLeft")?, idx("mouthUpperUpRight")?],
    })
}

fn lip_gap(row: &[f32], c: &Channels) -> f32 {
    (row[c.jaw_open] - row[c.close]).max(0.0)
        + 0.25 * (row[c.lower[0]] + row[c.lower[1]])
        + 0.25 * (row[c.upper[0]] + row[c.upper[1]])
}

/// Per-frame RMS of the audio over ±1/60 s around each frame time.
fn frame_rms(wav: &Path, frames: usize) -> Result<Vec<f32>> {
    let mut r =
        hound::WavReader::open(wav).with_context(|| format!("reading {}", wav.display()))?;
    let spec = r.spec();
    let ch = spec.channels.max(1) as usize;
    let s: Vec<f32> = match spec.sample_format {
        hound::SampleFormat::Int => {
            let scale = (1i64 << (spec.bits_per_sample - 1)) as f32;
            r.samples::<i32>()
                .map(|x| x.map(|v| v as f32 / scale))
                .collect::<std::result::Result<_, _>>()?
        }
        hound::SampleFormat::Float => r.samples::<f32>().collect::<std::result::Result<_, _>>()?,
    };
    let mono: Vec<f32> = s
        .chunks(ch)
        .map(|c| c.iter().sum::<f32>() / ch as f32)
        .collect();
    let sr = spec.sample_rate as f64;
    let half = (sr / 60.0) as usize;
    Ok((0..frames)
        .map(|k| {
            let c = (k as f64 * sr / 30.0) as usize;
            let a = c.saturating_sub(half).min(mono.len());
            let b = (c + half).min(mono.len());
            if b <= a {
                return 0.0;
            }
            (mono[a..b].iter().map(|v| v * v).sum::<f32>() / (b - a) as f32).sqrt()
        })
        .collect())
}

fn pearson(a: &[f32], b: &[f32]) -> f64 {
    let n = a.len().min(b.len()) as f64;
    let ma = a.iter().map(|&x| x as f64).sum::<f64>() / n;
    let mb = b.iter().map(|&x| x as f64).sum::<f64>() / n;
    let (mut sab, mut saa, mut sbb) = (0.0, 0.0, 0.0);
    for (x, y) in a.iter().zip(b) {
        let (dx, dy) = (*x as f64 - ma, *y as f64 - mb);
        sab += dx * dy;
        saa += dx * dx;
        sbb += dy * dy;
    }
    sab / (saa * sbb).sqrt().max(1e-12)
}

struct Clip {
    id: String,
    wav: PathBuf,
    motion: PathBuf,
    phonemes: Option<PathBuf>,
}

fn clips(data: &Path, split: &str) -> Result<Vec<Clip>> {
    let m: Value = serde_json::from_str(&std::fs::read_to_string(data.join("manifest.json"))?)
        .context("reading the dataset manifest")?;
    let list = m["clips"].as_array().context("manifest has no clips")?;
    Ok(list
        .iter()
        .filter(|c| c["split"] == split && c.get("augmentation").is_none())
        .filter_map(|c| {
            Some(Clip {
                id: c["id"].as_str()?.to_string(),
                wav: data.join(c["audio"].as_str()?),
                motion: data.join(c["motion"].as_str()?),
                phonemes: c["phonemes"].as_str().map(|p| data.join(p)),
            })
        })
        .collect())
}

fn load(rec: &Path) -> Result<(Layout, Vec<Vec<f32>>)> {
    let r = Recording::load(rec).with_context(|| format!("reading {}", rec.display()))?;
    let rows = r.frames().iter().map(|f| f.values().to_vec()).collect();
    Ok((r.layout().as_ref().clone(), rows))
}

#[derive(Default)]
struct Closure {
    events: usize,
    closed_model: usize,
    closed_target: usize,
    other_frames: usize,
    other_closed_model: usize,
}

pub fn run(a: &EvalArgs) -> Result<()> {
    std::fs::create_dir_all(&a.out)?;
    // Energy baseline: least squares jawOpen ≈ α·rms + β on the clean train clips.
    let train = clips(&a.data, "train")?;
    let (mut sx, mut sy, mut sxx, mut sxy, mut n) = (0f64, 0f64, 0f64, 0f64, 0f64);
    for c in train.iter().take(200) {
        let (lay, rows) = load(&c.motion)?;
        let ch = arkit_channels(&lay)?;
        let rms = frame_rms(&c.wav, rows.len())?;
        for (x, row) in rms.iter().zip(&rows) {
            let (x, y) = (*x as f64, row[ch.jaw_open] as f64);
            sx += x;
            sy += y;
            sxx += x * x;
            sxy += x * y;
            n += 1.0;
        }
    }
    let alpha = (n * sxy - sx * sy) / (n * sxx - sx * sx).max(1e-12);
    let beta = (sy - alpha * sx) / n.max(1.0);

    let mut list = clips(&a.data, &a.split)?;
    if list.is_empty() {
        bail!("the split `{}` has no clips", a.split);
    }
    if a.max_clips > 0 {
        list.truncate(a.max_clips);
    }
    let (mut pred, mut target, mut base) = (Vec::new(), Vec::new(), Vec::new());
    let (mut se_model, mut se_base) = (0f64, 0f64);
    let mut cl = Closure::default();
    for c in &list {
        let out = a.out.join(format!("{}.json", c.id));
        let mut cmd = Command::new(&a.facecast);
        cmd.arg("render")
            .arg(&c.wav)
            .arg("--out")
            .arg(&out)
            .arg("--model")
            .arg(&a.model)
            .arg("--steps")
            .arg(&a.steps)
            .arg("--seed")
            .arg("1");
        if let Some(g) = a.guidance {
            cmd.arg("--guidance").arg(g.to_string());
        }
        let o = cmd
            .output()
            .with_context(|| format!("running {}", a.facecast.display()))?;
        if !o.status.success() {
            bail!(
                "facecast render failed on {}: {}",
                c.id,
                String::from_utf8_lossy(&o.stderr)
            );
        }
        let (pl, prow) = load(&out)?;
        let (tl, trow) = load(&c.motion)?;
        let pc = arkit_channels(&pl)?;
        let tc = arkit_channels(&tl)?;
        let frames = prow.len().min(trow.len());
        let rms = frame_rms(&c.wav, frames)?;
        for k in 0..frames {
            let p = prow[k][pc.jaw_open];
            let t = trow[k][tc.jaw_open];
            let b = (alpha * rms[k] as f64 + beta) as f32;
            pred.push(p);
            target.push(t);
            base.push(b);
            se_model += ((p - t) as f64).powi(2);
            se_base += ((b - t) as f64).powi(2);
        }
        if let Some(pp) = &c.phonemes {
            let v: Value = serde_json::from_str(&std::fs::read_to_string(pp)?)?;
            let mut bilabial = vec![false; frames];
            for ph in v["phonemes"].as_array().into_iter().flatten() {
                let name = ph["phoneme"].as_str().unwrap_or("");
                if !matches!(name, "P" | "B" | "M") {
                    continue;
                }
                let s = ph["start"].as_f64().unwrap_or(0.0);
                let e = ph["end"].as_f64().unwrap_or(0.0);
                // Frames inside the interval, widened by one frame each side.
                let k0 = ((s * 30.0).floor() as isize - 1).max(0) as usize;
                let k1 = (((e * 30.0).ceil() as isize) + 1).min(frames as isize - 1);
                if k1 < 0 || k0 >= frames {
                    continue;
                }
                let k1 = k1 as usize;
                cl.events += 1;
                let closed = |rows: &Vec<Vec<f32>>, ch: &Channels| {
                    (k0..=k1).any(|k| lip_gap(&rows[k], ch) < a.closed_below)
                };
                cl.closed_model += closed(&prow, &pc) as usize;
                cl.closed_target += closed(&trow, &tc) as usize;
                for b in bilabial.iter_mut().take(k1 + 1).skip(k0) {
                    *b = true;
                }
            }
            for k in (0..frames).filter(|&k| !bilabial[k]) {
                cl.other_frames += 1;
                cl.other_closed_model += (lip_gap(&prow[k], &pc) < a.closed_below) as usize;
            }
        }
        eprintln!("eval: {} ({frames} frames)", c.id);
    }
    let nf = pred.len().max(1) as f64;
    let report = serde_json::json!({
        "model": a.model, "data": a.data, "split": a.split, "clips": list.len(), "frames": pred.len(),
        "steps": a.steps, "guidance": a.guidance,
        "jaw_open": {
            "model_pearson": pearson(&pred, &target),
            "energy_baseline_pearson": pearson(&base, &target),
            "model_rmse": (se_model / nf).sqrt(),
            "energy_baseline_rmse": (se_base / nf).sqrt(),
            "energy_fit_on_train": {"alpha": alpha, "beta": beta},
        },
        "lip_closure": {
            "definition": format!("a P/B/M counts as closed when a frame within ±1 frame of it has lip gap < {} (gap = max(0, jawOpen − mouthClose) + ½·mean(mouthLowerDown) + ½·mean(mouthUpperUp))", a.closed_below),
            "bilabials": cl.events,
            "model_recall": cl.closed_model as f64 / cl.events.max(1) as f64,
            "target_recall": cl.closed_target as f64 / cl.events.max(1) as f64,
            "model_closed_share_elsewhere": cl.other_closed_model as f64 / cl.other_frames.max(1) as f64,
        },
    });
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(a.out.join("report.json"), &text)?;
    println!("{text}");
    Ok(())
}
