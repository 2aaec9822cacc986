//! Live Link Face: the UDP packet Apple's iPhone face-capture app sends to Unreal Engine
//! (Unreal's `AppleARKitLiveLinkSource` reads it, by default on [`PORT`]), so facecast can drive
//! an Unreal rig through Unreal's own ARKit Live Link path instead of OSC.
//!
//! # Packet
//!
//! One frame per datagram, every multi-byte value big-endian:
//!
//! | bytes | field |
//! |---|---|
//! | 1 | `u8` packet version, [`PACKET_VERSION`] |
//! | 4 + d | device id: `i32` byte length `d`, then `d` UTF-8 bytes (no terminator) |
//! | 4 + s | subject name: `i32` byte length `s`, then `s` UTF-8 bytes |
//! | 16 | frame time: `i32` frame number, `f32` sub-frame in `[0, 1)`, rate as `i32` / `i32` |
//! | 1 | `u8` curve count, [`CURVE_COUNT`] |
//! | 244 | 61 × `f32` curves, named by [`CURVE_NAMES`] |
//!
//! That is [`FIXED_SIZE`] (270) bytes plus the two strings. Unreal drops packets outside roughly
//! 264..=774 bytes, so both strings are kept to 1..=[`MAX_NAME_BYTES`] (252) bytes each, which
//! puts every packet we encode or accept at [`MIN_PACKET_SIZE`]..=[`MAX_PACKET_SIZE`]
//! (272..=774) bytes.
//!
//! The device id tells a receiver which phone a subject comes from. [`device_id_for`] derives a
//! UUID-formatted (36-character) id from the subject name, so a receiver sees the same device on
//! every run, and decoders that assume the iPhone app's 36-byte UUID (pylivelinkface does) read
//! it.
//!
//! # From a facecast frame
//!
//! [`LiveLinkPacket::from_frame`]: the `arkit` group's 52 weights become curves 0..52, clamped
//! to `[0, 1]`; the head rotation `R_global · R_neck` and the two eye rotations become yaw,
//! pitch and roll (see [`axis_angle_to_ypr`]); frame number = frame index, sub-frame 0, rate
//! [`FPS`]/1.
//!
//! # What is verified, and what is assumed
//!
//! - **Verified:** the byte layout. `protocol/tests/livelink.rs` decodes a packet written by
//!   pylivelinkface 0.1 (an independent Python implementation) and re-encodes it byte for
//!   byte, and pylivelinkface decodes a packet this encoder wrote to the values we put in
//!   (`scripts/livelink_fixture.py`, fixtures in `protocol/tests/data/livelink/`). The curve
//!   names and order match pylivelinkface's `FaceBlendShape` enum (also checked there); that
//!   they are Unreal's `EARFaceBlendShape` order is what [`crate::arkit`] states.
//! - **Assumed, not checked inside Unreal:** the units and signs of the nine head and eye
//!   curves. Unreal's ARKit Live Link source publishes them as plain named curves, like the
//!   blendshapes; it does not turn them into a bone rotation, so what they mean is up to the
//!   animation blueprint that reads them. We send radians with FLAME's (and ARKit's face
//!   anchor's) axes and signs, documented at [`axis_angle_to_ypr`]. Whether the iPhone app
//!   sends the same units and signs has not been measured; a rig built for the app may need to
//!   scale or negate them.

use glam::{EulerRot, Quat, Vec3};

use crate::arkit::ARKIT_COUNT;
use crate::clock::FPS;
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::GroupKind;

/// UDP port Unreal's Live Link Face source listens on by default.
pub const PORT: u16 = 11111;
/// The packet version this module writes and accepts (the one Unreal's source expects).
pub const PACKET_VERSION: u8 = 6;
/// Number of curves in a packet: 52 ARKit blendshapes, then head and eye yaw/pitch/roll.
pub const CURVE_COUNT: usize = 61;
/// Index of `HeadYaw`, the first of the nine angle curves that follow the blendshapes.
pub const FIRST_ANGLE: usize = ARKIT_COUNT;
/// Bytes of a packet besides the two strings: version, two length prefixes, frame time, curve
/// count and curves (1 + 4 + 4 + 16 + 1 + 61 × 4).
pub const FIXED_SIZE: usize = 1 + 4 + 4 + 16 + 1 + CURVE_COUNT * 4;
/// Longest device id or subject name, in UTF-8 bytes: two of them fill a packet to exactly
/// [`MAX_PACKET_SIZE`].
pub const MAX_NAME_BYTES: usize = 252;
/// Smallest packet encoded or accepted (both strings one byte long).
pub const MIN_PACKET_SIZE: usize = FIXED_SIZE + 2;
/// Largest packet encoded or accepted (both strings [`MAX_NAME_BYTES`] long); the most Unreal's
/// source takes.
pub const MAX_PACKET_SIZE: usize = FIXED_SIZE + 2 * MAX_NAME_BYTES;

