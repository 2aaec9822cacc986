"""Settings, operators, panels and the File > Import entry."""

import bpy
from bpy.props import BoolProperty, EnumProperty, IntProperty, PointerProperty, StringProperty
from bpy_extras.io_utils import ImportHelper

from . import importer, live
from .receiver import DEFAULT_PORT


def _is_mesh(self, obj):
    return obj.type == "MESH"


def _is_armature(self, obj):
    return obj.type == "ARMATURE"


class FacecastSettings(bpy.types.PropertyGroup):
    mesh: PointerProperty(name="Face", type=bpy.types.Object, poll=_is_mesh,
                          description="Mesh whose shape keys get the ARKit weights")
    armature: PointerProperty(name="Armature", type=bpy.types.Object, poll=_is_armature,
                              description="Armature whose bones get the head and jaw rotations")
    bone: StringProperty(name="Head bone", description="Bone that gets the FLAME neck rotation "
                         "(with global composed in unless a global bone is set)")
    global_bone: StringProperty(name="Global bone", description="Optional bone for FLAME global")
    jaw_bone: StringProperty(name="Jaw bone", description="Optional bone for the FLAME jaw rotation")
    name_map: StringProperty(name="Name map", subtype="FILE_PATH",
                             description='Optional JSON {"arkitName": "shapeKeyName"}')
    port: IntProperty(name="Port", default=DEFAULT_PORT, min=1, max=65535)
    host: StringProperty(name="Listen on", default="127.0.0.1",
                         description="127.0.0.1: this machine only; 0.0.0.0: every interface (LAN)")
    profile: EnumProperty(name="Profile", default="auto", items=[
        ("auto", "Auto", "Accept the arkit, flame and vmc profiles"),
        ("arkit", "arkit", "facecast --to arkit@HOST:PORT (array or per-shape)"),
        ("flame", "flame", "facecast --to flame@HOST:PORT (/arkit, /neck, /jaw)"),
        ("vmc", "vmc", "facecast --to vmc@HOST:PORT (Blend/Val, Bone/Pos)"),
    ])
    namespace: StringProperty(name="Namespace", default="/facecast/default",
                              description="OSC namespace of arkit/flame (empty: any)")


def _targets(settings):
    return dict(mesh=settings.mesh, armature=settings.armature, bone=settings.bone or None,
                global_bone=settings.global_bone or None, jaw_bone=settings.jaw_bone or None,
                name_map=bpy.path.abspath(settings.name_map) if settings.name_map else None)


class FACECAST_OT_import(bpy.types.Operator, ImportHelper):
    """Import a facecast recording (.json or .csv) as shape-key and bone animation"""

    bl_idname = "facecast.import_recording"
    bl_label = "Import facecast recording"
    bl_options = {"REGISTER", "UNDO"}

    filename_ext = ".json"
    filter_glob: StringProperty(default="*.json;*.csv", options={"HIDDEN"})
    audio: BoolProperty(name="Add audio", default=True,
                        description="Add the recording's audio file as a sound strip at the start frame")
    use_scene_start: BoolProperty(name="At scene start", default=True)
    frame_start: IntProperty(name="Start frame", default=1)
    interpolation: EnumProperty(name="Interpolation", default="LINEAR", items=[
        (i, i.title(), "") for i in importer.INTERPOLATIONS])

    def draw(self, context):
        layout = self.layout
        s = context.scene.facecast
        layout.prop(s, "mesh")
        layout.prop(s, "armature")
        if s.armature:
            layout.prop_search(s, "bone", s.armature.data, "bones")
            layout.prop_search(s, "jaw_bone", s.armature.data, "bones")
        layout.prop(s, "name_map")
        layout.prop(self, "audio")
        layout.prop(self, "use_scene_start")
        if not self.use_scene_start:
            layout.prop(self, "frame_start")
        layout.prop(self, "interpolation")

    def execute(self, context):
        s = context.scene.facecast
        if s.mesh is None and context.active_object is not None and context.active_object.type == "MESH":
            s.mesh = context.active_object
        try:
            result = importer.import_recording(
                self.filepath, audio=self.audio, scene=context.scene,
                frame_start=None if self.use_scene_start else self.frame_start,
                interpolation=self.interpolation, **_targets(s))
        except Exception as e:
            self.report({"ERROR"}, "facecast import: %s" % e)
            return {"CANCELLED"}
        msg = "facecast: %d frames, %d shape keys, bones %s" % (
            result["frames"], len(result["shape_keys"]), ", ".join(result["bones"]) or "none")
        if result["missing_shapes"] and s.mesh is not None:
            msg += "; %d ARKit shapes not on the mesh" % len(result["missing_shapes"])
        self.report({"INFO"}, msg)
        return {"FINISHED"}


