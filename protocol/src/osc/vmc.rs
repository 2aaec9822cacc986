//! The `vmc` profile: the Virtual Motion Capture protocol as a Performer (to a Marionette on
//! [`MARIONETTE_PORT`]) or an Assistant (to a Performer on [`PERFORMER_PORT`]).
//!
//! Per frame, in this order: `/VMC/Thru/facecast/frame` (our frame header; VMC receivers ignore
//! `/VMC/Thru/...`), `/VMC/Ext/OK (i 1)`, `/VMC/Ext/T (f time)`, then if the layout has
//! `global` or `neck`: `/VMC/Ext/Bone/Pos` for `Neck` (FLAME global) and `Head` (FLAME neck),
//! then if it has `arkit`: `/VMC/Ext/Blend/Val (s name)(f value)` for all 52 shapes and
//! `/VMC/Ext/Blend/Apply`.
//!
//! # Coordinates
//!
//! FLAME is right-handed, Y up, the face looking along +Z, so +X is the subject's left. Unity is
//! left-handed, Y up; a humanoid faces +Z, so the subject's left is −X. The conversion is the
//! mirror `x → −x`: positions map `(x, y, z) → (−x, y, z)`; a rotation (a pseudovector) maps
//! axis-angle `(x, y, z) → (x, −y, −z)` and the quaternion `(x, y, z, w) → (x, −y, −z, w)`.
//! Bone rotations are local rotations of a humanoid whose rest pose has identity rotations
//! (VRM normalised bones), so FLAME's global rotation drives `Neck` and FLAME's neck rotation
//! drives `Head`.

use glam::{Quat, Vec3};
use rosc::{OscMessage, OscType};

use super::names::ResolvedNames;
use super::packet::{floats, type_tags};
use crate::arkit::{ARKIT_COUNT, ARKIT_NAMES};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::{Group, GroupKind};

/// Port a Marionette (EVMC4U, VMC4UE, Warudo, VNyan receivers) commonly listens on; send here
/// as a Performer.
pub const MARIONETTE_PORT: u16 = 39539;
/// Port a Performer (Virtual Motion Capture, VSeeFace, Waidayo) commonly listens on for
/// Assistants; send here as an Assistant.
pub const PERFORMER_PORT: u16 = 39540;

/// facecast's frame header inside a VMC stream.
pub const HEADER_ADDR: &str = "/VMC/Thru/facecast/frame";
/// Availability message: `(i loaded)`.
pub const OK_ADDR: &str = "/VMC/Ext/OK";
/// Sender time message: `(f seconds)`.
pub const TIME_ADDR: &str = "/VMC/Ext/T";
/// Bone pose: `(s name)(f px py pz)(f qx qy qz qw)`.
pub const BONE_ADDR: &str = "/VMC/Ext/Bone/Pos";
/// Blendshape value: `(s name)(f value)`.
pub const BLEND_VAL_ADDR: &str = "/VMC/Ext/Blend/Val";
/// Apply the blendshape values sent so far: no arguments.
pub const BLEND_APPLY_ADDR: &str = "/VMC/Ext/Blend/Apply";

/// Bone that carries FLAME's global rotation.
pub const NECK_BONE: &str = "Neck";
/// Bone that carries FLAME's neck rotation.
pub const HEAD_BONE: &str = "Head";
/// Default local position of the `Neck` bone (Unity metres; approximate adult proportions).
pub const DEFAULT_NECK_POSITION: [f32; 3] = [0.0, 0.1, 0.0];
/// Default local position of the `Head` bone (Unity metres; approximate adult proportions).
pub const DEFAULT_HEAD_POSITION: [f32; 3] = [0.0, 0.08, 0.0];

/// FLAME axis-angle rotation (radians, right-handed) → Unity quaternion (left-handed).
pub fn flame_rotation_to_unity(axis_angle: [f32; 3]) -> Quat {
    let q = Quat::from_scaled_axis(Vec3::from(axis_angle));
    Quat::from_xyzw(q.x, -q.y, -q.z, q.w)
}

/// Unity quaternion (left-handed) → FLAME axis-angle (radians, right-handed), angle in
/// `[0, π]`. The quaternion is normalised first; errors if it is not finite or far from unit
/// length.
pub fn unity_rotation_to_flame(q: Quat) -> Result<[f32; 3]> {
    let len = q.length();
    if !len.is_finite() || (len - 1.0).abs() > 1e-3 {
        return Err(Error::Malformed(format!(
            "bone rotation {q:?} is not a unit quaternion"
        )));
    }
    let mut r = Quat::from_xyzw(q.x, -q.y, -q.z, q.w) / len;
    // q and −q are the same rotation; pick the one with angle ≤ π.
    if r.w < 0.0 {
        r = -r;
    }
    Ok(r.to_scaled_axis().to_array())
}

/// FLAME position (metres, right-handed) → Unity position (left-handed).
pub fn flame_position_to_unity(p: [f32; 3]) -> [f32; 3] {
    [-p[0], p[1], p[2]]
}