/// The 61 curve names in wire order: [`crate::ARKIT_NAMES`] in PascalCase (Unreal's
/// `EARFaceBlendShape` names), then the head and eye angles.
pub const CURVE_NAMES: [&str; CURVE_COUNT] = [
    "EyeBlinkLeft",
    "EyeLookDownLeft",
    "EyeLookInLeft",
    "EyeLookOutLeft",
    "EyeLookUpLeft",
    "EyeSquintLeft",
    "EyeWideLeft",
    "EyeBlinkRight",
    "EyeLookDownRight",
    "EyeLookInRight",
    "EyeLookOutRight",
    "EyeLookUpRight",
    "EyeSquintRight",
    "EyeWideRight",
    "JawForward",
    "JawLeft",
    "JawRight",
    "JawOpen",
    "MouthClose",
    "MouthFunnel",
    "MouthPucker",
    "MouthLeft",
    "MouthRight",
    "MouthSmileLeft",
    "MouthSmileRight",
    "MouthFrownLeft",
    "MouthFrownRight",
    "MouthDimpleLeft",
    "MouthDimpleRight",
    "MouthStretchLeft",
    "MouthStretchRight",
    "MouthRollLower",
    "MouthRollUpper",
    "MouthShrugLower",
    "MouthShrugUpper",
    "MouthPressLeft",
    "MouthPressRight",
    "MouthLowerDownLeft",
    "MouthLowerDownRight",
    "MouthUpperUpLeft",
    "MouthUpperUpRight",
    "BrowDownLeft",
    "BrowDownRight",
    "BrowInnerUp",
    "BrowOuterUpLeft",
    "BrowOuterUpRight",
    "CheekPuff",
    "CheekSquintLeft",
    "CheekSquintRight",
    "NoseSneerLeft",
    "NoseSneerRight",
    "TongueOut",
    "HeadYaw",
    "HeadPitch",
    "HeadRoll",
    "LeftEyeYaw",
    "LeftEyePitch",
    "LeftEyeRoll",
    "RightEyeYaw",
    "RightEyePitch",
    "RightEyeRoll",
];

/// One Live Link Face packet.
#[derive(Clone, Debug, PartialEq)]
pub struct LiveLinkPacket {
    /// Which device sends the subject (the iPhone app sends a UUID); 1..=[`MAX_NAME_BYTES`]
    /// bytes of UTF-8.
    pub device_id: String,
    /// The Live Link subject name the receiver lists; 1..=[`MAX_NAME_BYTES`] bytes of UTF-8.
    pub subject: String,
    /// Frame number at `rate`.
    pub frame: i32,
    /// Position within the frame, in `[0, 1)`.
    pub subframe: f32,
    /// Frame rate as numerator / denominator, both positive.
    pub rate: (i32, i32),
    /// The curves, in [`CURVE_NAMES`] order; finite.
    pub curves: [f32; CURVE_COUNT],
}

