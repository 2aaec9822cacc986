//! Blendshape names on the wire: camelCase (Apple) or PascalCase (VRM Perfect Sync, Unreal),
//! plus per-shape overrides for avatars whose clips are named differently; the name tables
//! receivers use ([`NameTable`]: ARKit, Perfect Sync, VRM0 presets); and how a decoder matches
//! received names ([`NameMatching`]).

use std::collections::{BTreeMap, HashMap};
use std::str::FromStr;

use crate::arkit::{arkit_index, arkit_pascal_name, ARKIT_COUNT, ARKIT_NAMES};
use crate::error::{Error, Result};

/// Spelling of the canonical names.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NameCase {
    /// `jawOpen` (Apple's identifiers).
    #[default]
    Camel,
    /// `JawOpen` (VRM Perfect Sync clips, Unreal `EARFaceBlendShape`).
    Pascal,
}

/// The names sent for the 52 shapes: a case style plus overrides.
#[derive(Clone, Debug, PartialEq, Eq, Default)]
pub struct ShapeNames {
    /// Spelling of every shape without an override.
    pub case: NameCase,
    /// Canonical ARKit name (any case) → name to send instead, e.g. `jawOpen` → `A`.
    pub overrides: BTreeMap<String, String>,
}

/// Names a receiver knows the 52 ARKit shapes by.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum NameTable {
    /// Apple's identifiers: `jawOpen`.
    Arkit,
    /// VRM Perfect Sync clips and Unreal's `EARFaceBlendShape`: `JawOpen`.
    PerfectSync,
    /// VRM0 presets: the blink shapes are sent as `Blink_L`/`Blink_R` and the vowel shapes of
    /// [`VRM0_VOWELS`] as `A I U E O` (use with the `arkit-vrm0` map, which fills them); every
    /// other shape by its Perfect Sync name.
    Vrm0,
}

/// The ARKit slot each VRM0 vowel preset is carried in by the `arkit-vrm0` map and sent as.
pub const VRM0_VOWELS: [(&str, &str); 5] = [
    ("jawOpen", "A"),
    ("mouthStretchLeft", "I"),
    ("mouthPucker", "U"),
    ("mouthStretchRight", "E"),
    ("mouthFunnel", "O"),
];

/// The ARKit slots of the VRM0 blink presets `Blink_L` and `Blink_R`.
pub const VRM0_BLINKS: [(&str, &str); 2] =
    [("eyeBlinkLeft", "Blink_L"), ("eyeBlinkRight", "Blink_R")];

/// VRM0 BlendShapeClip presets without an ARKit slot (`Blink` closes both eyes, the emotions and
/// the `Look*` gaze clips have no single ARKit shape). Decoders report them as unmapped names.
pub const VRM0_PRESETS_WITHOUT_SLOT: [&str; 10] = [
    "Neutral",
    "Blink",
    "Joy",
    "Angry",
    "Sorrow",
    "Fun",
    "LookUp",
    "LookDown",
    "LookLeft",
    "LookRight",
];

impl FromStr for NameTable {
    type Err = Error;
    fn from_str(s: &str) -> Result<NameTable> {
        match s.to_ascii_lowercase().as_str() {
            "arkit" | "camel" => Ok(NameTable::Arkit),
            "perfect-sync" | "perfectsync" | "pascal" => Ok(NameTable::PerfectSync),
            "vrm0" => Ok(NameTable::Vrm0),
            _ => Err(Error::Config(format!(
                "name table `{s}`: expected arkit, perfect-sync or vrm0"
            ))),
        }
    }
}

impl NameTable {
    /// The name sent for ARKit shape `i` (canonical order).
    pub fn name(self, i: usize) -> Option<String> {
        let canonical = *ARKIT_NAMES.get(i)?;
        match self {
            NameTable::Arkit => Some(canonical.to_string()),
            NameTable::PerfectSync => arkit_pascal_name(i),
            NameTable::Vrm0 => {
                let preset = VRM0_BLINKS
                    .iter()
                    .chain(&VRM0_VOWELS)
                    .find(|(c, _)| *c == canonical);
                match preset {
                    Some((_, v)) => Some(v.to_string()),
                    None => arkit_pascal_name(i),
                }
            }
        }
    }

    /// Canonical ARKit name → sent name, for every shape whose name differs from the camelCase
    /// one (the form of [`ShapeNames::overrides`]).
    pub fn overrides(self) -> BTreeMap<String, String> {
        (0..ARKIT_NAMES.len())
            .filter_map(|i| {
                let n = self.name(i)?;
                (n != ARKIT_NAMES[i]).then(|| (ARKIT_NAMES[i].to_string(), n))
            })
            .collect()
    }

