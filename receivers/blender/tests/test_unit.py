"""Unit tests of the bpy-free modules: OSC parsing, frame reassembly, recordings,
coordinates, names. Run with plain python3 (no Blender):

    python3 receivers/blender/tests/test_unit.py
"""

import math
import os
import random
import struct
import sys
import tempfile
import unittest

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, os.path.dirname(HERE))
FIXTURES = os.path.normpath(os.path.join(HERE, "..", "..", "fixtures"))

from facecast_blender import coords, names  # noqa: E402
from facecast_blender.frames import FrameDecoder  # noqa: E402
from facecast_blender.osc import OscError, encode_bundle, encode_message, parse_datagram  # noqa: E402
from facecast_blender.recording import RecordingError, read_csv, read_json, read_recording  # noqa: E402

NS = "/facecast/default"


def f32(x):
    return struct.unpack(">f", struct.pack(">f", x))[0]


def header(index, time=None, part=0, parts=1, count=1, stream=7, ns=NS):
    address = "/VMC/Thru/facecast/frame" if ns == "vmc" else ns + "/frame"
    args = [index, float(index / 30.0 if time is None else time), part, parts, count]
    if stream is not None:
        args.append(stream)
    return encode_message(address, *args)


def arkit_frame(index, values, stream=7):
    return encode_bundle([header(index, stream=stream), encode_message(NS + "/arkit", *values)])


def weights(seed):
    rng = random.Random(seed)
    return [f32(rng.random()) for _ in range(52)]


class OscTests(unittest.TestCase):
    def test_message_roundtrip(self):
        data = encode_message("/a/b", 1, -2, 0.5, "hello", "")
        self.assertEqual(len(data) % 4, 0)
        (m,) = parse_datagram(data)
        self.assertEqual(m.address, "/a/b")
        self.assertEqual(m.args, [1, -2, 0.5, "hello", ""])
        self.assertIsNone(m.timetag)

    def test_nested_bundles(self):
        inner = encode_bundle([encode_message("/x", 1.0)], timetag=5)
        data = encode_bundle([encode_message("/a", 1), inner, encode_message("/b", "s")], timetag=9)
        msgs = parse_datagram(data)
        self.assertEqual([m.address for m in msgs], ["/a", "/x", "/b"])
        self.assertEqual([m.timetag for m in msgs], [9, 5, 9])
        self.assertEqual(msgs[0].bundle, msgs[2].bundle)
        self.assertNotEqual(msgs[0].bundle, msgs[1].bundle)

    def test_depth_limit(self):
        data = encode_message("/deep", 1)
        for _ in range(4):
            data = encode_bundle([data])
        parse_datagram(data)  # 4 deep is allowed
        with self.assertRaisesRegex(OscError, "nested"):
            parse_datagram(encode_bundle([data]))

    def test_malformed(self):
        good = encode_message("/a", 1, 2.0, "x")
        cases = {
            "empty": b"",
            "length": good + b"\x00",
            "no slash": encode_message("/a", 1).replace(b"/a", b"xa"),
            "type tag d": b"/a\x00\x00,d\x00\x00" + b"\x00" * 8,
            "truncated arg": good[:-4 - 4],
            "trailing": good + b"\x00\x00\x00\x00",
            "unterminated": b"/abc",
            "bad element size": b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", 400) + good,
            "negative size": b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", -4) + good,
            "odd size": b"#bundle\x00" + b"\x00" * 8 + struct.pack(">i", 3) + good,
            "short bundle": b"#bundle\x00\x00\x00\x00\x00",
            "no tags": b"/abc\x00\x00\x00\x00",
            "bad padding": b"/a\x00X,i\x00\x00\x00\x00\x00\x01",
            "not utf8": b"/\xff\x00\x00,\x00\x00\x00",
        }
        for name, data in cases.items():
            with self.subTest(name):
                with self.assertRaises(OscError):
                    parse_datagram(data)

    def test_against_python_osc(self):
        try:
            from pythonosc.osc_bundle_builder import OscBundleBuilder
            from pythonosc.osc_message_builder import OscMessageBuilder
        except ImportError:
            self.skipTest("python-osc not installed")
        mb = OscMessageBuilder(address="/facecast/default/arkit")
        for v in weights(3):
            mb.add_arg(v, "f")
        mb2 = OscMessageBuilder(address="/VMC/Ext/Blend/Val")
        mb2.add_arg("JawOpen")
        mb2.add_arg(0.25, "f")
        bb = OscBundleBuilder(1)
        bb.add_content(mb.build())
        bb.add_content(mb2.build())
        msgs = parse_datagram(bb.build().dgram)
        self.assertEqual(msgs[0].args, weights(3))
        self.assertEqual(msgs[1].args, ["JawOpen", 0.25])


