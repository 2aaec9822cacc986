"""Blender integration test of the facecast add-on (import, coordinates, render, live).

    blender -b --factory-startup --python-exit-code 1 --python receivers/blender/tests/test_blender.py \
        -- FACECAST_BIN OUT_DIR

Builds a test face (a mouth in a face grid, the 52 ARKit shape keys) and an armature,
imports receivers/fixtures/hello.json and hello.csv, checks every keyframe against the
recording, checks the bone conventions, renders a closed and an open mouth to OUT_DIR, and
receives facecast streams live (arkit, flame, vmc, per-shape unbundled). Exits 1 on failure.
"""

import json
import math
import os
import struct
import subprocess
import sys
import time

import bpy
from bpy_extras.object_utils import world_to_camera_view
from mathutils import Vector

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import checks  # noqa: E402 (the tally shared with the other Blender-side scripts)
from checks import check, failures  # noqa: E402
ROOT = os.path.normpath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.dirname(HERE))

import facecast_blender  # noqa: E402
from facecast_blender import coords, importer, live  # noqa: E402
from facecast_blender.names import ARKIT_NAMES  # noqa: E402
from facecast_blender.recording import read_recording  # noqa: E402

ARGS = sys.argv[sys.argv.index("--") + 1:] if "--" in sys.argv else []
FACECAST = ARGS[0] if ARGS else os.path.join(ROOT, "target", "release", "facecast")
OUT = ARGS[1] if len(ARGS) > 1 else os.path.join(ROOT, "target", "blender-receiver")
FIXTURES = os.path.join(ROOT, "receivers", "fixtures")
SPEECH = os.path.join(ROOT, "assets", "speech", "hello.wav")
os.makedirs(OUT, exist_ok=True)

figures = {}


def f32(x):
    return struct.unpack("<f", struct.pack("<f", x))[0]


# --- scene -----------------------------------------------------------------------------

MOUTH_HALF = 0.4       # mouth corners at x = +-0.4
UPPER_LIP, LOWER_LIP = -0.4, -0.5
JAW_DROP = 0.6


def build_face(name, key_names=ARKIT_NAMES):
    """A face grid in the XZ plane looking -Y, with a mouth slit and ARKit shape keys."""
    nx, nz, step = 21, 25, 0.1
    verts = [(-1.0 + i * step, 0.0, -1.2 + k * step) for k in range(nz) for i in range(nx)]
    faces = []
    for k in range(nz - 1):
        for i in range(nx - 1):
            cx, cz = -1.0 + (i + 0.5) * step, -1.2 + (k + 0.5) * step
            if abs(cx) < MOUTH_HALF and LOWER_LIP < cz < UPPER_LIP:
                continue  # the mouth opening
            a = k * nx + i
            faces.append((a, a + 1, a + 1 + nx, a + nx))
    me = bpy.data.meshes.new(name)
    me.from_pydata(verts, [], faces)
    me.update()
    obj = bpy.data.objects.new(name, me)
    bpy.context.scene.collection.objects.link(obj)
    mat = bpy.data.materials.new(name + " skin")
    mat.diffuse_color = (0.9, 0.7, 0.6, 1.0)
    me.materials.append(mat)

    obj.shape_key_add(name="Basis")
    for key_name in key_names:
        kb = obj.shape_key_add(name=key_name, from_mix=False)
        arkit = key_name.lower()
        for i, (x, _, z) in enumerate(verts):
            inside = max(0.0, min(1.0, (0.9 - abs(x)) / 0.5))  # 1 in the mouth, 0 past the cheeks
            dz = 0.0
            if arkit in ("jawopen", "mouth_open") and z <= LOWER_LIP + 1e-6:
                dz = -JAW_DROP * inside  # lower lip and chin drop
            elif arkit == "mouthclose" and abs(x) < MOUTH_HALF - 1e-6:
                if abs(z - LOWER_LIP) < 1e-6:
                    dz = 0.05
                elif abs(z - UPPER_LIP) < 1e-6:
                    dz = -0.05
            kb.data[i].co.z = z + dz
    return obj


def build_interior():
    me = bpy.data.meshes.new("MouthInterior")
    me.from_pydata([(-0.7, 0.1, -1.15), (0.7, 0.1, -1.15), (0.7, 0.1, -0.25), (-0.7, 0.1, -0.25)], [], [(0, 1, 2, 3)])
    obj = bpy.data.objects.new("MouthInterior", me)
    bpy.context.scene.collection.objects.link(obj)
    mat = bpy.data.materials.new("mouth")
    mat.diffuse_color = (0.15, 0.02, 0.03, 1.0)
    me.materials.append(mat)
    return obj


