//! `facecast batch LIST -o OUT`: renders a whole list of speech files (a folder, a glob or a
//! manifest) on every core, skips lines whose output is already complete for the same audio,
//! model and settings, never lets one bad line stop the others, and keeps a report.
//! docs/BATCH.md is the user's guide (sharding on Slurm and Kubernetes included).

mod list;
mod worker;

use std::collections::VecDeque;
use std::io::{BufRead, BufReader, IsTerminal, Write};
use std::os::unix::process::CommandExt;
use std::path::{Path, PathBuf};
use std::process::{Child, ChildStdin, ChildStdout, Command, Stdio};
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::{mpsc, Arc, Mutex};
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::{Args, ValueEnum};
use facecast_engine::audio::ChannelSelect;
use facecast_model::synth::Bundle;
use sha2::{Digest, Sha256};

use crate::model_args::{ModelArgs, Precision};
use crate::output;
use crate::render::WindowArgs;
pub use list::Format;
use worker::{Job, Outcome, Settings, Status, Worker};

pub use worker::run_process as run_worker;

#[derive(Args, Debug)]
pub struct BatchArgs {
    /// What to render: a folder (its audio files, recursively), a glob in quotes
    /// (`'voice/**/*.wav'`), or a manifest `.csv` / `.json` (columns audio, output, seed,
    /// identity or style, guidance, steps; others such as text are copied into the output).
    pub list: String,
    /// Output folder (made if missing); each line's output is named below it.
    #[arg(long, short)]
    pub out: PathBuf,
    /// The report, `.csv` or `.json`: one row per line (line, output, audio, status, frames,
    /// audio_seconds, seconds, error). Default: OUT/batch-report.csv, or
    /// OUT/batch-report-I-of-N.csv with --shard.
    #[arg(long)]
    pub report: Option<PathBuf>,
    /// Format of the outputs whose name does not end in .json or .csv.
    #[arg(long, value_enum, default_value_t = Format::Json)]
    pub format: Format,
    /// Lines rendered at once, each by a worker with its own model. Default: one per core.
    #[arg(long)]
    pub workers: Option<usize>,
    /// Threads each worker's model runs on. Default: the cores divided among the workers.
    #[arg(long)]
    pub threads: Option<usize>,
    /// Workers as child processes (a crash or an out-of-memory kill costs one line) or as
    /// threads of this process.
    #[arg(long, value_enum, default_value_t = WorkerKind::Process)]
    pub worker_kind: WorkerKind,
    /// Render only shard I of N (I from 0 to N-1): a line belongs to the shard its output
    /// name hashes to, so every task of a job array given the same list renders its own
    /// lines, whatever the others do.
    #[arg(long, value_parser = parse_shard)]
    pub shard: Option<Shard>,
    /// Render every line, even those whose output is already complete.
    #[arg(long)]
    pub force: bool,
    /// Input channel: `mix` or a channel number from 0.
    #[arg(long, default_value = "mix")]
    pub channel: String,
    #[command(flatten)]
    pub windows: WindowArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq, ValueEnum)]
pub enum WorkerKind {
    Process,
    Thread,
}

#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub struct Shard {
    pub index: u64,
    pub count: u64,
}

fn parse_shard(s: &str) -> std::result::Result<Shard, String> {
    let (i, n) = s
        .split_once('/')
        .ok_or_else(|| format!("`{s}`: expected I/N, e.g. 0/3"))?;
    let index: u64 = i.trim().parse().map_err(|e| format!("`{s}`: I: {e}"))?;
    let count: u64 = n.trim().parse().map_err(|e| format!("`{s}`: N: {e}"))?;
    if count == 0 || index >= count {
        return Err(format!("`{s}`: need 0 ≤ I < N"));
    }
    Ok(Shard { index, count })
}

impl Shard {
    /// The shard of the line writing `output`: its name's SHA-256 modulo N. It depends on
    /// that line alone, so lines added or removed elsewhere in the list never move it.
    fn of(output: &str, count: u64) -> u64 {
        let d = Sha256::digest(output.as_bytes());
        let mut first = [0u8; 8];
        first.copy_from_slice(&d[..8]);
        u64::from_be_bytes(first) % count
    }
}

