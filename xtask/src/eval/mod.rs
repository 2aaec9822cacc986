//! `cargo xtask eval`: quality of a trained model on a dataset split, from animations rendered by
//! the `facecast` binary (`facecast render`, i.e. `Holistic` + `render`, and `facecast stream`).
//!
//! - jawOpen: Pearson correlation of the rendered jawOpen with the target over all frames of the
//!   split, next to an energy baseline (per-frame speech RMS → jawOpen, least-squares line fitted
//!   on the train split, applied to the split).
//! - Lip closure on p/b/m: a bilabial phoneme counts as closed when some frame within ±1 frame of
//!   its interval has a lip gap below the threshold, the gap being DATASET.md's
//!   `max(0, jawOpen − mouthClose) + ½·mean(mouthLowerDown) + ½·mean(mouthUpperUp)`.
//!   Reported for the rendered animation and for the targets themselves (a sanity check), plus
//!   the share of other frames the animation closes (a model that always closes would score 1).
//! - Diversity Div^L (ARKit mouth*/jaw*) and Div^H (FLAME neck) over K seeds per clip, at each
//!   guidance scale (`diversity`).
//! - Head beat alignment against the targets' head beats, with the target against itself and
//!   against another clip's target as references (`beats`).
//! - The jawOpen and closure figures again on what the streaming engine sends (`streaming`).
//! - The head's spread per axis against the targets', its lean and the share of frames on the
//!   sampler's bound, offline and streamed, and with `--long-stream-minutes` a long stream's
//!   drift (`head`).
//!
//! Every clip is rendered in the style its targets were made with (the manifest's `style`, as
//! `--identity`), unless `--identity` fixes one for all.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_protocol::dataset::{Manifest, PhonemeFile, Split, MANIFEST_FILE};
use facecast_protocol::{Layout, LipChannels, Recording, CLOSED_LIP_GAP};
use serde_json::{json, Value};

mod beats;
mod diversity;
mod head;
mod noise;
pub mod real_voice;
mod streaming;

#[derive(Args, Debug, Clone)]
pub struct EvalArgs {
    /// The model's holistic.json.
    #[arg(long)]
    pub model: PathBuf,
    /// Dataset folder (DATASET.md).
    #[arg(long)]
    pub data: PathBuf,
    /// Dataset whose train split fits the energy baseline (default: --data; a test-only dataset
    /// such as `cargo xtask real-voice`'s has none).
    #[arg(long)]
    pub baseline_data: Option<PathBuf>,
    /// Split to evaluate (train, validation, test, test_voice).
    #[arg(long, default_value = "test")]
    pub split: Split,
    /// Diffusion steps passed to `facecast render --steps`.
    #[arg(long, default_value = "50")]
    pub steps: String,
    /// Guidance scale passed to `facecast render --guidance` (default: the bundle's).
    #[arg(long)]
    pub guidance: Option<f64>,
    /// Evaluate at most N clips (0 = all).
    #[arg(long, default_value_t = 0)]
    pub max_clips: usize,
    /// Seed of the evaluated animation (`--seed`; diversity samples use seed, seed+1, ...).
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Also measure the offline (and streaming) figures with seeds seed+1 .. seed+N−1 and report
    /// each seed and the medians: one sample's closures move by a few bilabials from seed to seed.
    #[arg(long, default_value_t = 1)]
    pub seeds: u64,
    /// Speaking style (identity class) to render every clip with. Default: each clip's own style
    /// from the dataset manifest (the style its targets were made with), else the bundle's.
    #[arg(long)]
    pub identity: Option<usize>,
    /// Lip-gap threshold for "closed".
    #[arg(long, default_value_t = CLOSED_LIP_GAP)]
    pub closed_below: f32,
    /// Samples per clip for Div^L / Div^H (seeds seed .. seed+K−1).
    #[arg(long, default_value_t = 3)]
    pub diversity_samples: usize,
    /// Clips (the split's first N) for the diversity figures (0 = all evaluated clips).
    #[arg(long, default_value_t = 10)]
    pub diversity_clips: usize,
    /// Guidance scales to measure diversity at.
    #[arg(long, value_delimiter = ',', default_values_t = [0.5, 1.0])]
    pub diversity_guidance: Vec<f64>,
    /// σ (frames) of the Gaussian smoothing of the head's angular speed before beat detection.
    #[arg(long, default_value_t = 5.0)]
    pub beat_smooth: f64,
    /// σ (frames) of the beat-alignment score.
    #[arg(long, default_value_t = 3.0)]
    pub beat_sigma: f64,
    /// Streaming-engine preset for the streaming-vs-offline figures.
    #[arg(long, default_value = "balanced")]
    pub stream_preset: String,
    /// `facecast stream --steps` (default: the preset's).
    #[arg(long)]
    pub stream_steps: Option<String>,
    /// `facecast stream --no-crossfade`.
    #[arg(long)]
    pub stream_no_crossfade: bool,
    /// `facecast stream --crossfade-frames` (default: facecast's).
    #[arg(long, conflicts_with = "stream_no_crossfade")]
    pub stream_crossfade_frames: Option<usize>,
    /// `facecast stream --lookahead` (default: the preset's).
    #[arg(long)]
    pub stream_lookahead: Option<usize>,
    /// `facecast stream --encoder-context` (default: facecast's).
    #[arg(long)]
    pub stream_encoder_context: Option<usize>,
    /// Also render offline at these steps (e.g. the preset's: 10 for balanced) so the report
    /// separates the streaming windows from the lower step count.
    #[arg(long)]
    pub stream_reference_steps: Option<String>,
    /// Skip the streaming-vs-offline figures.
    #[arg(long)]
    pub no_stream: bool,
    /// Also stream this many minutes of the split's clips back to back (with the bundle's style,
    /// at `--stream-preset`) and report the head's mean and spread per five minutes (0: off).
    #[arg(long, default_value_t = 0.0)]
    pub long_stream_minutes: f64,
    /// Also run the noise test (`noise`) with pink noise at these levels, dBFS RMS (repeat or
    /// comma-separate; none: off).
    #[arg(long, value_delimiter = ',', allow_negative_numbers = true)]
    pub noise_dbfs: Vec<f64>,
    /// The facecast binary.
    #[arg(long, default_value = "target/release/facecast")]
    pub facecast: PathBuf,
    /// Where to write the rendered animations and report.json.
    #[arg(long, short)]
    pub out: PathBuf,
}

