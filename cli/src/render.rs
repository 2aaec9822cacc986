//! `facecast render` and `facecast edit`: whole files, offline.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use facecast_engine::audio::{load_for_model, ChannelSelect};
use facecast_model::synth::render::{render, window_starts, Keep, Part, RenderOptions};
use facecast_model::synth::Holistic;
use facecast_protocol::{Frame, ModelIdentity, Recording, RecordingHeader};

use crate::model_args::ModelArgs;
use crate::output::{self, AtomicFile};

#[derive(Args, Debug)]
pub struct RenderArgs {
    /// Speech: WAV, FLAC, MP3 or Ogg Vorbis, any rate and channel count; `-` reads standard input.
    pub audio: PathBuf,
    /// Output animation: `.json` (facecast recording) or `.csv`.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Also write the animation as CSV here.
    #[arg(long)]
    pub csv: Option<PathBuf>,
    /// Diverse samples from the same audio: writes OUT, OUT-1, OUT-2, ... (seeds seed, seed+1, ...).
    #[arg(long, default_value_t = 1)]
    pub samples: usize,
    /// Input channel: `mix` or a channel number from 0.
    #[arg(long, default_value = "mix")]
    pub channel: String,
    #[command(flatten)]
    pub windows: WindowArgs,
    #[command(flatten)]
    pub model: ModelArgs,
    #[command(flatten)]
    pub rig: crate::retarget::RigArgs,
}

/// How a long clip is cut into diffusion windows.
#[derive(Args, Debug, Clone, Copy)]
pub struct WindowArgs {
    /// Longest diffusion window, frames (rounded down to the model's multiple): a clip up to
    /// this long is one window, longer ones are windows in-painted onto their overlap.
    #[arg(long, default_value_t = RenderOptions::default().max_window)]
    pub window: usize,
    /// Frames each window shares with the previous one (at most half a window).
    #[arg(long, default_value_t = RenderOptions::default().overlap)]
    pub overlap: usize,
}

impl WindowArgs {
    pub(crate) fn options(&self) -> Result<RenderOptions> {
        if self.window < 2 {
            bail!("--window {}: a window needs at least 2 frames", self.window);
        }
        Ok(RenderOptions {
            max_window: self.window,
            overlap: self.overlap,
        })
    }
}

#[derive(Clone, Copy, Debug, ValueEnum)]
pub enum PartArg {
    Face,
    Head,
    Both,
}

#[derive(Args, Debug)]
pub struct EditArgs {
    /// The animation to edit (facecast recording JSON, made from the same audio).
    pub animation: PathBuf,
    /// The speech the animation belongs to.
    #[arg(long)]
    pub audio: PathBuf,
    #[arg(long, short)]
    pub out: PathBuf,
    /// Time ranges to keep, seconds: `0-1.5,3-4`. Everything else is regenerated (in-betweening).
    #[arg(long, default_value = "")]
    pub keep: String,
    /// Single frames to keep as keyframes, seconds: `1.0,2.5` (or `t=1.0,t=2.5`).
    #[arg(long, default_value = "")]
    pub keyframes: String,
    /// Which part to regenerate outside the kept frames; the other part stays as it was.
    #[arg(long, value_enum, default_value = "both")]
    pub part: PartArg,
    #[arg(long, default_value = "mix")]
    pub channel: String,
    #[command(flatten)]
    pub windows: WindowArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// The model a recording names: its bundle's path and the digest of every file the bundle
/// reads ([`crate::digest::model_digest`]).
pub(crate) struct ModelUsed<'a> {
    pub path: &'a Path,
    pub sha256: &'a str,
}

pub(crate) fn to_recording(
    synth: &Holistic,
    opts: RenderOptions,
    values: &[f32],
    seed: u64,
    head_gain: f32,
    model: ModelUsed,
    audio: &Path,
) -> Result<Recording> {
    let frames = values.len() / synth.layout().len().max(1);
    let (_, overlap, starts) = window_starts(frames, synth.frame_multiple(), opts);
    let chunk_starts: Vec<usize> = starts
        .iter()
        .enumerate()
        .map(|(k, &s)| if k == 0 { s } else { s + overlap })
        .collect();
    let layout = synth.layout();
    let mut header = RecordingHeader::new((*layout).clone(), facecast_protocol::FPS as f64);
    header.sample_rate = Some(facecast_protocol::clock::SAMPLE_RATE);
    header.model = Some(ModelIdentity {
        name: model.path.display().to_string(),
        version: None,
        sha256: Some(model.sha256.to_string()),
    });
    header.seed = Some(seed);
    header
        .metadata
        .insert("audio".into(), audio.display().to_string().into());
    header
        .metadata
        .insert("chunk_starts".into(), serde_json::json!(chunk_starts));
    let mut rec = Recording::new(header)?;
    for (i, row) in values.chunks(layout.len()).enumerate() {
        let mut f = Frame::new(
            layout.clone(),
            i as u64,
            facecast_protocol::frame_time(i as u64),
            row.to_vec(),
        )?;
        // As the streaming engine's output: ARKit weights in [0, 1], the head's gain applied.
        f.clamp_arkit();
        f.scale_head(head_gain);
        rec.push(f)?;
    }
    Ok(rec)
}

