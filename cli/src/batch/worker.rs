//! One batch worker: a loaded model that renders lines one at a time. It runs as a thread of
//! `facecast batch` or as its own process (`facecast batch-worker`, driven over stdin/stdout
//! with one JSON object per line).

use std::io::{BufRead, Write};
use std::path::{Path, PathBuf};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Instant;

use anyhow::{bail, Context, Result};
use facecast_engine::audio::{load_for_model, ChannelSelect};
use facecast_model::diffusion::Sampling;
use facecast_model::synth::render::{render, RenderOptions};
use facecast_model::synth::Holistic;
use facecast_protocol::Recording;
use serde::{Deserialize, Serialize};
use serde_json::{json, Map, Value};

use super::list::Overrides;
use crate::digest::{file_sha256, sha256_hex};
use crate::model_args::{ModelArgs, Precision};
use crate::output;

/// Version of the skip key's recipe ([`Worker::key`]); a change re-renders everything.
const KEY_VERSION: u32 = 1;

/// The batch's settings, the same for every line unless the line overrides them. Values are
/// the effective ones (the bundle's defaults filled in), so the key does not depend on whether
/// a default was typed out.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Settings {
    /// The bundle, as render names it in the output's `model.name`.
    pub model: PathBuf,
    /// [`model_digest`] of the bundle.
    pub model_sha256: String,
    pub seed: u64,
    pub guidance: f64,
    pub identity: usize,
    pub steps: String,
    pub eta: f64,
    pub head: bool,
    /// `--head-gain`; hashed into the key only when it is not 1, so the keys of outputs made
    /// before the option existed still match.
    #[serde(default = "unit_gain")]
    pub head_gain: f32,
    pub bf16: bool,
    pub window: usize,
    pub overlap: usize,
    pub channel: String,
    /// Render even when the output is complete.
    pub force: bool,
}

fn unit_gain() -> f32 {
    1.0
}

/// One line to render.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Job {
    pub line: usize,
    pub audio: PathBuf,
    pub audio_label: String,
    pub out: PathBuf,
    pub csv: bool,
    pub overrides: Overrides,
    pub columns: Map<String, Value>,
}

#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Status {
    /// Rendered and written by this run.
    Rendered,
    /// Its output was already complete for the same audio, model and settings.
    Skipped,
    Failed,
    /// Not started (the run was stopped, or is still going).
    Pending,
}

impl Status {
    pub fn name(self) -> &'static str {
        match self {
            Status::Rendered => "rendered",
            Status::Skipped => "skipped",
            Status::Failed => "failed",
            Status::Pending => "pending",
        }
    }
}

/// What became of a line.
#[derive(Debug, Clone, Serialize, Deserialize)]
pub struct Outcome {
    pub line: usize,
    pub status: Status,
    pub frames: Option<usize>,
    pub audio_seconds: Option<f64>,
    /// Wall time spent on the line (hashing, checking, loading, rendering, writing).
    pub seconds: f64,
    pub error: Option<String>,
}

impl Outcome {
    pub fn failed(line: usize, seconds: f64, error: String) -> Outcome {
        Outcome {
            line,
            status: Status::Failed,
            frames: None,
            audio_seconds: None,
            seconds,
            error: Some(error),
        }
    }
}

/// A line's seed, guidance and style (set on the loaded model; steps change its sampler).
#[derive(Debug, Clone, PartialEq)]
struct Choice {
    seed: u64,
    guidance: f64,
    identity: usize,
}

pub struct Worker {
    settings: Settings,
    loaded: Option<(Choice, String, Holistic)>,
    /// Whoever started this worker is gone: its output is no longer wanted (a process worker
    /// whose batch was killed must not write a line a restarted batch is rendering).
    abandoned: Box<dyn Fn() -> bool + Send>,
}

impl Worker {
    /// Loads the batch's model (an error here is the whole batch's, not a line's).
    pub fn new(settings: Settings, abandoned: Box<dyn Fn() -> bool + Send>) -> Result<Worker> {
        let mut w = Worker {
            settings,
            loaded: None,
            abandoned,
        };
        let base = w.choice(&Overrides::default());
        let steps = w.settings.steps.clone();
        w.model(base, &steps)?;
        Ok(w)
    }

    fn choice(&self, o: &Overrides) -> Choice {
        Choice {
            seed: o.seed.unwrap_or(self.settings.seed),
            guidance: o.guidance.unwrap_or(self.settings.guidance),
            identity: o.identity.unwrap_or(self.settings.identity),
        }
    }