impl EvalArgs {
    /// The stream's cross-fade length as asked (`--stream-no-crossfade` is 0); `None`: facecast's.
    fn stream_crossfade(&self) -> Option<usize> {
        if self.stream_no_crossfade {
            Some(0)
        } else {
            self.stream_crossfade_frames
        }
    }
}

fn arkit_channels(layout: &Layout) -> Result<LipChannels> {
    LipChannels::of(layout).context("the layout has no arkit group")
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
    style: usize,
}

fn clips(data: &Path, split: Split) -> Result<Vec<Clip>> {
    let m: Manifest = serde_json::from_str(&std::fs::read_to_string(data.join(MANIFEST_FILE))?)
        .context("reading the dataset manifest")?;
    Ok(m.clips
        .into_iter()
        .filter(|c| c.split == split && !c.is_augmented())
        .map(|c| Clip {
            wav: data.join(&c.audio),
            motion: data.join(&c.motion),
            phonemes: c.phonemes.as_ref().map(|p| data.join(p)),
            style: c.style,
            id: c.id,
        })
        .collect())
}

fn load(rec: &Path) -> Result<(Layout, Vec<Vec<f32>>)> {
    let r = Recording::load(rec).with_context(|| format!("reading {}", rec.display()))?;
    let rows = r.frames().iter().map(|f| f.values().to_vec()).collect();
    Ok((r.layout().as_ref().clone(), rows))
}

/// Runs `facecast render` on one clip: `samples` animations with seeds seed, seed+1, ... written
/// to `out`, `out-1`, `out-2`, ...
fn render(
    a: &EvalArgs,
    t: &Target,
    steps: &str,
    out: &Path,
    samples: usize,
    guidance: Option<f64>,
) -> Result<()> {
    let mut cmd = facecast_on(a, "render", t, guidance);
    cmd.arg("--out")
        .arg(out)
        .arg("--steps")
        .arg(steps)
        .arg("--samples")
        .arg(samples.to_string());
    run_facecast(a, cmd, "render", &t.id)
}

/// `facecast COMMAND` on the clip's audio with the model options every eval run shares: the
/// model, the seed, the guidance (else the bundle's) and the clip's style.
fn facecast_on(a: &EvalArgs, command: &str, t: &Target, guidance: Option<f64>) -> Command {
    facecast_with(a, command, &t.wav, t, guidance)
}

/// As [`facecast_on`], on other audio (made from the clip) in the clip's style.
fn facecast_with(
    a: &EvalArgs,
    command: &str,
    wav: &Path,
    t: &Target,
    guidance: Option<f64>,
) -> Command {
    let mut cmd = Command::new(&a.facecast);
    cmd.arg(command)
        .arg(wav)
        .arg("--model")
        .arg(&a.model)
        .arg("--seed")
        .arg(a.seed.to_string());
    if let Some(g) = guidance {
        cmd.arg("--guidance").arg(g.to_string());
    }
    if let Some(i) = t.identity {
        cmd.arg("--identity").arg(i.to_string());
    }
    cmd
}

/// Runs a `facecast` command built by the caller; its stderr is the error when it fails.
fn run_facecast(a: &EvalArgs, mut cmd: Command, what: &str, id: &str) -> Result<()> {
    let o = cmd
        .output()
        .with_context(|| format!("running {}", a.facecast.display()))?;
    if !o.status.success() {
        bail!(
            "facecast {what} failed on {id}: {}",
            String::from_utf8_lossy(&o.stderr)
        );
    }
    Ok(())
}

/// `render`'s name for sample `i` of `out` (`x.json`, `x-1.json`, ...).
fn sample_path(out: &Path, i: usize) -> PathBuf {
    if i == 0 {
        return out.to_path_buf();
    }
    let stem = out.file_stem().and_then(|s| s.to_str()).unwrap_or("sample");
    let ext = out.extension().and_then(|s| s.to_str()).unwrap_or("json");
    out.with_file_name(format!("{stem}-{i}.{ext}"))
}

/// One clip's ground truth, loaded once and scored against every animation made from it.
struct Target {
    id: String,
    wav: PathBuf,
    rows: Vec<Vec<f32>>,
    ch: LipChannels,
    neck: Vec<[f64; 3]>,
    /// P/B/M intervals in seconds.
    bilabials: Vec<(f64, f64)>,
    /// The style the animation is rendered with (`None`: the bundle's).
    identity: Option<usize>,
}

fn load_target(c: &Clip, fixed_identity: Option<usize>) -> Result<Target> {
    let (tl, rows) = load(&c.motion)?;
    let ch = arkit_channels(&tl)?;
    let neck = neck_track(&tl, &rows).with_context(|| format!("target of {}", c.id))?;
    let bilabials = match &c.phonemes {
        Some(pp) => bilabials(pp)?,
        None => Vec::new(),
    };
    Ok(Target {
        id: c.id.clone(),
        wav: c.wav.clone(),
        rows,
        ch,
        neck,
        bilabials,
        identity: Some(fixed_identity.unwrap_or(c.style)),
    })
}

