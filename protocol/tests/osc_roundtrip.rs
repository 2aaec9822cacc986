//! Property tests: frame → datagrams → frame is the identity (VMC: up to rotation rounding and
//! the groups VMC carries), for every profile, packing and datagram limit; every datagram is
//! within the limit, 4-byte aligned, float32 only; all parts of a frame share one time tag.

mod common;

use std::sync::Arc;

use common::{assert_matches, expected_after};
use facecast_protocol::osc::{
    decode_packet, ArkitMode, Decoder, Encoder, NameCase, NtpTime, OscConfig, Packing, Profile,
    ProfileOptions, ShapeNames,
};
use facecast_protocol::{Frame, Group, GroupKind, Layout};
use proptest::prelude::*;
use rosc::{OscPacket, OscType};

fn group_strategy() -> impl Strategy<Value = Vec<Group>> {
    (
        proptest::option::of(1usize..=100),
        any::<[bool; 5]>(),
        proptest::option::of(1usize..=80),
        Just(()).prop_perturb(|_, mut rng| rng.random::<u64>()),
    )
        .prop_map(|(expr, flags, verts, shuffle)| {
            let mut g = Vec::new();
            if let Some(n) = expr {
                g.push(Group::Expression { count: n });
            }
            for (on, grp) in flags.iter().zip([
                Group::Global,
                Group::Neck,
                Group::Jaw,
                Group::Eyes,
                Group::Arkit,
            ]) {
                if *on {
                    g.push(grp);
                }
            }
            if let Some(n) = verts {
                g.push(Group::Vertices { count: n });
            }
            // A deterministic shuffle so layouts in any order are covered.
            let mut s = shuffle;
            for i in (1..g.len()).rev() {
                s = s
                    .wrapping_mul(6364136223846793005)
                    .wrapping_add(1442695040888963407);
                g.swap(i, (s >> 33) as usize % (i + 1));
            }
            g
        })
}

fn profile_strategy() -> impl Strategy<Value = Profile> {
    prop_oneof![
        Just(Profile::Flame),
        Just(Profile::Arkit),
        Just(Profile::Vmc)
    ]
}

fn config_for(
    profile: Profile,
    packing: Packing,
    max: usize,
    character: &str,
    per_shape: bool,
    pascal: bool,
) -> OscConfig {
    let mut c = OscConfig::new(profile).with_character(character);
    c.packing = packing;
    c.max_datagram = max;
    let case = if pascal {
        NameCase::Pascal
    } else {
        NameCase::Camel
    };
    match &mut c.profile {
        ProfileOptions::Arkit(o) => {
            o.mode = if per_shape {
                ArkitMode::PerShape
            } else {
                ArkitMode::Array
            };
            o.names = ShapeNames::new(case);
        }
        ProfileOptions::Vmc(o) => o.names = ShapeNames::new(case),
        ProfileOptions::Flame(_) => {}
    }
    c
}

/// Fill a frame from raw seeds: ARKit in [0, 1], rotations within ±1.5 rad per axis (so the
/// angle stays below π), everything else any finite f32 of moderate size.
fn fill(layout: Arc<Layout>, index: u64, time: f32, seeds: &[f32]) -> Frame {
    let mut f = Frame::zeros(layout.clone(), index, time as f64).unwrap();
    let mut k = 0;
    for (g, &o) in layout.groups().iter().zip(layout.offsets()) {
        for i in 0..g.len() {
            let s = seeds[k % seeds.len()] + k as f32 * 1e-3;
            k += 1;
            f.values_mut()[o + i] = match g.kind() {
                GroupKind::Arkit => s.rem_euclid(1.0),
                kind if kind.is_rotation() => s.rem_euclid(3.0) - 1.5,
                _ => s,
            };
        }
    }
    f
}

fn check_datagrams(config: &OscConfig, datagrams: &[Vec<u8>], tag: NtpTime) -> Result<(), String> {
    for d in datagrams {
        if d.len() > config.max_datagram || d.len() % 4 != 0 {
            return Err(format!(
                "datagram of {} bytes (limit {})",
                d.len(),
                config.max_datagram
            ));
        }
        let p = decode_packet(d).map_err(|e| e.to_string())?;
        let msgs = match p {
            OscPacket::Bundle(b) => {
                if config.packing != Packing::Bundled || NtpTime::from(b.timetag) != tag {
                    return Err("bundle where none expected, or wrong time tag".into());
                }
                b.content
                    .into_iter()
                    .map(|p| match p {
                        OscPacket::Message(m) => Ok(m),
                        OscPacket::Bundle(_) => Err("nested bundle".to_string()),
                    })
                    .collect::<Result<Vec<_>, _>>()?
            }
            OscPacket::Message(m) => {
                if config.packing != Packing::Unbundled {
                    return Err("bare message in bundled mode".into());
                }
                vec![m]
            }
        };
        for m in msgs {
            if m.args
                .iter()
                .any(|a| !matches!(a, OscType::Float(_) | OscType::Int(_) | OscType::String(_)))
            {
                return Err(format!("{}: a type other than i, f, s", m.addr));
            }
        }
    }
    Ok(())
}