/// Writes `rec` to `file` (CSV if `csv` or the name ends in `.csv`) and renames it onto its path.
fn save(rec: &Recording, file: AtomicFile, csv: bool) -> Result<()> {
    let path = file.path().to_path_buf();
    output::write_recording(file, rec, csv)?;
    eprintln!("wrote {} ({} frames)", path.display(), rec.frames().len());
    Ok(())
}

fn numbered(path: &Path, k: usize) -> PathBuf {
    if k == 0 {
        return path.to_path_buf();
    }
    let stem = path
        .file_stem()
        .map(|s| s.to_string_lossy())
        .unwrap_or_default();
    let name = match path.extension() {
        Some(e) => format!("{stem}-{k}.{}", e.to_string_lossy()),
        None => format!("{stem}-{k}"),
    };
    path.with_file_name(name)
}

fn progress_bar(label: &str) -> impl FnMut(usize, usize) + '_ {
    move |done, total| {
        eprint!("\r{label}: window {done}/{total}");
        if done == total {
            eprintln!();
        }
    }
}

pub fn run_render(a: RenderArgs) -> Result<()> {
    if a.samples == 0 {
        bail!("--samples must be at least 1");
    }
    let model = a.model.bundle_path()?;
    // Every output (OUT, OUT-1, ... and the CSVs) is checked and created, as a temporary file
    // next to it, before any work.
    let paths: Vec<(&str, PathBuf)> = (0..a.samples)
        .flat_map(|k| {
            let csv = a.csv.as_ref().map(|c| ("--csv", numbered(c, k)));
            std::iter::once(("-o", numbered(&a.out, k))).chain(csv)
        })
        .collect();
    let outputs: Vec<(&str, &Path)> = paths.iter().map(|(o, p)| (*o, p.as_path())).collect();
    let mut files = output::create_all(&outputs, &[("the audio", &a.audio)])?.into_iter();
    let channel: ChannelSelect = a.channel.parse()?;
    let audio = load_for_model(&a.audio, channel)?;
    let model_sha256 = crate::digest::model_digest(&model)?;
    let opts = a.windows.options()?;
    for k in 0..a.samples {
        let out = files.next().context("one file per output")?;
        let csv = match a.csv {
            Some(_) => Some(files.next().context("one file per output")?),
            None => None,
        };
        let mut margs = a.model.clone();
        margs.seed = a.model.seed.wrapping_add(k as u64);
        let synth = margs.load(None)?;
        let t = std::time::Instant::now();
        let mut bar = progress_bar("render");
        let v = render(&synth, &audio, None, opts, Some(&mut bar))?;
        let used = ModelUsed {
            path: &model,
            sha256: &model_sha256,
        };
        let rec = to_recording(
            &synth,
            opts,
            &v,
            margs.seed,
            margs.head_gain,
            used,
            &a.audio,
        )?;
        // Rig adapters (FLAME fit, map, blinks, smoothing), fresh per sample.
        let mut chain = a
            .rig
            .chain(rec.layout().clone(), Some(&model), margs.seed)?;
        let rec = if chain.is_identity() {
            rec
        } else {
            let out = facecast_engine::rig::apply_to_recording(&mut chain, &rec)?;
            if let Some(m) = chain.stats().flame_residual_mm_mean {
                eprintln!("sample {k}: FLAME fit residual mean {m:.3} mm");
            }
            out
        };
        eprintln!(
            "sample {k}: {:.2} s of motion in {:.2} s",
            audio.len() as f64 / 16_000.0,
            t.elapsed().as_secs_f64()
        );
        save(&rec, out, false)?;
        if let Some(csv) = csv {
            save(&rec, csv, true)?;
        }
    }
    Ok(())
}

