"""Live mode: a facecast OSC stream applied to shape keys and bones as it arrives.

A bpy.app.timers callback polls a non-blocking socket (receiver.Receiver) and applies the
newest complete frame. The callback never raises: a bad datagram is counted by the decoder,
and any error while applying is counted here and the timer keeps running.
"""

import bpy

from .receiver import Receiver
from .rig import RigBinding

INTERVAL = 1.0 / 120.0  # poll at twice the 60 Hz a viewport usually redraws at

_session = None


class LiveSession:
    def __init__(self, port, host="127.0.0.1", profile="auto", namespace="/facecast/default",
                 mesh=None, armature=None, bone=None, global_bone=None, jaw_bone=None, name_map=None):
        self.rig = RigBinding(mesh, armature, bone, global_bone, jaw_bone, name_map)
        self.mesh_name = self.rig.mesh.name if self.rig.mesh else None
        self.armature_name = self.rig.armature.name if self.rig.armature else None
        self.receiver = Receiver(port, host, profile, namespace)
        self.frames_applied = 0
        self.apply_errors = 0
        self.last_error = None

    @property
    def port(self):
        return self.receiver.port

    def _objects_alive(self):
        # Objects can be deleted or renamed while the stream runs; look them up by name.
        mesh = bpy.data.objects.get(self.mesh_name) if self.mesh_name else None
        arm = bpy.data.objects.get(self.armature_name) if self.armature_name else None
        return mesh, arm

    def apply(self, frame):
        mesh, arm = self._objects_alive()
        if mesh is not None and frame.arkit is not None and mesh.data.shape_keys is not None:
            blocks = mesh.data.shape_keys.key_blocks
            for slot, name in self.rig.shapes.items():
                value = frame.arkit[slot]
                kb = blocks.get(name)
                if value is not None and kb is not None:
                    kb.value = value
        if arm is not None:
            for name, q in self.rig.bone_quats(frame.neck, frame.global_, frame.jaw).items():
                pbone = arm.pose.bones.get(name)
                if pbone is not None:
                    pbone.rotation_mode = "QUATERNION"
                    pbone.rotation_quaternion = q
        self.frames_applied += 1

    def tick(self):
        """Poll once and apply the newest frame; True if one was applied."""
        try:
            frame = self.receiver.poll()
            if frame is None:
                return False
            self.apply(frame)
            _redraw()
            return True
        except Exception as e:  # never out of the timer: count, remember, go on
            self.apply_errors += 1
            self.last_error = "%s: %s" % (type(e).__name__, e)
            return False

    def close(self):
        self.receiver.close()


def _redraw():
    wm = getattr(bpy.context, "window_manager", None)
    if wm is None:
        return
    for window in wm.windows:
        for area in window.screen.areas:
            if area.type in ("VIEW_3D", "PROPERTIES"):
                area.tag_redraw()


def _timer():
    """The bpy.app.timers callback (also called directly by headless tests)."""
    session = _session
    if session is None:
        return None  # unregisters the timer
    session.tick()
    return INTERVAL


def start(port=9000, register_timer=True, **kwargs):
    """Start receiving (stopping a session already running). Returns the LiveSession."""
    global _session
    stop()
    _session = LiveSession(port, **kwargs)
    if register_timer and not bpy.app.timers.is_registered(_timer):
        bpy.app.timers.register(_timer, first_interval=0.0, persistent=True)
    return _session


def stop():
    global _session
    session, _session = _session, None
    if session is not None:
        session.close()
    if bpy.app.timers.is_registered(_timer):
        bpy.app.timers.unregister(_timer)
    return session


def session():
    return _session