    /// The table's name as `--names` takes it: `arkit`, `perfect-sync` or `vrm0`.
    pub fn label(self) -> &'static str {
        match self {
            NameTable::Arkit => "arkit",
            NameTable::PerfectSync => "perfect-sync",
            NameTable::Vrm0 => "vrm0",
        }
    }

    /// The [`ShapeNames`] of this table (camelCase plus [`NameTable::overrides`]).
    pub fn shape_names(self) -> ShapeNames {
        ShapeNames {
            case: NameCase::Camel,
            overrides: self.overrides(),
        }
    }
}

/// ARKit index of a shape name of any [`NameTable`], ignoring ASCII case: an ARKit or Perfect
/// Sync name (`jawOpen`, `JawOpen`), or a VRM0 preset with an ARKit slot (`Blink_L`, `Blink_R`,
/// the vowels of [`VRM0_VOWELS`]: `A` → jawOpen, …). `None` for every other name, e.g. the
/// presets of [`VRM0_PRESETS_WITHOUT_SLOT`].
pub fn shape_index_any(name: &str) -> Option<usize> {
    arkit_index(name).or_else(|| vrm0_slot(name))
}

/// ARKit index of a VRM0 preset name with an ARKit slot, ignoring ASCII case.
fn vrm0_slot(name: &str) -> Option<usize> {
    VRM0_BLINKS
        .iter()
        .chain(&VRM0_VOWELS)
        .find(|(_, preset)| preset.eq_ignore_ascii_case(name))
        .and_then(|(canonical, _)| arkit_index(canonical))
}

/// Which shape names a decoder recognises.
#[derive(Clone, Copy, Debug, PartialEq, Eq, Default)]
pub enum NameMatching {
    /// Only the names of `DecoderConfig::names`, i.e. what a facecast sender configured with
    /// the same names sends (ignoring ASCII case).
    #[default]
    Configured,
    /// The configured names and the names of every [`NameTable`] (see [`shape_index_any`]), so
    /// a stream is read whichever table its sender used.
    AnySet,
}

/// How a received shape name maps to the ARKit-52.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub(crate) enum ShapeMatch {
    /// A configured name, or (with [`NameMatching::AnySet`]) an ARKit/Perfect Sync name.
    Name(usize),
    /// A VRM0 preset carried in an ARKit slot ([`NameMatching::AnySet`] only); a shape's own
    /// name wins over it when a frame carries both.
    Alias(usize),
    /// No ARKit slot.
    Unmapped,
}

/// Names resolved for coding: the 52 sent names and a case-insensitive reverse lookup.
#[derive(Clone, Debug)]
pub(crate) struct ResolvedNames {
    pub sent: Vec<String>,
    lookup: HashMap<String, usize>,
    any_set: bool,
}

impl ResolvedNames {
    /// Canonical index of a received name (ignoring ASCII case).
    pub fn index_of(&self, name: &str) -> Option<usize> {
        match self.classify(name) {
            ShapeMatch::Name(i) | ShapeMatch::Alias(i) => Some(i),
            ShapeMatch::Unmapped => None,
        }
    }

    /// How a received name maps (ignoring ASCII case).
    pub fn classify(&self, name: &str) -> ShapeMatch {
        if let Some(i) = self.lookup.get(&name.to_ascii_lowercase()) {
            return ShapeMatch::Name(*i);
        }
        if !self.any_set {
            return ShapeMatch::Unmapped;
        }
        match (arkit_index(name), vrm0_slot(name)) {
            (Some(i), _) => ShapeMatch::Name(i),
            (None, Some(i)) => ShapeMatch::Alias(i),
            (None, None) => ShapeMatch::Unmapped,
        }
    }

    /// The same names, matched as `matching` says.
    pub fn with_matching(mut self, matching: NameMatching) -> ResolvedNames {
        self.any_set = matching == NameMatching::AnySet;
        self
    }
}

impl ShapeNames {
    /// Names in `case` with no overrides.
    pub fn new(case: NameCase) -> ShapeNames {
        ShapeNames {
            case,
            overrides: BTreeMap::new(),
        }
    }

    /// Add an override (builder style).
    pub fn with_override(mut self, canonical: &str, sent: &str) -> ShapeNames {
        self.overrides
            .insert(canonical.to_string(), sent.to_string());
        self
    }