impl LiveLinkPacket {
    /// The packet for `frame`, sent as `subject` from `device_id` (see [`device_id_for`]).
    ///
    /// Errors if the frame index does not fit the `i32` frame number, a value the packet uses
    /// is not finite, or a name is empty or longer than [`MAX_NAME_BYTES`].
    pub fn from_frame(frame: &Frame, subject: &str, device_id: &str) -> Result<LiveLinkPacket> {
        let index = frame.index();
        let number = i32::try_from(index).map_err(|_| Error::Encode {
            frame: index,
            message: format!("frame index is above {} (int32 in Live Link)", i32::MAX),
        })?;
        // Only the groups the packet uses need to be finite; a NaN vertex is not our concern.
        for kind in [
            GroupKind::Arkit,
            GroupKind::Global,
            GroupKind::Neck,
            GroupKind::Eyes,
        ] {
            let (Some(values), Some(range)) = (frame.group(kind), frame.layout().range(kind))
            else {
                continue;
            };
            if let Some(i) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::Frame(format!(
                    "frame {index}: `{}` is {}",
                    frame.channel_name(range.start + i),
                    values[i]
                )));
            }
        }

        let mut curves = [0.0f32; CURVE_COUNT];
        if let Some(w) = frame.group(GroupKind::Arkit) {
            for (c, &v) in curves.iter_mut().zip(w) {
                *c = v.clamp(0.0, 1.0);
            }
        }
        let rotation = |kind: GroupKind, v: &[f32]| {
            let v = Vec3::from_slice(v);
            // A finite vector whose length overflows f32 would turn into a NaN quaternion.
            if !v.length().is_finite() {
                return Err(Error::Frame(format!(
                    "frame {index}: `{}` rotation {v} is too large to convert",
                    kind.name()
                )));
            }
            Ok(Quat::from_scaled_axis(v))
        };
        let group_rotation = |kind| match frame.group(kind) {
            Some(v) => rotation(kind, v),
            None => Ok(Quat::IDENTITY),
        };
        // The neck turns the head within the frame the global (root) rotation sets.
        let head = group_rotation(GroupKind::Global)? * group_rotation(GroupKind::Neck)?;
        curves[FIRST_ANGLE..FIRST_ANGLE + 3].copy_from_slice(&quat_to_ypr(head));
        if let Some(eyes) = frame.group(GroupKind::Eyes) {
            let left = rotation(GroupKind::Eyes, &eyes[..3])?;
            let right = rotation(GroupKind::Eyes, &eyes[3..])?;
            curves[FIRST_ANGLE + 3..FIRST_ANGLE + 6].copy_from_slice(&quat_to_ypr(left));
            curves[FIRST_ANGLE + 6..FIRST_ANGLE + 9].copy_from_slice(&quat_to_ypr(right));
        }

        let packet = LiveLinkPacket {
            device_id: device_id.to_owned(),
            subject: subject.to_owned(),
            frame: number,
            subframe: 0.0,
            rate: (FPS as i32, 1),
            curves,
        };
        packet.validate()?;
        Ok(packet)
    }

    /// The 52 ARKit blendshape weights (curves 0..52), in [`crate::ARKIT_NAMES`] order.
    pub fn arkit(&self) -> [f32; ARKIT_COUNT] {
        let mut out = [0.0; ARKIT_COUNT];
        out.copy_from_slice(&self.curves[..ARKIT_COUNT]);
        out
    }

    /// The nine angle curves in wire order: head, left eye, right eye, each yaw, pitch, roll
    /// (radians as [`LiveLinkPacket::from_frame`] writes them; see [`ypr_to_axis_angle`]).
    pub fn angles(&self) -> [f32; 9] {
        let mut out = [0.0; 9];
        out.copy_from_slice(&self.curves[FIRST_ANGLE..]);
        out
    }

    /// The packet as a facecast frame (the reverse of [`Self::from_frame`], for receivers such
    /// as `facecast monitor`): layout `neck` (the head rotation), `eyes`, `arkit`; index = the
    /// frame number, time = frame / rate.
    pub fn to_frame(&self) -> Result<Frame> {
        let a = self.angles();
        let eye = |i: usize| ypr_to_axis_angle([a[i], a[i + 1], a[i + 2]]);
        let (head, left, right) = (eye(0), eye(3), eye(6));
        let mut values = Vec::with_capacity(3 + 6 + ARKIT_COUNT);
        values.extend_from_slice(&head);
        values.extend_from_slice(&left);
        values.extend_from_slice(&right);
        values.extend_from_slice(&self.curves[..ARKIT_COUNT]);
        let index = u64::try_from(self.frame).map_err(|_| {
            Error::Frame(format!("Live Link frame number {} is negative", self.frame))
        })?;
        let time = self.frame as f64 * self.rate.1 as f64 / self.rate.0 as f64;
        let layout = crate::Layout::new(vec![
            crate::Group::Neck,
            crate::Group::Eyes,
            crate::Group::Arkit,
        ])?;
        Frame::new(std::sync::Arc::new(layout), index, time, values)
    }

    /// Check the packet can be encoded: names of 1..=[`MAX_NAME_BYTES`] bytes, sub-frame in
    /// `[0, 1)`, positive rate, finite curves. [`Self::encode`] calls this.
    pub fn validate(&self) -> Result<()> {
        for (what, s) in [("device id", &self.device_id), ("subject", &self.subject)] {
            if s.is_empty() || s.len() > MAX_NAME_BYTES {
                return Err(Error::Config(format!(
                    "Live Link {what} `{s}` is {} bytes; it must be 1..={MAX_NAME_BYTES}",
                    s.len()
                )));
            }
        }
        let frame = self.frame;
        if !(0.0..1.0).contains(&self.subframe) {
            return Err(Error::Frame(format!(
                "Live Link frame {frame}: sub-frame {} is outside [0, 1)",
                self.subframe
            )));
        }
        if self.rate.0 <= 0 || self.rate.1 <= 0 {
            return Err(Error::Frame(format!(
                "Live Link frame {frame}: rate {}/{} is not positive",
                self.rate.0, self.rate.1
            )));
        }
        if let Some(i) = self.curves.iter().position(|v| !v.is_finite()) {
            return Err(Error::Frame(format!(
                "Live Link frame {frame}: curve {} is {}",
                CURVE_NAMES[i], self.curves[i]
            )));
        }
        Ok(())
    }

    /// The packet's bytes (one UDP datagram), after [`Self::validate`].
    pub fn encode(&self) -> Result<Vec<u8>> {
        self.validate()?;
        let mut out = Vec::with_capacity(FIXED_SIZE + self.device_id.len() + self.subject.len());
        out.push(PACKET_VERSION);
        for s in [&self.device_id, &self.subject] {
            // validate() bounds the length to MAX_NAME_BYTES, so it fits an i32.
            out.extend_from_slice(&(s.len() as i32).to_be_bytes());
            out.extend_from_slice(s.as_bytes());
        }
        out.extend_from_slice(&self.frame.to_be_bytes());
        out.extend_from_slice(&self.subframe.to_be_bytes());
        out.extend_from_slice(&self.rate.0.to_be_bytes());
        out.extend_from_slice(&self.rate.1.to_be_bytes());
        out.push(CURVE_COUNT as u8);
        for c in &self.curves {
            out.extend_from_slice(&c.to_be_bytes());
        }
        Ok(out)
    }

    /// Parse one datagram. Accepts exactly what [`Self::encode`] can write, so a decoded
    /// packet re-encodes to the same bytes. Errors ([`Error::Malformed`]) name the field and its
    /// byte offset: truncated fields, a version other than [`PACKET_VERSION`], a string length
    /// that is negative, runs past the end or is outside 1..=[`MAX_NAME_BYTES`], invalid UTF-8,
    /// a sub-frame outside `[0, 1)`, a non-positive rate, a curve count other than
    /// [`CURVE_COUNT`], a non-finite curve, and bytes after the last curve.
    pub fn decode(bytes: &[u8]) -> Result<LiveLinkPacket> {
        let mut r = Reader { bytes, pos: 0 };
        let at = r.pos;
        let version = r.u8("packet version")?;
        if version != PACKET_VERSION {
            return Err(malformed(
                at,
                format!("packet version is {version}, expected {PACKET_VERSION}"),
            ));
        }
        let device_id = r.string("device id")?;
        let subject = r.string("subject")?;
        let frame = r.i32("frame number")?;
        let at = r.pos;
        let subframe = r.f32("sub-frame")?;
        if !(0.0..1.0).contains(&subframe) {
            return Err(malformed(
                at,
                format!("sub-frame {subframe} is outside [0, 1)"),
            ));
        }
        let at = r.pos;
        let rate = (r.i32("rate numerator")?, r.i32("rate denominator")?);
        if rate.0 <= 0 || rate.1 <= 0 {
            return Err(malformed(
                at,
                format!("rate {}/{} is not positive", rate.0, rate.1),
            ));
        }
        let at = r.pos;
        let count = r.u8("curve count")?;
        if count as usize != CURVE_COUNT {
            return Err(malformed(
                at,
                format!("curve count is {count}, expected {CURVE_COUNT}"),
            ));
        }
        let mut curves = [0.0f32; CURVE_COUNT];
        for (c, name) in curves.iter_mut().zip(CURVE_NAMES) {
            let at = r.pos;
            *c = r.f32(name)?;
            if !c.is_finite() {
                return Err(malformed(at, format!("curve {name} is {c}")));
            }
        }
        if r.pos != bytes.len() {
            return Err(malformed(
                r.pos,
                format!(
                    "{} trailing byte(s) after the last curve (a packet with these names is {} \
                     bytes)",
                    bytes.len() - r.pos,
                    r.pos
                ),
            ));
        }
        Ok(LiveLinkPacket {
            device_id,
            subject,
            frame,
            subframe,
            rate,
            curves,
        })
    }
}