/// Frame ranges from `0-1.5,3-4` (seconds, inclusive of both ends' frames).
pub fn parse_ranges(spec: &str, frames: usize) -> Result<Vec<bool>> {
    let mut keep = vec![false; frames];
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (a, b) = part
            .split_once('-')
            .with_context(|| format!("--keep `{part}`: expected START-END in seconds"))?;
        let (a, b): (f64, f64) = (
            a.trim()
                .parse()
                .with_context(|| format!("--keep `{part}`: bad start"))?,
            b.trim()
                .parse()
                .with_context(|| format!("--keep `{part}`: bad end"))?,
        );
        if !(a.is_finite() && b.is_finite() && a >= 0.0 && b >= a) {
            bail!("--keep `{part}`: need 0 ≤ start ≤ end");
        }
        let (fa, fb) = ((a * 30.0).round() as usize, (b * 30.0).round() as usize);
        if fa >= frames {
            bail!(
                "--keep `{part}` starts after the animation's end ({:.2} s)",
                frames as f64 / 30.0
            );
        }
        for k in keep.iter_mut().take(fb.min(frames - 1) + 1).skip(fa) {
            *k = true;
        }
    }
    Ok(keep)
}

/// Keyframes from `1.0,2.5` or `t=1.0,t=2.5` (seconds).
pub fn parse_keyframes(spec: &str, frames: usize) -> Result<Vec<bool>> {
    let mut keep = vec![false; frames];
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let v = part.strip_prefix("t=").unwrap_or(part);
        let t: f64 = v
            .parse()
            .with_context(|| format!("--keyframes `{part}`: expected seconds, e.g. t=1.5"))?;
        let f = (t * 30.0).round();
        if !(t.is_finite() && t >= 0.0) || f as usize >= frames {
            bail!(
                "--keyframes `{part}` is outside the animation (0–{:.2} s)",
                frames as f64 / 30.0
            );
        }
        keep[f as usize] = true;
    }
    Ok(keep)
}

pub fn run_edit(a: EditArgs) -> Result<()> {
    let opts = a.windows.options()?;
    let out = output::create_all(&[("-o", &a.out)], &[("the audio", &a.audio)])?
        .pop()
        .context("the output file")?;
    let synth = a.model.load(None)?;
    let channel: ChannelSelect = a.channel.parse()?;
    let audio = load_for_model(&a.audio, channel)?;
    let anim = Recording::load(&a.animation)?;
    let layout = synth.layout();
    if anim.layout().as_ref() != layout.as_ref() {
        bail!(
            "{} has channels {:?}, the model makes {:?}",
            a.animation.display(),
            anim.layout().channel_names().len(),
            layout.len()
        );
    }
    let frames = facecast_protocol::clock::frames_for_samples(audio.len() as u64) as usize;
    if anim.frames().len() != frames {
        bail!(
            "{} has {} frames but the audio is {} frames long; edit needs the animation of this audio",
            a.animation.display(),
            anim.frames().len(),
            frames
        );
    }
    let values: Vec<f32> = anim
        .frames()
        .iter()
        .flat_map(|f| f.values().iter().copied())
        .collect();
    let ranges = parse_ranges(&a.keep, frames)?;
    let keys = parse_keyframes(&a.keyframes, frames)?;
    let kept: Vec<bool> = ranges.iter().zip(&keys).map(|(r, k)| *r || *k).collect();
    if !kept.iter().any(|&k| k) {
        bail!("nothing to keep: give --keep ranges and/or --keyframes");
    }
    let all = vec![true; frames];
    let part = match a.part {
        PartArg::Face => Part::Face,
        PartArg::Head => Part::Head,
        PartArg::Both => Part::Both,
    };
    let keep = match part {
        Part::Face => Keep {
            face: kept,
            head: all,
        },
        Part::Head => Keep {
            face: all,
            head: kept,
        },
        Part::Both => Keep {
            face: kept.clone(),
            head: kept,
        },
    };
    let mut bar = progress_bar("edit");
    let v = render(&synth, &audio, Some((&values, &keep)), opts, Some(&mut bar))?;
    let model = a.model.bundle_path()?;
    let used = ModelUsed {
        path: &model,
        sha256: &crate::digest::model_digest(&model)?,
    };
    let rec = to_recording(
        &synth,
        opts,
        &v,
        a.model.seed,
        a.model.head_gain,
        used,
        &a.audio,
    )?;
    save(&rec, out, false)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn ranges_and_keyframes() {
        let k = parse_ranges("0-0.1, 1-1.1", 40).unwrap();
        assert_eq!(k.iter().filter(|&&x| x).count(), 4 + 4);
        assert!(k[0] && k[3] && !k[4] && k[30] && k[33] && !k[34]);
        assert!(parse_ranges("2-1", 40).is_err());
        assert!(parse_ranges("5-6", 40).is_err());
        assert!(parse_ranges("a-b", 40).is_err());
        let f = parse_keyframes("t=0.5,1.0", 40).unwrap();
        assert!(f[15] && f[30] && f.iter().filter(|&&x| x).count() == 2);
        assert!(parse_keyframes("t=9", 40).is_err());
        assert!(parse_keyframes("-1", 40).is_err());
    }
}
