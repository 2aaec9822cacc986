#!/usr/bin/env python3
"""Cross-check facecast's Live Link Face coder (protocol/src/livelink.rs) with pylivelinkface 0.1,
an independent Python implementation, and write the fixtures protocol/tests/livelink.rs reads
(so the Rust tests need no Python):

  (a) pylivelinkface ENCODES a packet with known, distinct values:
        protocol/tests/data/livelink/pylivelinkface_encoded.bin   its bytes
        protocol/tests/data/livelink/pylivelinkface_encoded.json  the values it was given
      The Rust test decodes the bytes to those values and re-encodes them byte for byte.
  (b) pylivelinkface DECODES the packet facecast encoded,
        protocol/tests/data/livelink/facecast_encoded.{bin,json}  (written by
        `FACECAST_WRITE_LIVELINK_FIXTURES=1 cargo test -p facecast-protocol --test livelink`),
      checks the result against facecast_encoded.json and records what it decoded in
        protocol/tests/data/livelink/pylivelinkface_decoded.json
      which the Rust test compares with its own packet.

    pip install pylivelinkface==0.1 timecode numpy
    python3 scripts/livelink_fixture.py

Exits non-zero if pylivelinkface is not version 0.1 or decodes facecast's packet to anything
other than the values facecast put in.

How pylivelinkface's packets are the Live Link Face format: its encoder packs the version as a
little-endian u32 (06 00 00 00) and then the bytes of its uuid, which it prefixes with `$`. With
a 36-character uuid that is byte 06 (the u8 version), then 00 00 00 24 (the big-endian i32 length
36, whose low byte 0x24 is the `$`), then the 36 uuid bytes: exactly the format, but only for a
36-byte device id. Its decoder reads the same fixed offsets (version from bytes 0..4, "uuid" =
bytes 4..41 including the `$`, subject length at 41), which is why facecast's default device id
is 36 characters long.
"""

import datetime
import importlib.metadata
import json
import pathlib
import struct
import sys
import types

import pylivelinkface.pylivelinkface as pll
from pylivelinkface import FaceBlendShape, PyLiveLinkFace
from timecode import Timecode

DATA = pathlib.Path(__file__).resolve().parent.parent / "protocol" / "tests" / "data" / "livelink"

SUBJECT = "pylivelinkface-fixture"
DEVICE_ID = "0f8fad5b-d9cb-469f-a165-70867728950e"  # 36 characters, as the format needs
FPS = 60  # pylivelinkface sends denominator int(fps / 60), which is 0 below 60 fps
# Angles: HeadYaw, HeadPitch, HeadRoll, LeftEye..., RightEye... (signed, distinct).
ANGLES = [0.1, -0.2, 0.3, -0.15, 0.25, -0.05, 0.12, -0.22, 0.07]
# pylivelinkface's encoder stamps the packet with the wall clock; a fixed one keeps the
# fixture reproducible.
CLOCK = datetime.datetime(2025, 6, 1, 12, 34, 56, 250000)


def f32(x):
    """x rounded to float32, as the packet carries it."""
    return struct.unpack(">f", struct.pack(">f", x))[0]


def f32_bits(x):
    return struct.unpack(">I", struct.pack(">f", x))[0]


class FixedClock(datetime.datetime):
    @classmethod
    def now(cls, tz=None):
        return CLOCK


def write_json(path, value):
    path.write_text(json.dumps(value, indent=2) + "\n")


