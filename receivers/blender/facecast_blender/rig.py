"""Binding facecast channels to a Blender rig: shape keys by ARKit name, bones by role.

Shared by the importer (keyframes) and live mode (values). Needs bpy only through the
objects it is given.
"""

from . import coords
from .names import ARKIT_NAMES, load_name_map, match_shape_keys


class RigError(ValueError):
    pass


def resolve_object(obj, kind):
    """An Object from an Object or a name (None stays None); checks its type."""
    if obj is None or obj == "":
        return None
    if isinstance(obj, str):
        import bpy

        found = bpy.data.objects.get(obj)
        if found is None:
            raise RigError("no object named %r" % obj)
        obj = found
    if obj.type != kind:
        raise RigError("%s is a %s, not a %s" % (obj.name, obj.type, kind))
    return obj


def _rest(bone):
    m = bone.matrix_local
    return tuple(tuple(float(m[i][j]) for j in range(3)) for i in range(3))


class RigBinding:
    """Which shape key gets which ARKit slot, which bone gets which rotation.

    Bones (all optional): `bone` gets FLAME neck (composed with global when the rig has no
    `global_bone`); `global_bone` gets FLAME global; `jaw_bone` gets FLAME jaw."""

    def __init__(self, mesh=None, armature=None, bone=None, global_bone=None, jaw_bone=None,
                 name_map=None):
        self.mesh = resolve_object(mesh, "MESH")
        self.armature = resolve_object(armature, "ARMATURE")
        self.name_map = load_name_map(name_map)
        self.shapes = {}     # slot -> shape key name
        self.missing = list(ARKIT_NAMES)
        if self.mesh is not None:
            key = self.mesh.data.shape_keys
            if key is None:
                raise RigError("%s has no shape keys" % self.mesh.name)
            names = [kb.name for kb in key.key_blocks if kb != key.reference_key]
            self.shapes, self.missing = match_shape_keys(names, self.name_map)
        self.bones = {}      # role -> (bone name, rest 3x3)
        roles = {"neck": bone, "global": global_bone, "jaw": jaw_bone}
        if any(roles.values()) and self.armature is None:
            raise RigError("bones were named but no armature was given")
        if self.armature is not None:
            if not bone:
                # A convenience for the common rig: its neck (else head) bone.
                bone = next((b.name for n in ("neck", "head") for b in self.armature.data.bones
                             if b.name.lower() == n), None)
                roles["neck"] = bone
            for role, name in roles.items():
                if not name:
                    continue
                b = self.armature.data.bones.get(name)
                if b is None:
                    raise RigError("armature %s has no bone %r" % (self.armature.name, name))
                self.bones[role] = (name, _rest(b))

    @property
    def key(self):
        return self.mesh.data.shape_keys if self.mesh is not None else None

    def bone_quats(self, neck=None, global_=None, jaw=None):
        """Pose-bone quaternions (w, x, y, z) by bone name for FLAME axis-angle inputs."""
        out = {}
        if "neck" in self.bones and (neck is not None or global_ is not None):
            head = neck if neck is not None else (0.0, 0.0, 0.0)
            if global_ is not None and "global" not in self.bones:
                head = coords.compose_flame(global_, head)
            name, rest = self.bones["neck"]
            out[name] = coords.flame_to_bone_quat(head, rest)
        for role, value in (("global", global_), ("jaw", jaw)):
            if role in self.bones and value is not None:
                name, rest = self.bones[role]
                out[name] = coords.flame_to_bone_quat(value, rest)
        return out
