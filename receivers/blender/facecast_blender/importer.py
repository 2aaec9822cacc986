"""Importing a facecast recording as keyframes (shape keys, bones, a sound strip).

Timing: recording time t goes to scene frame `frame_start + t * scene_fps`, one keyframe per
recording frame at that (possibly fractional) frame, with linear interpolation. Nothing is
resampled, so every keyframe holds the recording's value and a 24 or 60 fps scene plays
the motion at its true speed (Blender evaluates the curves in between).
"""

import math
import os

import bpy

from . import coords
from .recording import read_recording
from .rig import RigBinding, RigError

INTERPOLATIONS = ("LINEAR", "CONSTANT", "BEZIER")


# --- F-curves across Blender versions -----------------------------------------------


def fcurve_collection(id_data):
    """The F-curves animating `id_data` (None if it has no action).

    Blender 4.4+ keeps them in a layered action's channel bag for the ID's slot; older
    versions (and 4.4's backwards-compatible API) in action.fcurves."""
    ad = id_data.animation_data
    if ad is None or ad.action is None:
        return None
    action = ad.action
    layers = getattr(action, "layers", None)
    if layers is not None and len(layers) > 0:
        slot = getattr(ad, "action_slot", None)
        for layer in layers:
            for strip in layer.strips:
                bag = strip.channelbag(slot) if slot is not None else None
                if bag is not None:
                    return bag.fcurves
        return None
    return getattr(action, "fcurves", None)


def find_fcurve(id_data, data_path, index=0):
    fcurves = fcurve_collection(id_data)
    if fcurves is None:
        return None
    for fc in fcurves:
        if fc.data_path == data_path and fc.array_index == index:
            return fc
    return None


def _remove_fcurves(id_data, data_path):
    fcurves = fcurve_collection(id_data)
    if fcurves is None:
        return
    for fc in [fc for fc in fcurves if fc.data_path == data_path]:
        fcurves.remove(fc)


def _key_channel(owner, prop, id_data, data_path, frames, columns, interpolation):
    """Keyframe owner.prop (array channels: one column each) at every frame.

    One keyframe_insert creates the action, slot and F-curves the way this Blender version
    wants; the rest of the points are then written in bulk."""
    _remove_fcurves(id_data, data_path)
    owner.keyframe_insert(prop, frame=frames[0])
    n = len(frames)
    for index, values in enumerate(columns):
        fc = find_fcurve(id_data, data_path, index)
        if fc is None:
            raise RuntimeError("no F-curve for %s[%d] after keyframe_insert" % (data_path, index))
        points = fc.keyframe_points
        points.add(n - len(points))
        co = [0.0] * (2 * n)
        co[0::2] = frames
        co[1::2] = values
        points.foreach_set("co", co)
        for p in points:
            p.interpolation = interpolation
        fc.update()


# --- the import ---------------------------------------------------------------------------


def _scene_fps(scene):
    return scene.render.fps / scene.render.fps_base


def _add_sound(scene, path, frame_start):
    se = scene.sequence_editor or scene.sequence_editor_create()
    # 5.0 renamed SequenceEditor.sequences to .strips.
    strips = getattr(se, "strips", None)
    if strips is None:
        strips = se.sequences
    name = "facecast " + os.path.basename(path)
    old = strips.get(name)
    if old is not None:
        strips.remove(old)
    all_strips = getattr(se, "strips_all", None) or getattr(se, "sequences_all", [])
    channel = 1 + max([s.channel for s in all_strips] or [0])
    return strips.new_sound(name, path, channel, int(frame_start))


def import_recording(path, mesh=None, armature=None, bone=None, global_bone=None, jaw_bone=None,
                     audio=True, name_map=None, scene=None, frame_start=None,
                     interpolation="LINEAR", set_frame_range=True):
    """Import a facecast recording (.json or .csv) as animation.

    mesh: Object (or name) whose shape keys get the ARKit weights (matched by name ignoring
    case, or through name_map: a dict or JSON file {"arkitName": "shapeKeyName"}).
    armature + bone: the bone that gets the FLAME neck rotation (with global composed in,
    unless global_bone is given); jaw_bone gets the jaw rotation.
    audio: True = the recording's own audio file (metadata "audio") if found, a path, or
    False. frame_start: scene frame of recording time 0 (default: the scene's start).

    Returns a dict describing what was keyed."""
    if interpolation not in INTERPOLATIONS:
        raise ValueError("interpolation must be one of %s" % ", ".join(INTERPOLATIONS))
    scene = scene or bpy.context.scene
    rec = read_recording(path)
    if not rec.frames:
        raise RigError("%s has no frames" % path)
    rig = RigBinding(mesh, armature, bone, global_bone, jaw_bone, name_map)
    if rig.mesh is None and not rig.bones:
        raise RigError("nothing to animate: give a mesh with shape keys and/or an armature bone")
    start = scene.frame_start if frame_start is None else frame_start
    fps = _scene_fps(scene)
    frames = [start + f.time * fps for f in rec.frames]
    result = {"frames": len(frames), "first_frame": frames[0], "last_frame": frames[-1],
              "scene_fps": fps, "shape_keys": {}, "missing_shapes": [], "bones": [], "audio": None}

    arkit = rec.group("arkit")
    key = rig.key
    had_action = bool(key is not None and key.animation_data and key.animation_data.action)
    if key is not None and arkit is not None:
        for slot, key_name in sorted(rig.shapes.items()):
            col = [f.values[arkit.offset + slot] for f in rec.frames]
            kb = key.key_blocks[key_name]
            _key_channel(kb, "value", key, 'key_blocks["%s"].value' % key_name, frames, [col], interpolation)
            result["shape_keys"][key_name] = slot
        result["missing_shapes"] = rig.missing
    if not had_action and key is not None and key.animation_data and key.animation_data.action:
        key.animation_data.action.name = "facecast " + os.path.basename(path)

    if rig.bones:
        per_frame = [rig.bone_quats(rec.values(f, "neck"), rec.values(f, "global"), rec.values(f, "jaw"))
                     for f in rec.frames]
        arm = rig.armature
        for name in sorted({n for q in per_frame for n in q}):
            quats = coords.continuous([q[name] for q in per_frame if name in q])
            keyed = [fr for fr, q in zip(frames, per_frame) if name in q]
            pbone = arm.pose.bones[name]
            pbone.rotation_mode = "QUATERNION"
            columns = [[q[i] for q in quats] for i in range(4)]
            _key_channel(pbone, "rotation_quaternion", arm, 'pose.bones["%s"].rotation_quaternion' % name,
                         keyed, columns, interpolation)
            result["bones"].append(name)

    if audio:
        audio_path = audio if isinstance(audio, str) else rec.audio_path()
        if audio_path:
            strip = _add_sound(scene, audio_path, start)
            result["audio"] = strip.name

    if set_frame_range:
        scene.frame_end = max(scene.frame_start, int(math.ceil(frames[-1] - 1e-9)))
    return result