/// The P/B/M intervals (seconds) of a phoneme file.
fn bilabials(path: &Path) -> Result<Vec<(f64, f64)>> {
    let f: PhonemeFile = serde_json::from_str(
        &std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?,
    )
    .with_context(|| format!("parsing {}", path.display()))?;
    Ok(f.phonemes
        .into_iter()
        .filter(|ph| matches!(ph.phoneme.as_str(), "P" | "B" | "M"))
        .map(|ph| (ph.start, ph.end))
        .collect())
}

fn neck_track(layout: &Layout, rows: &[Vec<f32>]) -> Result<Vec<[f64; 3]>> {
    let n = diversity::neck_channels(layout)?;
    Ok(rows
        .iter()
        .map(|r| [r[n[0]] as f64, r[n[1]] as f64, r[n[2]] as f64])
        .collect())
}

#[derive(Default)]
struct Closure {
    events: usize,
    closed_model: usize,
    closed_target: usize,
    other_frames: usize,
    other_closed_model: usize,
    /// Frames away from P/B/M where the target's lips are open, and of them those the model closes.
    target_open_frames: usize,
    false_closed_model: usize,
}

impl Closure {
    fn closed_share_elsewhere(&self) -> f64 {
        self.other_closed_model as f64 / self.other_frames.max(1) as f64
    }

    fn false_closure_share(&self) -> f64 {
        self.false_closed_model as f64 / self.target_open_frames.max(1) as f64
    }
}

/// jawOpen and lip-closure sums over a split, for one way of making the animation.
#[derive(Default)]
struct LipScores {
    pred: Vec<f32>,
    target: Vec<f32>,
    base: Vec<f32>,
    se_model: f64,
    se_base: f64,
    closure: Closure,
}

/// The energy baseline's line, jawOpen ≈ alpha·rms + beta.
struct EnergyFit {
    alpha: f64,
    beta: f64,
}

impl LipScores {
    fn add(
        &mut self,
        t: &Target,
        pl: &Layout,
        prow: &[Vec<f32>],
        fit: &EnergyFit,
        closed_below: f32,
    ) -> Result<usize> {
        let pc = arkit_channels(pl)?;
        let frames = prow.len().min(t.rows.len());
        let rms = frame_rms(&t.wav, frames)?;
        for k in 0..frames {
            let p = prow[k][pc.jaw_open];
            let y = t.rows[k][t.ch.jaw_open];
            let b = (fit.alpha * rms[k] as f64 + fit.beta) as f32;
            self.pred.push(p);
            self.target.push(y);
            self.base.push(b);
            self.se_model += ((p - y) as f64).powi(2);
            self.se_base += ((b - y) as f64).powi(2);
        }
        if frames == 0 {
            return Ok(0);
        }
        let cl = &mut self.closure;
        let mut bilabial = vec![false; frames];
        for &(s, e) in &t.bilabials {
            // Frames inside the interval, widened by one frame each side.
            let k0 = ((s * 30.0).floor() as isize - 1).max(0) as usize;
            let k1 = (((e * 30.0).ceil() as isize) + 1).min(frames as isize - 1);
            if k1 < 0 || k0 >= frames {
                continue;
            }
            let k1 = k1 as usize;
            cl.events += 1;
            let closed = |rows: &[Vec<f32>], ch: &LipChannels| {
                (k0..=k1).any(|k| ch.gap(&rows[k]) < closed_below)
            };
            cl.closed_model += closed(prow, &pc) as usize;
            cl.closed_target += closed(&t.rows, &t.ch) as usize;
            for b in bilabial.iter_mut().take(k1 + 1).skip(k0) {
                *b = true;
            }
        }
        for k in (0..frames).filter(|&k| !bilabial[k]) {
            let model_closed = pc.gap(&prow[k]) < closed_below;
            cl.other_frames += 1;
            cl.other_closed_model += model_closed as usize;
            // Pauses and some consonants close the target's lips too; only where the target is
            // open is a closed model a false closure.
            if t.ch.gap(&t.rows[k]) >= closed_below {
                cl.target_open_frames += 1;
                cl.false_closed_model += model_closed as usize;
            }
        }
        Ok(frames)
    }

    fn jaw_pearson(&self) -> f64 {
        pearson(&self.pred, &self.target)
    }

    fn recall(&self) -> f64 {
        self.closure.closed_model as f64 / self.closure.events.max(1) as f64
    }
}

/// Head beat alignment over a split: per-clip BA, averaged over the clips whose target has beats.
#[derive(Default)]
struct BeatScores {
    model: Vec<f64>,
    target_self: Vec<f64>,
    other_target: Vec<f64>,
    target_beats: usize,
    model_beats: usize,
    frames: usize,
}

impl BeatScores {
    /// Scores the animation of clip `i` (neck track `pred`) against `targets[i]`; the baseline
    /// is the next clip's target head (different audio, same kind of motion).
    fn add(&mut self, targets: &[Target], i: usize, pred: &[[f64; 3]], a: &EvalArgs) {
        let t = &targets[i];
        let frames = pred.len().min(t.neck.len());
        let tb = beats::motion_beats(&t.neck[..frames], a.beat_smooth);
        let pb = beats::motion_beats(&pred[..frames], a.beat_smooth);
        self.target_beats += tb.len();
        self.model_beats += pb.len();
        self.frames += frames;
        let Some(m) = beats::beat_alignment(&tb, &pb, a.beat_sigma) else {
            return;
        };
        self.model.push(m);
        if let Some(s) = beats::beat_alignment(&tb, &tb, a.beat_sigma) {
            self.target_self.push(s);
        }
        if targets.len() > 1 {
            let o = &targets[(i + 1) % targets.len()].neck;
            let ob = beats::motion_beats(&o[..frames.min(o.len())], a.beat_smooth);
            if let Some(s) = beats::beat_alignment(&tb, &ob, a.beat_sigma) {
                self.other_target.push(s);
            }
        }
    }

