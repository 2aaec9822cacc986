"""Install the zipped add-on the way a user does, enable it, run its import operator.

    BLENDER_USER_SCRIPTS=$(mktemp -d) BLENDER_USER_CONFIG=$(mktemp -d) \
    blender -b --factory-startup --python-exit-code 1 --python receivers/blender/tests/test_install.py -- ZIP

(the two variables keep the install out of the user's own Blender folders).
"""

import os
import sys

import bpy
import addon_utils  # after bpy: the bpy module (PyPI) puts Blender's modules on sys.path

HERE = os.path.dirname(os.path.abspath(__file__))
sys.path.insert(0, HERE)
import checks  # noqa: E402 (the tally shared with the other Blender-side scripts)
from checks import check, failures  # noqa: E402
FIXTURE = os.path.normpath(os.path.join(HERE, "..", "..", "fixtures", "hello.json"))
ZIP = sys.argv[sys.argv.index("--") + 1]



try:
    bpy.ops.preferences.addon_install(filepath=ZIP, overwrite=True)
    addon_utils.enable("facecast_blender", default_set=True)
    mod = sys.modules.get("facecast_blender")
    check(mod is not None and mod.__file__.startswith(os.environ.get("BLENDER_USER_SCRIPTS", "/nonexistent")),
          "installed into BLENDER_USER_SCRIPTS (%s)" % (mod and mod.__file__))
    check(hasattr(bpy.ops.facecast, "import_recording") and hasattr(bpy.ops.facecast, "live_start"),
          "operators registered")
    check(mod.bl_info["blender"] <= bpy.app.version, "bl_info minimum version")

    # The operator with the panel's settings, as File > Import runs it.
    cube = bpy.data.objects["Cube"]
    cube.shape_key_add(name="Basis")
    cube.shape_key_add(name="JawOpen")  # PascalCase matches jawOpen
    bpy.context.scene.facecast.mesh = cube
    result = bpy.ops.facecast.import_recording(filepath=FIXTURE, audio=True)
    check(result == {"FINISHED"}, "import operator finished (%s)" % result)
    ad = cube.data.shape_keys.animation_data
    check(ad is not None and ad.action is not None, "shape keys animated")
    se = bpy.context.scene.sequence_editor
    check(se is not None and len(getattr(se, "strips_all", None) or se.sequences_all) == 1, "sound strip added")
    scene = bpy.context.scene
    fps = scene.render.fps / scene.render.fps_base  # the factory scene is 24 fps
    want_end = scene.frame_start + int(round(370 / 30.0 * fps))
    check(scene.frame_end == want_end, "frame range set (%d, want %d)" % (scene.frame_end, want_end))
    try:
        bpy.ops.facecast.import_recording(filepath=FIXTURE + ".missing")
        check(False, "a missing file must report an error")
    except RuntimeError as e:  # bpy.ops turns the operator's ERROR report into this
        check("No such file" in str(e), "a missing file reports an error (%s)" % e)
    addon_utils.disable("facecast_blender")
    check(not hasattr(bpy.types.Scene, "facecast"), "disabled cleanly")
except Exception:
    import traceback

    traceback.print_exc()
    failures.append("exception")

print("install (Blender %s): %d passed, %d failed" % (bpy.app.version_string, checks.passed, len(failures)))
sys.exit(1 if failures else 0)
