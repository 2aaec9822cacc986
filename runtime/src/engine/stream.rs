//! The engine's worker loop: audio from a ring (live device, or a file fed at real-time pace) or from
//! memory (a file as fast as possible) → 16 kHz → chunk scheduler → sinks, with latency measurement,
//! adaptation when compute falls behind, and a live status line.

use std::io::Write as _;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant, SystemTime};

use super::plan::{WindowPlan, FPS, SAMPLE_RATE};
use super::scheduler::{Committed, Scheduler, WindowModel};
use crate::audio::live::{LiveCounters, LiveInput};
use crate::audio::StreamResampler;
use crate::sink::{OscSender, Recorder, SendReport};
use crate::{Error, Result};

/// How a file is fed to the engine.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Pacing {
    /// As a device would deliver it: blocks at the audio's own pace (latency is meaningful).
    RealTime,
    /// All at once; measures throughput.
    AsFastAsPossible,
}

/// Where audio comes from.
pub enum Source {
    /// Mono samples at `rate` Hz.
    File {
        samples: Vec<f32>,
        rate: u32,
        pacing: Pacing,
    },
    Live(LiveInput),
}

#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// Adapt (fewer steps, then longer hops) when the engine falls behind real time.
    pub adapt: bool,
    /// Longest hop adaptation may reach, in frames.
    pub max_hop: usize,
    /// Print a one-line status to stderr twice a second.
    pub status_line: bool,
}

impl Default for StreamOptions {
    fn default() -> Self {
        Self {
            adapt: true,
            max_hop: 32,
            status_line: false,
        }
    }
}

/// Something the engine did to keep up.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Adaptation {
    /// Frames committed when it happened.
    pub at_frame: u64,
    pub action: String,
}

/// Everything the user (and the benchmarks) want to know about a run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StreamStats {
    pub audio_s: f64,
    pub wall_s: f64,
    /// Seconds the worker spent in the models.
    pub compute_s: f64,
    /// compute_s / audio_s.
    pub real_time_factor: f64,
    pub frames: u64,
    pub windows: u64,
    pub latency_ms_p50: Option<f64>,
    pub latency_ms_p95: Option<f64>,
    pub latency_ms_max: Option<f64>,
    pub adaptations: Vec<Adaptation>,
    pub final_plan: Option<WindowPlan>,
    /// Input samples the ring had no room for (replaced by silence to keep time).
    pub dropped_audio_samples: u64,
    /// NaN/inf/subnormal samples replaced by silence, and samples clipped to ±1.
    pub repaired_samples: u64,
    pub clipped_samples: u64,
    pub max_context_deviation: f32,
    pub osc: Option<SendReport>,
    /// Why the stream ended early (device lost, ...), if it did. Frames before it were kept.
    pub stopped_by: Option<String>,
    /// Resident memory (kB, Linux) against seconds of audio processed, once a minute of audio.
    pub rss_kb: Vec<(f64, u64)>,
}

/// Resident set size of this process in kB (Linux `/proc`); `None` elsewhere.
pub fn rss_kb() -> Option<u64> {
    let s = std::fs::read_to_string("/proc/self/status").ok()?;
    let line = s.lines().find(|l| l.starts_with("VmRSS:"))?;
    line.split_whitespace().nth(1)?.parse().ok()
}

fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    Some(sorted[i])
}

/// Feeds a file into a ring at real-time pace, in device-like blocks.
fn spawn_feeder(
    samples: Vec<f32>,
    rate: u32,
    mut producer: rtrb::Producer<f32>,
    counters: Arc<LiveCounters>,
    done: Arc<AtomicBool>,
) -> std::thread::JoinHandle<()> {
    std::thread::spawn(move || {
        let block = 256usize;
        let start = Instant::now();
        for (i, chunk) in samples.chunks(block).enumerate() {
            // Deliver block i when its last sample has "happened", as a capture device does.
            let due = Duration::from_secs_f64(((i + 1) * block) as f64 / rate as f64);
            if let Some(wait) = due.checked_sub(start.elapsed()) {
                std::thread::sleep(wait);
            }
            crate::audio::live::push_block(
                chunk,
                1,
                crate::audio::ChannelSelect::Downmix,
                &mut producer,
                &counters,
            );
        }
        done.store(true, Ordering::Release);
    })
}