fn malformed(offset: usize, message: String) -> Error {
    Error::Malformed(format!("Live Link packet, byte {offset}: {message}"))
}

/// A cursor over a datagram whose errors say where they happened.
struct Reader<'a> {
    bytes: &'a [u8],
    pos: usize,
}

impl<'a> Reader<'a> {
    fn take(&mut self, n: usize, what: &str) -> Result<&'a [u8]> {
        let left = self.bytes.len() - self.pos;
        if n > left {
            return Err(malformed(
                self.pos,
                format!(
                    "{what} needs {n} byte{} but the {}-byte packet has {left} left",
                    if n == 1 { "" } else { "s" },
                    self.bytes.len()
                ),
            ));
        }
        let s = &self.bytes[self.pos..self.pos + n];
        self.pos += n;
        Ok(s)
    }

    fn array<const N: usize>(&mut self, what: &str) -> Result<[u8; N]> {
        let mut a = [0u8; N];
        a.copy_from_slice(self.take(N, what)?);
        Ok(a)
    }

    fn u8(&mut self, what: &str) -> Result<u8> {
        Ok(self.array::<1>(what)?[0])
    }

    fn i32(&mut self, what: &str) -> Result<i32> {
        Ok(i32::from_be_bytes(self.array(what)?))
    }

    fn f32(&mut self, what: &str) -> Result<f32> {
        Ok(f32::from_be_bytes(self.array(what)?))
    }

    fn string(&mut self, what: &str) -> Result<String> {
        let at = self.pos;
        let len = self.i32(&format!("{what} length"))?;
        let left = self.bytes.len() - self.pos;
        let n = usize::try_from(len)
            .map_err(|_| malformed(at, format!("{what} length {len} is negative")))?;
        if n > left {
            return Err(malformed(
                at,
                format!("{what} length {n} runs past the end ({left} bytes follow it)"),
            ));
        }
        if n == 0 || n > MAX_NAME_BYTES {
            return Err(malformed(
                at,
                format!("{what} length {n} is outside 1..={MAX_NAME_BYTES}"),
            ));
        }
        let start = self.pos;
        let raw = self.take(n, what)?;
        let s = std::str::from_utf8(raw).map_err(|e| {
            malformed(
                start + e.valid_up_to(),
                format!("{what} is not valid UTF-8"),
            )
        })?;
        Ok(s.to_owned())
    }
}