/// One report row.
#[derive(Debug, Clone, serde::Serialize)]
struct Row {
    line: usize,
    output: String,
    audio: String,
    status: Status,
    frames: Option<usize>,
    audio_seconds: Option<f64>,
    seconds: Option<f64>,
    error: Option<String>,
}

fn write_report(path: &Path, rows: &[Row], list: &str, shard: Option<Shard>) -> Result<()> {
    let file = output::create("--report", path)?;
    if output::is_csv(path) {
        output::write_with(file, |f| {
            let mut w = csv::Writer::from_writer(&mut *f);
            w.write_record([
                "line",
                "output",
                "audio",
                "status",
                "frames",
                "audio_seconds",
                "seconds",
                "error",
            ])?;
            for r in rows {
                let line = r.line.to_string();
                let seconds = |v: Option<f64>| v.map(|v| format!("{v:.3}")).unwrap_or_default();
                let frames = r.frames.map(|v| v.to_string()).unwrap_or_default();
                let (audio_seconds, wall) = (seconds(r.audio_seconds), seconds(r.seconds));
                let cells: [&str; 8] = [
                    &line,
                    &r.output,
                    &r.audio,
                    r.status.name(),
                    &frames,
                    &audio_seconds,
                    &wall,
                    r.error.as_deref().unwrap_or(""),
                ];
                w.write_record(cells)?;
            }
            w.flush()?;
            Ok(())
        })
    } else {
        let count = |s: Status| rows.iter().filter(|r| r.status == s).count();
        let v = serde_json::json!({
            "list": list,
            "shard": shard.map(|s| format!("{}/{}", s.index, s.count)),
            "rendered": count(Status::Rendered),
            "skipped": count(Status::Skipped),
            "failed": count(Status::Failed),
            "pending": count(Status::Pending),
            "lines": rows,
        });
        output::write_json(file, &v)
    }
}

/// A worker the batch drives: in this process, or a child `facecast batch-worker`.
enum Driver {
    Thread(Box<Worker>),
    Process {
        child: Child,
        stdin: ChildStdin,
        stdout: BufReader<ChildStdout>,
    },
}

impl Driver {
    fn start(kind: WorkerKind, settings: &Settings, threads: usize) -> Result<Driver> {
        match kind {
            WorkerKind::Thread => Ok(Driver::Thread(Box::new(Worker::new(
                settings.clone(),
                Box::new(|| false),
            )?))),
            WorkerKind::Process => {
                let exe = std::env::current_exe().context("finding the facecast binary")?;
                // A group of its own: a terminal's Ctrl-C (sent to the foreground group) reaches
                // only the batch, which stops the workers by closing their input once their
                // line is done. In the batch's group, a worker still starting up would be
                // killed by it before it could ignore it.
                let mut child = Command::new(exe)
                    .process_group(0)
                    .arg("batch-worker")
                    .env("RAYON_NUM_THREADS", threads.to_string())
                    .stdin(Stdio::piped())
                    .stdout(Stdio::piped())
                    .stderr(Stdio::inherit())
                    .spawn()
                    .context("starting a worker process")?;
                let mut stdin = child.stdin.take().context("worker stdin")?;
                let mut stdout = BufReader::new(child.stdout.take().context("worker stdout")?);
                writeln!(stdin, "{}", serde_json::to_string(settings)?)?;
                stdin.flush()?;
                let mut answer = String::new();
                stdout.read_line(&mut answer)?;
                let v: serde_json::Value = serde_json::from_str(&answer).unwrap_or_default();
                if v.get("ready").and_then(|r| r.as_bool()) != Some(true) {
                    let _ = child.wait();
                    bail!(
                        "{}",
                        v.get("error")
                            .and_then(|e| e.as_str())
                            .unwrap_or("the worker process ended before loading the model")
                    );
                }
                Ok(Driver::Process {
                    child,
                    stdin,
                    stdout,
                })
            }
        }
    }