    fn model_ba(&self) -> f64 {
        mean(&self.model)
    }

    fn report(&self, a: &EvalArgs) -> Value {
        let secs = self.frames as f64 / 30.0;
        json!({
            "definition": format!("motion beats = strict local minima of the neck's angular speed (geodesic angle between consecutive frames) after Gaussian smoothing σ = {} frames; BA = mean over target beats of exp(−d²/(2σ²)), d = frames to the nearest predicted beat, σ = {} frames; averaged over clips whose target has beats", a.beat_smooth, a.beat_sigma),
            "clips_scored": self.model.len(),
            "model_ba": self.model_ba(),
            "target_vs_itself_ba": mean(&self.target_self),
            "other_clip_target_ba": mean(&self.other_target),
            "target_beats_per_s": self.target_beats as f64 / secs.max(1e-9),
            "model_beats_per_s": self.model_beats as f64 / secs.max(1e-9),
        })
    }
}

fn mean(v: &[f64]) -> f64 {
    if v.is_empty() {
        return f64::NAN;
    }
    v.iter().sum::<f64>() / v.len() as f64
}

/// Pooled standard deviation of the neck angles over all frames and axes (rad).
fn neck_std(tracks: &[Vec<[f64; 3]>]) -> f64 {
    let all: Vec<f64> = tracks.iter().flatten().flatten().copied().collect();
    // No frames: no figure (NaN, written as null), rather than a still head's 0.
    let m = mean(&all);
    (all.iter().map(|v| (v - m).powi(2)).sum::<f64>() / all.len() as f64).sqrt()
}

fn energy_fit(data: &Path) -> Result<EnergyFit> {
    // Least squares jawOpen ≈ α·rms + β on the clean train clips.
    let train = clips(data, Split::Train)?;
    if train.is_empty() {
        bail!(
            "{} has no train split to fit the energy baseline on (--baseline-data names one)",
            data.display()
        );
    }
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
    Ok(EnergyFit { alpha, beta })
}

/// Div^L and Div^H at one guidance scale over the first clips.
fn diversity_at(a: &EvalArgs, targets: &[Target], g: f64) -> Result<Value> {
    let dir = a.out.join(format!("diversity-g{g}"));
    std::fs::create_dir_all(&dir)?;
    let n = if a.diversity_clips == 0 {
        targets.len()
    } else {
        a.diversity_clips.min(targets.len())
    };
    let (mut lips, mut head) = (Vec::new(), Vec::new());
    let mut tracks = Vec::new();
    for t in &targets[..n] {
        let out = dir.join(format!("{}.json", t.id));
        render(a, t, &a.steps, &out, a.diversity_samples, Some(g))?;
        let mut samples = Vec::new();
        let mut layout = None;
        for i in 0..a.diversity_samples {
            let (l, rows) = load(&sample_path(&out, i))?;
            if let Some(prev) = &layout {
                if *prev != l {
                    bail!("the diversity samples of {} have different layouts", t.id);
                }
            }
            tracks.push(neck_track(&l, &rows)?);
            layout = Some(l);
            samples.push(rows);
        }
        let l = layout.context("no diversity samples")?;
        lips.push(diversity::mean_pairwise_distance(
            &samples,
            &diversity::lip_channels(&l)?,
        )?);
        head.push(diversity::mean_pairwise_distance(
            &samples,
            &diversity::neck_channels(&l)?,
        )?);
        eprintln!("eval: diversity g={g} {}", t.id);
    }
    Ok(json!({
        "guidance": g, "clips": n, "samples": a.diversity_samples,
        "div_l": mean(&lips), "div_h": mean(&head),
        "neck_std_rad": neck_std(&tracks),
    }))
}

/// One seed's offline animations (and the streaming engine's, unless `--no-stream`), scored.
struct SeedScores {
    off: LipScores,
    off_beats: BeatScores,
    pred_necks: Vec<Vec<[f64; 3]>>,
    offline_s: f64,
    stream: Option<StreamScores>,
}

/// What the streaming engine sent, scored: lips, head beats, and the neck tracks.
struct StreamScores {
    lips: LipScores,
    beats: BeatScores,
    necks: Vec<Vec<[f64; 3]>>,
}

/// Renders every clip offline with `a.seed` into `dir` (and streams it into
/// `dir/stream-PRESET`), and scores both.
fn score_seed(a: &EvalArgs, targets: &[Target], fit: &EnergyFit, dir: &Path) -> Result<SeedScores> {
    let started = std::time::Instant::now();
    let mut off = LipScores::default();
    let mut off_beats = BeatScores::default();
    let mut pred_necks = Vec::new();
    for (i, t) in targets.iter().enumerate() {
        let out = dir.join(format!("{}.json", t.id));
        render(a, t, &a.steps, &out, 1, a.guidance)?;
        let (pl, prow) = load(&out)?;
        let frames = off.add(t, &pl, &prow, fit, a.closed_below)?;
        let neck = neck_track(&pl, &prow).with_context(|| format!("animation of {}", t.id))?;
        off_beats.add(targets, i, &neck, a);
        pred_necks.push(neck);
        eprintln!("eval: {} seed {} ({frames} frames)", t.id, a.seed);
    }
    let offline_s = started.elapsed().as_secs_f64();
    let stream = if a.no_stream {
        None
    } else {
        let dir = dir.join(format!("stream-{}", a.stream_preset));
        std::fs::create_dir_all(&dir)?;
        let mut st = LipScores::default();
        let mut st_beats = BeatScores::default();
        let mut st_necks = Vec::new();
        for (i, t) in targets.iter().enumerate() {
            let out = dir.join(format!("{}.json", t.id));
            streaming::record(a, t, &out)?;
            let (pl, prow) = load(&out)?;
            st.add(t, &pl, &prow, fit, a.closed_below)?;
            let neck = neck_track(&pl, &prow).with_context(|| format!("stream of {}", t.id))?;
            st_beats.add(targets, i, &neck, a);
            st_necks.push(neck);
            eprintln!("eval: streamed {} seed {}", t.id, a.seed);
        }
        Some(StreamScores {
            lips: st,
            beats: st_beats,
            necks: st_necks,
        })
    };
    Ok(SeedScores {
        off,
        off_beats,
        pred_necks,
        offline_s,
        stream,
    })
}

