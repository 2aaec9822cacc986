//! Procedural eye behaviour none of the 3DiFACE models produce: blinks and gaze (fixations with
//! micro-saccades), deterministic for a seed, written to ARKit's eyeBlink/eyeLook channels and
//! FLAME's eye rotations.
//!
//! # Distributions (defaults)
//!
//! - Blink rate: 17 per minute at rest, in the 15–20/min of natural blinking; inter-blink
//!   intervals are log-normal (σ = 0.55 in log space, median chosen so the mean interval is
//!   60/rate s), never under 0.6 s after the previous blink.
//! - Blink duration: log-normal, median 200 ms, σ = 0.3, clamped to 100–400 ms; the lid closes
//!   in the first 35 % and opens over the rest (closing is faster than opening).
//! - Phrase ends: when mouth activity (ARKit jawOpen, else FLAME jaw pitch / 0.35 rad) has been
//!   high for 0.5 s and then stays low for 0.15 s (silence after speech), a blink follows within
//!   0–250 ms with probability 0.6 (unless one happened in the last second).
//! - Never mid-closure of the jaw: a blink does not start while the mouth is closing faster than
//!   1.5 units/s (e.g. a plosive); it waits (at most 0.3 s) for the closure to end.
//! - Gaze: fixations last log-normal(median 1.2 s, σ 0.5); each picks a target with yaw ~ N(0, 4°)
//!   and pitch ~ N(0, 2.5°) (clamped to ±12° / ±8°); within a fixation micro-saccades of
//!   log-normal(median 0.25°, σ 0.5) amplitude every log-normal(median 0.45 s) move the eyes
//!   around the target; both eyes rotate together and reach a new target within ~2 frames.
//!
//! The rates and durations are the project's targets (15–20 blinks/min, 100–400 ms, more at
//! phrase ends); the distribution shapes above are facecast's own choices. For where the adapters
//! sit in the data flow, see docs/ARCHITECTURE.md §1 (rig adapters).

use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, LogNormal, Normal};

use facecast_protocol::{arkit_index, Frame, GroupKind};

use crate::{Error, Result};

/// Blink parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct BlinkConfig {
    /// Seed of the blink timing and durations (the same seed gives the same blinks).
    pub seed: u64,
    /// Blinks per minute at rest.
    pub rate_per_min: f64,
    /// Median blink duration, seconds.
    pub duration_median_s: f64,
    /// Probability of a blink at a phrase end.
    pub phrase_end_probability: f64,
}

impl Default for BlinkConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            rate_per_min: 17.0,
            duration_median_s: 0.2,
            phrase_end_probability: 0.6,
        }
    }
}

/// Gaze parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct GazeConfig {
    /// Seed of the fixations and micro-saccades.
    pub seed: u64,
    /// Median fixation duration, seconds.
    pub fixation_median_s: f64,
    /// Standard deviation of fixation targets, degrees (yaw, pitch).
    pub spread_deg: (f64, f64),
    /// Median micro-saccade amplitude, degrees.
    pub microsaccade_deg: f64,
}

impl Default for GazeConfig {
    fn default() -> Self {
        Self {
            seed: 1,
            fixation_median_s: 1.2,
            spread_deg: (4.0, 2.5),
            microsaccade_deg: 0.25,
        }
    }
}

const BLINK_SIGMA: f64 = 0.55;
const MIN_INTERVAL_S: f64 = 0.6;
const CLOSE_FRACTION: f64 = 0.35;
const ACTIVE_LEVEL: f32 = 0.08;
const CLOSING_SPEED: f32 = 1.5;
const MAX_DEFER_S: f64 = 0.3;
/// ARKit eyeLook value 1 corresponds to this rotation.
const EYE_LOOK_FULL_DEG: f64 = 30.0;

fn lognormal(median: f64, sigma: f64) -> LogNormal<f64> {
    // Parameters are validated constants or checked configs; the fallback is never hit.
    LogNormal::new(median.max(1e-6).ln(), sigma)
        .unwrap_or_else(|_| LogNormal::new(0.0, 0.1).expect("valid"))
}

/// Blink state machine over frames.
pub(crate) struct Blinks {
    cfg: BlinkConfig,
    rng: ChaCha8Rng,
    interval: LogNormal<f64>,
    duration: LogNormal<f64>,
    next_at: f64,
    /// (start, duration) of the blink in progress.
    current: Option<(f64, f64)>,
    last_end: f64,
    deferred_since: Option<f64>,
    prev_activity: Option<(f64, f32)>,
    active_since: Option<f64>,
    quiet_since: Option<f64>,
    phrase_armed: bool,
    /// Blinks started so far.
    pub count: u64,
    /// Of which at phrase ends.
    pub phrase_end_count: u64,
}