fn bone(name: &str, pos: [f32; 3], q: Quat) -> OscMessage {
    let mut args = vec![OscType::String(name.to_string())];
    args.extend(pos.iter().map(|v| OscType::Float(*v)));
    args.extend(q.to_array().iter().map(|v| OscType::Float(*v)));
    OscMessage {
        addr: BONE_ADDR.to_string(),
        args,
    }
}

pub(crate) fn encode(
    frame: &Frame,
    names: &ResolvedNames,
    neck_position: [f32; 3],
    head_position: [f32; 3],
) -> Result<Vec<OscMessage>> {
    let global = frame.group(GroupKind::Global);
    let neck = frame.group(GroupKind::Neck);
    let arkit = frame.group(GroupKind::Arkit);
    if global.is_none() && neck.is_none() && arkit.is_none() {
        return Err(Error::Encode {
            frame: frame.index(),
            message: "the vmc profile needs an arkit, global or neck group in the layout".into(),
        });
    }
    let mut out = vec![
        OscMessage {
            addr: OK_ADDR.to_string(),
            args: vec![OscType::Int(1)],
        },
        OscMessage {
            addr: TIME_ADDR.to_string(),
            args: vec![OscType::Float(frame.time() as f32)],
        },
    ];
    if global.is_some() || neck.is_some() {
        let rot = |g: Option<&[f32]>| match g {
            Some(v) => flame_rotation_to_unity([v[0], v[1], v[2]]),
            None => Quat::IDENTITY,
        };
        out.push(bone(NECK_BONE, neck_position, rot(global)));
        out.push(bone(HEAD_BONE, head_position, rot(neck)));
    }
    if let Some(w) = arkit {
        for (v, name) in w.iter().zip(&names.sent) {
            out.push(OscMessage {
                addr: BLEND_VAL_ADDR.to_string(),
                args: vec![OscType::String(name.clone()), OscType::Float(*v)],
            });
        }
        out.push(OscMessage {
            addr: BLEND_APPLY_ADDR.to_string(),
            args: vec![],
        });
    }
    Ok(out)
}

pub(crate) fn decode(
    names: &ResolvedNames,
    messages: &[OscMessage],
) -> Result<(Vec<Group>, Vec<f32>)> {
    let mut blend = [0f32; ARKIT_COUNT];
    let mut seen = [false; ARKIT_COUNT];
    let mut applied = false;
    let mut neck_bone: Option<[f32; 3]> = None;
    let mut head_bone: Option<[f32; 3]> = None;
    for m in messages {
        match m.addr.as_str() {
            OK_ADDR => {
                if m.args.is_empty()
                    || m.args.len() > 4
                    || !m.args.iter().all(|a| matches!(a, OscType::Int(_)))
                {
                    return Err(Error::Malformed(format!(
                        "{OK_ADDR}: expected 1 to 4 ints, got {}",
                        type_tags(m)
                    )));
                }
            }
            TIME_ADDR => {
                if !matches!(m.args.as_slice(), [OscType::Float(_)]) {
                    return Err(Error::Malformed(format!(
                        "{TIME_ADDR}: expected (f time), got {}",
                        type_tags(m)
                    )));
                }
            }
            BONE_ADDR => {
                let name = match m.args.first() {
                    Some(OscType::String(s)) if m.args.len() == 8 => s.as_str(),
                    _ => {
                        return Err(Error::Malformed(format!(
                            "{BONE_ADDR}: expected (s name)(f×7), got {}",
                            type_tags(m)
                        )))
                    }
                };
                let v = floats(m, 1)?;
                let r = unity_rotation_to_flame(Quat::from_xyzw(v[3], v[4], v[5], v[6]))?;
                let slot = match name {
                    NECK_BONE => &mut neck_bone,
                    HEAD_BONE => &mut head_bone,
                    other => {
                        return Err(Error::Malformed(format!(
                            "{BONE_ADDR}: facecast sends only Neck and Head, got `{other}`"
                        )))
                    }
                };
                if slot.replace(r).is_some() {
                    return Err(Error::Malformed(format!(
                        "{BONE_ADDR}: bone `{name}` appears twice in a frame"
                    )));
                }
            }
            BLEND_VAL_ADDR => {
                let (name, value) = match m.args.as_slice() {
                    [OscType::String(s), OscType::Float(v)] if v.is_finite() => (s, *v),
                    _ => {
                        return Err(Error::Malformed(format!(
                            "{BLEND_VAL_ADDR}: expected (s name)(f value), got {}",
                            type_tags(m)
                        )))
                    }
                };
                if applied {
                    return Err(Error::Malformed(format!(
                        "{BLEND_VAL_ADDR} `{name}` after {BLEND_APPLY_ADDR}"
                    )));
                }
                let i = names.index_of(name).ok_or_else(|| {
                    Error::Malformed(format!("{BLEND_VAL_ADDR}: unknown shape `{name}`"))
                })?;
                if seen[i] {
                    return Err(Error::Malformed(format!(
                        "{BLEND_VAL_ADDR}: `{name}` appears twice in a frame"
                    )));
                }
                blend[i] = value;
                seen[i] = true;
            }
            BLEND_APPLY_ADDR => {
                if !m.args.is_empty() || applied {
                    return Err(Error::Malformed(format!(
                        "{BLEND_APPLY_ADDR}: expected one, without arguments"
                    )));
                }
                applied = true;
            }
            other => return Err(Error::Malformed(format!("unknown address {other}"))),
        }
    }
    let mut groups = Vec::new();
    let mut values = Vec::new();
    match (neck_bone, head_bone) {
        (Some(n), Some(h)) => {
            groups.extend([Group::Global, Group::Neck]);
            values.extend(n);
            values.extend(h);
        }
        (None, None) => {}
        _ => {
            return Err(Error::Malformed(
                "a frame must carry both the Neck and the Head bone".into(),
            ))
        }
    }
    let any_blend = seen.iter().any(|s| *s);
    if any_blend || applied {
        if let Some(i) = seen.iter().position(|s| !s) {
            return Err(Error::Malformed(format!(
                "frame is missing shape `{}` ({} of {ARKIT_COUNT} received)",
                ARKIT_NAMES[i],
                seen.iter().filter(|s| **s).count()
            )));
        }
        if !applied {
            return Err(Error::Malformed(format!(
                "blendshape values without {BLEND_APPLY_ADDR}"
            )));
        }
        groups.push(Group::Arkit);
        values.extend(blend);
    }
    if groups.is_empty() {
        return Err(Error::Malformed(
            "frame carries no bones and no blendshapes".into(),
        ));
    }
    Ok((groups, values))
}