class FrameTests(unittest.TestCase):
    def test_bundled_array(self):
        d = FrameDecoder("arkit")
        (fr,) = d.feed(arkit_frame(3, weights(1)))
        self.assertEqual((fr.index, fr.stream), (3, 7))
        self.assertEqual(fr.arkit, weights(1))
        self.assertEqual(d.stats["frames"], 1)

    def test_multipart_out_of_order(self):
        d = FrameDecoder("flame")
        w = weights(2)
        p0 = encode_bundle([header(5, part=0, parts=2, count=1), encode_message(NS + "/arkit", *w)])
        p1 = encode_bundle([header(5, part=1, parts=2, count=2), encode_message(NS + "/neck", 0.1, 0.2, 0.3),
                            encode_message(NS + "/jaw", 0.05, 0.0, 0.0)])
        self.assertEqual(d.feed(p1), [])
        (fr,) = d.feed(p0)
        self.assertEqual(fr.arkit, w)
        self.assertEqual(fr.neck, (f32(0.1), f32(0.2), f32(0.3)))
        self.assertEqual(fr.jaw, (f32(0.05), 0.0, 0.0))

    def test_unbundled_per_shape(self):
        d = FrameDecoder("arkit")
        w = weights(4)
        self.assertEqual(d.feed(header(0, parts=53, count=0)), [])
        out = []
        for name, v in zip(names.ARKIT_NAMES, w):
            # Perfect Sync (PascalCase) names are matched ignoring case.
            out += d.feed(encode_message(NS + "/arkit/" + name[0].upper() + name[1:], v))
        self.assertEqual(len(out), 1)
        self.assertEqual(out[0].arkit, w)

    def test_vmc(self):
        d = FrameDecoder("vmc")
        # FLAME neck turn of +0.3 about Y is -0.3 about Unity Y (PROTOCOL §6).
        s = math.sin(0.15)
        msgs = [header(0, ns="vmc", count=4), encode_message("/VMC/Ext/OK", 1),
                encode_message("/VMC/Ext/Bone/Pos", "Head", 0.0, 0.08, 0.0, 0.0, -s, 0.0, math.cos(0.15)),
                encode_message("/VMC/Ext/Blend/Val", "JawOpen", 0.5),
                encode_message("/VMC/Ext/Blend/Apply")]
        (fr,) = d.feed(encode_bundle(msgs))
        self.assertAlmostEqual(fr.neck[1], 0.3, places=6)
        self.assertAlmostEqual(fr.neck[0], 0.0, places=9)
        self.assertEqual(fr.arkit[17], 0.5)
        self.assertIsNone(fr.arkit[0])  # not sent, not invented

    def test_stream_supersede(self):
        d = FrameDecoder("arkit")
        w = weights(5)
        old_part = encode_bundle([header(9, part=0, parts=2, count=1, stream=1), encode_message(NS + "/arkit", *w)])
        self.assertEqual(d.feed(old_part), [])
        self.assertEqual(len(d.feed(arkit_frame(0, w, stream=2))), 1)
        self.assertEqual(d.stats["incomplete"], 1)  # stream 1's waiting frame dropped
        self.assertEqual(d.feed(arkit_frame(10, w, stream=1)), [])  # late datagram of stream 1
        self.assertEqual(d.stats["superseded"], 1)
        self.assertEqual(len(d.feed(arkit_frame(1, w, stream=2))), 1)

    def test_old_header_without_stream(self):
        d = FrameDecoder("arkit")
        data = encode_bundle([header(0, stream=None), encode_message(NS + "/arkit", *weights(6))])
        self.assertEqual(len(d.feed(data)), 1)

    def test_bad_frames_are_counted(self):
        d = FrameDecoder("arkit")
        w = weights(7)
        cases = {
            "truncated": encode_bundle([header(0, count=2), encode_message(NS + "/arkit", *w)]),
            "bad-arguments": arkit_frame(1, w[:51]),
            "non-finite": arkit_frame(2, w[:51] + [float("nan")]),
            "bad-header": encode_bundle([encode_message(NS + "/frame", 1.0, 2.0), encode_message(NS + "/arkit", *w)]),
            "missing-header": encode_bundle([encode_message(NS + "/arkit", *w), header(3)]),
            "not-osc": b"\x00\x01\x02",
            "empty-frame": encode_bundle([header(4, count=1), encode_message(NS + "/unknown", 1.0)]),
        }
        for reason, data in cases.items():
            with self.subTest(reason):
                self.assertEqual(d.feed(data), [])
                self.assertEqual(d.stats["bad"].get(reason), 1, d.stats["bad"])
        self.assertEqual(len(d.feed(arkit_frame(5, w))), 1)  # still decodes afterwards

    def test_garbage_never_raises(self):
        rng = random.Random(0)
        d = FrameDecoder("auto")
        good = [arkit_frame(i, weights(i)) for i in range(20)]
        for i in range(3000):
            g = bytearray(rng.choice(good))
            kind = i % 3
            if kind == 0:
                g = g[: rng.randrange(len(g) + 1)]
            elif kind == 1:
                for _ in range(rng.randrange(1, 8)):
                    g[rng.randrange(len(g))] = rng.randrange(256)
            else:
                g = bytes(rng.randrange(256) for _ in range(rng.randrange(0, 64)))
            d.feed(bytes(g))
        self.assertEqual(d.stats["datagrams"], 3000)
        self.assertNotIn("internal", d.stats["bad"])
        self.assertGreater(d.bad_total(), 1000)

    def test_headerless(self):
        d = FrameDecoder("auto")
        w = weights(8)
        self.assertEqual(len(d.feed(encode_message(NS + "/arkit", *w))), 1)
        vals = [encode_message("/VMC/Ext/Blend/Val", "EyeBlinkLeft", 1.0), encode_message("/VMC/Ext/Blend/Apply")]
        (fr,) = d.feed(encode_bundle(vals))
        self.assertEqual(fr.arkit[0], 1.0)
        self.assertEqual(d.stats["headerless_frames"], 2)

    def test_namespace_filter(self):
        d = FrameDecoder("arkit", namespace="/facecast/other")
        self.assertEqual(d.feed(arkit_frame(0, weights(9))), [])
        self.assertEqual(len(FrameDecoder("arkit", namespace="").feed(arkit_frame(0, weights(9)))), 1)