/// Most blinks per minute at rest (2 a second is already a twitch).
pub const MAX_RATE_PER_MIN: f64 = 120.0;

/// Checks a blink rate against (0, [`MAX_RATE_PER_MIN`]].
pub fn check_rate(rate_per_min: f64) -> Result<()> {
    if rate_per_min > 0.0 && rate_per_min <= MAX_RATE_PER_MIN {
        return Ok(());
    }
    Err(Error::Config(format!(
        "blink rate {rate_per_min} per minute is outside (0, {MAX_RATE_PER_MIN}]"
    )))
}

impl Blinks {
    pub fn new(cfg: BlinkConfig) -> Result<Blinks> {
        check_rate(cfg.rate_per_min)?;
        if !(cfg.duration_median_s >= 0.05 && cfg.duration_median_s <= 1.0) {
            return Err(Error::Config(format!(
                "blink duration {} s is outside 0.05–1 s",
                cfg.duration_median_s
            )));
        }
        if !(0.0..=1.0).contains(&cfg.phrase_end_probability) {
            return Err(Error::Config(
                "phrase-end blink probability must be in [0, 1]".into(),
            ));
        }
        let mean = 60.0 / cfg.rate_per_min;
        let median = mean / (BLINK_SIGMA * BLINK_SIGMA / 2.0).exp();
        let mut rng = ChaCha8Rng::seed_from_u64(cfg.seed);
        let interval = lognormal(median, BLINK_SIGMA);
        let duration = lognormal(cfg.duration_median_s, 0.3);
        // First blink somewhere in the first interval, not at t = 0 for every stream.
        let next_at = rng.random::<f64>() * mean;
        Ok(Blinks {
            cfg,
            rng,
            interval,
            duration,
            next_at,
            current: None,
            last_end: f64::NEG_INFINITY,
            deferred_since: None,
            prev_activity: None,
            active_since: None,
            quiet_since: None,
            phrase_armed: false,
            count: 0,
            phrase_end_count: 0,
        })
    }

    fn schedule_next(&mut self, from: f64) {
        let dt = self.interval.sample(&mut self.rng).max(MIN_INTERVAL_S);
        self.next_at = from + dt;
    }

    /// Eyelid closure in [0, 1] at time `t` (seconds), given mouth activity `activity`
    /// (0 = closed, ~1 = wide open). Call once per frame, in time order.
    pub fn step(&mut self, t: f64, activity: f32) -> f32 {
        let speed = match self.prev_activity {
            Some((t0, a0)) if t > t0 => (activity - a0) / (t - t0) as f32,
            _ => 0.0,
        };
        self.prev_activity = Some((t, activity));
        // Phrase-end detection on mouth activity.
        if activity > ACTIVE_LEVEL {
            self.active_since.get_or_insert(t);
            self.quiet_since = None;
            if self.active_since.is_some_and(|s| t - s >= 0.5) {
                self.phrase_armed = true;
            }
        } else {
            self.active_since = None;
            let q = *self.quiet_since.get_or_insert(t);
            if self.phrase_armed && t - q >= 0.15 {
                self.phrase_armed = false;
                if self.current.is_none()
                    && t - self.last_end > 1.0
                    && self.rng.random::<f64>() < self.cfg.phrase_end_probability
                {
                    let at = t + self.rng.random::<f64>() * 0.25;
                    if at < self.next_at {
                        self.next_at = at;
                        self.phrase_end_count += 1;
                    }
                }
            }
        }
        if self.current.is_none() && t >= self.next_at {
            let closing = speed < -CLOSING_SPEED;
            let waited = self.deferred_since.map_or(0.0, |s| t - s);
            if closing && waited < MAX_DEFER_S {
                self.deferred_since.get_or_insert(t);
            } else {
                self.deferred_since = None;
                let d = self.duration.sample(&mut self.rng).clamp(0.1, 0.4);
                self.current = Some((t, d));
                self.count += 1;
            }
        }
        match self.current {
            Some((s, d)) => {
                let u = (t - s) / d;
                if u >= 1.0 {
                    self.current = None;
                    self.last_end = t;
                    self.schedule_next(t);
                    0.0
                } else if u < CLOSE_FRACTION {
                    smoothstep(u / CLOSE_FRACTION) as f32
                } else {
                    1.0 - smoothstep((u - CLOSE_FRACTION) / (1.0 - CLOSE_FRACTION)) as f32
                }
            }
            None => 0.0,
        }
    }
}

fn smoothstep(x: f64) -> f64 {
    let x = x.clamp(0.0, 1.0);
    x * x * (3.0 - 2.0 * x)
}

