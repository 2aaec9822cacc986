//! Window geometry: every hop of H frames the engine runs the models on W = C + H + L frames
//! (C context frames already sent, H new frames, L lookahead frames generated and thrown away).

use facecast_protocol::clock::FPS;

use crate::{Error, Result};

/// Named starting points; every value can be overridden.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default, serde::Serialize, serde::Deserialize)]
#[serde(rename_all = "kebab-case")]
pub enum Preset {
    /// Long windows, more steps: best motion, ~0.6 s latency.
    Quality,
    /// The default: seams hidden by 10 context frames, ~0.2 s of buffering.
    #[default]
    Balanced,
    /// Shortest buffering the models tolerate, ~0.1 s.
    LowLatency,
}

impl Preset {
    /// Every preset, from best motion to lowest latency.
    pub const ALL: [Preset; 3] = [Preset::Quality, Preset::Balanced, Preset::LowLatency];

    /// The name the command line and the plugin use (`quality`, `balanced`, `low-latency`).
    pub fn name(self) -> &'static str {
        match self {
            Preset::Quality => "quality",
            Preset::Balanced => "balanced",
            Preset::LowLatency => "low-latency",
        }
    }

    /// Diffusion steps (respaced) the preset samples with unless told otherwise.
    pub fn steps(self) -> usize {
        match self {
            Preset::Quality => 25,
            Preset::Balanced => 10,
            Preset::LowLatency => 5,
        }
    }

    /// (context, hop, lookahead) in frames before rounding to the model's multiple.
    pub fn frames(self) -> (usize, usize, usize) {
        match self {
            Preset::Quality => (16, 8, 8),
            Preset::Balanced => (10, 4, 2),
            Preset::LowLatency => (5, 2, 1),
        }
    }
}

impl std::str::FromStr for Preset {
    type Err = Error;
    fn from_str(s: &str) -> Result<Self> {
        Preset::ALL
            .into_iter()
            .find(|p| p.name() == s)
            .ok_or_else(|| {
                Error::InvalidInput(format!(
                    "preset `{s}`: expected one of quality, balanced, low-latency"
                ))
            })
    }
}

/// A validated window geometry.
#[derive(Debug, Clone, Copy, PartialEq, Eq, serde::Serialize)]
pub struct WindowPlan {
    /// C: frames already sent that the window repeats and the model keeps.
    pub context: usize,
    /// H: frames committed per window.
    pub hop: usize,
    /// L: frames generated past the hop and thrown away.
    pub lookahead: usize,
}

impl WindowPlan {
    /// Builds a plan whose window length is a multiple of `multiple` (the models halve the time axis
    /// once per U-Net level). When C + H + L is not a multiple, C grows to the next one: more context
    /// costs compute but no latency, unlike more lookahead.
    pub fn new(context: usize, hop: usize, lookahead: usize, multiple: usize) -> Result<Self> {
        if hop == 0 {
            return Err(Error::InvalidInput("hop must be at least 1 frame".into()));
        }
        if multiple == 0 {
            return Err(Error::Config("window multiple of 0".into()));
        }
        let w = context + hop + lookahead;
        if w > 30 * 60 {
            return Err(Error::InvalidInput(format!(
                "window of {w} frames (context {context} + hop {hop} + lookahead {lookahead}) is over a minute"
            )));
        }
        let rounded = w.div_ceil(multiple) * multiple;
        Ok(Self {
            context: context + (rounded - w),
            hop,
            lookahead,
        })
    }

    /// The preset's geometry through [`Self::new`].
    pub fn from_preset(p: Preset, multiple: usize) -> Result<Self> {
        let (c, h, l) = p.frames();
        Self::new(c, h, l, multiple)
    }

    /// W = C + H + L.
    pub fn window(&self) -> usize {
        self.context + self.hop + self.lookahead
    }

    /// Audio the engine must buffer past a frame before that frame can be sent, at worst
    /// (the first frame of a hop): (H − 1 + L) frames, in seconds.
    pub fn buffering_s(&self) -> f64 {
        (self.hop - 1 + self.lookahead) as f64 / FPS as f64
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn plans_round_context_up() {
        let p = WindowPlan::new(10, 4, 2, 8).unwrap();
        assert_eq!((p.context, p.hop, p.lookahead, p.window()), (10, 4, 2, 16));
        let p = WindowPlan::new(5, 2, 1, 4).unwrap();
        assert_eq!((p.context, p.window()), (5, 8));
        let p = WindowPlan::new(3, 2, 1, 4).unwrap();
        assert_eq!((p.context, p.window()), (5, 8));
        assert!(WindowPlan::new(3, 0, 1, 4).is_err());
        for preset in Preset::ALL {
            for m in [1, 2, 4, 8, 16] {
                let p = WindowPlan::from_preset(preset, m).unwrap();
                assert_eq!(p.window() % m, 0);
            }
        }
    }

    #[test]
    fn presets_parse() {
        for p in Preset::ALL {
            assert_eq!(p.name().parse::<Preset>().unwrap(), p);
        }
        assert!("fast".parse::<Preset>().is_err());
    }
}