/// `(needed, limit)` from the encoder's "needs a N-byte datagram, over the M-byte limit".
fn datagram_sizes(text: &str) -> Option<(usize, usize)> {
    let num_before = |marker: &str| -> Option<usize> {
        let head = &text[..text.find(marker)?];
        let digits: String = head
            .chars()
            .rev()
            .take_while(|c| c.is_ascii_digit())
            .collect::<Vec<_>>()
            .into_iter()
            .rev()
            .collect();
        digits.parse().ok()
    };
    Some((num_before("-byte datagram")?, num_before("-byte limit")?))
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 300, ..ProptestConfig::default() })]

    #[test]
    fn frame_datagrams_frame(
        groups in group_strategy(),
        profile in profile_strategy(),
        bundled in any::<bool>(),
        max in 576usize..=4096,
        character in "[a-z][a-z0-9_]{0,11}",
        per_shape in any::<bool>(),
        pascal in any::<bool>(),
        index in 0u64..=i32::MAX as u64,
        time in 0f32..1e6,
        seeds in proptest::collection::vec(-1e3f32..1e3, 1..64),
        tag_secs in 0u32..u32::MAX,
        tag_frac in any::<u32>(),
    ) {
        let mut groups = groups;
        // Give the profile something it can carry.
        match profile {
            Profile::Arkit | Profile::Vmc if !groups.contains(&Group::Arkit) && profile == Profile::Arkit => groups.push(Group::Arkit),
            Profile::Vmc if !groups.iter().any(|g| matches!(g, Group::Arkit | Group::Neck | Group::Global)) => groups.push(Group::Neck),
            Profile::Flame if groups.is_empty() => groups.push(Group::Jaw),
            _ => {}
        }
        let layout = Arc::new(Layout::new(groups).unwrap());
        let frame = fill(layout, index, time, &seeds);
        let packing = if bundled { Packing::Bundled } else { Packing::Unbundled };
        let config = config_for(profile, packing, max, &character, per_shape, pascal);
        let tag = NtpTime { seconds: tag_secs, fraction: tag_frac };
        let datagrams = match Encoder::new(config.clone()).unwrap().encode(&frame, tag) {
            Ok(d) => d,
            Err(e) => {
                // A group's message is never split: a 100-coefficient expression message with
                // a long character name (and, bundled, the header) does not fit the smallest
                // limits, and the encoder must refuse it naming both sizes. Nothing else may fail.
                let text = e.to_string();
                let (need, limit) = datagram_sizes(&text)
                    .ok_or_else(|| TestCaseError::fail(format!("unexpected error: {text}")))?;
                prop_assert_eq!(limit, max, "{}", text);
                prop_assert!(need > limit && need <= 640, "{}", text);
                prop_assert!(text.contains("/expression"), "{}", text);
                return Err(TestCaseError::reject("one message is above the limit"));
            }
        };
        check_datagrams(&config, &datagrams, tag).map_err(TestCaseError::fail)?;

        let mut decoder = Decoder::new(config.decoder()).unwrap();
        let n = datagrams.len();
        let mut decoded = None;
        for (i, d) in datagrams.iter().enumerate() {
            let out = decoder.push(d).map_err(|e| TestCaseError::fail(e.to_string()))?;
            prop_assert_eq!(out.is_some(), i + 1 == n, "frame completes on the last datagram only");
            decoded = out.or(decoded);
        }
        let decoded = decoded.unwrap();
        prop_assert_eq!(decoded.parts as usize, n);
        prop_assert_eq!(decoded.time_tag, bundled.then_some(tag));
        let want = expected_after(profile, &frame);
        assert_matches(profile, &decoded.frame, &want).map_err(TestCaseError::fail)?;
    }

    /// Bundled parts may arrive in any order (UDP does not promise order).
    #[test]
    fn split_bundles_reassemble_in_any_order(
        profile in profile_strategy(),
        max in 576usize..=1472,
        rotate in 0usize..16,
    ) {
        let layout = common::full_layout();
        let frame = common::sample_frame(layout, 42);
        let config = config_for(profile, Packing::Bundled, max, "a", false, true);
        let mut datagrams = Encoder::new(config.clone()).unwrap()
            .encode(&frame, NtpTime::IMMEDIATELY).unwrap();
        let n = datagrams.len();
        datagrams.rotate_left(rotate % n);
        datagrams.swap(0, n / 2);
        let frames = common::decode_all(&config, &datagrams);
        prop_assert_eq!(frames.len(), 1);
        assert_matches(profile, &frames[0].frame, &expected_after(profile, &frame))
            .map_err(TestCaseError::fail)?;
    }
}

#[test]
fn default_limit_splits_vmc_into_several_bundles_and_4096_fits_one() {
    let frame = common::sample_frame(Arc::new(Layout::arkit()), 1);
    let mut config = OscConfig::vmc();
    let d = Encoder::new(config.clone())
        .unwrap()
        .encode(&frame, NtpTime::IMMEDIATELY)
        .unwrap();
    assert!(d.len() >= 2, "52 blendshapes exceed 1472 bytes");
    config.max_datagram = facecast_protocol::osc::OSCJACK_MAX_DATAGRAM;
    let d = Encoder::new(config)
        .unwrap()
        .encode(&frame, NtpTime::IMMEDIATELY)
        .unwrap();
    assert_eq!(d.len(), 1);
}

#[test]
fn frames_of_a_stream_decode_in_sequence_with_one_decoder() {
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        for packing in [Packing::Bundled, Packing::Unbundled] {
            let mut config = OscConfig::new(profile);
            config.packing = packing;
            let enc = Encoder::new(config.clone()).unwrap();
            let frames: Vec<Frame> = (0..20)
                .map(|k| common::sample_frame(common::full_layout(), k))
                .collect();
            let datagrams: Vec<Vec<u8>> = frames
                .iter()
                .flat_map(|f| enc.encode(f, NtpTime::IMMEDIATELY).unwrap())
                .collect();
            let got = common::decode_all(&config, &datagrams);
            assert_eq!(got.len(), 20, "{profile} {packing:?}");
            for (g, f) in got.iter().zip(&frames) {
                assert_matches(profile, &g.frame, &expected_after(profile, f)).unwrap();
            }
        }
    }
}