/// Runs a stream to its end (or until `stop` is set) and reports.
pub fn run<M: WindowModel>(
    scheduler: &mut Scheduler<M>,
    source: Source,
    osc: Option<&mut OscSender>,
    recorder: Option<&mut Recorder>,
    opts: &StreamOptions,
    stop: &AtomicBool,
) -> Result<StreamStats> {
    run_with_hook(scheduler, source, osc, recorder, opts, stop, &mut Ok)
}

/// [`run`] with `hook` applied to every committed frame before the sinks (the rig adapters:
/// FLAME fit, retargeting, blinks, smoothing). A hook error stops nothing already sent; it is
/// returned at the end like a recorder error.
pub fn run_with_hook<M: WindowModel>(
    scheduler: &mut Scheduler<M>,
    source: Source,
    mut osc: Option<&mut OscSender>,
    mut recorder: Option<&mut Recorder>,
    opts: &StreamOptions,
    stop: &AtomicBool,
    hook: &mut dyn FnMut(facecast_protocol::Frame) -> Result<facecast_protocol::Frame>,
) -> Result<StreamStats> {
    let t_start = Instant::now();
    let wall_start = SystemTime::now();
    let mut stats = StreamStats::default();
    let mut compute = Duration::ZERO;
    let mut lags: Vec<f64> = Vec::new();
    let mut window_of_last = u64::MAX;
    let mut windows = 0u64;
    let mut errors: Option<Error> = None;

    // Every committed frame goes to every sink; the time tag is when its audio happened.
    let mut deliver = |c: Committed,
                       osc: &mut Option<&mut OscSender>,
                       recorder: &mut Option<&mut Recorder>,
                       lags: &mut Vec<f64>| {
        let stamp = wall_start + Duration::from_secs_f64(c.frame.time());
        if let Some(ready) = c.audio_ready {
            lags.push(ready.elapsed().as_secs_f64());
        }
        let new_chunk = c.window_index != window_of_last;
        if new_chunk {
            window_of_last = c.window_index;
            windows += 1;
        }
        let frame = match hook(c.frame) {
            Ok(f) => f,
            Err(e) => {
                errors.get_or_insert(e);
                return;
            }
        };
        if let Some(r) = recorder.as_deref_mut() {
            if new_chunk {
                r.mark_chunk_start(frame.index());
            }
            if let Err(e) = r.push(frame.clone()) {
                errors.get_or_insert(e);
            }
        }
        if let Some(o) = osc.as_deref_mut() {
            o.send(frame, stamp, c.audio_ready);
        }
    };

    match source {
        Source::File {
            samples,
            rate,
            pacing: Pacing::AsFastAsPossible,
        } => {
            let x = crate::audio::resample_offline(&samples, rate, SAMPLE_RATE)?;
            let t = Instant::now();
            // Whole seconds at a time, as a long file would be read.
            for (i, chunk) in x.chunks(SAMPLE_RATE as usize).enumerate() {
                if i % 60 == 0 {
                    if let Some(kb) = rss_kb() {
                        stats.rss_kb.push((i as f64, kb));
                    }
                }
                if stop.load(Ordering::Acquire) {
                    stats.stopped_by = Some("stopped by the user".into());
                    break;
                }
                scheduler.push_audio(chunk, &mut |c| {
                    deliver(c, &mut osc, &mut recorder, &mut lags)
                })?;
            }
            scheduler.flush(&mut |c| deliver(c, &mut osc, &mut recorder, &mut lags))?;
            compute += t.elapsed();
            stats.audio_s = x.len() as f64 / SAMPLE_RATE as f64;
            lags.clear(); // latency is meaningless without pacing
        }
        source => {
            let (mut consumer, rate, counters, done, feeder, live) = match source {
                Source::File { samples, rate, .. } => {
                    let (p, c) = rtrb::RingBuffer::<f32>::new((rate as usize) * 4);
                    let counters = Arc::new(LiveCounters::default());
                    let done = Arc::new(AtomicBool::new(false));
                    let h = spawn_feeder(samples, rate, p, counters.clone(), done.clone());
                    (c, rate, counters, Some(done), Some(h), None)
                }
                Source::Live(live) => {
                    // The device stream stays alive (owned here) while we read its ring.
                    let LiveInput {
                        stream,
                        consumer,
                        sample_rate,
                        counters,
                        failure,
                        ..
                    } = live;
                    (
                        consumer,
                        sample_rate,
                        counters,
                        None,
                        None,
                        Some((stream, failure)),
                    )
                }
            };
            let mut resampler = StreamResampler::new(rate, SAMPLE_RATE)?;
            let mut raw = vec![0.0f32; rate as usize];
            let mut x16 = Vec::with_capacity(SAMPLE_RATE as usize);
            let mut raw_total = 0u64;
            let mut dropped_seen = 0u64;
            let mut last_status = Instant::now();
            let mut lag_window: Vec<f64> = Vec::new();
            let mut next_rss = 0.0f64;
            loop {
                let finished = done.as_ref().is_some_and(|d| d.load(Ordering::Acquire));
                let lost = counters.lost.load(Ordering::Acquire);
                let n = consumer.slots().min(raw.len());
                // Keep time: audio the ring had to drop comes back as silence of the same length.
                let dropped = counters.dropped.load(Ordering::Relaxed);
                let gap = (dropped - dropped_seen) as usize;
                dropped_seen = dropped;
                if n == 0 && gap == 0 {
                    if finished || lost || stop.load(Ordering::Acquire) {
                        if lost {
                            stats.stopped_by = Some(
                                live.as_ref()
                                    .and_then(|(_, f)| f.lock().ok().and_then(|f| f.clone()))
                                    .unwrap_or_else(|| "the input device disappeared".into()),
                            );
                        } else if !finished {
                            stats.stopped_by = Some("stopped by the user".into());
                        }
                        break;
                    }
                    std::thread::sleep(Duration::from_millis(2));
                    continue;
                }
                x16.clear();
                if gap > 0 {
                    let zeros = vec![0.0f32; gap];
                    resampler.push(&zeros, &mut x16)?;
                    raw_total += gap as u64;
                }
                if n > 0 {
                    let chunk = consumer
                        .read_chunk(n)
                        .map_err(|e| Error::InvalidInput(format!("audio ring: {e}")))?;
                    let (a, b) = chunk.as_slices();
                    raw[..a.len()].copy_from_slice(a);
                    raw[a.len()..a.len() + b.len()].copy_from_slice(b);
                    chunk.commit_all();
                    resampler.push(&raw[..n], &mut x16)?;
                    raw_total += n as u64;
                }
                let now = Instant::now();
                scheduler.note_arrival(raw_total * SAMPLE_RATE as u64 / rate as u64, now);
                let before = lags.len();
                let t = Instant::now();
                scheduler.push_audio(&x16, &mut |c| {
                    deliver(c, &mut osc, &mut recorder, &mut lags)
                })?;
                compute += t.elapsed();
                lag_window.extend_from_slice(&lags[before..]);

                if opts.adapt && lag_window.len() >= 30 {
                    let mut w = std::mem::take(&mut lag_window);
                    w.sort_by(f64::total_cmp);
                    let plan = scheduler.plan();
                    let budget = plan.buffering_s() + plan.hop as f64 / FPS as f64 + 0.25;
                    if w[w.len() / 2] > budget {
                        let at_frame = scheduler.emitted();
                        if let Some(what) = scheduler.model_mut().reduce_cost() {
                            stats.adaptations.push(Adaptation {
                                at_frame,
                                action: what,
                            });
                        } else if plan.hop * 2 <= opts.max_hop {
                            let m = scheduler.model_mut().frame_multiple();
                            let next =
                                WindowPlan::new(plan.context, plan.hop * 2, plan.lookahead, m)?;
                            scheduler.set_plan(next)?;
                            stats.adaptations.push(Adaptation {
                                at_frame,
                                action: format!("hop {} → {} frames", plan.hop, next.hop),
                            });
                        }
                    }
                }
                let audio_s = raw_total as f64 / rate as f64;
                if audio_s >= next_rss {
                    next_rss += 60.0;
                    if let Some(kb) = rss_kb() {
                        stats.rss_kb.push((audio_s, kb));
                    }
                }
                if opts.status_line && last_status.elapsed() > Duration::from_millis(500) {
                    last_status = Instant::now();
                    print_status(
                        scheduler.emitted(),
                        t_start,
                        compute,
                        raw_total,
                        rate,
                        &lags,
                        &counters,
                    );
                }
            }
            // End of stream: drain the resampler, pad the last window, commit everything.
            x16.clear();
            resampler.flush(&mut x16)?;
            let t = Instant::now();
            scheduler.push_audio(&x16, &mut |c| {
                deliver(c, &mut osc, &mut recorder, &mut lags)
            })?;
            scheduler.flush(&mut |c| deliver(c, &mut osc, &mut recorder, &mut lags))?;
            compute += t.elapsed();
            if let Some(h) = feeder {
                let _ = h.join();
            }
            stats.audio_s = raw_total as f64 / rate as f64;
            stats.dropped_audio_samples = counters.dropped.load(Ordering::Relaxed);
            stats.repaired_samples = counters.non_finite.load(Ordering::Relaxed);
            stats.clipped_samples = counters.clipped.load(Ordering::Relaxed);
            if opts.status_line {
                eprintln!();
            }
            drop(live);
        }
    }
    if let Some(e) = errors {
        return Err(e);
    }
    stats.wall_s = t_start.elapsed().as_secs_f64();
    stats.compute_s = compute.as_secs_f64();
    stats.real_time_factor = if stats.audio_s > 0.0 {
        stats.compute_s / stats.audio_s
    } else {
        0.0
    };
    stats.frames = scheduler.emitted();
    stats.windows = windows;
    stats.final_plan = Some(scheduler.plan());
    stats.max_context_deviation = scheduler.max_context_deviation();
    Ok(stats)
}

