//! The 52 ARKit blendshapes, by Apple's `ARFaceAnchor.BlendShapeLocation` identifiers, in the
//! canonical order shared by Unreal's `EARFaceBlendShape` and Live Link Face.

/// Number of ARKit blendshapes.
pub const ARKIT_COUNT: usize = 52;

/// The 52 ARKit blendshape names (camelCase, Apple's spelling) in canonical order.
///
/// The PascalCase spelling used by VRM "Perfect Sync" clips and Unreal is the same string with
/// its first letter upper-cased; see [`arkit_pascal_name`].
pub const ARKIT_NAMES: [&str; ARKIT_COUNT] = [
    "eyeBlinkLeft",
    "eyeLookDownLeft",
    "eyeLookInLeft",
    "eyeLookOutLeft",
    "eyeLookUpLeft",
    "eyeSquintLeft",
    "eyeWideLeft",
    "eyeBlinkRight",
    "eyeLookDownRight",
    "eyeLookInRight",
    "eyeLookOutRight",
    "eyeLookUpRight",
    "eyeSquintRight",
    "eyeWideRight",
    "jawForward",
    "jawLeft",
    "jawRight",
    "jawOpen",
    "mouthClose",
    "mouthFunnel",
    "mouthPucker",
    "mouthLeft",
    "mouthRight",
    "mouthSmileLeft",
    "mouthSmileRight",
    "mouthFrownLeft",
    "mouthFrownRight",
    "mouthDimpleLeft",
    "mouthDimpleRight",
    "mouthStretchLeft",
    "mouthStretchRight",
    "mouthRollLower",
    "mouthRollUpper",
    "mouthShrugLower",
    "mouthShrugUpper",
    "mouthPressLeft",
    "mouthPressRight",
    "mouthLowerDownLeft",
    "mouthLowerDownRight",
    "mouthUpperUpLeft",
    "mouthUpperUpRight",
    "browDownLeft",
    "browDownRight",
    "browInnerUp",
    "browOuterUpLeft",
    "browOuterUpRight",
    "cheekPuff",
    "cheekSquintLeft",
    "cheekSquintRight",
    "noseSneerLeft",
    "noseSneerRight",
    "tongueOut",
];

/// The PascalCase spelling of shape `index` (e.g. `JawOpen`), as VRM Perfect Sync clips and
/// Unreal's `EARFaceBlendShape` name it. Returns `None` for an index outside `0..52`.
pub fn arkit_pascal_name(index: usize) -> Option<String> {
    let name = ARKIT_NAMES.get(index)?;
    let mut chars = name.chars();
    let first = chars.next()?;
    Some(first.to_ascii_uppercase().to_string() + chars.as_str())
}

/// Index of an ARKit shape by name, ignoring ASCII case (so `jawOpen`, `JawOpen` and `jawopen`
/// all match), because receivers and senders in the field disagree on case.
pub fn arkit_index(name: &str) -> Option<usize> {
    ARKIT_NAMES
        .iter()
        .position(|n| n.eq_ignore_ascii_case(name))
}

/// Lip gap below which a frame's lips count as closed (facecast's evaluation and training).
pub const CLOSED_LIP_GAP: f32 = 0.05;

/// The ARKit channels that say how far apart the lips are, at their positions in a frame row.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct LipChannels {
    /// `jawOpen`.
    pub jaw_open: usize,
    /// `mouthClose`.
    pub mouth_close: usize,
    /// `mouthLowerDownLeft`, `mouthLowerDownRight`.
    pub lower_down: [usize; 2],
    /// `mouthUpperUpLeft`, `mouthUpperUpRight`.
    pub upper_up: [usize; 2],
}

impl LipChannels {
    /// The lip channels of `layout`'s ARKit group; `None` without one.
    pub fn of(layout: &crate::Layout) -> Option<Self> {
        let r = layout.range(crate::GroupKind::Arkit)?;
        let at = |n: &str| arkit_index(n).map(|i| r.start + i);
        Some(Self {
            jaw_open: at("jawOpen")?,
            mouth_close: at("mouthClose")?,
            lower_down: [at("mouthLowerDownLeft")?, at("mouthLowerDownRight")?],
            upper_up: [at("mouthUpperUpLeft")?, at("mouthUpperUpRight")?],
        })
    }

    /// Lip gap of a frame row, in blendshape units: the jaw opens the lips unless mouthClose
    /// seals them against it; lowering the lower lip or raising the upper lip opens them
    /// further. `max(0, jawOpen − mouthClose) + ½·mean(mouthLowerDown) + ½·mean(mouthUpperUp)`.
    pub fn gap(&self, row: &[f32]) -> f32 {
        (row[self.jaw_open] - row[self.mouth_close]).max(0.0)
            + 0.25 * (row[self.lower_down[0]] + row[self.lower_down[1]])
            + 0.25 * (row[self.upper_up[0]] + row[self.upper_up[1]])
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn names_are_unique_and_canonical_endpoints_match() {
        let mut seen = std::collections::HashSet::new();
        for n in ARKIT_NAMES {
            assert!(seen.insert(n.to_ascii_lowercase()), "duplicate {n}");
        }
        assert_eq!(ARKIT_NAMES[0], "eyeBlinkLeft");
        assert_eq!(ARKIT_NAMES[17], "jawOpen");
        assert_eq!(ARKIT_NAMES[43], "browInnerUp");
        assert_eq!(ARKIT_NAMES[51], "tongueOut");
    }

    #[test]
    fn pascal_and_lookup() {
        assert_eq!(arkit_pascal_name(17).as_deref(), Some("JawOpen"));
        assert_eq!(arkit_pascal_name(52), None);
        assert_eq!(arkit_index("JawOpen"), Some(17));
        assert_eq!(arkit_index("MOUTHCLOSE"), Some(18));
        assert_eq!(arkit_index("jaw_open"), None);
    }

    #[test]
    fn lip_gap_reads_the_arkit_group_where_it_lies() {
        use crate::{Group, Layout};
        // Jaw (3) then ARKit: the ARKit channels start at 3.
        let layout = Layout::new(vec![Group::Jaw, Group::Arkit]).unwrap();
        let c = LipChannels::of(&layout).unwrap();
        assert_eq!((c.jaw_open, c.mouth_close), (3 + 17, 3 + 18));
        let mut row = vec![0f32; layout.len()];
        row[c.jaw_open] = 0.4;
        row[c.mouth_close] = 0.3;
        assert!((c.gap(&row) - 0.1).abs() < 1e-6);
        // mouthClose beyond the jaw seals the lips, it does not make the gap negative.
        row[c.mouth_close] = 0.6;
        assert_eq!(c.gap(&row), 0.0);
        for (i, k) in [c.lower_down, c.upper_up].concat().into_iter().enumerate() {
            row[k] = 0.1 * (i + 1) as f32;
        }
        assert!((c.gap(&row) - 0.25 * (0.1 + 0.2 + 0.3 + 0.4)).abs() < 1e-6);
        assert!(c.gap(&row) > CLOSED_LIP_GAP);
        assert_eq!(
            LipChannels::of(&Layout::new(vec![Group::Jaw]).unwrap()),
            None
        );
    }
}