    /// Check the overrides and build the 52 names. Errors if an override's key is not an ARKit
    /// name, its value is empty or holds a NUL, or two shapes would get the same name
    /// (ignoring case, since receivers such as EVMC4U ignore case).
    pub(crate) fn resolve(&self) -> Result<ResolvedNames> {
        let mut sent: Vec<String> = (0..ARKIT_COUNT)
            .map(|i| match self.case {
                NameCase::Camel => ARKIT_NAMES[i].to_string(),
                NameCase::Pascal => arkit_pascal_name(i).unwrap_or_default(),
            })
            .collect();
        for (key, value) in &self.overrides {
            let i = arkit_index(key).ok_or_else(|| {
                Error::Config(format!("name map key `{key}` is not an ARKit shape name"))
            })?;
            if value.is_empty() || value.contains('\0') || value.len() > 128 {
                return Err(Error::Config(format!(
                    "name map value for `{key}` must be 1 to 128 bytes without NUL"
                )));
            }
            sent[i] = value.clone();
        }
        let mut lookup = HashMap::with_capacity(ARKIT_COUNT);
        for (i, name) in sent.iter().enumerate() {
            if let Some(j) = lookup.insert(name.to_ascii_lowercase(), i) {
                return Err(Error::Config(format!(
                    "shapes `{}` and `{}` would both be sent as `{name}`",
                    ARKIT_NAMES[j], ARKIT_NAMES[i]
                )));
            }
        }
        Ok(ResolvedNames {
            sent,
            lookup,
            any_set: false,
        })
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn pascal_and_overrides() {
        let n = ShapeNames::new(NameCase::Pascal)
            .with_override("jawopen", "A")
            .resolve()
            .unwrap();
        assert_eq!(n.sent[0], "EyeBlinkLeft");
        assert_eq!(n.sent[17], "A");
        assert_eq!(n.index_of("a"), Some(17));
        assert_eq!(n.index_of("JawOpen"), None);
        assert_eq!(n.index_of("eyeblinkleft"), Some(0));
    }

    #[test]
    fn bad_overrides() {
        let r = |k: &str, v: &str| ShapeNames::default().with_override(k, v).resolve();
        assert!(r("jawOpenWide", "x").is_err());
        assert!(r("jawOpen", "").is_err());
        let e = r("jawOpen", "MouthClose").unwrap_err().to_string();
        assert!(e.contains("both"), "{e}");
    }

    #[test]
    fn name_tables() {
        assert_eq!(NameTable::PerfectSync.name(17).unwrap(), "JawOpen");
        assert_eq!(NameTable::Vrm0.name(0).unwrap(), "Blink_L");
        assert_eq!(NameTable::Vrm0.name(7).unwrap(), "Blink_R");
        assert_eq!(NameTable::Vrm0.name(17).unwrap(), "A");
        assert_eq!(NameTable::Vrm0.name(20).unwrap(), "U");
        assert_eq!(NameTable::Vrm0.name(51).unwrap(), "TongueOut");
        assert_eq!(NameTable::Arkit.name(52), None);
        assert_eq!(NameTable::Arkit.overrides().len(), 0);
        assert_eq!(NameTable::PerfectSync.overrides().len(), 52);
        assert_eq!(
            NameTable::Vrm0.shape_names().resolve().unwrap().sent[19],
            "O"
        );
        assert!("vrm1".parse::<NameTable>().is_err());
        assert_eq!(
            "Perfect-Sync".parse::<NameTable>().unwrap(),
            NameTable::PerfectSync
        );
    }

    #[test]
    fn any_table_names_map_to_arkit_slots() {
        for t in [NameTable::Arkit, NameTable::PerfectSync, NameTable::Vrm0] {
            for i in 0..ARKIT_COUNT {
                let n = t.name(i).unwrap();
                assert_eq!(shape_index_any(&n), Some(i), "{t:?} {n}");
                assert_eq!(shape_index_any(&n.to_ascii_uppercase()), Some(i), "{n}");
            }
        }
        assert_eq!(shape_index_any("blink_l"), Some(0));
        assert_eq!(shape_index_any("o"), Some(19));
        for p in VRM0_PRESETS_WITHOUT_SLOT {
            assert_eq!(shape_index_any(p), None, "{p}");
        }
        assert_eq!(shape_index_any("Blink_LL"), None);
    }

    #[test]
    fn matching_configured_or_any_set() {
        let vrm0 = NameTable::Vrm0.shape_names().resolve().unwrap();
        assert_eq!(vrm0.classify("a"), ShapeMatch::Name(17));
        assert_eq!(vrm0.classify("JawOpen"), ShapeMatch::Unmapped);
        let any = vrm0.with_matching(NameMatching::AnySet);
        assert_eq!(any.classify("JawOpen"), ShapeMatch::Name(17));
        assert_eq!(any.classify("A"), ShapeMatch::Name(17));
        assert_eq!(any.classify("Joy"), ShapeMatch::Unmapped);
        let camel = ShapeNames::default()
            .resolve()
            .unwrap()
            .with_matching(NameMatching::AnySet);
        assert_eq!(camel.classify("A"), ShapeMatch::Alias(17));
        assert_eq!(camel.classify("BLINK_R"), ShapeMatch::Alias(7));
        assert_eq!(camel.classify("EyeBlinkRight"), ShapeMatch::Name(7));
        assert_eq!(camel.index_of("u"), Some(20));
        let strict = ShapeNames::default().resolve().unwrap();
        assert_eq!(strict.index_of("A"), None);
    }
}
