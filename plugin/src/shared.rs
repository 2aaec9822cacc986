//! What the audio thread tells the worker, and the counters everyone can read without a lock.

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};

/// A message from `process` to the worker, placed at a position of the mono stream (samples
/// handed over plus samples dropped), so the worker applies it between exactly the right samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Control {
    /// A new animation stream starts here (activation, reset, transport start or jump). `host_pos`
    /// is the host's timeline position of this sample when the transport plays and says.
    Restart {
        at: u64,
        playing: bool,
        host_pos: Option<i64>,
        wall_ns: u64,
    },
    /// The transport stopped: the stream so far ends here and its last frames are sent.
    End { at: u64 },
    /// Sample `at` reached the plugin at this wall-clock time (time tags follow the wall clock).
    Anchor { at: u64, wall_ns: u64 },
    /// The ring was full: `samples` samples from `at` were dropped; the worker puts silence in
    /// their place so the animation keeps time with the host.
    Gap { at: u64, samples: u64 },
}

impl Control {
    pub fn at(&self) -> u64 {
        match *self {
            Control::Restart { at, .. }
            | Control::End { at }
            | Control::Anchor { at, .. }
            | Control::Gap { at, .. } => at,
        }
    }
}

/// Where the engine is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
#[repr(u8)]
pub enum EngineState {
    /// Not activated.
    Idle = 0,
    Loading = 1,
    Running = 2,
    /// The model did not load (see the `error` text); audio still passes through.
    Failed = 3,
}

/// Shared between the plugin, its audio thread and its worker threads.
#[derive(Debug, Default)]
pub struct Shared {
    state: AtomicU8,
    /// Samples `process` could not hand over because the ring was full.
    pub dropped_samples: AtomicU64,
    /// Control messages lost because their ring was full (only when the worker is stuck).
    pub lost_controls: AtomicU64,
    /// Frames handed to the OSC sender.
    pub frames_sent: AtomicU64,
    /// 16 kHz samples skipped in real time when the engine fell more than a few seconds behind.
    pub skipped_samples: AtomicU64,
    /// The latency `process` applies and reports now (samples), for the time tags.
    pub latency: AtomicU32,
    /// Test hook: the ingest thread stops reading the ring while set (a stalled worker).
    pub pause_ingest: AtomicBool,
}

impl Shared {
    pub fn state(&self) -> EngineState {
        match self.state.load(Ordering::Acquire) {
            1 => EngineState::Loading,
            2 => EngineState::Running,
            3 => EngineState::Failed,
            _ => EngineState::Idle,
        }
    }

    pub(crate) fn set_state(&self, s: EngineState) {
        self.state.store(s as u8, Ordering::Release);
    }
}

/// Wall-clock nanoseconds since the Unix epoch (a vDSO read: no lock, no allocation).
pub fn wall_ns() -> u64 {
    std::time::SystemTime::now()
        .duration_since(std::time::UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}