def build_armature():
    arm_data = bpy.data.armatures.new("Rig")
    arm = bpy.data.objects.new("Rig", arm_data)
    bpy.context.scene.collection.objects.link(arm)
    bpy.context.view_layer.objects.active = arm
    bpy.ops.object.mode_set(mode="EDIT")
    neck = arm_data.edit_bones.new("neck")
    neck.head, neck.tail = (0.0, 0.2, -1.6), (0.0, 0.2, -1.0)
    head = arm_data.edit_bones.new("head")
    head.head, head.tail, head.parent = (0.0, 0.2, -1.0), (0.0, 0.2, 0.6), neck
    jaw = arm_data.edit_bones.new("jaw")  # oblique, rolled: a non-trivial rest frame
    jaw.head, jaw.tail, jaw.roll, jaw.parent = (0.0, 0.1, -0.3), (0.0, -0.8, -0.7), 0.5, head
    bpy.ops.object.mode_set(mode="OBJECT")
    return arm


def setup_scene():
    for obj in list(bpy.data.objects):
        bpy.data.objects.remove(obj)
    scene = bpy.context.scene
    scene.render.fps, scene.render.fps_base = 30, 1.0
    scene.frame_start = 1
    face = build_face("Face")
    build_interior()
    arm = build_armature()
    cam_data = bpy.data.cameras.new("Cam")
    cam_data.type = "ORTHO"
    cam_data.ortho_scale = 3.0
    cam = bpy.data.objects.new("Cam", cam_data)
    cam.location = (0.0, -6.0, -0.3)
    cam.rotation_euler = (math.pi / 2, 0.0, 0.0)
    scene.collection.objects.link(cam)
    scene.camera = cam
    return scene, face, arm


# --- checks ------------------------------------------------------------------------------


def check_bone_conventions(arm):
    """PROTOCOL §6's three cases on real pose bones: the evaluated armature-space rotation
    must be the Blender-frame rotation and move the face the documented way."""
    cases = {"nod": ((0.3, 0.0, 0.0), "forward", 2, -1),
             "turn to the subject's left": ((0.0, 0.3, 0.0), "forward", 0, +1),
             "tilt (left side up)": ((0.0, 0.0, 0.3), "left", 2, +1)}
    vec = {"forward": Vector((0.0, -1.0, 0.0)), "left": Vector((1.0, 0.0, 0.0))}
    worst = 0.0
    for bone_name in ("neck", "jaw"):
        bone = arm.data.bones[bone_name]
        rest = tuple(tuple(bone.matrix_local[i][j] for j in range(3)) for i in range(3))
        pbone = arm.pose.bones[bone_name]
        pbone.rotation_mode = "QUATERNION"
        for case, (v, which, axis, sign) in cases.items():
            for b in arm.pose.bones:
                b.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
            pbone.rotation_quaternion = coords.flame_to_bone_quat(v, rest)
            bpy.context.view_layer.update()
            r_arm = pbone.matrix.to_3x3() @ bone.matrix_local.to_3x3().inverted()
            moved = r_arm @ vec[which]
            check(sign * moved[axis] > 0.29, "%s bone, %s: %s moved to %s" % (bone_name, case, which, tuple(moved)))
            want = coords.quat_to_matrix(coords.flame_rotation_to_blender_quat(v))
            worst = max(worst, max(abs(r_arm[i][j] - want[i][j]) for i in range(3) for j in range(3)))
    for b in arm.pose.bones:
        b.rotation_quaternion = (1.0, 0.0, 0.0, 0.0)
    figures["bone convention max matrix error"] = worst
    check(worst < 1e-5, "bone rotations match the conversion (max error %g)" % worst)


