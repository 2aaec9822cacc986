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
    /// Frames the OS refused to send, or that a receiver's host answered with "port
    /// unreachable" (nothing listens there): the sender's figure, for the window.
    pub frames_failed: AtomicU64,
    /// 16 kHz samples skipped in real time when the engine fell more than a few seconds behind.
    pub skipped_samples: AtomicU64,
    /// What the engine did to keep up (fewer steps, longer hops), counted.
    pub adaptations: AtomicU64,
    /// The latency `process` applies and reports now (samples), for the time tags.
    pub latency: AtomicU32,
    /// The host's sample rate of the running activation (Hz, rounded; 0 before the first), to
    /// show the latency in milliseconds.
    pub sample_rate: AtomicU32,
    /// The engine's real-time factor over the last second or so of audio (compute time / audio
    /// time; below 1 keeps up), as `f32` bits; NaN when no audio came lately. See
    /// [`Shared::real_time_factor`].
    real_time_factor: AtomicU32,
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

    /// The engine's recent real-time factor, `None` before any audio or when none came lately.
    pub fn real_time_factor(&self) -> Option<f32> {
        let f = f32::from_bits(self.real_time_factor.load(Ordering::Relaxed));
        // 0 bits (the default) is "not measured yet" too: a real factor is never exactly 0.
        (f.is_finite() && f > 0.0).then_some(f)
    }

    pub(crate) fn set_real_time_factor(&self, f: Option<f32>) {
        let bits = f.unwrap_or(f32::NAN).to_bits();
        self.real_time_factor.store(bits, Ordering::Relaxed);
    }
}