class FACECAST_OT_live_start(bpy.types.Operator):
    """Receive a facecast OSC stream and apply it to the face and bones"""

    bl_idname = "facecast.live_start"
    bl_label = "Start live"

    def execute(self, context):
        s = context.scene.facecast
        try:
            live.start(port=s.port, host=s.host, profile=s.profile, namespace=s.namespace, **_targets(s))
        except Exception as e:
            self.report({"ERROR"}, "facecast live: %s" % e)
            return {"CANCELLED"}
        self.report({"INFO"}, "facecast: listening on %s:%d" % (s.host, s.port))
        return {"FINISHED"}


class FACECAST_OT_live_stop(bpy.types.Operator):
    """Stop receiving"""

    bl_idname = "facecast.live_stop"
    bl_label = "Stop live"

    def execute(self, context):
        live.stop()
        return {"FINISHED"}


class FACECAST_PT_main(bpy.types.Panel):
    bl_label = "facecast"
    bl_space_type = "VIEW_3D"
    bl_region_type = "UI"
    bl_category = "facecast"

    def draw(self, context):
        layout = self.layout
        s = context.scene.facecast
        col = layout.column()
        col.prop(s, "mesh")
        col.prop(s, "armature")
        if s.armature:
            col.prop_search(s, "bone", s.armature.data, "bones")
            col.prop_search(s, "global_bone", s.armature.data, "bones")
            col.prop_search(s, "jaw_bone", s.armature.data, "bones")
        col.prop(s, "name_map")
        layout.operator(FACECAST_OT_import.bl_idname, icon="IMPORT")

        box = layout.box()
        box.label(text="Live")
        session = live.session()
        row = box.row()
        row.enabled = session is None
        row.prop(s, "port")
        row.prop(s, "profile", text="")
        sub = box.column()
        sub.enabled = session is None
        sub.prop(s, "host")
        sub.prop(s, "namespace")
        if session is None:
            box.operator(FACECAST_OT_live_start.bl_idname, icon="PLAY")
        else:
            st = session.receiver.stats
            box.label(text="frames %d, bad datagrams %d" % (session.receiver.frames_received,
                                                             sum(st["bad"].values())))
            if session.apply_errors:
                box.label(text="apply errors %d: %s" % (session.apply_errors, session.last_error))
            box.operator(FACECAST_OT_live_stop.bl_idname, icon="PAUSE")


def _menu_import(self, context):
    self.layout.operator(FACECAST_OT_import.bl_idname, text="facecast recording (.json/.csv)")


CLASSES = (FacecastSettings, FACECAST_OT_import, FACECAST_OT_live_start, FACECAST_OT_live_stop,
           FACECAST_PT_main)


def register():
    for cls in CLASSES:
        bpy.utils.register_class(cls)
    bpy.types.Scene.facecast = PointerProperty(type=FacecastSettings)
    bpy.types.TOPBAR_MT_file_import.append(_menu_import)


def unregister():
    live.stop()
    bpy.types.TOPBAR_MT_file_import.remove(_menu_import)
    del bpy.types.Scene.facecast
    for cls in reversed(CLASSES):
        bpy.utils.unregister_class(cls)
