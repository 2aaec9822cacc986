"""Live mode in Blender's real event loop (under Xvfb): the add-on's timer, not the test,
polls the socket while facecast streams in real time (paced); the panel is screenshotted.

    xvfb-run -a -s "-screen 0 1280x800x24" blender --factory-startup --python-exit-code 1 \
        --python receivers/blender/tests/test_gui.py -- FACECAST_BIN OUT_DIR
"""

import os
import subprocess
import sys
import time

import bpy

HERE = os.path.dirname(os.path.abspath(__file__))
ROOT = os.path.normpath(os.path.join(HERE, "..", "..", ".."))
sys.path.insert(0, os.path.dirname(HERE))

import facecast_blender  # noqa: E402
from facecast_blender import live  # noqa: E402

ARGS = sys.argv[sys.argv.index("--") + 1:]
FACECAST, OUT = ARGS[0], ARGS[1]
os.makedirs(OUT, exist_ok=True)
SPEECH = os.path.join(ROOT, "assets", "speech", "hello.wav")
TIMEOUT = 60.0

state = {"t0": time.time(), "proc": None, "done_at": None, "status": None}


def setup():
    facecast_blender.register()
    cube = bpy.data.objects["Cube"]
    cube.shape_key_add(name="Basis")
    for name in ("jawOpen", "mouthClose", "eyeBlinkLeft"):
        cube.shape_key_add(name=name)
    s = bpy.context.scene.facecast
    s.mesh = cube
    import socket

    probe = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    probe.bind(("127.0.0.1", 0))
    s.port = probe.getsockname()[1]  # a free port
    probe.close()
    bpy.ops.facecast.live_start()
    session = live.session()
    state["proc"] = subprocess.Popen([FACECAST, "stream", SPEECH, "--to", "arkit@127.0.0.1:%d" % session.port,
                                      "-q", "--record", os.path.join(OUT, "gui_live.json")])
    # Open the sidebar. Its active tab cannot be chosen from Python in 3.4, so the panel is
    # also drawn (same draw code) in the "Item" tab it opens on.
    from facecast_blender.ui import FACECAST_PT_main

    class FACECAST_PT_screenshot(FACECAST_PT_main):
        bl_idname = "FACECAST_PT_screenshot"
        bl_category = "Item"

    bpy.utils.register_class(FACECAST_PT_screenshot)
    for window in bpy.context.window_manager.windows:
        for area in window.screen.areas:
            if area.type == "VIEW_3D":
                area.spaces.active.show_region_ui = True


def finish(status):
    session = live.session()
    got = session.receiver.frames_received if session else -1
    key = bpy.data.objects["Cube"].data.shape_keys.key_blocks["jawOpen"].value
    window = bpy.context.window_manager.windows[0]
    shot = os.path.join(OUT, "gui_panel.png")
    try:
        with bpy.context.temp_override(window=window, area=window.screen.areas[0]):
            bpy.ops.screen.screenshot(filepath=shot)
    except Exception as e:
        print("screenshot failed:", e)
    print("gui: timer-driven frames received %d, applied %d, jawOpen now %.4f, bad %d, status %s"
          % (got, session.frames_applied if session else -1, key,
             sum(session.receiver.stats["bad"].values()) if session else -1, status))
    ok = status == "ok" and got == 371 and session.apply_errors == 0
    print("gui: %d passed, %d failed" % (1 if ok else 0, 0 if ok else 1))
    sys.stdout.flush()
    os._exit(0 if ok else 1)  # from inside a timer; quitting normally would need a context


def watch():
    proc = state["proc"]
    if proc is None:
        return 0.1
    if time.time() - state["t0"] > TIMEOUT:
        proc.kill()
        finish("timeout")
    if proc.poll() is not None:
        if state["done_at"] is None:
            state["done_at"] = time.time()
        elif time.time() - state["done_at"] > 1.0:  # the add-on's timer drains what is left
            bpy.ops.wm.redraw_timer(type="DRAW_WIN_SWAP", iterations=1)
            finish("ok" if proc.returncode == 0 else "facecast exited %d" % proc.returncode)
    return 0.1


def start():
    try:
        setup()
    except Exception as e:
        import traceback

        traceback.print_exc()
        print("gui: 0 passed, 1 failed")
        os._exit(1)
    return None


bpy.context.preferences.view.show_splash = False  # read when the window opens, after this script
bpy.app.timers.register(start, first_interval=0.5)
bpy.app.timers.register(watch, first_interval=1.0)
