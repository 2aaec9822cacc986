//! The counters and the state everyone can read without a lock (the messages from the audio
//! thread to the engine are the engine's [`facecast_engine::source::host::Control`]).

use std::sync::atomic::{AtomicBool, AtomicU32, AtomicU64, AtomicU8, Ordering};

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