#[cfg(test)]
mod tests {
    use std::f32::consts::FRAC_PI_2;

    use super::*;

    const EPS: f32 = 1e-6;

    fn close(a: Vec3, b: Vec3) -> bool {
        (a - b).abs().max_element() < EPS
    }

    // In both frames the face looks along +Z and Y is up. FLAME's +X is the subject's left;
    // Unity's −X is the subject's left.
    #[test]
    fn nod_about_flame_x_looks_down_in_both_frames() {
        let a = 0.3f32;
        let flame = Quat::from_scaled_axis(Vec3::new(a, 0.0, 0.0));
        let unity = flame_rotation_to_unity([a, 0.0, 0.0]);
        let f = flame * Vec3::Z;
        let u = unity * Vec3::Z;
        assert!(
            f.y < 0.0 && u.y < 0.0,
            "positive X rotation pitches the face down"
        );
        // Mirroring x leaves a pure nod unchanged.
        assert!(close(u, Vec3::new(-f.x, f.y, f.z)));
        assert!((unity.x - (a / 2.0).sin()).abs() < EPS);
    }

    #[test]
    fn turn_about_flame_y_turns_to_the_subjects_left() {
        let unity = flame_rotation_to_unity([0.0, FRAC_PI_2, 0.0]);
        // FLAME: +Z turns to +X (subject's left). Unity: the subject's left is −X.
        assert!(close(Quat::from_rotation_y(FRAC_PI_2) * Vec3::Z, Vec3::X));
        assert!(close(unity * Vec3::Z, -Vec3::X));
        assert!(unity.y < 0.0);
    }

    #[test]
    fn tilt_about_flame_z_raises_the_subjects_left_side() {
        let a = 0.4f32;
        let unity = flame_rotation_to_unity([0.0, 0.0, a]);
        // FLAME: the subject's left (+X) rotates up toward +Y.
        let f = Quat::from_rotation_z(a) * Vec3::X;
        assert!(f.y > 0.0);
        // Unity: the subject's left (−X) rotates up by the same amount.
        let u = unity * -Vec3::X;
        assert!(close(u, Vec3::new(-f.x, f.y, f.z)));
        assert!(unity.z < 0.0);
    }

    #[test]
    fn mirror_conjugation_holds_for_any_rotation() {
        // R_unity = M R_flame M with M = diag(−1, 1, 1), for points and directions alike.
        let r = [0.3f32, -0.7, 1.1];
        let flame = Quat::from_scaled_axis(Vec3::from(r));
        let unity = flame_rotation_to_unity(r);
        let m = |v: Vec3| Vec3::new(-v.x, v.y, v.z);
        for p in [Vec3::X, Vec3::Y, Vec3::Z, Vec3::new(0.2, -0.5, 0.9)] {
            assert!(close(unity * m(p), m(flame * p)));
        }
        let back = unity_rotation_to_flame(unity).unwrap();
        assert!(close(Vec3::from(back), Vec3::from(r)));
        assert_eq!(flame_position_to_unity([1.0, 2.0, 3.0]), [-1.0, 2.0, 3.0]);
    }

    #[test]
    fn non_unit_quaternions_are_rejected() {
        assert!(unity_rotation_to_flame(Quat::from_xyzw(0.0, 0.0, 0.0, 2.0)).is_err());
        assert!(unity_rotation_to_flame(Quat::from_xyzw(f32::NAN, 0.0, 0.0, 1.0)).is_err());
        assert_eq!(
            unity_rotation_to_flame(Quat::from_xyzw(0.0, 0.0, 0.0, -1.0)).unwrap(),
            [0.0; 3]
        );
    }
}
