//! Output smoothing for jitter-sensitive receivers, per channel group, off by default:
//!
//! - One Euro filter (Casiez, Roussel & Vogel, CHI 2012): a low-pass whose cutoff rises with the
//!   signal's speed, `cutoff = min_cutoff + beta·|ẋ|`, so slow motion is smoothed hard and fast
//!   motion (a jaw opening) keeps little lag. The derivative is itself low-passed at
//!   `d_cutoff` = 1 Hz.
//! - Minimum hold: a channel may reverse direction at most once per hold period; a reversal that
//!   comes sooner is held at the turning value until the period has passed. It removes the
//!   flicker that users of viseme-driven rigs complain about (met4citizen/HeadAudio issue #3: a
//!   120 ms hold "looks markedly more natural").
//!
//! The adapter's place in the chain: see docs/ARCHITECTURE.md §1 (rig adapters).
//!
//! Specs (`--smooth`, `--min-hold`): `[GROUP=]one-euro[:MIN_CUTOFF,BETA]`, `[GROUP=]none`,
//! `[GROUP=]MS`; a spec without a group applies to every group without its own.

use std::collections::BTreeMap;
use std::f64::consts::PI;
use std::sync::Arc;

use facecast_protocol::{Frame, GroupKind, Layout};

use crate::{Error, Result};

/// One Euro parameters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct OneEuro {
    /// Hz.
    pub min_cutoff: f64,
    /// Cutoff increase per unit of speed (units/s).
    pub beta: f64,
    /// Hz.
    pub d_cutoff: f64,
}

impl Default for OneEuro {
    /// Tuned on 30 fps blendshape/jaw channels: 1.7 Hz keeps lips readable, beta 0.3 lets a
    /// fast jaw open through with ~1 frame of lag.
    fn default() -> Self {
        Self {
            min_cutoff: 1.7,
            beta: 0.3,
            d_cutoff: 1.0,
        }
    }
}

/// Per-group smoothing choices; `default` applies to groups without an entry.
#[derive(Debug, Clone, Default, PartialEq)]
pub struct SmoothingConfig {
    pub(crate) one_euro_default: Option<OneEuro>,
    pub(crate) one_euro: BTreeMap<GroupKind, Option<OneEuro>>,
    pub(crate) hold_default_s: Option<f64>,
    pub(crate) hold_s: BTreeMap<GroupKind, Option<f64>>,
}

fn split_group(spec: &str) -> Result<(Option<GroupKind>, &str)> {
    match spec.split_once('=') {
        Some((g, rest)) => {
            let kind = GroupKind::from_name(g.trim()).ok_or_else(|| {
                Error::InvalidInput(format!(
                    "smoothing spec `{spec}`: `{g}` is not a group name"
                ))
            })?;
            Ok((Some(kind), rest.trim()))
        }
        None => Ok((None, spec.trim())),
    }
}

impl SmoothingConfig {
    pub(crate) fn is_off(&self) -> bool {
        self.one_euro_default.is_none()
            && self.hold_default_s.is_none()
            && self.one_euro.values().all(Option::is_none)
            && self.hold_s.values().all(Option::is_none)
    }

    /// Adds a `--smooth` spec: `[GROUP=]one-euro[:MIN_CUTOFF,BETA]` or `[GROUP=]none`.
    pub fn add_smooth(&mut self, spec: &str) -> Result<()> {
        let (group, rest) = split_group(spec)?;
        let filter = if rest.eq_ignore_ascii_case("none") {
            None
        } else {
            let params = rest
                .strip_prefix("one-euro")
                .ok_or_else(|| {
                    Error::InvalidInput(format!(
                        "--smooth `{spec}`: expected [GROUP=]one-euro[:MIN_CUTOFF,BETA] or [GROUP=]none"
                    ))
                })?;
            let mut f = OneEuro::default();
            if let Some(p) = params.strip_prefix(':') {
                let v: Vec<&str> = p.split(',').map(str::trim).collect();
                let num = |s: &str| -> Result<f64> {
                    s.parse::<f64>()
                        .ok()
                        .filter(|x| x.is_finite() && *x >= 0.0)
                        .ok_or_else(|| {
                            Error::InvalidInput(format!(
                                "--smooth `{spec}`: `{s}` is not a number ≥ 0"
                            ))
                        })
                };
                if v.len() != 2 {
                    return Err(Error::InvalidInput(format!(
                        "--smooth `{spec}`: give both MIN_CUTOFF and BETA, e.g. one-euro:1.7,0.3"
                    )));
                }
                f.min_cutoff = num(v[0])?;
                f.beta = num(v[1])?;
                if f.min_cutoff <= 0.0 {
                    return Err(Error::InvalidInput(format!(
                        "--smooth `{spec}`: MIN_CUTOFF must be above 0 Hz"
                    )));
                }
            } else if !params.is_empty() {
                return Err(Error::InvalidInput(format!(
                    "--smooth `{spec}`: unexpected `{params}`"
                )));
            }
            Some(f)
        };
        match group {
            Some(g) => {
                self.one_euro.insert(g, filter);
            }
            None => self.one_euro_default = filter,
        }
        Ok(())
    }

