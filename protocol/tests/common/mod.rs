//! Shared helpers for the protocol integration tests: sample frames and what each profile is
//! expected to carry of them.

#![allow(dead_code)]

use std::sync::Arc;

use facecast_protocol::osc::{DecodedFrame, Decoder, OscConfig, Profile};
use facecast_protocol::{Frame, Group, GroupKind, Layout};

/// Tolerance on rotations after the VMC quaternion round trip (radians).
pub const VMC_ROTATION_TOL: f32 = 2e-5;

/// A frame of `layout` with deterministic, in-range values.
pub fn sample_frame(layout: Arc<Layout>, index: u64) -> Frame {
    let mut f = Frame::zeros(layout.clone(), index, (index as f32 / 30.0) as f64).unwrap();
    for (g, &o) in layout.groups().iter().zip(layout.offsets()) {
        for i in 0..g.len() {
            let x = ((o + i) as f32 * 0.618_034 + index as f32 * 0.1) % 1.0;
            f.values_mut()[o + i] = match g.kind() {
                GroupKind::Arkit => x,
                k if k.is_rotation() => (x - 0.5) * 1.2,
                _ => (x - 0.5) * 4.0,
            };
        }
    }
    f
}

/// The layout every profile can carry something of.
pub fn full_layout() -> Arc<Layout> {
    Arc::new(
        Layout::new(vec![
            Group::Expression { count: 50 },
            Group::Global,
            Group::Neck,
            Group::Jaw,
            Group::Eyes,
            Group::Arkit,
            Group::Vertices { count: 30 },
        ])
        .unwrap(),
    )
}

/// What a frame looks like after a trip through `profile`: the groups the profile carries,
/// in the order its decoder reports them.
pub fn expected_after(profile: Profile, frame: &Frame) -> Frame {
    let l = frame.layout();
    let groups = match profile {
        Profile::Flame => return frame.clone(),
        Profile::Arkit => vec![Group::Arkit],
        Profile::Vmc => {
            let mut g = Vec::new();
            if l.contains(GroupKind::Global) || l.contains(GroupKind::Neck) {
                g.extend([Group::Global, Group::Neck]);
            }
            if l.contains(GroupKind::Arkit) {
                g.push(Group::Arkit);
            }
            g
        }
    };
    frame
        .project(Arc::new(Layout::new(groups).unwrap()))
        .unwrap()
}

/// Compare a decoded frame with the expected one: exact, except VMC rotations (tolerance).
pub fn assert_matches(profile: Profile, got: &Frame, want: &Frame) -> Result<(), String> {
    if got.layout() != want.layout() {
        return Err(format!("layout {:?} != {:?}", got.layout(), want.layout()));
    }
    if got.index() != want.index() || got.time() != want.time() {
        return Err(format!(
            "position {} {} != {} {}",
            got.index(),
            got.time(),
            want.index(),
            want.time()
        ));
    }
    for (i, (a, b)) in got.values().iter().zip(want.values()).enumerate() {
        let rotation = profile == Profile::Vmc && i < 6 && want.layout().contains(GroupKind::Neck);
        let ok = if rotation {
            (a - b).abs() <= VMC_ROTATION_TOL
        } else {
            a.to_bits() == b.to_bits()
        };
        if !ok {
            return Err(format!("{}: {a} != {b}", want.channel_name(i)));
        }
    }
    Ok(())
}

/// Feed datagrams to a decoder; return the frames completed, in order.
pub fn decode_all(config: &OscConfig, datagrams: &[Vec<u8>]) -> Vec<DecodedFrame> {
    let mut d = Decoder::new(config.decoder()).unwrap();
    datagrams
        .iter()
        .filter_map(|x| d.push(x).unwrap())
        .collect()
}