/// A 36-character device id for `subject`, formatted like a UUID (8-4-4-4-12 lower-case hex).
///
/// It is the 128-bit FNV-1a hash of `facecast/` followed by the subject's UTF-8 bytes, with
/// the version and variant bits of an RFC 9562 version-8 (vendor-defined) UUID set. The same
/// subject always gets the same id, so a receiver keeps seeing one device across runs; changing
/// this derivation would show users a new device.
pub fn device_id_for(subject: &str) -> String {
    const OFFSET: u128 = 0x6c62_272e_07bb_0142_62b8_2175_6295_c58d;
    const PRIME: u128 = 0x0000_0000_0100_0000_0000_0000_0000_013b;
    let mut h = OFFSET;
    for &b in b"facecast/".iter().chain(subject.as_bytes()) {
        h ^= b as u128;
        h = h.wrapping_mul(PRIME);
    }
    let mut b = h.to_be_bytes();
    b[6] = (b[6] & 0x0f) | 0x80;
    b[8] = (b[8] & 0x3f) | 0x80;
    let hex: String = b.iter().map(|x| format!("{x:02x}")).collect();
    format!(
        "{}-{}-{}-{}-{}",
        &hex[0..8],
        &hex[8..12],
        &hex[12..16],
        &hex[16..20],
        &hex[20..32]
    )
}