    /// Renders `job`. Errors only when a worker process is lost (the line then failed).
    fn run(&mut self, job: &Job) -> Result<Outcome> {
        match self {
            Driver::Thread(w) => Ok(w.run(job)),
            Driver::Process {
                child,
                stdin,
                stdout,
            } => {
                let mut answer = String::new();
                let sent = writeln!(stdin, "{}", serde_json::to_string(job)?)
                    .and_then(|()| stdin.flush())
                    .and_then(|()| stdout.read_line(&mut answer));
                match sent {
                    Ok(n) if n > 0 => serde_json::from_str(&answer).with_context(|| {
                        format!("the worker process answered `{}`", answer.trim())
                    }),
                    _ => {
                        let status = child.wait().map(|s| s.to_string()).unwrap_or_default();
                        bail!("the worker process ended ({status}) while rendering this line")
                    }
                }
            }
        }
    }

    /// Ends a worker process: its input closes, it returns.
    fn finish(self) {
        if let Driver::Process {
            mut child, stdin, ..
        } = self
        {
            drop(stdin);
            let _ = child.wait();
        }
    }
}

enum Event {
    Done(Outcome),
    /// A worker could not start (the model does not load): the batch's error.
    Fatal(String),
}

/// What the progress line shows.
struct Progress {
    start: Instant,
    total: usize,
    tty: bool,
    last_line: Instant,
}

impl Progress {
    fn show(&mut self, rows: &[Row], in_flight: usize, end: bool) {
        let count = |s: Status| rows.iter().filter(|r| r.status == s).count();
        let (rendered, skipped, failed) = (
            count(Status::Rendered),
            count(Status::Skipped),
            count(Status::Failed),
        );
        let done = rendered + skipped + failed;
        let hours: f64 = rows
            .iter()
            .filter(|r| r.status == Status::Rendered)
            .filter_map(|r| r.audio_seconds)
            .sum::<f64>()
            / 3600.0
            + 0.0; // An empty sum is -0.0, shown as "-0.000 h".
        let elapsed = self.start.elapsed().as_secs_f64();
        let eta = if done > 0 && done < self.total {
            let left = elapsed / done as f64 * (self.total - done) as f64;
            format!(", about {} left", duration(left))
        } else {
            String::new()
        };
        let text = format!(
            "batch: {done}/{} lines ({rendered} rendered, {skipped} skipped, {failed} failed, {in_flight} in flight), {hours:.3} h of audio in {}{eta}",
            self.total,
            duration(elapsed)
        );
        if self.tty {
            eprint!("\r\x1b[2K{text}");
            if end {
                eprintln!();
            }
        } else if end || self.last_line.elapsed() >= Duration::from_secs(30) {
            // Logs (a Slurm job's) get a line every 30 s, not a redraw per line.
            eprintln!("{text}");
            self.last_line = Instant::now();
        }
    }
}

fn duration(s: f64) -> String {
    let s = s.max(0.0).round() as u64;
    if s >= 3600 {
        format!("{}h{:02}m", s / 3600, s / 60 % 60)
    } else if s >= 60 {
        format!("{}m{:02}s", s / 60, s % 60)
    } else {
        format!("{s}s")
    }
}

