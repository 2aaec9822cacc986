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
}