/// A FLAME axis-angle rotation (radians) as `[yaw, pitch, roll]` (radians).
///
/// FLAME's frame is right-handed with Y up, the face looking along +Z and +X the subject's left
/// (the axes of ARKit's face anchor). The rotation is decomposed as `R = R_y(yaw) · R_x(pitch) ·
/// R_z(roll)` (intrinsic Y, then X, then Z), so with FLAME's signs positive yaw turns the face
/// to the subject's left, positive pitch nods it down and positive roll raises the subject's
/// left side. Pitch lies in `[-π/2, π/2]`, yaw and roll in `[-π, π]`.
pub fn axis_angle_to_ypr(axis_angle: [f32; 3]) -> [f32; 3] {
    quat_to_ypr(Quat::from_scaled_axis(Vec3::from(axis_angle)))
}

/// The inverse of [`axis_angle_to_ypr`]: `[yaw, pitch, roll]` (radians) as a FLAME axis-angle
/// rotation with angle in `[0, π]`.
pub fn ypr_to_axis_angle(ypr: [f32; 3]) -> [f32; 3] {
    let mut q = Quat::from_euler(EulerRot::YXZ, ypr[0], ypr[1], ypr[2]);
    // q and −q are the same rotation; the one with w ≥ 0 has angle ≤ π.
    if q.w < 0.0 {
        q = -q;
    }
    q.to_scaled_axis().to_array()
}

fn quat_to_ypr(q: Quat) -> [f32; 3] {
    let (yaw, pitch, roll) = q.to_euler(EulerRot::YXZ);
    [yaw, pitch, roll]
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn sizes() {
        assert_eq!(FIXED_SIZE, 270);
        assert_eq!(MIN_PACKET_SIZE, 272);
        assert_eq!(MAX_PACKET_SIZE, 774);
    }

    #[test]
    fn curve_names_are_arkit_in_pascal_case_then_angles() {
        for (i, name) in CURVE_NAMES.iter().enumerate().take(ARKIT_COUNT) {
            assert_eq!(Some(name.to_string()), crate::arkit_pascal_name(i), "{i}");
        }
        assert_eq!(
            CURVE_NAMES[FIRST_ANGLE..],
            [
                "HeadYaw",
                "HeadPitch",
                "HeadRoll",
                "LeftEyeYaw",
                "LeftEyePitch",
                "LeftEyeRoll",
                "RightEyeYaw",
                "RightEyePitch",
                "RightEyeRoll"
            ]
        );
    }

    #[test]
    fn glam_yxz_is_yaw_then_pitch_then_roll() {
        // The decomposition the docs promise, checked against glam's own composition.
        let (y, p, r) = (0.3, -0.2, 0.5);
        let q = Quat::from_rotation_y(y) * Quat::from_rotation_x(p) * Quat::from_rotation_z(r);
        let [a, b, c] = quat_to_ypr(q);
        assert!((a - y).abs() < 1e-6 && (b - p).abs() < 1e-6 && (c - r).abs() < 1e-6);
    }

    #[test]
    fn to_frame_reverses_from_frame() {
        let layout = std::sync::Arc::new(
            crate::Layout::new(vec![
                crate::Group::Neck,
                crate::Group::Eyes,
                crate::Group::Arkit,
            ])
            .unwrap(),
        );
        let mut values = vec![0.1, -0.05, 0.02, 0.03, 0.01, 0.0, -0.02, 0.04, 0.0];
        values.extend((0..52).map(|i| i as f32 / 60.0));
        let f = Frame::new(layout, 45, 1.5, values.clone()).unwrap();
        let back = LiveLinkPacket::from_frame(&f, "s", &device_id_for("s"))
            .unwrap()
            .to_frame()
            .unwrap();
        assert_eq!((back.index(), back.time()), (45, 1.5));
        for (a, b) in back.values().iter().zip(&values) {
            assert!((a - b).abs() < 1e-5, "{a} vs {b}");
        }
    }
}