impl SeedScores {
    /// The headline figures of this seed.
    fn figures(&self, seed: u64) -> SeedFigures {
        SeedFigures {
            seed,
            offline: [
                self.off.jaw_pearson(),
                self.off.recall(),
                self.off.closure.false_closure_share(),
                self.off_beats.model_ba(),
            ],
            closed: self.off.closure.closed_model,
            stream: self
                .stream
                .as_ref()
                .map(|s| [s.lips.jaw_pearson(), s.lips.recall(), s.beats.model_ba()]),
        }
    }
}

/// jawOpen Pearson, closure recall, false-closure share and head BA offline, and jawOpen,
/// closure and BA through the streaming engine.
struct SeedFigures {
    seed: u64,
    offline: [f64; 4],
    closed: usize,
    stream: Option<[f64; 3]>,
}

const OFFLINE_FIGURES: [&str; 4] = [
    "jaw_open_pearson",
    "closure_recall",
    "false_closure_share",
    "head_ba",
];
const STREAM_FIGURES: [&str; 3] = [
    "stream_jaw_open_relative_difference",
    "stream_closure_relative_difference",
    "stream_head_ba_relative_difference",
];
/// The offline figure (index into `offline`) each streaming figure is compared with.
const STREAM_OFFLINE: [usize; 3] = [0, 1, 3];

impl SeedFigures {
    /// Streaming relative to offline, per figure (NaN where the offline figure is 0 or undefined).
    fn stream_relative(&self) -> Option<[f64; 3]> {
        self.stream.map(|st| {
            std::array::from_fn(|i| {
                streaming::relative_difference(st[i], self.offline[STREAM_OFFLINE[i]])
                    .unwrap_or(f64::NAN)
            })
        })
    }
}

/// Median of the finite values (NaN when there are none).
fn median(v: &[f64]) -> f64 {
    let mut v: Vec<f64> = v.iter().copied().filter(|x| x.is_finite()).collect();
    if v.is_empty() {
        return f64::NAN;
    }
    v.sort_by(f64::total_cmp);
    let n = v.len();
    if n % 2 == 1 {
        v[n / 2]
    } else {
        0.5 * (v[n / 2 - 1] + v[n / 2])
    }
}

/// Each seed's headline figures and their medians (`null` with one seed).
fn by_seed(seeds: &[SeedFigures]) -> Value {
    if seeds.len() < 2 {
        return Value::Null;
    }
    let row = |f: &SeedFigures| {
        let mut m = serde_json::Map::new();
        m.insert("seed".into(), json!(f.seed));
        for (k, v) in OFFLINE_FIGURES.iter().zip(f.offline) {
            m.insert((*k).into(), json!(v));
        }
        m.insert("bilabials_closed".into(), json!(f.closed));
        if let Some(rel) = f.stream_relative() {
            for (k, v) in STREAM_FIGURES.iter().zip(rel) {
                m.insert((*k).into(), json!(v));
            }
        }
        Value::Object(m)
    };
    let mut med = serde_json::Map::new();
    for (i, k) in OFFLINE_FIGURES.iter().enumerate() {
        let v: Vec<f64> = seeds.iter().map(|f| f.offline[i]).collect();
        med.insert((*k).into(), json!(median(&v)));
    }
    let closed: Vec<f64> = seeds.iter().map(|f| f.closed as f64).collect();
    med.insert("bilabials_closed".into(), json!(median(&closed)));
    // Pooled: the seeds' mean streaming figure against their mean offline figure. The head BA's
    // streaming difference moves by up to 40 % from seed to seed, so one seed's is mostly noise.
    let mut pooled = serde_json::Map::new();
    if seeds.iter().all(|f| f.stream.is_some()) {
        for (i, k) in STREAM_FIGURES.iter().enumerate() {
            let v: Vec<f64> = seeds
                .iter()
                .filter_map(|f| f.stream_relative().map(|s| s[i]))
                .collect();
            med.insert((*k).into(), json!(median(&v)));
            let both: Vec<(f64, f64)> = seeds
                .iter()
                .filter_map(|f| f.stream.map(|s| (s[i], f.offline[STREAM_OFFLINE[i]])))
                .filter(|(s, o)| s.is_finite() && o.is_finite())
                .collect();
            let mean =
                |f: fn(&(f64, f64)) -> f64| both.iter().map(f).sum::<f64>() / both.len() as f64;
            // None (null) where no seed has both (NaN means), or the mean offline figure is 0.
            let rel = streaming::relative_difference(mean(|p| p.0), mean(|p| p.1));
            pooled.insert((*k).into(), json!(rel));
        }
    }
    json!({
        "definition": "the offline (and streaming) figures with seeds seed .. seed+N−1 (--seeds N), each clip in the same style; the sections above are the first seed's. median: of the seeds' figures; pooled: the seeds' mean streaming figure relative to their mean offline figure",
        "seeds": seeds.iter().map(row).collect::<Vec<_>>(),
        "median": Value::Object(med),
        "pooled": Value::Object(pooled),
    })
}

