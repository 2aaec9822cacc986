//! Where audio comes from: every front door hands the [run loop](crate::run) a [`Source`].
//!
//! - [`file`]: a file, as fast as possible or paced as a device would deliver it;
//! - [`ring`]: a lock-free ring filled by a capture callback (a device, behind the `live`
//!   feature, or a file's feeder thread);
//! - [`host`]: the plugin's ring: audio and transport messages from a host's `process`.
//!
//! A source resamples to the model clock ([`facecast_protocol::clock`]) and says where each
//! frame it is asked about lies for the receiver (its index, time and OSC time tag).

pub mod capture;
pub mod file;
pub mod host;
pub mod ring;

use std::time::{Instant, SystemTime};

use crate::Result;

/// What a source had to say.
#[derive(Debug, Clone, PartialEq)]
pub enum Event {
    /// Model-rate samples were appended to the buffer. `arrival` says when the last of them
    /// reached the source, in real time (for latency and catch-up).
    Audio {
        /// When the audio arrived (absent for a file read as fast as possible, an offline render).
        arrival: Option<Arrival>,
    },
    /// Model-rate samples that were dropped to catch up with real time: the stream's timeline
    /// moves on by that much without frames.
    Skipped(u64),
    /// A new animation stream starts here (transport start or jump): frames still owed for
    /// earlier audio are dropped, never sent after it.
    Restart,
    /// The stream so far ends here (transport stop): the frames still owed are sent.
    End,
    /// Nothing yet; the source waited a few milliseconds.
    Idle,
    /// The input is over: the frames still owed are sent and the loop ends.
    Finished,
    /// The input failed (e.g. the device disappeared): the frames still owed are sent, and the
    /// loop ends, reporting this.
    Failed(String),
}

/// When audio reached a source.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Arrival {
    /// Model-rate samples since the last restart, up to the end of this audio, as the input
    /// clock counts them.
    pub through: u64,
    /// When they arrived.
    pub at: Instant,
}

/// Where an animation stream (a segment between restarts) lies on the receiver's timeline.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Segment {
    /// The source's own position (its native rate) of the segment's first sample.
    pub start: u64,
    /// Timeline seconds of that sample (0 for a file, the host's position for a playing DAW).
    pub time0: f64,
    /// Frame index the segment starts at (its time on the 30 fps grid).
    pub index0: u64,
}

/// A frame as the receiver sees it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Placement {
    /// Frame index on the receiver's timeline.
    pub index: u64,
    /// Timeline seconds.
    pub time: f64,
    /// The OSC time tag: when the frame's sound is heard.
    pub stamp: SystemTime,
}

impl Placement {
    /// Frame `k` of a stream whose first sample happened at `wall_start` (a file, a device):
    /// index k at k/FPS seconds, tagged with when its audio happened.
    pub fn on_wall_clock(wall_start: SystemTime, k: u64) -> Self {
        let time = facecast_protocol::clock::frame_time(k);
        Self {
            index: k,
            time,
            stamp: wall_start + std::time::Duration::from_secs_f64(time),
        }
    }
}

/// Input figures for the run's statistics.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct InputStats {
    /// Seconds of audio received.
    pub audio_s: f64,
    /// Samples the input had no room for (replaced by silence to keep time).
    pub dropped: u64,
    /// NaN/inf/subnormal samples replaced by silence.
    pub repaired: u64,
    /// Samples clipped to ±1.
    pub clipped: u64,
    /// Seconds of silence put in for samples the input dropped (so later frames keep time).
    pub silence_s: f64,
    /// Seconds of input discarded because a device delivered them faster than real time.
    pub ahead_discarded_s: f64,
}

impl InputStats {
    /// Seconds of input lost: filled with silence or discarded.
    pub fn lost_s(&self) -> f64 {
        self.silence_s + self.ahead_discarded_s
    }
}

/// An input of the run loop. Not used from a real-time thread: a source may allocate and wait
/// (a few milliseconds at most in [`Source::next`]).
pub trait Source {
    /// Appends model-rate audio to `out` (or not) and says what happened.
    fn next(&mut self, out: &mut Vec<f32>) -> Result<Event>;

    /// Audio already received but still inside the source (a resampler's delay line), appended
    /// to `out` when the loop ends.
    fn close(&mut self, _out: &mut Vec<f32>) -> Result<()> {
        Ok(())
    }

    /// Whether the audio arrives in real time (a device, a paced file, a playing host), so that
    /// falling behind matters.
    fn real_time(&self) -> bool;

    /// Seconds of audio received that [`Source::next`] has not handed out yet.
    fn backlog_s(&self) -> f64 {
        0.0
    }

    /// Drops the audio waiting (it comes back as [`Event::Skipped`], in order with everything
    /// else); returns the model-rate samples dropped.
    fn skip_backlog(&mut self) -> u64 {
        0
    }

    /// The segment that starts `offset` model-rate samples after the last restart.
    fn segment(&self, offset: u64) -> Segment {
        let _ = offset;
        Segment {
            start: 0,
            time0: 0.0,
            index0: 0,
        }
    }

    /// Frame `k` of segment `seg` as the receiver should see it.
    fn place(&self, seg: &Segment, k: u64) -> Placement;

    /// What the input saw so far.
    fn stats(&self) -> InputStats;
}

impl<T: Source + ?Sized> Source for Box<T> {
    fn next(&mut self, out: &mut Vec<f32>) -> Result<Event> {
        (**self).next(out)
    }
    fn close(&mut self, out: &mut Vec<f32>) -> Result<()> {
        (**self).close(out)
    }
    fn real_time(&self) -> bool {
        (**self).real_time()
    }
    fn backlog_s(&self) -> f64 {
        (**self).backlog_s()
    }
    fn skip_backlog(&mut self) -> u64 {
        (**self).skip_backlog()
    }
    fn segment(&self, offset: u64) -> Segment {
        (**self).segment(offset)
    }
    fn place(&self, seg: &Segment, k: u64) -> Placement {
        (**self).place(seg, k)
    }
    fn stats(&self) -> InputStats {
        (**self).stats()
    }
}
