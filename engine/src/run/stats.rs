//! What a run reports: latency, real-time factor, adaptations, input repairs, memory.

use std::io::Write as _;
use std::time::{Duration, Instant};

use crate::plan::WindowPlan;
use crate::sink::SendReport;
use crate::source::InputStats;

/// Something the engine did to keep up.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Adaptation {
    /// Frames committed when it happened.
    pub at_frame: u64,
    /// What it did, e.g. `hop 4 → 8 frames` or the model's own description.
    pub action: String,
}

/// Everything the user (and the benchmarks) want to know about a run.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct StreamStats {
    /// Seconds of audio the source delivered.
    pub audio_s: f64,
    /// Wall-clock seconds of the run.
    pub wall_s: f64,
    /// Seconds the worker spent in the models.
    pub compute_s: f64,
    /// compute_s / audio_s.
    pub real_time_factor: f64,
    /// Frames committed.
    pub frames: u64,
    /// Windows the models ran.
    pub windows: u64,
    /// Median latency, ms: from the arrival of the audio at a frame's end to its first OSC
    /// datagram leaving (absent without an OSC sender or arrival times).
    pub latency_ms_p50: Option<f64>,
    /// 95th percentile of the same latency, ms.
    pub latency_ms_p95: Option<f64>,
    /// Largest latency, ms.
    pub latency_ms_max: Option<f64>,
    /// From the start of the stream (its first frame's sound) to that frame's first OSC
    /// datagram leaving, ms (absent without an OSC sender or in a run not in real time).
    pub first_frame_ms: Option<f64>,
    /// What the engine did to keep up, in order.
    pub adaptations: Vec<Adaptation>,
    /// The window geometry at the end (adaptation may have lengthened the hop).
    pub final_plan: Option<WindowPlan>,
    /// Input samples the ring had no room for (replaced by silence to keep time).
    pub dropped_audio_samples: u64,
    /// Model-rate samples skipped because the engine fell too far behind real time.
    pub skipped_audio_samples: u64,
    /// Seconds of silence put in for input samples the ring dropped.
    pub silence_filled_s: f64,
    /// Seconds of input discarded because the device delivered them faster than real time.
    pub ahead_discarded_s: f64,
    /// Seconds of audio lost in all (filled with silence, discarded ahead of real time,
    /// skipped to catch up): the frames for them carry silence or were never made.
    pub lost_audio_s: f64,
    /// NaN/inf/subnormal samples replaced by silence.
    pub repaired_samples: u64,
    /// Samples clipped to ±1.
    pub clipped_samples: u64,
    /// Largest difference between a context frame as sent and as a model returned it (the
    /// sent value is kept).
    pub max_context_deviation: f32,
    /// What the OSC sender reports (frames sent, dropped, send errors), when there was one.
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

pub(crate) fn percentile(sorted: &[f64], p: f64) -> Option<f64> {
    if sorted.is_empty() {
        return None;
    }
    let i = ((sorted.len() - 1) as f64 * p).round() as usize;
    Some(sorted[i])
}

/// Fills the latency figures from the sender's per-frame measurements (ready → datagram left).
pub fn add_send_report(stats: &mut StreamStats, report: SendReport) {
    let mut l: Vec<f64> = report.latencies_s.iter().map(|s| s * 1e3).collect();
    l.sort_by(f64::total_cmp);
    stats.latency_ms_p50 = percentile(&l, 0.5);
    stats.latency_ms_p95 = percentile(&l, 0.95);
    stats.latency_ms_max = l.last().copied();
    stats.first_frame_ms = report.first_frame_s.map(|s| s * 1e3);
    stats.osc = Some(report);
}

/// The system's load averages over 1, 5 and 15 minutes as `/proc/loadavg` gives them (Linux;
/// `None` elsewhere): benchmarks print them so a busy run can be told from a quiet one.
pub fn load_average() -> Option<String> {
    let s = std::fs::read_to_string("/proc/loadavg").ok()?;
    Some(s.split_whitespace().take(3).collect::<Vec<_>>().join(" "))
}

/// The live status line (stderr, one line rewritten in place). Audio lost so far (dropped by a
/// full ring, discarded ahead of real time, skipped to catch up) is shown when there is any.
pub(crate) fn print_status(
    frames: u64,
    t0: Instant,
    compute: Duration,
    input: &InputStats,
    skipped_s: f64,
    lags: &[f64],
) {
    let audio = input.audio_s;
    let tail = &lags[lags.len().saturating_sub(60)..];
    let mut t: Vec<f64> = tail.to_vec();
    t.sort_by(f64::total_cmp);
    let p50 = percentile(&t, 0.5)
        .map(|v| format!("{:.0} ms", v * 1e3))
        .unwrap_or_else(|| "–".into());
    let lost = input.lost_s() + skipped_s;
    let _ = write!(
        std::io::stderr(),
        "\r{:7.1} s  frames {frames:6}  latency {p50:>7}  rtf {:.2}  wall {:.1} s{}   ",
        audio,
        if audio > 0.0 {
            compute.as_secs_f64() / audio
        } else {
            0.0
        },
        t0.elapsed().as_secs_f64(),
        if lost > 0.0 {
            format!("  LOST {lost:.1} s of audio")
        } else {
            String::new()
        }
    );
}