/// Gaze: fixations with micro-saccades.
pub(crate) struct Gaze {
    rng: ChaCha8Rng,
    fixation: LogNormal<f64>,
    micro_interval: LogNormal<f64>,
    micro_amp: LogNormal<f64>,
    spread: (Normal<f64>, Normal<f64>),
    target: (f64, f64),
    micro: (f64, f64),
    current: (f64, f64),
    next_fixation: f64,
    next_micro: f64,
    started: bool,
    /// Fixations (gaze shifts) so far.
    pub fixations: u64,
    /// Micro-saccades so far.
    pub microsaccades: u64,
}

impl Gaze {
    pub fn new(cfg: GazeConfig) -> Result<Gaze> {
        let ok = |v: f64, lo: f64, hi: f64| v.is_finite() && v >= lo && v <= hi;
        if !ok(cfg.fixation_median_s, 0.1, 10.0)
            || !ok(cfg.spread_deg.0, 0.0, 30.0)
            || !ok(cfg.spread_deg.1, 0.0, 30.0)
            || !ok(cfg.microsaccade_deg, 0.0, 2.0)
        {
            return Err(Error::Config(format!(
                "gaze parameters out of range: {cfg:?}"
            )));
        }
        let normal =
            |s: f64| Normal::new(0.0, s).unwrap_or_else(|_| Normal::new(0.0, 1.0).expect("valid"));
        Ok(Gaze {
            rng: ChaCha8Rng::seed_from_u64(cfg.seed),
            fixation: lognormal(cfg.fixation_median_s, 0.5),
            micro_interval: lognormal(0.45, 0.5),
            micro_amp: lognormal(cfg.microsaccade_deg.max(1e-3), 0.5),
            spread: (normal(cfg.spread_deg.0), normal(cfg.spread_deg.1)),
            target: (0.0, 0.0),
            micro: (0.0, 0.0),
            current: (0.0, 0.0),
            next_fixation: 0.0,
            next_micro: 0.0,
            started: false,
            fixations: 0,
            microsaccades: 0,
        })
    }

    /// Eye rotation (yaw about +Y, pitch about +X; radians, FLAME frame: +yaw looks to the
    /// subject's left, +pitch looks down) at time `t`. Call once per frame, in time order.
    pub fn step(&mut self, t: f64) -> (f64, f64) {
        if !self.started || t >= self.next_fixation {
            self.started = true;
            self.target = (
                self.spread.0.sample(&mut self.rng).clamp(-12.0, 12.0),
                self.spread.1.sample(&mut self.rng).clamp(-8.0, 8.0),
            );
            self.micro = (0.0, 0.0);
            self.next_fixation = t + self.fixation.sample(&mut self.rng).clamp(0.2, 6.0);
            self.next_micro = t + self.micro_interval.sample(&mut self.rng).clamp(0.1, 2.0);
            self.fixations += 1;
        } else if t >= self.next_micro {
            let a = self.micro_amp.sample(&mut self.rng).min(1.5);
            let phi = self.rng.random::<f64>() * std::f64::consts::TAU;
            // Around the fixation target, not accumulating (fixational eye movements stay close).
            self.micro = (a * phi.cos(), a * phi.sin());
            self.next_micro = t + self.micro_interval.sample(&mut self.rng).clamp(0.1, 2.0);
            self.microsaccades += 1;
        }
        let want = (self.target.0 + self.micro.0, self.target.1 + self.micro.1);
        // Saccades take 20–80 ms: 70 % of the way per 33 ms frame.
        self.current.0 += 0.7 * (want.0 - self.current.0);
        self.current.1 += 0.7 * (want.1 - self.current.1);
        (self.current.0.to_radians(), self.current.1.to_radians())
    }
}

/// Mouth activity of a frame: ARKit jawOpen if present, else FLAME jaw pitch / 0.35 rad.
pub fn mouth_activity(frame: &Frame) -> f32 {
    if let (Some(a), Some(i)) = (frame.group(GroupKind::Arkit), arkit_index("jawOpen")) {
        return a[i];
    }
    if let Some(j) = frame.group(GroupKind::Jaw) {
        return j[0] / 0.35;
    }
    0.0
}