/// Fills the latency figures from the sender's per-frame measurements (ready → datagram left).
pub fn add_send_report(stats: &mut StreamStats, report: SendReport) {
    let mut l: Vec<f64> = report.latencies_s.iter().map(|s| s * 1e3).collect();
    l.sort_by(f64::total_cmp);
    stats.latency_ms_p50 = percentile(&l, 0.5);
    stats.latency_ms_p95 = percentile(&l, 0.95);
    stats.latency_ms_max = l.last().copied();
    stats.osc = Some(report);
}

fn print_status(
    frames: u64,
    t0: Instant,
    compute: Duration,
    raw: u64,
    rate: u32,
    lags: &[f64],
    counters: &LiveCounters,
) {
    let audio = raw as f64 / rate as f64;
    let tail = &lags[lags.len().saturating_sub(60)..];
    let mut t: Vec<f64> = tail.to_vec();
    t.sort_by(f64::total_cmp);
    let p50 = percentile(&t, 0.5)
        .map(|v| format!("{:.0} ms", v * 1e3))
        .unwrap_or_else(|| "–".into());
    let _ =
        write!(
        std::io::stderr(),
        "\r{:7.1} s  frames {frames:6}  latency {p50:>7}  rtf {:.2}  dropped {}  wall {:.1} s   ",
        audio,
        if audio > 0.0 { compute.as_secs_f64() / audio } else { 0.0 },
        counters.dropped.load(Ordering::Relaxed),
        t0.elapsed().as_secs_f64()
    );
}
