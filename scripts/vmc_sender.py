#!/usr/bin/env python3
"""A plain VMC Performer (not facecast): sends N frames of VMC protocol messages with python-osc.

Each frame is, in this order:
  /VMC/Ext/OK (i 1), /VMC/Ext/T (f time), /VMC/Ext/Root/Pos (s "root", 7 f),
  /VMC/Ext/Bone/Pos for Hips, Neck, Head (s name, 3 f position, 4 f quaternion),
  /VMC/Ext/Blend/Val (s name, f value) for the 52 Perfect Sync clips (or --names vrm0: Blink_L,
  Blink_R and the vowels A I U E O in their ARKit slots, Perfect Sync names for the rest),
  optionally the VRM0 presets Neutral, Joy, Blink (--extra-presets; they have no ARKit slot),
  /VMC/Ext/Blend/Apply.
No facecast frame header is sent. A frame is one bundle (pythonosc's osc_bundle_builder) or, with
--unbundled, one datagram per message (SimpleUDPClient.send_message).

For every frame sent, one JSON line goes to stdout:
  {"frame": k, "time": t, "blend": [52 values, ARKit canonical order],
   "neck": [qx, qy, qz, qw], "head": [qx, qy, qz, qw]}
so a test can compare what a receiver decoded with what was sent.

Example: python3 scripts/vmc_sender.py --port 39539 --frames 300 --interval 0.033
"""

import argparse
import json
import math
import sys
import time

try:
    from pythonosc import osc_bundle_builder, osc_message_builder
    from pythonosc.udp_client import SimpleUDPClient
except ImportError:  # pragma: no cover - reported to the caller
    sys.exit("vmc_sender.py needs python-osc: pip install python-osc")

# ARKit-52 in canonical order (PROTOCOL.md section 5).
ARKIT = (
    "eyeBlinkLeft eyeLookDownLeft eyeLookInLeft eyeLookOutLeft eyeLookUpLeft eyeSquintLeft "
    "eyeWideLeft eyeBlinkRight eyeLookDownRight eyeLookInRight eyeLookOutRight eyeLookUpRight "
    "eyeSquintRight eyeWideRight jawForward jawLeft jawRight jawOpen mouthClose mouthFunnel "
    "mouthPucker mouthLeft mouthRight mouthSmileLeft mouthSmileRight mouthFrownLeft "
    "mouthFrownRight mouthDimpleLeft mouthDimpleRight mouthStretchLeft mouthStretchRight "
    "mouthRollLower mouthRollUpper mouthShrugLower mouthShrugUpper mouthPressLeft "
    "mouthPressRight mouthLowerDownLeft mouthLowerDownRight mouthUpperUpLeft mouthUpperUpRight "
    "browDownLeft browDownRight browInnerUp browOuterUpLeft browOuterUpRight cheekPuff "
    "cheekSquintLeft cheekSquintRight noseSneerLeft noseSneerRight tongueOut"
).split()
assert len(ARKIT) == 52

VRM0 = {
    "eyeBlinkLeft": "Blink_L",
    "eyeBlinkRight": "Blink_R",
    "jawOpen": "A",
    "mouthStretchLeft": "I",
    "mouthPucker": "U",
    "mouthStretchRight": "E",
    "mouthFunnel": "O",
}


def clip_name(canonical, names):
    if names == "vrm0" and canonical in VRM0:
        return VRM0[canonical]
    return canonical[0].upper() + canonical[1:]


def unit_quaternion(axis, angle_sin):
    """A unit quaternion with sine part `angle_sin` on `axis` (0, 1 or 2)."""
    q = [0.0, 0.0, 0.0, math.sqrt(1.0 - angle_sin * angle_sin)]
    q[axis] = angle_sin
    return q


def frame_messages(k, fps, names, extra_presets):
    t = k / fps
    blend = [((k * 7 + i * 3) % 100) / 100.0 for i in range(52)]
    neck = unit_quaternion(0, 0.01 * (k % 20))
    head = unit_quaternion(1, 0.02 * (k % 10) + 0.01)
    msgs = [
        ("/VMC/Ext/OK", [1]),
        ("/VMC/Ext/T", [float(t)]),
        ("/VMC/Ext/Root/Pos", ["root", 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        ("/VMC/Ext/Bone/Pos", ["Hips", 0.0, 1.0, 0.0, 0.0, 0.0, 0.0, 1.0]),
        ("/VMC/Ext/Bone/Pos", ["Neck", 0.0, 0.1, 0.0] + neck),
        ("/VMC/Ext/Bone/Pos", ["Head", 0.0, 0.08, 0.0] + head),
    ]
    for canonical, v in zip(ARKIT, blend):
        msgs.append(("/VMC/Ext/Blend/Val", [clip_name(canonical, names), v]))
    if extra_presets:
        for preset in ("Neutral", "Joy", "Blink"):
            msgs.append(("/VMC/Ext/Blend/Val", [preset, 0.5]))
    msgs.append(("/VMC/Ext/Blend/Apply", []))
    record = {"frame": k, "time": t, "blend": blend, "neck": neck, "head": head}
    return msgs, record


def build(address, args):
    m = osc_message_builder.OscMessageBuilder(address=address)
    for a in args:
        if isinstance(a, str):
            m.add_arg(a, arg_type="s")
        elif isinstance(a, int):
            m.add_arg(a, arg_type="i")
        else:
            m.add_arg(float(a), arg_type="f")
    return m.build()


def main():
    p = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    p.add_argument("--host", default="127.0.0.1")
    p.add_argument("--port", type=int, default=39539)
    p.add_argument("--frames", type=int, default=30)
    p.add_argument("--fps", type=float, default=30.0, help="stream time step of /VMC/Ext/T")
    p.add_argument("--interval", type=float, default=0.002, help="seconds between frames")
    p.add_argument("--unbundled", action="store_true", help="one datagram per message")
    p.add_argument("--names", choices=["perfect-sync", "vrm0"], default="perfect-sync")
    p.add_argument("--extra-presets", action="store_true",
                   help="also send the VRM0 presets Neutral, Joy, Blink (no ARKit slot)")
    a = p.parse_args()

    client = SimpleUDPClient(a.host, a.port)
    for k in range(a.frames):
        msgs, record = frame_messages(k, a.fps, a.names, a.extra_presets)
        if a.unbundled:
            for address, args in msgs:
                client.send_message(address, args)
        else:
            b = osc_bundle_builder.OscBundleBuilder(osc_bundle_builder.IMMEDIATELY)
            for address, args in msgs:
                b.add_content(build(address, args))
            client.send(b.build())
        print(json.dumps(record), flush=True)
        if a.interval > 0:
            time.sleep(a.interval)


if __name__ == "__main__":
    main()