class RecordingTests(unittest.TestCase):
    def test_fixtures_agree(self):
        j = read_recording(os.path.join(FIXTURES, "hello.json"))
        c = read_recording(os.path.join(FIXTURES, "hello.csv"))
        self.assertEqual(len(j.frames), 371)
        self.assertEqual([g.kind for g in j.groups], ["jaw", "arkit", "neck"])
        self.assertEqual(j.fps, 30.0)
        for a, b in zip(j.frames, c.frames):
            self.assertEqual((a.index, a.time, a.values), (b.index, b.time, b.values))
        self.assertEqual(len(j.values(j.frames[0], "arkit")), 52)
        self.assertEqual(j.values(j.frames[0], "jaw")[0], 0.08279952)  # first value as written
        self.assertIsNone(j.values(j.frames[0], "global"))
        self.assertTrue(j.audio_path().endswith("hello.wav"))

    def test_csv_without_header_line(self):
        with open(os.path.join(FIXTURES, "hello.csv")) as f:
            lines = f.read().splitlines()[1:]
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "x.csv")
            with open(path, "w") as f:
                f.write("\n".join(lines) + "\n")
            r = read_csv(path)
        self.assertEqual([g.kind for g in r.groups], ["jaw", "arkit", "neck"])
        self.assertEqual((len(r.frames), r.fps), (371, 30.0))

    def _bad(self, text, ext, pattern):
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "bad" + ext)
            with open(path, "w") as f:
                f.write(text)
            with self.assertRaisesRegex(RecordingError, pattern):
                (read_json if ext == ".json" else read_csv)(path)

    def test_malformed(self):
        head = '{"format":"facecast-recording","version":1,"layout":{"groups":[{"kind":"neck"}]},"fps":30.0,"frames":[\n'
        self._bad(head + '{"index":0,"time":0.0,"values":[1,2,3]},\n{"index":0,"time":0.1,"values":[1,2,3]}\n]}',
                  ".json", "strictly increase")
        self._bad(head + '{"index":0,"time":0.0,"values":[1,2]}\n]}', ".json", "2 values")
        self._bad(head + '{"index":0,"time":0.0,"values":[1,2,3]},\n', ".json", "cut off")
        self._bad(head.replace("facecast-recording", "other") + "]}", ".json", "not a facecast recording")
        self._bad(head.replace('"neck"', '"tail"') + "]}", ".json", "unknown layout group")
        self._bad("frame,time,neck.x,neck.y,neck.z\n0,0.0,1,2\n", ".csv", "line 2")
        self._bad("frame,time,neck.x,neck.y,neck.z\n0,0.0,1,2,nan\n", ".csv", "non-finite")
        self._bad("frame,time,neck.x,neck.z,neck.y\n", ".csv", "columns do not match")