def check_import(scene, face, arm, path, frame_start, fps, label):
    scene.render.fps, scene.render.fps_base = fps, 1.0
    rec = read_recording(path)
    t0 = time.time()
    result = facecast_blender.import_recording(path, mesh=face, armature=arm, bone="neck", jaw_bone="jaw",
                                               scene=scene, frame_start=frame_start)
    figures["%s import seconds" % label] = round(time.time() - t0, 3)
    check(result["frames"] == len(rec.frames) == 371, "%s: frames %s" % (label, result["frames"]))
    check(len(result["shape_keys"]) == 52 and not result["missing_shapes"], "%s: all 52 shapes matched" % label)
    key = face.data.shape_keys
    arkit = rec.group("arkit")
    frames = [frame_start + f.time * fps for f in rec.frames]
    err_v = err_f = 0.0
    for slot, name in enumerate(ARKIT_NAMES):
        fc = importer.find_fcurve(key, 'key_blocks["%s"].value' % name)
        if fc is None or len(fc.keyframe_points) != len(rec.frames):
            check(False, "%s: F-curve of %s has %s points" % (label, name, fc and len(fc.keyframe_points)))
            continue
        for p, fr, want in zip(fc.keyframe_points, frames, rec.frames):
            err_v = max(err_v, abs(p.co[1] - want.values[arkit.offset + slot]))
            err_f = max(err_f, abs(p.co[0] - fr))
            if p.interpolation != "LINEAR":
                err_v = float("inf")
    figures["%s max abs keyframe value error" % label] = err_v
    figures["%s max keyframe time error (frames)" % label] = err_f
    check(err_v <= 1e-6, "%s: keyframe values within 1e-6 (max %g)" % (label, err_v))
    check(err_f <= 1e-4, "%s: keyframes at frame_start + t*fps (max error %g)" % (label, err_f))

    # Bones: the keys are the converted neck/jaw poses.
    err_q = 0.0
    for bone_name, group in (("neck", "neck"), ("jaw", "jaw")):
        bone = arm.data.bones[bone_name]
        rest = tuple(tuple(bone.matrix_local[i][j] for j in range(3)) for i in range(3))
        want = coords.continuous([coords.flame_to_bone_quat(rec.values(f, group), rest) for f in rec.frames])
        path_q = 'pose.bones["%s"].rotation_quaternion' % bone_name
        for i in range(4):
            fc = importer.find_fcurve(arm, path_q, i)
            if fc is None or len(fc.keyframe_points) != len(rec.frames):
                check(False, "%s: %s[%d] F-curve" % (label, path_q, i))
                continue
            for p, q in zip(fc.keyframe_points, want):
                err_q = max(err_q, abs(p.co[1] - q[i]))
    figures["%s max abs bone quaternion key error" % label] = err_q
    check(err_q <= 1e-6, "%s: bone keys within 1e-6 (max %g)" % (label, err_q))

    # Evaluated: at the frame of recording frame 200 the pose is that frame's pose.
    k = 200
    scene.frame_set(int(round(frames[k])), subframe=frames[k] - int(round(frames[k])))
    nk = face.data.shape_keys.key_blocks["jawOpen"].value
    check(abs(nk - rec.values(rec.frames[k], "arkit")[17]) < 1e-5, "%s: evaluated jawOpen %g" % (label, nk))

    # The sound strip at frame_start.
    se = scene.sequence_editor
    strips = list(getattr(se, "strips_all", None) or se.sequences_all) if se else []
    sound = [s for s in strips if s.type == "SOUND"]
    check(len(sound) == 1 and sound[0].frame_start == frame_start
          and sound[0].sound.filepath.endswith("hello.wav"),
          "%s: one sound strip at frame %s (%s)" % (label, frame_start, [(s.name, s.frame_start) for s in sound]))
    check(scene.frame_end == math.ceil(frames[-1] - 1e-9), "%s: frame_end %d" % (label, scene.frame_end))
    return rec


def check_name_map():
    """A rig with other names: PascalCase matches by itself, a map renames the rest."""
    names = [n[0].upper() + n[1:] for n in ARKIT_NAMES]
    names[17] = "Mouth_Open"
    names[7] = "Blink_R"
    obj = build_face("OtherRig", names)
    map_path = os.path.join(OUT, "name_map.json")
    with open(map_path, "w") as f:
        json.dump({"jawOpen": "Mouth_Open", "eyeBlinkRight": "Blink_R"}, f)
    res = facecast_blender.import_recording(os.path.join(FIXTURES, "hello.json"), mesh=obj.name,
                                            name_map=map_path, audio=False, set_frame_range=False)
    check(len(res["shape_keys"]) == 52, "name map: 52 shapes keyed (%d)" % len(res["shape_keys"]))
    fc = importer.find_fcurve(obj.data.shape_keys, 'key_blocks["Mouth_Open"].value')
    rec = read_recording(os.path.join(FIXTURES, "hello.json"))
    ok = fc is not None and all(abs(p.co[1] - rec.values(f, "arkit")[17]) <= 1e-6
                                for p, f in zip(fc.keyframe_points, rec.frames))
    check(ok, "name map: Mouth_Open carries jawOpen")
    res2 = facecast_blender.import_recording(os.path.join(FIXTURES, "hello.json"), mesh=obj, audio=False,
                                             set_frame_range=False)
    check(sorted(res2["missing_shapes"]) == ["eyeBlinkRight", "jawOpen"], "without the map 2 shapes are missing")
    bpy.data.objects.remove(obj)


