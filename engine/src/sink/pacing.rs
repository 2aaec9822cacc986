//! When each frame leaves: the sender's pacing rule, clock-free (times are nanoseconds on the
//! wall clock, given by the caller) so it is deterministic and tested with made-up arrivals.
//!
//! The engine commits frames in bursts, a whole hop at once (4 frames every 133 ms with the
//! balanced preset). Receivers that apply the latest value per tick (OscJack, extOSC, Unreal's
//! OSC plugin) then show one frame of each burst. Paced, frame k leaves at `stamp_k + D`:
//! its sound's time plus one delay D shared by all frames, so frames leave 1/30 s apart and
//! stay in step with the sound. D is the largest lateness (arrival − stamp) seen over the last
//! second plus a small margin: it rises at once when a frame would be late and falls when
//! the frames have come earlier for a while, by a quarter of the excess per frame, at least
//! 1 ms and at most a third of a frame period (frames then leave at least 22 ms apart, so a
//! 60 Hz receiver still shows each). The stream's first window comes later than the rest (it
//! waits for a whole window of audio): its frames set the starting D but are left out of the
//! recent lateness, so D falls to what the following windows need within about two seconds.
//! D is never negative: no frame leaves before its sound is heard (the
//! plugin's frames come early, since its reported latency covers the engine's buffering).

use std::collections::VecDeque;

use facecast_protocol::clock::FPS;

/// How the sender times frames.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum SendMode {
    /// Each frame at its sound's time plus one shared, adaptive delay (see the module docs),
    /// tagged with the time it leaves.
    #[default]
    Paced,
    /// Each frame as soon as it is committed, tagged with its sound's time (for receivers that
    /// buffer by time tag).
    Burst,
}

impl std::str::FromStr for SendMode {
    type Err = crate::Error;
    fn from_str(s: &str) -> crate::Result<SendMode> {
        match s {
            "paced" => Ok(SendMode::Paced),
            "burst" => Ok(SendMode::Burst),
            _ => Err(crate::Error::InvalidInput(format!(
                "send mode `{s}`: expected paced or burst"
            ))),
        }
    }
}

/// Tuning of [`Pacer`].
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct PacerConfig {
    /// Slack added to the largest recent lateness (thread wake-up and send time).
    pub margin_ns: i64,
    /// How many recent frames the largest lateness is taken over.
    pub window_frames: usize,
    /// How much D falls per frame at least, when it is above the recent need.
    pub decay_min_ns: i64,
    /// How much D falls per frame at most.
    pub decay_max_ns: i64,
    /// Largest D; a frame later than this leaves at once and resets the pacing (a stalled
    /// engine, a wall-clock jump).
    pub max_delay_ns: i64,
    /// Frames arriving this soon after the first one of a stream belong to its first window.
    pub first_burst_ns: i64,
}

impl Default for PacerConfig {
    fn default() -> Self {
        Self {
            margin_ns: 5_000_000,
            window_frames: FPS as usize,
            decay_min_ns: 1_000_000,
            decay_max_ns: 1_000_000_000 / (3 * FPS as i64),
            max_delay_ns: 3_000_000_000,
            first_burst_ns: 5_000_000,
        }
    }
}

/// The pacing state of one stream.
#[derive(Debug, Clone)]
pub struct Pacer {
    cfg: PacerConfig,
    delay_ns: Option<i64>,
    recent: VecDeque<i64>,
    last_due: i64,
    /// Until when arrivals belong to the first window (set by a stream's first frame).
    first_burst_until: Option<i64>,
    late: u64,
    max_delay_seen: i64,
}

impl Pacer {
    /// A pacer that has seen no frame.
    pub fn new(cfg: PacerConfig) -> Self {
        Self {
            cfg,
            delay_ns: None,
            recent: VecDeque::with_capacity(cfg.window_frames.max(1)),
            last_due: i64::MIN,
            first_burst_until: None,
            late: 0,
            max_delay_seen: 0,
        }
    }

    /// A frame whose sound is at `stamp_ns` arrived at `now_ns`: the time it should leave
    /// (never before `now_ns`, never before the previous frame's).
    pub fn due(&mut self, stamp_ns: i64, now_ns: i64) -> i64 {
        let lateness = now_ns.saturating_sub(stamp_ns);
        if self.delay_ns.is_none() {
            self.first_burst_until = Some(now_ns.saturating_add(self.cfg.first_burst_ns));
        }
        if self.first_burst_until.is_some_and(|t| now_ns > t) {
            self.first_burst_until = None;
        }
        if self.first_burst_until.is_none() {
            if self.recent.len() == self.cfg.window_frames.max(1) {
                self.recent.pop_front();
            }
            self.recent.push_back(lateness);
        }
        let target = (self.recent.iter().copied().max().unwrap_or(lateness))
            .saturating_add(self.cfg.margin_ns)
            .max(0);
        let d = match self.delay_ns {
            // The first frame, or one after a stall: start from what this frame needs.
            None => target,
            Some(d) if stamp_ns.saturating_add(d) < now_ns => {
                self.late += 1;
                target
            }
            // The rest of the first window leaves on the first frame's schedule.
            Some(d) if self.first_burst_until.is_some() => d,
            Some(d) if d > target => {
                let step = ((d - target) / 4).clamp(self.cfg.decay_min_ns, self.cfg.decay_max_ns);
                (d - step).max(target)
            }
            Some(d) => d,
        };
        let due = if d > self.cfg.max_delay_ns {
            // Too late to pace: send now and start afresh with the next frame.
            self.delay_ns = None;
            self.recent.clear();
            now_ns
        } else {
            self.delay_ns = Some(d);
            self.max_delay_seen = self.max_delay_seen.max(d);
            stamp_ns.saturating_add(d).max(now_ns)
        };
        let due = due.max(self.last_due);
        self.last_due = due;
        due
    }