    /// Adds a `--min-hold` spec: `[GROUP=]MS` or `[GROUP=]none`.
    pub fn add_hold(&mut self, spec: &str) -> Result<()> {
        let (group, rest) = split_group(spec)?;
        let hold = if rest.eq_ignore_ascii_case("none") {
            None
        } else {
            let ms: f64 = rest
                .strip_suffix("ms")
                .unwrap_or(rest)
                .trim()
                .parse()
                .ok()
                .filter(|v: &f64| v.is_finite() && *v > 0.0 && *v <= 2000.0)
                .ok_or_else(|| {
                    Error::InvalidInput(format!(
                        "--min-hold `{spec}`: expected [GROUP=]MS with 0 < MS ≤ 2000"
                    ))
                })?;
            Some(ms / 1e3)
        };
        match group {
            Some(g) => {
                self.hold_s.insert(g, hold);
            }
            None => self.hold_default_s = hold,
        }
        Ok(())
    }
}

/// One channel's One Euro state.
#[derive(Debug, Clone, Copy, Default)]
struct EuroState {
    x: f64,
    dx: f64,
    init: bool,
}

fn alpha(cutoff: f64, dt: f64) -> f64 {
    let tau = 1.0 / (2.0 * PI * cutoff);
    1.0 / (1.0 + tau / dt)
}

impl OneEuro {
    fn step(&self, s: &mut EuroState, x: f64, dt: f64) -> f64 {
        if !s.init {
            *s = EuroState {
                x,
                dx: 0.0,
                init: true,
            };
            return x;
        }
        let dx = (x - s.x) / dt;
        s.dx += alpha(self.d_cutoff, dt) * (dx - s.dx);
        let cutoff = self.min_cutoff + self.beta * s.dx.abs();
        s.x += alpha(cutoff, dt) * (x - s.x);
        s.x
    }
}

#[derive(Debug, Clone, Copy, Default)]
struct HoldState {
    y: f32,
    dir: i8,
    since: f64,
    init: bool,
}

fn hold_step(s: &mut HoldState, x: f32, t: f64, hold: f64) -> f32 {
    if !s.init {
        *s = HoldState {
            y: x,
            dir: 0,
            since: t,
            init: true,
        };
        return x;
    }
    let d = if x > s.y + 1e-6 {
        1
    } else if x < s.y - 1e-6 {
        -1
    } else {
        0
    };
    if d == 0 || d == s.dir {
        s.y = x;
    } else if s.dir == 0 || t - s.since >= hold - 1e-9 {
        s.y = x;
        s.dir = d;
        s.since = t;
    }
    s.y
}

/// The smoothing stage for one layout.
pub(crate) struct Smoother {
    /// Per value: filter and hold of its group.
    euro: Vec<Option<OneEuro>>,
    hold: Vec<Option<f64>>,
    euro_state: Vec<EuroState>,
    hold_state: Vec<HoldState>,
    bounded: Vec<bool>,
    last_time: Option<f64>,
}

