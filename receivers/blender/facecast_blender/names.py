"""ARKit-52 names (PROTOCOL.md §5) and matching them to a rig's shape keys. No bpy."""

import json

ARKIT_NAMES = (
    "eyeBlinkLeft", "eyeLookDownLeft", "eyeLookInLeft", "eyeLookOutLeft", "eyeLookUpLeft",
    "eyeSquintLeft", "eyeWideLeft", "eyeBlinkRight", "eyeLookDownRight", "eyeLookInRight",
    "eyeLookOutRight", "eyeLookUpRight", "eyeSquintRight", "eyeWideRight", "jawForward",
    "jawLeft", "jawRight", "jawOpen", "mouthClose", "mouthFunnel", "mouthPucker", "mouthLeft",
    "mouthRight", "mouthSmileLeft", "mouthSmileRight", "mouthFrownLeft", "mouthFrownRight",
    "mouthDimpleLeft", "mouthDimpleRight", "mouthStretchLeft", "mouthStretchRight",
    "mouthRollLower", "mouthRollUpper", "mouthShrugLower", "mouthShrugUpper", "mouthPressLeft",
    "mouthPressRight", "mouthLowerDownLeft", "mouthLowerDownRight", "mouthUpperUpLeft",
    "mouthUpperUpRight", "browDownLeft", "browDownRight", "browInnerUp", "browOuterUpLeft",
    "browOuterUpRight", "cheekPuff", "cheekSquintLeft", "cheekSquintRight", "noseSneerLeft",
    "noseSneerRight", "tongueOut",
)
assert len(ARKIT_NAMES) == 52

# Lower-cased name -> slot. camelCase and PascalCase (Perfect Sync) differ only in case.
ARKIT_INDEX = {name.lower(): i for i, name in enumerate(ARKIT_NAMES)}


def arkit_slot(name):
    """The ARKit slot of a shape name (any case), or None."""
    return ARKIT_INDEX.get(name.lower())


def load_name_map(source):
    """A name map {"arkitName": "shapeKeyName"} from a dict, a JSON file path or None.

    Keys are matched to ARKit names ignoring case; unknown keys are an error so a typo
    in the map does not silently leave a shape unanimated."""
    if source is None or source == "":
        return {}
    if isinstance(source, dict):
        raw = source
    else:
        with open(source, "r", encoding="utf-8") as f:
            raw = json.load(f)
    if not isinstance(raw, dict):
        raise ValueError("name map must be a JSON object {\"arkitName\": \"shapeKeyName\"}")
    out = {}
    for key, value in raw.items():
        slot = arkit_slot(str(key))
        if slot is None:
            raise ValueError("name map: %r is not an ARKit-52 name" % key)
        if not isinstance(value, str) or not value:
            raise ValueError("name map: the shape key for %r must be a non-empty string" % key)
        out[ARKIT_NAMES[slot]] = value
    return out


def match_shape_keys(key_names, name_map=None):
    """Map each ARKit slot to one of `key_names` (a rig's shape key names).

    A name-map entry wins (exact name first, then ignoring case); otherwise the ARKit
    name itself ignoring case (so `jawOpen`, `JawOpen`, `JAWOPEN` all match).
    Returns (slot -> key name, list of ARKit names left unmatched)."""
    name_map = name_map or {}
    exact = set(key_names)
    folded = {}
    for name in key_names:
        folded.setdefault(name.lower(), name)  # first one wins on a case clash
    matched = {}
    missing = []
    for slot, arkit in enumerate(ARKIT_NAMES):
        wanted = name_map.get(arkit, arkit)
        if wanted in exact:
            matched[slot] = wanted
        elif wanted.lower() in folded:
            matched[slot] = folded[wanted.lower()]
        else:
            missing.append(arkit)
    return matched, missing