pub fn run(a: &EvalArgs) -> Result<()> {
    if a.diversity_samples < 2 {
        bail!(
            "--diversity-samples must be at least 2 (got {})",
            a.diversity_samples
        );
    }
    if a.diversity_guidance.is_empty() || a.diversity_guidance.iter().any(|g| !g.is_finite()) {
        bail!("--diversity-guidance needs finite guidance scales");
    }
    if a.seeds == 0 {
        bail!("--seeds must be at least 1");
    }
    if !(a.beat_smooth >= 0.0 && a.beat_sigma > 0.0) {
        bail!("--beat-smooth must be ≥ 0 and --beat-sigma > 0");
    }
    if !(a.long_stream_minutes.is_finite() && a.long_stream_minutes >= 0.0) {
        bail!("--long-stream-minutes must be a number of minutes, at least 0");
    }
    let range = head::HeadRange::of_bundle(&a.model)?;
    std::fs::create_dir_all(&a.out)?;
    let started = std::time::Instant::now();
    let fit = energy_fit(a.baseline_data.as_ref().unwrap_or(&a.data))?;

    let mut list = clips(&a.data, a.split)?;
    if list.is_empty() {
        bail!("the split `{}` has no clips", a.split);
    }
    if a.max_clips > 0 {
        list.truncate(a.max_clips);
    }
    let targets = list
        .iter()
        .map(|c| load_target(c, a.identity))
        .collect::<Result<Vec<_>>>()?;

    let first = score_seed(a, &targets, &fit, &a.out)?;
    let offline_s = first.offline_s;
    let (off, off_beats, pred_necks) = (&first.off, &first.off_beats, &first.pred_necks);
    let target_necks: Vec<Vec<[f64; 3]>> = targets.iter().map(|t| t.neck.clone()).collect();
    let mut seeds = vec![first.figures(a.seed)];
    for k in 1..a.seeds {
        let b = EvalArgs {
            seed: a.seed + k,
            ..a.clone()
        };
        let dir = a.out.join(format!("seed-{}", b.seed));
        std::fs::create_dir_all(&dir)?;
        seeds.push(score_seed(&b, &targets, &fit, &dir)?.figures(b.seed));
    }

    // Streaming engine on the same clips.
    let streaming = match &first.stream {
        None => Value::Null,
        Some(StreamScores {
            lips: st,
            beats: st_beats,
            ..
        }) => {
            let rel = |s: f64, o: f64| streaming::relative_difference(s, o);
            let within = |r: Option<f64>| r.map(|r| r.abs() <= 0.10);
            let jaw = rel(st.jaw_pearson(), off.jaw_pearson());
            let rec = rel(st.recall(), off.recall());
            let ba = rel(st_beats.model_ba(), off_beats.model_ba());
            // Offline at the stream's step count: what is left is the windowing's own cost.
            let reference = match &a.stream_reference_steps {
                None => Value::Null,
                Some(steps) => {
                    let dir = a.out.join(format!("offline-steps{steps}"));
                    std::fs::create_dir_all(&dir)?;
                    let b = EvalArgs {
                        steps: steps.clone(),
                        no_stream: true,
                        ..a.clone()
                    };
                    let SeedScores {
                        off: r,
                        off_beats: r_beats,
                        ..
                    } = score_seed(&b, &targets, &fit, &dir)?;
                    let jaw = rel(st.jaw_pearson(), r.jaw_pearson());
                    let rec = rel(st.recall(), r.recall());
                    let ba = rel(st_beats.model_ba(), r_beats.model_ba());
                    json!({
                        "steps": steps,
                        "jaw_open_pearson": {"offline": r.jaw_pearson(), "streaming_relative_difference": jaw, "within_10_percent": within(jaw)},
                        "closure_recall": {"offline": r.recall(), "streaming_relative_difference": rec, "within_10_percent": within(rec)},
                        "head_ba": {"offline": r_beats.model_ba(), "streaming_relative_difference": ba},
                    })
                }
            };
            json!({
                "preset": a.stream_preset,
                "steps": a.stream_steps.clone().unwrap_or_else(|| "the preset's".into()),
                "crossfade_frames": a.stream_crossfade().map_or_else(|| json!("facecast's"), |n| json!(n)),
                "lookahead": a.stream_lookahead.map_or_else(|| json!("the preset's"), |l| json!(l)),
                "encoder_context": a.stream_encoder_context.map_or_else(|| json!("facecast's"), |c| json!(c)),
                "frames": st.pred.len(),
                "jaw_open_pearson": {"streaming": st.jaw_pearson(), "offline": off.jaw_pearson(), "relative_difference": jaw, "within_10_percent": within(jaw)},
                "closure_recall": {"streaming": st.recall(), "offline": off.recall(), "relative_difference": rec, "within_10_percent": within(rec)},
                "closed_share_elsewhere": {"streaming": st.closure.closed_share_elsewhere(), "offline": off.closure.closed_share_elsewhere()},
                "false_closure_share": {"streaming": st.closure.false_closure_share(), "offline": off.closure.false_closure_share()},
                "head_ba": {"streaming": st_beats.model_ba(), "offline": off_beats.model_ba(), "relative_difference": ba, "within_10_percent": within(ba)},
                "offline_at_stream_steps": reference,
            })
        }
    };

    let mut div = Vec::new();
    for &g in &a.diversity_guidance {
        div.push(diversity_at(a, &targets, g)?);
    }
    // Lower guidance should spread the samples more: check the order the scales give.
    let mut by_g: Vec<(f64, f64, f64)> = div
        .iter()
        .map(|d| {
            (
                d["guidance"].as_f64().unwrap_or(f64::NAN),
                d["div_l"].as_f64().unwrap_or(f64::NAN),
                d["div_h"].as_f64().unwrap_or(f64::NAN),
            )
        })
        .collect();
    by_g.sort_by(|x, y| x.0.total_cmp(&y.0));
    let decreasing = |f: fn(&(f64, f64, f64)) -> f64| by_g.windows(2).all(|w| f(&w[0]) > f(&w[1]));

    let long_stream = if a.long_stream_minutes > 0.0 {
        let target_std = head::axis_std(&target_necks);
        head::long_stream(a, &targets, target_std, range.as_ref(), &a.out)?
    } else {
        Value::Null
    };
    let noise = if a.noise_dbfs.is_empty() {
        Value::Null
    } else {
        noise::noise_test(a, &targets, &a.out)?
    };
    let nf = off.pred.len().max(1) as f64;
    let cl = &off.closure;
    let report = json!({
        "model": a.model, "data": a.data, "split": a.split, "clips": list.len(), "frames": off.pred.len(),
        "steps": a.steps, "guidance": a.guidance, "seed": a.seed,
        "identity": a.identity.map_or_else(|| json!("each clip's style (manifest)"), |i| json!(i)),
        "jaw_open": {
            "model_pearson": off.jaw_pearson(),
            "energy_baseline_pearson": pearson(&off.base, &off.target),
            "model_rmse": (off.se_model / nf).sqrt(),
            "energy_baseline_rmse": (off.se_base / nf).sqrt(),
            "energy_fit_on_train": {"alpha": fit.alpha, "beta": fit.beta},
        },
        "lip_closure": {
            "definition": format!("a P/B/M counts as closed when a frame within ±1 frame of it has lip gap < {} (gap = max(0, jawOpen − mouthClose) + ½·mean(mouthLowerDown) + ½·mean(mouthUpperUp))", a.closed_below),
            "bilabials": cl.events,
            "model_recall": off.recall(),
            "target_recall": cl.closed_target as f64 / cl.events.max(1) as f64,
            "model_closed_share_elsewhere": cl.closed_share_elsewhere(),
            "target_closed_share_elsewhere": 1.0 - cl.target_open_frames as f64 / cl.other_frames.max(1) as f64,
            "model_false_closure_share": cl.false_closure_share(),
        },
        "head": {
            "model_neck_std_rad": neck_std(pred_necks),
            "target_neck_std_rad": neck_std(&target_necks),
            "beat_alignment": off_beats.report(a),
            "offline": head::figures(pred_necks, &target_necks, range.as_ref()),
            "streaming": first.stream.as_ref().map(|s| head::figures(&s.necks, &target_necks, range.as_ref())),
            "long_stream": long_stream,
        },
        "diversity": {
            "definition": "per clip: K samples (seeds seed..seed+K−1, same steps), mean over frames of the mean pairwise L2 distance between samples; Div^L on the 27 ARKit mouth*/jaw* channels, Div^H on the FLAME neck axis-angle (rad); averaged over clips",
            "by_guidance": div,
            "lower_guidance_more_diverse_lips": decreasing(|x| x.1),
            "lower_guidance_more_diverse_head": decreasing(|x| x.2),
        },
        "streaming_vs_offline": streaming,
        "noise": noise,
        "by_seed": by_seed(&seeds),
        "seconds": {"offline": offline_s, "total": started.elapsed().as_secs_f64()},
    });
    let text = serde_json::to_string_pretty(&report)?;
    std::fs::write(a.out.join("report.json"), &text)?;
    println!("{text}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn clips_of_a_split_skip_augmented_variants_and_read_bilabials() {
        let dir = std::env::temp_dir().join(format!("facecast-eval-clips-{}", std::process::id()));
        std::fs::create_dir_all(dir.join("clips")).unwrap();
        let clip = |id: &str, split: &str, extra: Value| {
            let mut c = json!({
                "id": id, "split": split, "style": 2, "audio": format!("clips/{id}.wav"),
                "motion": format!("clips/{id}.motion.json"),
            });
            c.as_object_mut()
                .unwrap()
                .extend(extra.as_object().unwrap().clone());
            c
        };
        let manifest = json!({
            "format": "facecast-dataset", "version": 1, "sample_rate": 16000, "fps": 30.0,
            "layout": {"groups": [{"kind": "neck"}, {"kind": "arkit"}]},
            "clips": [
                clip("a-test", "test", json!({"phonemes": "clips/a-test.phonemes.json"})),
                clip("a-test-noise24", "test", json!({"augmentation": {"kind": "noise"}, "source": "a-test"})),
                clip("b-train", "train", json!({})),
                clip("c-test", "test", json!({})),
            ],
        });
        std::fs::write(dir.join("manifest.json"), manifest.to_string()).unwrap();
        let test = clips(&dir, Split::Test).unwrap();
        let ids: Vec<&str> = test.iter().map(|c| c.id.as_str()).collect();
        assert_eq!(ids, ["a-test", "c-test"]);
        assert_eq!(test[0].wav, dir.join("clips/a-test.wav"));
        assert_eq!(test[0].motion, dir.join("clips/a-test.motion.json"));
        assert_eq!(
            test[0].phonemes,
            Some(dir.join("clips/a-test.phonemes.json"))
        );
        assert_eq!((test[0].style, test[1].phonemes.is_none()), (2, true));
        assert_eq!(clips(&dir, Split::Validation).unwrap().len(), 0);

        let ph = dir.join("clips/a-test.phonemes.json");
        std::fs::write(
            &ph,
            r#"{"format":"facecast-phonemes","version":1,"phonemes":[{"phoneme":"SIL","start":0.0,"end":0.1},{"phoneme":"M","source":"m","start":0.1,"end":0.18},{"phoneme":"AA","start":0.18,"end":0.3},{"phoneme":"B","start":0.3,"end":0.35}]}"#,
        )
        .unwrap();
        assert_eq!(bilabials(&ph).unwrap(), [(0.1, 0.18), (0.3, 0.35)]);
        std::fs::write(&ph, "{}").unwrap();
        let e = format!("{:#}", bilabials(&ph).unwrap_err());
        assert!(
            e.contains("parsing") && e.contains("a-test.phonemes.json"),
            "{e}"
        );
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn sample_paths_follow_render_naming() {
        // `facecast render --samples 3 --out d/x.json` writes d/x.json, d/x-1.json, d/x-2.json.
        let out = Path::new("d/x.json");
        assert_eq!(sample_path(out, 0), PathBuf::from("d/x.json"));
        assert_eq!(sample_path(out, 2), PathBuf::from("d/x-2.json"));
    }

    #[test]
    fn seeds_report_each_seed_and_the_medians() {
        assert_eq!(median(&[3.0, 1.0, 2.0]), 2.0);
        assert_eq!(median(&[4.0, 1.0, f64::NAN, 2.0, 3.0]), 2.5);
        assert!(median(&[f64::NAN]).is_nan());
        // Offline BA `ba` and streamed BA `st`; jawOpen and closure stream as offline.
        let f = |seed: u64, recall: f64, closed: usize, ba: f64, st: f64| SeedFigures {
            seed,
            offline: [0.9, recall, 0.01, ba],
            closed,
            stream: Some([0.9, recall, st]),
        };
        assert_eq!(by_seed(&[f(1, 0.8, 8, 0.3, 0.3)]), Value::Null);
        let r = by_seed(&[
            f(1, 0.8, 8, 0.2, 0.3),
            f(2, 0.9, 9, 0.4, 0.3),
            f(3, 0.7, 7, 0.3, f64::NAN),
        ]);
        assert_eq!(r["seeds"].as_array().unwrap().len(), 3);
        assert_eq!(r["seeds"][1]["seed"], 2);
        assert_eq!(r["seeds"][1]["closure_recall"], 0.9);
        assert!(
            (r["seeds"][1]["stream_head_ba_relative_difference"]
                .as_f64()
                .unwrap()
                + 0.25)
                .abs()
                < 1e-12
        );
        assert_eq!(r["median"]["closure_recall"], 0.8);
        assert_eq!(r["median"]["bilabials_closed"], 8.0);
        assert_eq!(r["median"]["stream_closure_relative_difference"], 0.0);
        // A seed whose BA is undefined is left out of that median (+50 % and −25 %) and of the
        // pooled figure (mean streamed 0.3 against mean offline 0.3).
        let ba = |sec: &str| {
            r[sec]["stream_head_ba_relative_difference"]
                .as_f64()
                .unwrap()
        };
        assert!((ba("median") - 0.125).abs() < 1e-12, "{}", ba("median"));
        assert!(ba("pooled").abs() < 1e-12, "{}", ba("pooled"));
        // An offline figure of 0 leaves the pooled difference undefined.
        let r = by_seed(&[f(1, 0.0, 0, 0.3, 0.3), f(2, 0.0, 0, 0.3, 0.3)]);
        assert!(r["pooled"]["stream_closure_relative_difference"].is_null());
        // Without streaming figures the medians have none.
        let no_stream = |seed| SeedFigures {
            stream: None,
            ..f(seed, 0.8, 8, 0.3, 0.3)
        };
        let r = by_seed(&[no_stream(1), no_stream(2)]);
        assert!(r["median"]
            .get("stream_closure_relative_difference")
            .is_none());
        assert_eq!(r["pooled"], json!({}));
    }

    #[test]
    fn neck_std_pools_axes_and_frames() {
        let t = vec![vec![[1.0, -1.0, 1.0], [-1.0, 1.0, -1.0]]];
        assert!((neck_std(&t) - 1.0).abs() < 1e-12);
        assert!(neck_std(&[]).is_nan());
    }

    #[test]
    fn false_closures_count_only_where_the_target_is_open() {
        use facecast_protocol::Group;
        let layout = Layout::canonical(vec![Group::Arkit]).unwrap();
        let ch = arkit_channels(&layout).unwrap();
        let width = layout.len();
        // A row with the lips closed (gap 0) or open (jawOpen 0.5, gap 0.5).
        let row = |open: bool| {
            let mut r = vec![0.0f32; width];
            r[ch.jaw_open] = if open { 0.5 } else { 0.0 };
            r
        };
        let dir =
            std::env::temp_dir().join(format!("facecast-eval-closure-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let wav = dir.join("a.wav");
        crate::corpus::audio::write_wav(&wav, &vec![0.1f32; 16000], 16000).unwrap();
        // Target: a pause (frames 0–2, lips closed), then open; one P at frame 5 (closed).
        let target: Vec<Vec<f32>> = (0..10).map(|k| row(k > 2 && k != 5)).collect();
        let t = Target {
            id: "a".into(),
            wav,
            rows: target,
            ch: arkit_channels(&layout).unwrap(),
            neck: vec![],
            bilabials: vec![(5.0 / 30.0, 6.0 / 30.0)],
            identity: None,
        };
        // Model: closed in the pause at 1, on the P at 5, and wrongly at 8.
        let model: Vec<Vec<f32>> = (0..10).map(|k| row(![1, 5, 8].contains(&k))).collect();
        let mut s = LipScores::default();
        let fit = EnergyFit {
            alpha: 0.0,
            beta: 0.0,
        };
        assert_eq!(s.add(&t, &layout, &model, &fit, 0.05).unwrap(), 10);
        std::fs::remove_dir_all(&dir).unwrap();
        assert_eq!(s.recall(), 1.0);
        // Away from the P (frames 4–7 with its ±1 frame): 0, 1, 2, 3, 8, 9.
        assert_eq!(s.closure.other_frames, 6);
        assert!((s.closure.closed_share_elsewhere() - 2.0 / 6.0).abs() < 1e-12);
        // Of those, the target is open at 3, 8 and 9; the model closes 8.
        assert_eq!(s.closure.target_open_frames, 3);
        assert!((s.closure.false_closure_share() - 1.0 / 3.0).abs() < 1e-12);
    }
}