    /// The model for `c` with `steps`: the loaded one, its style, guidance, seed and sampler
    /// set to the line's, else (the first line) a fresh load.
    fn model(&mut self, c: Choice, steps: &str) -> Result<&Holistic> {
        if let Some((have, _, h)) = self.loaded.as_mut() {
            if *have != c {
                // The same weights, other options: nothing to load.
                h.set_style(c.identity, c.guidance, c.seed)
                    .context("the line's settings")?;
                *have = c;
            }
        } else {
            let s = &self.settings;
            let args = ModelArgs {
                model: Some(s.model.clone()),
                seed: c.seed,
                guidance: Some(c.guidance),
                steps: Some(steps.to_string()),
                eta: s.eta,
                identity: Some(c.identity),
                no_head: !s.head,
                head_gain: s.head_gain,
                precision: if s.bf16 {
                    Precision::Bf16
                } else {
                    Precision::F32
                },
            };
            let h = args.load(None)?;
            self.loaded = Some((c, steps.to_string(), h));
        }
        let eta = self.settings.eta;
        let (_, have_steps, h) = self.loaded.as_mut().context("a loaded model")?;
        if have_steps != steps {
            h.set_sampling(Sampling::parse(steps, eta).context("steps")?)?;
            *have_steps = steps.to_string();
        }
        Ok(h)
    }

    /// Renders `job`; every error (and a panic) becomes the line's failure.
    pub fn run(&mut self, job: &Job) -> Outcome {
        let t = Instant::now();
        let r = std::panic::catch_unwind(std::panic::AssertUnwindSafe(|| self.run_inner(job)));
        let seconds = t.elapsed().as_secs_f64();
        match r {
            Ok(Ok((status, frames, audio_seconds))) => Outcome {
                line: job.line,
                status,
                frames: Some(frames),
                audio_seconds: Some(audio_seconds),
                seconds,
                error: None,
            },
            Ok(Err(e)) => Outcome::failed(job.line, seconds, format!("{e:#}")),
            Err(p) => {
                // The model may be half-way through a call: load a fresh one for the next line.
                self.loaded = None;
                let msg = p
                    .downcast_ref::<String>()
                    .map(String::as_str)
                    .or_else(|| p.downcast_ref::<&str>().copied())
                    .unwrap_or("unknown");
                Outcome::failed(job.line, seconds, format!("internal error (panic): {msg}"))
            }
        }
    }

    /// The settings a line is rendered with, as stored in its output and hashed into its key.
    fn key_settings(&self, job: &Job, audio_sha256: &str) -> Value {
        let s = &self.settings;
        let c = self.choice(&job.overrides);
        let mut v = json!({
            "audio_sha256": audio_sha256,
            "model_sha256": s.model_sha256,
            "seed": c.seed,
            "guidance": c.guidance,
            "identity": c.identity,
            "steps": job.overrides.steps.as_deref().unwrap_or(&s.steps),
            "eta": s.eta,
            "head": s.head,
            "precision": if s.bf16 { "bf16" } else { "f32" },
            "window": s.window,
            "overlap": s.overlap,
            "channel": s.channel,
            "format": if job.csv { "csv" } else { "json" },
        });
        if s.head_gain != 1.0 {
            v["head_gain"] = json!(s.head_gain);
        }
        v
    }