/// Writes blink closure and gaze into a frame: ARKit eyeBlink/eyeLook channels (the larger of
/// the model's value and ours) and FLAME eye rotations (added to the model's).
pub fn write_eyes(frame: &mut Frame, blink: Option<f32>, gaze: Option<(f64, f64)>) {
    let idx = |n: &str| arkit_index(n).unwrap_or(0);
    if let Some(a) = frame.group_mut(GroupKind::Arkit) {
        if let Some(b) = blink {
            for n in ["eyeBlinkLeft", "eyeBlinkRight"] {
                let v = &mut a[idx(n)];
                *v = v.max(b).clamp(0.0, 1.0);
            }
        }
        if let Some((yaw, pitch)) = gaze {
            let full = EYE_LOOK_FULL_DEG.to_radians();
            let (y, p) = ((yaw / full) as f32, (pitch / full) as f32);
            // +yaw (subject's left): left eye looks out, right eye looks in.
            let pairs = [
                ("eyeLookOutLeft", y),
                ("eyeLookInLeft", -y),
                ("eyeLookInRight", y),
                ("eyeLookOutRight", -y),
                ("eyeLookDownLeft", p),
                ("eyeLookDownRight", p),
                ("eyeLookUpLeft", -p),
                ("eyeLookUpRight", -p),
            ];
            for (n, v) in pairs {
                let s = &mut a[idx(n)];
                *s = s.max(v.clamp(0.0, 1.0));
            }
        }
    }
    if let (Some(e), Some((yaw, pitch))) = (frame.group_mut(GroupKind::Eyes), gaze) {
        for eye in 0..2 {
            e[3 * eye] += pitch as f32;
            e[3 * eye + 1] += yaw as f32;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn run(seed: u64, seconds: f64, activity: impl Fn(f64) -> f32) -> (Vec<f32>, Blinks) {
        let mut b = Blinks::new(BlinkConfig {
            seed,
            ..BlinkConfig::default()
        })
        .unwrap();
        let n = (seconds * 30.0) as usize;
        let v = (0..n)
            .map(|k| {
                let t = k as f64 / 30.0;
                b.step(t, activity(t))
            })
            .collect();
        (v, b)
    }

    #[test]
    fn rate_and_duration_are_natural_and_deterministic() {
        let (v, b) = run(3, 600.0, |_| 0.0);
        let per_min = b.count as f64 / 10.0;
        assert!((14.0..=20.0).contains(&per_min), "{per_min} blinks/min");
        let (v2, _) = run(3, 600.0, |_| 0.0);
        assert_eq!(v, v2);
        let (v3, _) = run(4, 600.0, |_| 0.0);
        assert_ne!(v, v3);
        // Closed-lid runs (value > 0) last 100–400 ms: 2–13 frames at 30 fps.
        let mut run_len = 0;
        for x in v.iter().chain([0.0f32].iter()) {
            if *x > 0.0 {
                run_len += 1;
            } else if run_len > 0 {
                assert!((2..=13).contains(&run_len), "blink of {run_len} frames");
                run_len = 0;
            }
        }
        assert!(v.iter().all(|x| (0.0..=1.0).contains(x)));
    }

    #[test]
    fn more_blinks_at_phrase_ends() {
        // Speech for 1.5 s, silence for 1.5 s, repeated.
        let speech = |t: f64| if t % 3.0 < 1.5 { 0.5 } else { 0.0 };
        let (_, b) = run(5, 600.0, speech);
        assert!(
            b.phrase_end_count > 50,
            "{} phrase-end blinks",
            b.phrase_end_count
        );
        let (_, rest) = run(5, 600.0, |_| 0.0);
        assert!(b.count > rest.count + 30, "{} vs {}", b.count, rest.count);
    }

    #[test]
    fn no_blink_starts_while_the_jaw_closes() {
        // The jaw closes from 1 to 0 over 0.2 s every second (5/s closing speed).
        let jaw = |t: f64| {
            let u = t % 1.0;
            if u < 0.8 {
                1.0
            } else {
                (1.0 - (u - 0.8) / 0.2) as f32
            }
        };
        let mut b = Blinks::new(BlinkConfig::default()).unwrap();
        let mut starts = 0;
        for k in 0..(300 * 30) {
            let t = k as f64 / 30.0;
            let before = b.count;
            b.step(t, jaw(t));
            let u = t % 1.0;
            if b.count > before {
                starts += 1;
                // A start inside a closure is only allowed once the 0.3 s wait ran out, which
                // cannot happen in a 0.2 s closure.
                assert!(
                    !(u > 0.8 + 1e-9 && u < 1.0 - 1e-9),
                    "blink started at {t} mid-closure"
                );
            }
        }
        assert!(starts > 40, "{starts}");
    }

    #[test]
    fn gaze_stays_small_and_moves() {
        let mut g = Gaze::new(GazeConfig::default()).unwrap();
        let mut max = 0.0f64;
        let mut prev = (0.0, 0.0);
        let mut moves = 0;
        for k in 0..(120 * 30) {
            let (y, p) = g.step(k as f64 / 30.0);
            max = max.max(y.abs().max(p.abs()));
            if (y - prev.0).abs() + (p - prev.1).abs() > 1e-4 {
                moves += 1;
            }
            prev = (y, p);
        }
        assert!(max <= 13.6f64.to_radians(), "{max}");
        assert!(
            g.fixations > 50 && g.microsaccades > 50,
            "{} {}",
            g.fixations,
            g.microsaccades
        );
        assert!(moves > 300);
    }
}