impl Smoother {
    pub fn new(layout: &Arc<Layout>, cfg: &SmoothingConfig) -> Smoother {
        let n = layout.len();
        let mut euro = vec![None; n];
        let mut hold = vec![None; n];
        let mut bounded = vec![false; n];
        for (g, &off) in layout.groups().iter().zip(layout.offsets()) {
            let k = g.kind();
            let e = cfg
                .one_euro
                .get(&k)
                .copied()
                .unwrap_or(cfg.one_euro_default);
            let h = cfg.hold_s.get(&k).copied().unwrap_or(cfg.hold_default_s);
            for i in off..off + g.len() {
                euro[i] = e;
                hold[i] = h;
                bounded[i] = k == GroupKind::Arkit;
            }
        }
        Smoother {
            euro_state: vec![EuroState::default(); n],
            hold_state: vec![HoldState::default(); n],
            euro,
            hold,
            bounded,
            last_time: None,
        }
    }

    /// Smooths a frame in place (frames must come in time order).
    pub fn apply(&mut self, frame: &mut Frame) -> Result<()> {
        if frame.values().len() != self.euro.len() {
            return Err(Error::InvalidInput(format!(
                "smoother built for {} channels got a frame with {}",
                self.euro.len(),
                frame.values().len()
            )));
        }
        let t = frame.time();
        let dt = match self.last_time {
            Some(t0) if t > t0 => t - t0,
            _ => 1.0 / facecast_protocol::FPS as f64,
        };
        self.last_time = Some(t);
        for (i, v) in frame.values_mut().iter_mut().enumerate() {
            if let Some(h) = self.hold[i] {
                *v = hold_step(&mut self.hold_state[i], *v, t, h);
            }
            if let Some(f) = self.euro[i] {
                *v = f.step(&mut self.euro_state[i], *v as f64, dt) as f32;
            }
            if self.bounded[i] {
                *v = v.clamp(0.0, 1.0);
            }
        }
        Ok(())
    }
}

/// One Euro over a plain signal (for the benchmark and tests): filters `x` sampled every `dt`.
pub fn one_euro_signal(f: OneEuro, x: &[f32], dt: f64) -> Vec<f32> {
    let mut s = EuroState::default();
    x.iter()
        .map(|&v| f.step(&mut s, v as f64, dt) as f32)
        .collect()
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn specs_parse() {
        let mut c = SmoothingConfig::default();
        assert!(c.is_off());
        c.add_smooth("one-euro").unwrap();
        assert_eq!(c.one_euro_default, Some(OneEuro::default()));
        c.add_smooth("jaw=one-euro:2.5,0.1").unwrap();
        assert_eq!(c.one_euro[&GroupKind::Jaw].unwrap().min_cutoff, 2.5);
        c.add_smooth("neck=none").unwrap();
        assert_eq!(c.one_euro[&GroupKind::Neck], None);
        c.add_hold("arkit=120").unwrap();
        assert_eq!(c.hold_s[&GroupKind::Arkit], Some(0.12));
        for bad in [
            "one-euro:1",
            "ears=one-euro",
            "kalman",
            "one-euro:0,1",
            "one-euro:a,b",
        ] {
            assert!(c.add_smooth(bad).is_err(), "{bad}");
        }
        for bad in ["0", "-5", "x", "3000"] {
            assert!(c.add_hold(bad).is_err(), "{bad}");
        }
    }

    #[test]
    fn min_hold_limits_reversals() {
        // A channel flickering every frame (15 reversals/s at 30 fps).
        let mut s = HoldState::default();
        let mut out = Vec::new();
        for k in 0..300 {
            let x = if k % 2 == 0 { 0.2 } else { 0.6 };
            out.push(hold_step(&mut s, x, k as f64 / 30.0, 0.12));
        }
        // Direction changes of the output, ignoring the held (flat) frames.
        let steps: Vec<f32> = out
            .windows(2)
            .map(|w| w[1] - w[0])
            .filter(|d| *d != 0.0)
            .collect();
        let reversals = steps.windows(2).filter(|w| w[0] * w[1] < 0.0).count();
        // At most one reversal per 120 ms: ≤ 10 s / 0.12 s.
        assert!(reversals <= 84, "{reversals}");
        assert!(reversals > 0);
        // A monotone ramp passes unchanged.
        let mut s = HoldState::default();
        for k in 0..30 {
            let x = k as f32 * 0.01;
            assert_eq!(hold_step(&mut s, x, k as f64 / 30.0, 0.12), x);
        }
    }
}