def encode_with_pylivelinkface():
    pll.datetime = types.SimpleNamespace(datetime=FixedClock)
    face = PyLiveLinkFace(name=SUBJECT, uuid=DEVICE_ID, fps=FPS)
    values = [i / 100 for i in range(52)] + ANGLES
    for i, v in enumerate(values):
        face.set_blendshape(FaceBlendShape(i), v, no_filter=True)
    data = face.encode()

    # What pylivelinkface puts in the frame time: the frame count of its timecode string for
    # the clock, its constant sub-frame (packed as the u32 1056060032, i.e. the bits of an f32)
    # and the rate fps / int(fps / 60).
    now = CLOCK
    frame = Timecode(FPS, f"{now.hour}:{now.minute}:{now.second}:{now.microsecond * 0.001}").frames
    subframe = struct.unpack(">f", struct.pack(">I", face._sub_frame))[0]
    expected = {
        "device_id": DEVICE_ID,
        "subject": SUBJECT,
        "frame": frame,
        "subframe": subframe,
        "rate": [FPS, int(FPS / 60)],
        "curves": [f32(v) for v in values],
        # pylivelinkface's own names for the 61 slots, for the Rust test to compare.
        "curve_names": [FaceBlendShape(i).name for i in range(61)],
    }
    (DATA / "pylivelinkface_encoded.bin").write_bytes(data)
    write_json(DATA / "pylivelinkface_encoded.json", expected)
    print(
        f"(a) pylivelinkface encoded {len(data)} bytes: device id {DEVICE_ID!r}, subject "
        f"{SUBJECT!r}, frame {frame}, sub-frame {subframe!r} (bits {face._sub_frame}), rate "
        f"{FPS}/{int(FPS / 60)}, curve 17 = {expected['curves'][17]!r}, HeadPitch = "
        f"{expected['curves'][53]!r}"
    )
    print(f"    first bytes {data[:8].hex(' ')} (version 06, length 00 00 00 24 = 36)")


def decode_with_pylivelinkface():
    bin_path = DATA / "facecast_encoded.bin"
    if not bin_path.exists():
        sys.exit(
            f"{bin_path} is missing: run `FACECAST_WRITE_LIVELINK_FIXTURES=1 cargo test -p "
            "facecast-protocol --test livelink` first"
        )
    data = bin_path.read_bytes()
    want = json.loads((DATA / "facecast_encoded.json").read_text())
    found, face = PyLiveLinkFace.decode(data)
    record = {
        "decoder": "pylivelinkface 0.1 PyLiveLinkFace.decode",
        "packet_hex": data.hex(),
        "found_face": found,
        "version": face._version,
        "uuid": face.uuid,
        "name": face.name,
        "frame": face._frames,
        "subframe": face._sub_frame,
        "fps": face.fps,
        "denominator": face._denominator,
        "curves": list(face._blend_shapes),
    }

    problems = []

    def check(what, got, expected):
        if got != expected:
            problems.append(f"{what}: pylivelinkface decoded {got!r}, facecast sent {expected!r}")

    check("found a face", found, True)
    check("version", record["version"], 6)
    # The decoder's "uuid" includes the length's low byte, `$`.
    check("uuid", record["uuid"], "$" + want["device_id"])
    check("subject", record["name"], want["subject"])
    check("frame", record["frame"], want["frame"])
    check("sub-frame bits", f32_bits(record["subframe"]), f32_bits(want["subframe"]))
    check("rate", [record["fps"], record["denominator"]], want["rate"])
    check("curve count", len(record["curves"]), len(want["curves"]))
    bit_equal = 0
    for i, (got, exp) in enumerate(zip(record["curves"], want["curves"])):
        # Bits, so that -0.0 and 0.0 count as different.
        if f32_bits(got) == f32_bits(exp):
            bit_equal += 1
        else:
            check(f"curve {FaceBlendShape(i).name}", got, exp)
    record["matches_facecast_json"] = not problems
    write_json(DATA / "pylivelinkface_decoded.json", record)

    print(
        f"(b) pylivelinkface decoded facecast's {len(data)}-byte packet: version "
        f"{record['version']}, uuid {record['uuid']!r}, subject {record['name']!r}, frame "
        f"{record['frame']}, sub-frame {record['subframe']!r}, rate {record['fps']}/"
        f"{record['denominator']}, {bit_equal}/{len(want['curves'])} curves bit-identical"
    )
    if problems:
        print("MISMATCH:\n  " + "\n  ".join(problems), file=sys.stderr)
        sys.exit(1)
    print("    all fields match facecast_encoded.json")


def main():
    version = importlib.metadata.version("pylivelinkface")
    if version != "0.1":
        sys.exit(f"pylivelinkface {version} is installed; these fixtures are for 0.1")
    DATA.mkdir(parents=True, exist_ok=True)
    encode_with_pylivelinkface()
    decode_with_pylivelinkface()


if __name__ == "__main__":
    main()
