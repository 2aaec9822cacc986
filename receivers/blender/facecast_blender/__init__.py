"""facecast receiver for Blender: import recordings, receive live OSC streams.

Script API (after `import facecast_blender` inside Blender):
    facecast_blender.import_recording(path, mesh=..., armature=..., bone=..., audio=True, name_map=...)
    facecast_blender.live_start(port=9000, mesh=..., ...), facecast_blender.live_stop()

The submodules osc, frames, receiver, recording, coords and names need no bpy and run
under plain python3.
"""

bl_info = {
    "name": "facecast receiver",
    "author": "facecast",
    "version": (0, 1, 0),
    "blender": (3, 4, 0),
    "location": "File > Import > facecast recording; View3D > Sidebar > facecast",
    "description": "Speech-driven face animation: import facecast recordings, receive live OSC streams",
    "category": "Animation",
}

try:
    import bpy  # noqa: F401
except ImportError:  # plain python3: only the bpy-free submodules are usable
    bpy = None


def import_recording(path, **kwargs):
    """See importer.import_recording."""
    from . import importer

    return importer.import_recording(path, **kwargs)


def live_start(port=9000, **kwargs):
    """See live.start; returns the LiveSession."""
    from . import live

    return live.start(port, **kwargs)


def live_stop():
    from . import live

    return live.stop()


def register():
    from . import ui

    ui.register()


def unregister():
    from . import ui

    ui.unregister()