class CoordTests(unittest.TestCase):
    FORWARD = (0.0, -1.0, 0.0)  # a Blender character faces -Y
    LEFT = (1.0, 0.0, 0.0)      # its left side is +X

    def test_nod(self):
        q = coords.flame_rotation_to_blender_quat((0.3, 0.0, 0.0))
        f = coords.rotate_vector(q, self.FORWARD)
        self.assertLess(f[2], -0.29)  # the face looks down
        self.assertAlmostEqual(f[0], 0.0)

    def test_turn_to_subjects_left(self):
        q = coords.flame_rotation_to_blender_quat((0.0, 0.3, 0.0))
        f = coords.rotate_vector(q, self.FORWARD)
        self.assertGreater(f[0], 0.29)  # toward the subject's left (+X)
        self.assertAlmostEqual(f[2], 0.0)

    def test_tilt(self):
        q = coords.flame_rotation_to_blender_quat((0.0, 0.0, 0.3))
        left = coords.rotate_vector(q, self.LEFT)
        self.assertGreater(left[2], 0.29)  # the subject's left side goes up
        f = coords.rotate_vector(q, self.FORWARD)
        self.assertAlmostEqual(f[2], 0.0)

    def test_axis_mapping(self):
        self.assertEqual(coords.flame_vector_to_blender((1.0, 2.0, 3.0)), (1.0, -3.0, 2.0))

    def test_upright_bone_keeps_flame_values(self):
        # A bone pointing +Z with roll 0: local X = X, Y = Z, Z = -Y (Blender's rest matrix).
        rest = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))
        v = (0.1, -0.2, 0.3)
        q = coords.flame_to_bone_quat(v, rest)
        for a, b in zip(q, coords.axis_angle_to_quat(v)):
            self.assertAlmostEqual(a, b, places=12)

    def test_bone_local_is_conjugation(self):
        rest = coords.quat_to_matrix(coords.axis_angle_to_quat((0.4, -1.1, 0.7)))
        q_arm = coords.flame_rotation_to_blender_quat((0.2, 0.1, -0.3))
        q_loc = coords.armature_quat_to_bone_local(q_arm, rest)
        # rest @ local == armature @ rest
        b = coords.matrix_to_quat(rest)
        lhs = coords.quat_mul(b, q_loc)
        rhs = coords.quat_mul(q_arm, b)
        sign = 1.0 if sum(x * y for x, y in zip(lhs, rhs)) > 0 else -1.0
        for x, y in zip(lhs, rhs):
            self.assertAlmostEqual(x, sign * y, places=12)

    def test_roundtrips(self):
        rng = random.Random(1)
        for _ in range(200):
            v = tuple(rng.uniform(-1.5, 1.5) for _ in range(3))
            back = coords.quat_to_axis_angle(coords.axis_angle_to_quat(v))
            for a, b in zip(v, back):
                self.assertAlmostEqual(a, b, places=9)
            q = coords.axis_angle_to_quat(v)
            q2 = coords.matrix_to_quat(coords.quat_to_matrix(q))
            sign = 1.0 if q[0] >= 0 else -1.0
            for a, b in zip(q, q2):
                self.assertAlmostEqual(sign * a, b, places=9)

    def test_unity_inverse(self):
        # PROTOCOL §6: FLAME (x, y, z, w) -> Unity (x, -y, -z, w).
        v = (0.2, -0.1, 0.3)
        w, x, y, z = coords.axis_angle_to_quat(v)
        back = coords.unity_quat_to_flame_axis_angle(x, -y, -z, w)
        for a, b in zip(v, back):
            self.assertAlmostEqual(a, b, places=12)
        with self.assertRaises(ValueError):
            coords.unity_quat_to_flame_axis_angle(0.0, 0.0, 0.0, 0.0)

    def test_compose_and_continuity(self):
        c = coords.compose_flame((0.0, 0.2, 0.0), (0.0, 0.1, 0.0))
        self.assertAlmostEqual(c[1], 0.3, places=12)
        qs = coords.continuous([(1.0, 0.0, 0.0, 0.0), (-0.99, -0.1, 0.0, 0.0)])
        self.assertGreater(qs[1][0], 0)