    /// The current delay D (sound time to leaving), if pacing has started.
    pub fn delay_ns(&self) -> Option<i64> {
        self.delay_ns
    }

    /// The largest D so far.
    pub fn max_delay_ns(&self) -> i64 {
        self.max_delay_seen
    }

    /// Frames that arrived after their due time (each raised D).
    pub fn late_frames(&self) -> u64 {
        self.late
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const MS: i64 = 1_000_000;
    /// Frame k's sound time on the 30 fps grid, ns.
    fn stamp(k: i64) -> i64 {
        k * 1_000_000_000 / FPS as i64
    }

    /// Bursts of `hop` frames, each burst arriving `late` ms (plus `jitter(b)`) after the
    /// sound of its first frame: the due times.
    fn run(hop: i64, late: i64, jitter: impl Fn(i64) -> i64, frames: i64) -> (Vec<i64>, Pacer) {
        let mut p = Pacer::new(PacerConfig::default());
        let mut due = Vec::new();
        for k in 0..frames {
            let b = k / hop;
            let arrival = stamp(b * hop) + late * MS + jitter(b) * MS;
            due.push(p.due(stamp(k), arrival));
        }
        (due, p)
    }

    #[test]
    fn bursts_leave_one_frame_period_apart() {
        for hop in [2, 4, 8] {
            let (due, p) = run(hop, 300, |_| 0, 300);
            for w in due.windows(2) {
                let gap = w[1] - w[0];
                assert!((gap - stamp(1)).abs() <= 1, "hop {hop}: gap {gap}");
            }
            assert_eq!(p.late_frames(), 0);
            // D = the burst's lateness plus the margin.
            assert_eq!(p.delay_ns(), Some(300 * MS + 5 * MS));
        }
    }

    #[test]
    fn a_late_burst_raises_the_delay_once_then_spacing_resumes() {
        // Burst 20 is 60 ms later than the rest.
        let (due, p) = run(4, 200, |b| if b == 20 { 60 } else { 0 }, 240);
        let gaps: Vec<i64> = due.windows(2).map(|w| w[1] - w[0]).collect();
        let long = gaps.iter().filter(|g| **g > stamp(1) + 2 * MS).count();
        assert_eq!(long, 1, "{gaps:?}");
        assert_eq!(p.late_frames(), 1);
        // After a second without late frames D decays back, frames never closer than 22 ms.
        assert!(
            gaps.iter().all(|g| *g >= stamp(1) - stamp(1) / 3 - 1),
            "{gaps:?}"
        );
        assert_eq!(p.delay_ns(), Some(205 * MS));
    }

    #[test]
    fn a_slow_first_window_settles_within_two_seconds() {
        // The first burst is 400 ms later than the steady 150 ms.
        let (due, p) = run(4, 150, |b| if b == 0 { 400 } else { 0 }, 300);
        let gaps: Vec<i64> = due.windows(2).map(|w| w[1] - w[0]).collect();
        assert!(
            gaps.iter().all(|g| *g >= stamp(1) - stamp(1) / 3 - 1),
            "{gaps:?}"
        );
        // D falls to the steady need (+ margin) and the spacing is one frame period again.
        let settled = 2 * FPS as usize;
        assert!(
            gaps[settled..].iter().all(|g| (g - stamp(1)).abs() <= 1),
            "{gaps:?}"
        );
        assert_eq!(p.delay_ns(), Some(155 * MS));
    }

    #[test]
    fn early_frames_wait_for_their_sound() {
        // The plugin: frames come 100 ms before their sound is heard.
        let mut p = Pacer::new(PacerConfig::default());
        for k in 0..30 {
            let due = p.due(stamp(k), stamp(k) - 100 * MS);
            assert_eq!(due, stamp(k));
        }
        assert_eq!(p.delay_ns(), Some(0));
    }

    #[test]
    fn a_stall_longer_than_the_limit_sends_at_once_and_restarts() {
        let mut p = Pacer::new(PacerConfig::default());
        assert_eq!(p.due(stamp(0), stamp(0) + 100 * MS), stamp(0) + 105 * MS);
        let now = stamp(1) + 5_000 * MS;
        assert_eq!(p.due(stamp(1), now), now);
        assert_eq!(p.delay_ns(), None);
        // The next frame starts pacing again from its own lateness.
        let d = p.due(stamp(2), stamp(2) + 100 * MS);
        assert!(d >= now);
    }

    #[test]
    fn due_times_never_go_backwards() {
        let mut p = Pacer::new(PacerConfig::default());
        let a = p.due(stamp(10), stamp(10) + 50 * MS);
        // A restart whose stamps begin earlier (a DAW loop): not before the previous frame.
        let b = p.due(stamp(0), stamp(10) + 60 * MS);
        assert!(b >= a);
    }

    #[test]
    fn send_modes_parse() {
        assert_eq!("paced".parse::<SendMode>().unwrap(), SendMode::Paced);
        assert_eq!("burst".parse::<SendMode>().unwrap(), SendMode::Burst);
        assert!("fast".parse::<SendMode>().is_err());
    }
}
