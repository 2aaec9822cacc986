//! Blendshape names on the wire: camelCase (Apple) or PascalCase (VRM Perfect Sync, Unreal),
//! plus per-shape overrides for avatars whose clips are named differently.

use std::collections::{BTreeMap, HashMap};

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

/// Names resolved for coding: the 52 sent names and a case-insensitive reverse lookup.
#[derive(Clone, Debug)]
pub(crate) struct ResolvedNames {
    pub sent: Vec<String>,
    lookup: HashMap<String, usize>,
}

impl ResolvedNames {
    /// Canonical index of a received name (ignoring ASCII case).
    pub fn index_of(&self, name: &str) -> Option<usize> {
        self.lookup.get(&name.to_ascii_lowercase()).copied()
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
        Ok(ResolvedNames { sent, lookup })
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
}