pub fn run(a: BatchArgs) -> Result<()> {
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let workers = a.workers.unwrap_or(cores);
    if workers == 0 {
        bail!("--workers must be at least 1");
    }
    let threads = a.threads.unwrap_or((cores / workers).max(1));
    if threads == 0 {
        bail!("--threads must be at least 1");
    }
    if a.worker_kind == WorkerKind::Thread {
        // Before any model code runs: the models' thread pool is sized once, from this.
        std::env::set_var("RAYON_NUM_THREADS", threads.to_string());
    }
    let opts = a.windows.options()?;
    let _: ChannelSelect = a.channel.parse()?;
    let model = a.model.bundle_path()?;
    let bundle = Bundle::read(&model)?;
    let steps = a
        .model
        .steps
        .clone()
        .or(bundle.offline_steps.clone())
        .unwrap_or_else(|| "full".into());
    let settings = Settings {
        model_sha256: crate::digest::model_digest(&model)?,
        model,
        seed: a.model.seed,
        guidance: a.model.guidance.unwrap_or(bundle.guidance),
        identity: a.model.identity.unwrap_or(bundle.identity),
        steps,
        eta: a.model.eta,
        head: !a.model.no_head,
        head_gain: a.model.head_gain,
        bf16: a.model.precision == Precision::Bf16,
        window: opts.max_window,
        overlap: opts.overlap,
        channel: a.channel.clone(),
        force: a.force,
    };
    std::fs::create_dir_all(&a.out)
        .with_context(|| format!("-o {}: cannot make the folder", a.out.display()))?;
    let report = a.report.clone().unwrap_or_else(|| {
        a.out.join(match a.shard {
            Some(s) => format!("batch-report-{}-of-{}.csv", s.index, s.count),
            None => "batch-report.csv".into(),
        })
    });
    // The report must be writable before any work, and must not be the list.
    let list_file = Path::new(&a.list);
    output::check_distinct(&[("--report", &report)], &[("the list", list_file)])?;
    drop(output::create("--report", &report)?);

    let mut lines = list::read(&a.list, a.format)?;
    let total_listed = lines.len();
    if let Some(s) = a.shard {
        lines.retain(|l| Shard::of(&l.output, s.count) == s.index);
    }
    let mut rows = Vec::with_capacity(lines.len());
    let mut jobs = VecDeque::new();
    for l in lines {
        let out = a.out.join(&l.output);
        let mut error = l.error.clone();
        if error.is_none() {
            let inputs = [("the list", list_file), ("its audio", l.audio.as_path())];
            if let Err(e) =
                output::check_distinct(&[("output", &out), ("--report", &report)], &inputs)
            {
                error = Some(format!("{e:#}"));
            }
        }
        let failed = error.is_some();
        rows.push(Row {
            line: l.number,
            output: l.output.clone(),
            audio: l.audio_label.clone(),
            status: if failed {
                Status::Failed
            } else {
                Status::Pending
            },
            frames: None,
            audio_seconds: None,
            seconds: None,
            error,
        });
        if !failed {
            jobs.push_back(Job {
                line: l.number,
                audio: l.audio,
                audio_label: l.audio_label,
                csv: output::is_csv(&out),
                out,
                overrides: l.overrides,
                columns: l.columns,
            });
        }
    }
    let index_of: std::collections::HashMap<usize, usize> =
        rows.iter().enumerate().map(|(i, r)| (r.line, i)).collect();
    eprintln!(
        "batch: {} lines{} ({} listed), {} worker {}{} × {} thread{}",
        rows.len(),
        a.shard
            .map(|s| format!(" in shard {}/{}", s.index, s.count))
            .unwrap_or_default(),
        total_listed,
        workers.min(jobs.len().max(1)),
        match a.worker_kind {
            WorkerKind::Process => "process",
            WorkerKind::Thread => "thread",
        },
        if workers.min(jobs.len().max(1)) == 1 {
            ""
        } else {
            "es"
        },
        threads,
        if threads == 1 { "" } else { "s" }
    );

    let stop = Arc::new(AtomicBool::new(false));
    {
        let s = stop.clone();
        // Ctrl-C, SIGTERM (Slurm's scancel, Kubernetes) and SIGHUP: no new line starts, the
        // lines in flight finish and the report is written; a second one ends at once.
        let _ = ctrlc::set_handler(move || {
            if s.swap(true, Ordering::AcqRel) {
                std::process::exit(130);
            }
            eprintln!("\nbatch: stopping after the lines in flight (again to quit now)");
        });
    }

    let n_drivers = workers.min(jobs.len());
    let queue = Arc::new(Mutex::new(jobs));
    let (tx, rx) = mpsc::channel::<Event>();
    let in_flight = Arc::new(std::sync::atomic::AtomicUsize::new(0));
    let mut handles = Vec::new();
    for _ in 0..n_drivers {
        let (queue, tx, stop, settings) =
            (queue.clone(), tx.clone(), stop.clone(), settings.clone());
        let kind = a.worker_kind;
        let in_flight = in_flight.clone();
        handles.push(std::thread::spawn(move || {
            let mut driver = match Driver::start(kind, &settings, threads) {
                Ok(d) => d,
                Err(e) => {
                    let _ = tx.send(Event::Fatal(format!("{e:#}")));
                    return;
                }
            };
            loop {
                if stop.load(Ordering::Acquire) {
                    break;
                }
                let Some(job) = queue.lock().map(|mut q| q.pop_front()).unwrap_or(None) else {
                    break;
                };
                in_flight.fetch_add(1, Ordering::AcqRel);
                let outcome = match driver.run(&job) {
                    Ok(o) => o,
                    Err(e) => {
                        // The worker process died (a crash, an out-of-memory kill): this
                        // line failed; the rest go on with a new worker.
                        let o = Outcome::failed(job.line, 0.0, format!("{e:#}"));
                        driver.finish();
                        match Driver::start(kind, &settings, threads) {
                            Ok(d) => driver = d,
                            Err(e) => {
                                in_flight.fetch_sub(1, Ordering::AcqRel);
                                let _ = tx.send(Event::Done(o));
                                let _ = tx.send(Event::Fatal(format!("{e:#}")));
                                return;
                            }
                        }
                        o
                    }
                };
                in_flight.fetch_sub(1, Ordering::AcqRel);
                if tx.send(Event::Done(outcome)).is_err() {
                    break;
                }
            }
            driver.finish();
        }));
    }
    drop(tx);

    let mut progress = Progress {
        start: Instant::now(),
        total: rows.len(),
        tty: std::io::stderr().is_terminal(),
        last_line: Instant::now(),
    };
    let mut fatal = None;
    let mut last_write = Instant::now();
    loop {
        match rx.recv_timeout(Duration::from_millis(500)) {
            Ok(Event::Done(o)) => {
                if let Some(&i) = index_of.get(&o.line) {
                    let r = &mut rows[i];
                    r.status = o.status;
                    r.frames = o.frames;
                    r.audio_seconds = o.audio_seconds;
                    r.seconds = Some(o.seconds);
                    r.error = o.error;
                }
            }
            Ok(Event::Fatal(e)) => {
                // The model does not load: no line can be rendered.
                stop.store(true, Ordering::Release);
                fatal.get_or_insert(e);
            }
            Err(mpsc::RecvTimeoutError::Timeout) => {}
            Err(mpsc::RecvTimeoutError::Disconnected) => break,
        }
        progress.show(&rows, in_flight.load(Ordering::Acquire), false);
        // Rewritten now and then, so even a SIGKILL leaves a recent report.
        if last_write.elapsed() >= Duration::from_secs(2) {
            write_report(&report, &rows, &a.list, a.shard)?;
            last_write = Instant::now();
        }
    }
    for h in handles {
        let _ = h.join();
    }
    progress.show(&rows, 0, true);
    write_report(&report, &rows, &a.list, a.shard)?;
    eprintln!("batch: report {}", report.display());
    if let Some(e) = fatal {
        bail!("{e}");
    }
    let failed = rows.iter().filter(|r| r.status == Status::Failed).count();
    let pending = rows.iter().filter(|r| r.status == Status::Pending).count();
    if stop.load(Ordering::Acquire) && pending > 0 {
        eprintln!(
            "batch: stopped; {pending} lines not started (run the same command again to go on)"
        );
        std::process::exit(130);
    }
    if failed > 0 {
        bail!(
            "{failed} of {} lines failed (see {})",
            rows.len(),
            report.display()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn shards_split_every_line_once() {
        assert_eq!(parse_shard("1/3"), Ok(Shard { index: 1, count: 3 }));
        assert!(parse_shard("3/3").is_err());
        assert!(parse_shard("0/0").is_err());
        assert!(parse_shard("1").is_err());
        let names: Vec<String> = (0..300).map(|i| format!("line_{i:04}.json")).collect();
        let mut sizes = [0usize; 3];
        for n in &names {
            let s = Shard::of(n, 3);
            sizes[s as usize] += 1;
            // Stable: the same name, the same shard, whatever else is listed.
            assert_eq!(Shard::of(n, 3), s);
            // The first 64 bits of the name's SHA-256 (16 hex digits) modulo N.
            let h = crate::digest::sha256_hex(n.as_bytes());
            assert_eq!(u64::from_str_radix(&h[..16], 16).unwrap() % 3, s);
        }
        assert_eq!(sizes.iter().sum::<usize>(), 300);
        assert!(sizes.iter().all(|&n| n > 70), "{sizes:?}");
    }

    #[test]
    fn durations_read_well() {
        assert_eq!(duration(5.2), "5s");
        assert_eq!(duration(125.0), "2m05s");
        assert_eq!(duration(7260.0), "2h01m");
    }
}
