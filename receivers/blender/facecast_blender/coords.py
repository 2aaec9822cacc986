"""FLAME -> Blender rotation conversion (PROTOCOL.md §6). Pure Python, no bpy.

FLAME: right-handed, Y up, the face looks along +Z, +X is the subject's left.
Blender: right-handed, Z up, a character faces -Y, its left side is +X.

So a FLAME vector (x, y, z) is the Blender vector (x, -z, y): the change of basis
P = [[1,0,0],[0,0,-1],[0,1,0]], a proper rotation (+90 degrees about X), so
axis-angle vectors map the same way as positions and R_blender = P R_flame P^T:

- nod (+a about FLAME X, face down)           -> +a about Blender X
- turn to the subject's left (+a about FLAME Y) -> +a about Blender Z
- tilt, subject's left side up (+a about FLAME Z) -> -a about Blender Y

A pose bone's rotation is relative to its rest pose, in the bone's own rest frame, so a
rotation in armature space is finally expressed in the bone's frame:
q_local = B^-1 q_armature B, with B the bone's rest orientation in the armature
(bone.matrix_local). For a bone pointing up (+Z) with roll 0 the bone frame is FLAME's frame
and the FLAME axis-angle comes through unchanged.

Quaternions here are (w, x, y, z), Blender's order. Matrices are row-major 3x3 lists.
"""

import math

# Blender coordinates of the FLAME axes (columns of P).
FLAME_TO_BLENDER = ((1.0, 0.0, 0.0), (0.0, 0.0, -1.0), (0.0, 1.0, 0.0))


def flame_vector_to_blender(v):
    """A FLAME position or axis-angle vector in Blender's frame."""
    x, y, z = v
    return (x, -z, y)


def axis_angle_to_quat(v):
    """Axis-angle vector (direction = axis, length = angle, radians) -> unit quaternion."""
    x, y, z = (float(c) for c in v)
    angle = math.sqrt(x * x + y * y + z * z)
    if angle < 1e-12:
        # sin(a/2)/a -> 1/2 as a -> 0: stays exact for tiny rotations.
        return (1.0, 0.5 * x, 0.5 * y, 0.5 * z)
    s = math.sin(0.5 * angle) / angle
    return (math.cos(0.5 * angle), x * s, y * s, z * s)


def quat_to_axis_angle(q):
    """Unit quaternion -> axis-angle vector with angle in [0, pi]."""
    w, x, y, z = q
    if w < 0:
        w, x, y, z = -w, -x, -y, -z
    s = math.sqrt(x * x + y * y + z * z)
    if s < 1e-12:
        return (2.0 * x, 2.0 * y, 2.0 * z)
    angle = 2.0 * math.atan2(s, w)
    return (x / s * angle, y / s * angle, z / s * angle)


def quat_mul(a, b):
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    return (
        aw * bw - ax * bx - ay * by - az * bz,
        aw * bx + ax * bw + ay * bz - az * by,
        aw * by - ax * bz + ay * bw + az * bx,
        aw * bz + ax * by - ay * bx + az * bw,
    )


def quat_to_matrix(q):
    w, x, y, z = q
    return (
        (1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)),
        (2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)),
        (2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)),
    )


def matrix_to_quat(m):
    """Rotation matrix -> unit quaternion (Shepperd's method, w >= 0)."""
    trace = m[0][0] + m[1][1] + m[2][2]
    if trace > 0:
        s = 2.0 * math.sqrt(trace + 1.0)
        q = (0.25 * s, (m[2][1] - m[1][2]) / s, (m[0][2] - m[2][0]) / s, (m[1][0] - m[0][1]) / s)
    elif m[0][0] > m[1][1] and m[0][0] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[0][0] - m[1][1] - m[2][2])
        q = ((m[2][1] - m[1][2]) / s, 0.25 * s, (m[0][1] + m[1][0]) / s, (m[0][2] + m[2][0]) / s)
    elif m[1][1] > m[2][2]:
        s = 2.0 * math.sqrt(1.0 + m[1][1] - m[0][0] - m[2][2])
        q = ((m[0][2] - m[2][0]) / s, (m[0][1] + m[1][0]) / s, 0.25 * s, (m[1][2] + m[2][1]) / s)
    else:
        s = 2.0 * math.sqrt(1.0 + m[2][2] - m[0][0] - m[1][1])
        q = ((m[1][0] - m[0][1]) / s, (m[0][2] + m[2][0]) / s, (m[1][2] + m[2][1]) / s, 0.25 * s)
    n = math.sqrt(sum(c * c for c in q))
    q = tuple(c / n for c in q)
    return q if q[0] >= 0 else tuple(-c for c in q)


def _orthonormal(m):
    """The rotation part of a 3x3 matrix given as rows (scale removed column by column)."""
    cols = []
    for j in range(3):
        c = [m[i][j] for i in range(3)]
        n = math.sqrt(sum(v * v for v in c)) or 1.0
        cols.append([v / n for v in c])
    return tuple(tuple(cols[j][i] for j in range(3)) for i in range(3))


def flame_rotation_to_blender_quat(v):
    """A FLAME axis-angle rotation as a quaternion in Blender (armature) space."""
    return axis_angle_to_quat(flame_vector_to_blender(v))


def armature_quat_to_bone_local(q, bone_rest=None):
    """Express an armature-space rotation in a bone's rest frame: B^-1 q B.

    bone_rest: the bone's rest orientation in armature space, a 3x3 matrix (rows), e.g.
    bone.matrix_local.to_3x3(); None means identity (a bone aligned with the armature)."""
    if bone_rest is None:
        return q
    b = matrix_to_quat(_orthonormal(bone_rest))
    b_inv = (b[0], -b[1], -b[2], -b[3])
    return quat_mul(quat_mul(b_inv, q), b)


def flame_to_bone_quat(v, bone_rest=None):
    """FLAME axis-angle -> pose-bone rotation_quaternion (w, x, y, z)."""
    return armature_quat_to_bone_local(flame_rotation_to_blender_quat(v), bone_rest)


def compose_flame(parent, child):
    """FLAME axis-angle of `parent` then `child` in the chain (global then neck): the
    child's world rotation R_parent R_child, as axis-angle."""
    return quat_to_axis_angle(quat_mul(axis_angle_to_quat(parent), axis_angle_to_quat(child)))


def unity_quat_to_flame_axis_angle(qx, qy, qz, qw):
    """A VMC (Unity-frame) bone quaternion back to FLAME axis-angle: the mirror x -> -x
    turns (x, y, z, w) into (x, -y, -z, w) (PROTOCOL.md §6)."""
    n = math.sqrt(qx * qx + qy * qy + qz * qz + qw * qw)
    if not n or not math.isfinite(n):
        raise ValueError("bad quaternion")
    return quat_to_axis_angle((qw / n, qx / n, -qy / n, -qz / n))


def continuous(quats):
    """Flip signs so consecutive quaternions lie in the same hemisphere (q and -q are
    one rotation, but keyframe interpolation between them takes the long way round)."""
    out = []
    prev = None
    for q in quats:
        if prev is not None and sum(a * b for a, b in zip(prev, q)) < 0:
            q = tuple(-c for c in q)
        out.append(q)
        prev = q
    return out


def rotate_vector(q, v):
    """Rotate a 3-vector by a unit quaternion (used by the tests)."""
    m = quat_to_matrix(q)
    return tuple(sum(m[i][j] * v[j] for j in range(3)) for i in range(3))