class NameTests(unittest.TestCase):
    def test_match_ignoring_case(self):
        keys = ["Basis", "JawOpen", "eyeblinkleft", "mouthClose", "jaw_open"]
        matched, missing = names.match_shape_keys(keys)
        self.assertEqual(matched[17], "JawOpen")
        self.assertEqual(matched[0], "eyeblinkleft")
        self.assertEqual(matched[18], "mouthClose")
        self.assertEqual(len(missing), 49)

    def test_name_map(self):
        m = names.load_name_map({"JAWOPEN": "Mouth_Open", "eyeBlinkLeft": "Blink_L"})
        matched, _ = names.match_shape_keys(["mouth_open", "Blink_L", "jawOpen"], m)
        self.assertEqual(matched[17], "mouth_open")  # the map wins over the ARKit name
        self.assertEqual(matched[0], "Blink_L")
        with self.assertRaisesRegex(ValueError, "not an ARKit"):
            names.load_name_map({"jawOpn": "x"})
        with tempfile.TemporaryDirectory() as tmp:
            path = os.path.join(tmp, "map.json")
            with open(path, "w") as f:
                f.write('{"jawOpen": "A"}')
            self.assertEqual(names.load_name_map(path), {"jawOpen": "A"})


if __name__ == "__main__":
    result = unittest.main(exit=False, verbosity=1).result
    failed = len(result.failures) + len(result.errors)
    print("unit: %d passed, %d failed, %d skipped"
          % (result.testsRun - failed - len(result.skipped), failed, len(result.skipped)))
    sys.exit(1 if failed else 0)