def mean_diff(a, b, w, h, box):
    x0, y0, x1, y1 = box
    total, n = 0.0, 0
    for y in range(y0, y1):
        for x in range(x0, x1):
            i = 4 * (y * w + x)
            total += sum(abs(a[i + c] - b[i + c]) for c in range(3)) / 3.0
            n += 1
    return total / max(n, 1)


def check_render(scene, face, rec):
    scene.render.fps, scene.render.fps_base = 30, 1.0
    facecast_blender.import_recording(os.path.join(FIXTURES, "hello.json"), mesh=face, scene=scene,
                                      frame_start=1, audio=False)
    jaw = [f.values[rec.group("arkit").offset + 17] for f in rec.frames]
    k_closed, k_open = jaw.index(min(jaw)), jaw.index(max(jaw))
    scene.render.engine = "BLENDER_WORKBENCH"
    scene.view_settings.view_transform = "Standard"
    scene.display.shading.light = "STUDIO"
    scene.display.shading.color_type = "MATERIAL"
    scene.render.resolution_x = scene.render.resolution_y = 256
    scene.render.resolution_percentage = 100
    scene.render.image_settings.file_format = "PNG"
    paths = {}
    for label, k in (("closed", k_closed), ("open", k_open)):
        scene.frame_set(1 + k)
        paths[label] = os.path.join(OUT, "mouth_%s_frame%d.png" % (label, 1 + k))
        scene.render.filepath = paths[label]
        bpy.ops.render.render(write_still=True)
    imgs = {k: bpy.data.images.load(p) for k, p in paths.items()}
    w, h = imgs["open"].size
    px = {k: list(img.pixels) for k, img in imgs.items()}
    # The mouth region in pixels: the opening at full jaw drop, projected by the camera.
    corners = [world_to_camera_view(scene, scene.camera, Vector(p))
               for p in ((-MOUTH_HALF, 0, UPPER_LIP), (MOUTH_HALF, 0, LOWER_LIP - JAW_DROP))]
    xs = sorted(int(c.x * w) for c in corners)
    ys = sorted(int(c.y * h) for c in corners)
    mouth = (max(xs[0], 0), max(ys[0], 0), min(xs[1], w), min(ys[1], h))
    forehead = (int(0.3 * w), int(0.75 * h), int(0.7 * w), int(0.9 * h))
    d_mouth = mean_diff(px["open"], px["closed"], w, h, mouth)
    d_far = mean_diff(px["open"], px["closed"], w, h, forehead)
    figures["render frames (closed, open)"] = (1 + k_closed, 1 + k_open)
    figures["jawOpen at those frames"] = (round(jaw[k_closed], 4), round(jaw[k_open], 4))
    figures["mean abs pixel difference, mouth region"] = round(d_mouth, 4)
    figures["mean abs pixel difference, forehead"] = round(d_far, 4)
    figures["renders"] = sorted(paths.values())
    check(d_mouth > 0.05, "the renders differ in the mouth region (%g)" % d_mouth)
    check(d_far < 1e-3, "the renders agree away from the mouth (%g)" % d_far)


# --- live --------------------------------------------------------------------------------


