//! The voices: espeak-ng accents × variants (`en-gb-scotland+f3`) and festival's three English
//! voices, each clip with its own rate and pitch. Some voices are held out of training entirely:
//! they make the second test split.

use serde::{Deserialize, Serialize};

use super::festival;
use super::rng::Rng;

/// espeak-ng English accents (voices in espeak-ng-data/lang/gmw).
pub const ESPEAK_ACCENTS: [&str; 8] = [
    "en-us",
    "en", // British English (gmw/en); `en-gb+VARIANT` does not resolve by name
    "en-gb-scotland",
    "en-gb-x-rp",
    "en-gb-x-gbclan",
    "en-gb-x-gbcwmd",
    "en-029",
    "en-us-nyc",
];

/// espeak-ng variants (espeak-ng-data/voices/!v) that sound like different speakers; the
/// whispering and robot-like ones are left out because no face talks like them.
pub const ESPEAK_VARIANTS: [&str; 17] = [
    "", "m1", "m2", "m3", "m4", "m5", "m6", "m7", "f1", "f2", "f3", "f4", "f5", "klatt", "klatt2",
    "klatt3", "klatt4",
];

/// Voices that never appear in train/validation/test: the held-out-voice test split. One
/// festival voice and one espeak accent (with all its variants).
pub const DEFAULT_HELD_OUT: [&str; 2] = ["festival:ked_diphone", "espeak:en-gb-x-gbcwmd"];

#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
#[serde(tag = "engine", rename_all = "snake_case")]
pub enum Voice {
    Espeak {
        /// espeak voice name, e.g. `en-gb-scotland+f3`.
        name: String,
        /// Words per minute.
        rate: u32,
        /// Base pitch and pitch range, espeak's 0–100.
        pitch: u32,
        range: u32,
    },
    Festival {
        name: String,
        /// Duration factor (> 1 slower).
        stretch: f64,
        f0_mean: f64,
        f0_std: f64,
        semitones: f64,
    },
}

impl Voice {
    /// The speaker identity (without per-clip prosody): `espeak:en-us+f3`, `festival:kal_diphone`.
    pub fn id(&self) -> String {
        match self {
            Voice::Espeak { name, .. } => format!("espeak:{name}"),
            Voice::Festival { name, .. } => format!("festival:{name}"),
        }
    }

    /// Whether this voice is covered by a held-out entry (`espeak:ACCENT` holds out every variant).
    pub fn is_held_out(&self, held_out: &[String]) -> bool {
        let id = self.id();
        held_out.iter().any(|h| {
            id == *h
                || (h.starts_with("espeak:")
                    && !h.contains('+')
                    && id.starts_with(&format!("{h}+")))
        })
    }
}

/// Whether clip number `i` of a series is festival's: 2 in 5 (festival's voices sound more
/// natural, espeak's give the variety), in a fixed rotation so even a tiny corpus has both.
pub fn festival_turn(i: usize) -> bool {
    matches!(i % 5, 1 | 3)
}

/// A voice with random prosody, drawn from the pool that `held_out` selects: `true` draws only
/// held-out voices, `false` only the others; from festival's voices if `festival` (falling back
/// to the other engine when the pool has none of that engine).
pub fn draw(
    rng: &mut Rng,
    held_out: &[String],
    want_held_out: bool,
    festival: bool,
) -> Option<Voice> {
    let mut pool: Vec<(String, bool)> = Vec::new(); // (identity, is_festival)
    for (f, _) in festival::VOICES {
        pool.push((f.to_string(), true));
    }
    for a in ESPEAK_ACCENTS {
        for v in ESPEAK_VARIANTS {
            let name = if v.is_empty() {
                a.to_string()
            } else {
                format!("{a}+{v}")
            };
            pool.push((name, false));
        }
    }
    let make = |name: &str, festival: bool, rng: &mut Rng| -> Voice {
        if festival {
            Voice::Festival {
                name: name.to_string(),
                stretch: rng.range(0.85, 1.25),
                f0_mean: rng.range(90.0, 145.0),
                f0_std: rng.range(10.0, 28.0),
                semitones: rng.range(-3.0, 3.0),
            }
        } else {
            Voice::Espeak {
                name: name.to_string(),
                rate: rng.range(135.0, 205.0) as u32,
                pitch: rng.range(30.0, 72.0) as u32,
                range: rng.range(35.0, 85.0) as u32,
            }
        }
    };
    let allowed: Vec<&(String, bool)> = pool
        .iter()
        .filter(|(n, f)| make(n, *f, &mut Rng::new(0)).is_held_out(held_out) == want_held_out)
        .collect();
    let fest: Vec<&&(String, bool)> = allowed.iter().filter(|(_, f)| *f).collect();
    let esp: Vec<&&(String, bool)> = allowed.iter().filter(|(_, f)| !*f).collect();
    let use_festival = match (fest.is_empty(), esp.is_empty()) {
        (true, true) => return None,
        (false, true) => true,
        (true, false) => false,
        (false, false) => festival,
    };
    let (name, festival) = if use_festival {
        (**rng.choose(&fest)?).clone()
    } else {
        (**rng.choose(&esp)?).clone()
    };
    Some(make(&name, festival, rng))
}

#[cfg(test)]
mod tests {
    use super::*;

    fn held() -> Vec<String> {
        DEFAULT_HELD_OUT.iter().map(|s| s.to_string()).collect()
    }

    #[test]
    fn held_out_accents_cover_their_variants() {
        let v = Voice::Espeak {
            name: "en-gb-x-gbcwmd+f2".into(),
            rate: 160,
            pitch: 50,
            range: 50,
        };
        assert!(v.is_held_out(&held()));
        let w = Voice::Espeak {
            name: "en-gb+f2".into(),
            rate: 160,
            pitch: 50,
            range: 50,
        };
        assert!(!w.is_held_out(&held()));
    }

    #[test]
    fn draws_respect_the_held_out_split_and_mix_engines() {
        let mut rng = Rng::new(3);
        let h = held();
        let mut festival = 0;
        for i in 0..500 {
            let v = draw(&mut rng, &h, false, festival_turn(i)).unwrap();
            assert!(!v.is_held_out(&h), "{}", v.id());
            if matches!(v, Voice::Festival { .. }) {
                festival += 1;
            }
            let w = draw(&mut rng, &h, true, i % 2 == 0).unwrap();
            assert_eq!(matches!(w, Voice::Festival { .. }), i % 2 == 0);
            assert!(w.is_held_out(&h), "{}", w.id());
        }
        assert_eq!(festival, 200);
        // A pool without festival voices still yields a voice when festival's turn comes.
        let only: Vec<String> = vec!["espeak:en-us".into()];
        let v = draw(&mut rng, &only, true, true).unwrap();
        assert_eq!(v.id().split('+').next(), Some("espeak:en-us"));
    }
}