    fn run_inner(&mut self, job: &Job) -> Result<(Status, usize, f64)> {
        let audio_sha256 =
            file_sha256(&job.audio).with_context(|| format!("reading {}", job.audio.display()))?;
        let settings = self.key_settings(job, &audio_sha256);
        // serde_json's maps are sorted by key: the same settings always hash the same.
        let key = sha256_hex(format!("facecast-batch-key {KEY_VERSION}\n{settings}").as_bytes());
        if !self.settings.force {
            if let Some((frames, secs)) = complete(&job.out, &key) {
                return Ok((Status::Skipped, frames, secs));
            }
        }
        let steps = job
            .overrides
            .steps
            .clone()
            .unwrap_or_else(|| self.settings.steps.clone());
        let choice = self.choice(&job.overrides);
        let channel: ChannelSelect = self.settings.channel.parse()?;
        let opts = RenderOptions {
            max_window: self.settings.window,
            overlap: self.settings.overlap,
        };
        let audio = load_for_model(&job.audio, channel)
            .with_context(|| format!("reading {}", job.audio.display()))?;
        let audio_seconds = audio.len() as f64 / facecast_protocol::clock::SAMPLE_RATE as f64;
        let model_path = self.settings.model.clone();
        let model_sha256 = self.settings.model_sha256.clone();
        let head_gain = self.settings.head_gain;
        let synth = self.model(choice.clone(), &steps)?;
        let values = render(synth, &audio, None, opts, None)?;
        let mut rec = crate::render::to_recording(
            synth,
            opts,
            &values,
            choice.seed,
            head_gain,
            crate::render::ModelUsed {
                path: &model_path,
                sha256: &model_sha256,
            },
            Path::new(&job.audio_label),
        )?;
        let frames = rec.frames().len();
        rec.metadata_mut().insert(
            "batch".into(),
            json!({
                "key": key,
                "audio_seconds": audio_seconds,
                "settings": settings,
                "columns": job.columns,
            }),
        );
        if let Some(dir) = job.out.parent() {
            std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
        }
        let file = output::create("output", &job.out)?;
        let csv = job.csv;
        let abandoned = &self.abandoned;
        output::write_with(file, |f| {
            if csv {
                rec.write_csv(&mut *f)?;
            } else {
                rec.write_json(&mut *f)?;
            }
            // Last thing before the rename: a batch killed meanwhile may have been restarted,
            // and the restarted one renders this line itself.
            if abandoned() {
                bail!("the batch that started this worker has gone; not writing its output");
            }
            Ok(())
        })?;
        Ok((Status::Rendered, frames, audio_seconds))
    }
}

/// The frame count and audio length of `out` when it is a complete output made with `key`.
/// Outputs are renamed into place only when complete, so an existing file that loads is one.
fn complete(out: &Path, key: &str) -> Option<(usize, f64)> {
    if !out.is_file() {
        return None;
    }
    let rec = Recording::load(out).ok()?;
    let batch = rec.header().metadata.get("batch")?;
    if batch.get("key")?.as_str()? != key {
        return None;
    }
    let secs = batch.get("audio_seconds")?.as_f64()?;
    Some((rec.frames().len(), secs))
}

/// `facecast batch-worker`: reads the [`Settings`] line, answers `{"ready": true}` (or
/// `{"ready": false, "error": ...}`), then renders one [`Job`] per input line, answering each
/// with its [`Outcome`]. Ends at the end of its input.
pub fn run_process() -> Result<()> {
    // The batch starts workers in a process group of their own, so a terminal's Ctrl-C does
    // not reach them; a signal sent to this process anyway (a `kill` of every facecast) is
    // ignored as well: the batch decides, lets the line in flight finish, then closes the input.
    let _ = ctrlc::set_handler(|| {});
    let parent = std::os::unix::process::parent_id();
    // The batch sends a job only when this worker is idle and closes the input only then, so
    // the input ending while a line is in flight means the batch died (the kernel closes its
    // end at once): a thread reads the input to see that.
    let gone = Arc::new(AtomicBool::new(false));
    let (tx, input) = std::sync::mpsc::channel::<String>();
    {
        let gone = gone.clone();
        std::thread::spawn(move || {
            for line in std::io::stdin().lock().lines() {
                let Ok(line) = line else { break };
                if tx.send(line).is_err() {
                    break;
                }
            }
            gone.store(true, Ordering::Release);
        });
    }
    let mut out = std::io::stdout().lock();
    let first = input.recv().context("no settings on stdin")?;
    let settings: Settings = serde_json::from_str(&first).context("batch-worker settings")?;
    let abandoned = Box::new(move || {
        gone.load(Ordering::Acquire) || std::os::unix::process::parent_id() != parent
    });
    let mut worker = match Worker::new(settings, abandoned) {
        Ok(w) => {
            writeln!(out, "{}", json!({"ready": true}))?;
            out.flush()?;
            w
        }
        Err(e) => {
            writeln!(
                out,
                "{}",
                json!({"ready": false, "error": format!("{e:#}")})
            )?;
            out.flush()?;
            return Ok(());
        }
    };
    for line in input {
        let job: Job = serde_json::from_str(&line).context("batch-worker job")?;
        let o = worker.run(&job);
        writeln!(out, "{}", serde_json::to_string(&o)?)?;
        out.flush()?;
    }
    Ok(())
}