def run_live(profile, extra, mesh, arm):
    tag = "-".join([profile] + [e.strip("-") for e in extra])
    record = os.path.join(OUT, "live_%s.json" % tag)
    stats_path = os.path.join(OUT, "live_%s_stats.json" % tag)
    session = live.start(port=0, mesh=mesh, armature=arm, bone="neck", jaw_bone="jaw", profile="auto")
    cmd = [FACECAST, "stream", SPEECH, "--to", "%s@127.0.0.1:%d" % (profile, session.port), "--fast", "-q",
           "--record", record, "--stats", stats_path] + extra
    proc = subprocess.Popen(cmd)
    deadline = time.time() + 120
    while proc.poll() is None and time.time() < deadline:
        live._timer()  # blender -b runs no event loop: poll by hand
        time.sleep(0.0005)
    if proc.poll() is None:
        proc.kill()
    quiet_since = time.time()
    while time.time() - quiet_since < 0.3:  # drain what is still queued
        before = session.receiver.stats["datagrams"]
        live._timer()
        if session.receiver.stats["datagrams"] != before:
            quiet_since = time.time()
        time.sleep(0.001)
    live.stop()
    rc = proc.wait()
    check(rc == 0, "live %s: facecast exited %d" % (tag, rc))
    rec = read_recording(record)
    with open(stats_path) as f:
        sent = json.load(f)["osc"]["frames_sent"]
    got = session.receiver.frames_received
    st = session.receiver.stats
    figures["live %s frames sent/recorded/received" % tag] = (sent, len(rec.frames), got)
    figures["live %s datagrams, bad" % tag] = (st["datagrams"], sum(st["bad"].values()))
    check(got == sent == len(rec.frames) == 371, "live %s: received %d of %d frames" % (tag, got, sent))
    check(not st["bad"] and st["incomplete"] == 0 and session.apply_errors == 0,
          "live %s: no bad datagrams (%s), apply errors %d (%s)" % (tag, st, session.apply_errors, session.last_error))
    last = rec.frames[-1]
    check(session.receiver.last_frame.index == last.index, "live %s: last frame %s" % (tag, session.receiver.last_frame))
    blocks = mesh.data.shape_keys.key_blocks
    want = rec.values(last, "arkit")
    err = max(abs(blocks[n].value - f32(v)) for n, v in zip(ARKIT_NAMES, want))
    figures["live %s last-frame max abs shape key error (vs float32)" % tag] = err
    check(err == 0.0, "live %s: last frame's shape keys equal the recording's (max %g)" % (tag, err))
    if profile in ("flame", "vmc"):
        bone = arm.data.bones["neck"]
        rest = tuple(tuple(bone.matrix_local[i][j] for j in range(3)) for i in range(3))
        q = coords.flame_to_bone_quat(rec.values(last, "neck"), rest)
        have = arm.pose.bones["neck"].rotation_quaternion
        sign = 1.0 if sum(a * b for a, b in zip(q, have)) >= 0 else -1.0
        err_q = max(abs(sign * a - b) for a, b in zip(q, have))
        figures["live %s last-frame neck quaternion error" % tag] = err_q
        check(err_q < 1e-6, "live %s: neck bone (max error %g)" % (tag, err_q))


def main():
    facecast_blender.register()
    scene, face, arm = setup_scene()
    check(hasattr(bpy.types.Scene, "facecast") and hasattr(bpy.ops.facecast, "import_recording"),
          "add-on registered")
    check_bone_conventions(arm)
    rec = check_import(scene, face, arm, os.path.join(FIXTURES, "hello.json"), 1, 30, "json@30fps")
    # Re-import over the same channels: a 24 fps scene, start frame 10, from the CSV.
    check_import(scene, face, arm, os.path.join(FIXTURES, "hello.csv"), 10, 24, "csv@24fps")
    check_import(scene, face, arm, os.path.join(FIXTURES, "hello.json"), 1, 60, "json@60fps")
    check_name_map()
    check_render(scene, face, rec)

    live_face = build_face("LiveFace")  # no keyframes: nothing overrides the live values
    live_arm = build_armature()
    for profile, extra in (("arkit", []), ("flame", []), ("vmc", []),
                           ("arkit", ["--arkit-mode", "per-shape", "--packing", "unbundled"])):
        run_live(profile, extra, live_face, live_arm)

    # The timer survives garbage: bad datagrams are counted, nothing raises.
    session = live.start(port=0, mesh=live_face)
    import socket
    s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    for junk in (b"", b"abc", b"#bundle\x00" + b"\xff" * 12, b"/facecast/default/arkit\x00,f\x00\x00"):
        s.sendto(junk, ("127.0.0.1", session.port))
    time.sleep(0.05)
    for _ in range(5):
        check(live._timer() == live.INTERVAL, "timer keeps running")
    st = session.receiver.stats
    figures["garbage datagrams counted bad"] = sum(st["bad"].values())
    check(sum(st["bad"].values()) == 4 and session.apply_errors == 0, "garbage counted: %s" % st["bad"])
    live.stop()
    s.close()
    check(live._timer() is None, "stopped timer unregisters")
    facecast_blender.unregister()
    check(not hasattr(bpy.types.Scene, "facecast"), "add-on unregistered")


try:
    main()
except Exception:
    import traceback

    traceback.print_exc()
    failures.append("exception")

print("\nBlender %s" % bpy.app.version_string)
for k, v in figures.items():
    print("  %s: %s" % (k, v))
print("blender: %d passed, %d failed" % (checks.passed, len(failures)))
sys.exit(1 if failures else 0)
