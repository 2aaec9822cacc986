//! The header-optional `LenientDecoder`: VMC Performer and ARKit streams without facecast's
//! frame header (bundled and bare, with Root/Pos and other ignored messages, VRM0 names),
//! facecast's own streams decoded exactly as by the strict `Decoder` (also with VRM0 names),
//! garbage between valid packets, and random bytes (never a panic, bounded memory).

mod common;

use common::{full_layout, sample_frame};
use facecast_protocol::osc::vmc::unity_rotation_to_flame;
use facecast_protocol::osc::{
    Decoder, DecoderConfig, Encoder, LenientDecoder, NameMatching, NameTable, NtpTime, OscConfig,
    Packing, ProblemKind, Profile, ProfileOptions, Received, ReceivedFrame, MAX_NAME_BYTES,
    MAX_PROBLEMS_PER_DATAGRAM, MAX_UNMAPPED_NAMES,
};
use facecast_protocol::{arkit_pascal_name, GroupKind, ARKIT_COUNT, ARKIT_NAMES};
use glam::Quat;
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};

fn msg(addr: &str, args: Vec<OscType>) -> OscMessage {
    OscMessage {
        addr: addr.to_string(),
        args,
    }
}

fn bytes(p: &OscPacket) -> Vec<u8> {
    rosc::encoder::encode(p).unwrap()
}

fn bundle(messages: &[OscMessage]) -> Vec<u8> {
    bytes(&OscPacket::Bundle(OscBundle {
        timetag: OscTime {
            seconds: 3_900_000_000,
            fractional: 7,
        },
        content: messages.iter().cloned().map(OscPacket::Message).collect(),
    }))
}

fn bare(m: &OscMessage) -> Vec<u8> {
    bytes(&OscPacket::Message(m.clone()))
}

fn blend(name: &str, v: f32) -> OscMessage {
    msg(
        "/VMC/Ext/Blend/Val",
        vec![OscType::String(name.into()), OscType::Float(v)],
    )
}

fn bone(name: &str, q: [f32; 4]) -> OscMessage {
    let mut args = vec![OscType::String(name.into())];
    args.extend([0.0, 0.1, 0.0].map(OscType::Float));
    args.extend(q.map(OscType::Float));
    msg("/VMC/Ext/Bone/Pos", args)
}

fn apply() -> OscMessage {
    msg("/VMC/Ext/Blend/Apply", vec![])
}

/// Unit quaternions whose rotations are distinct per frame `k`.
fn neck_q(k: u64) -> [f32; 4] {
    let x = 0.01 * (k % 20) as f64;
    [x as f32, 0.0, 0.0, (1.0 - x * x).sqrt() as f32]
}
fn head_q(k: u64) -> [f32; 4] {
    let y = 0.02 * (k % 10) as f64 + 0.01;
    [0.0, y as f32, 0.0, (1.0 - y * y).sqrt() as f32]
}

fn weight(k: u64, i: usize) -> f32 {
    ((k as usize * 7 + i * 3) % 100) as f32 / 100.0
}

/// What a VMC Performer (not facecast) sends for frame `k`: OK, T, Root/Pos, a few bones
/// (Hips, Neck, Head, Spine), the 52 Perfect Sync values, Apply.
fn performer_frame(k: u64) -> Vec<OscMessage> {
    let mut m = vec![
        msg("/VMC/Ext/OK", vec![OscType::Int(1)]),
        msg("/VMC/Ext/T", vec![OscType::Float(k as f32 * 0.5)]),
        msg(
            "/VMC/Ext/Root/Pos",
            std::iter::once(OscType::String("root".into()))
                .chain([0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 1.0].map(OscType::Float))
                .collect(),
        ),
        bone("Hips", [0.0, 0.0, 0.0, 1.0]),
        bone("Neck", neck_q(k)),
        bone("Head", head_q(k)),
        bone("Spine", [0.0, 0.0, 0.0, 1.0]),
    ];
    for i in 0..ARKIT_COUNT {
        m.push(blend(&arkit_pascal_name(i).unwrap(), weight(k, i)));
    }
    m.push(apply());
    m
}

fn lenient(profile: Profile) -> LenientDecoder {
    LenientDecoder::new(DecoderConfig::any(profile), NameMatching::AnySet).unwrap()
}

fn push_all(d: &mut LenientDecoder, datagrams: &[Vec<u8>]) -> Vec<Received> {
    datagrams.iter().map(|x| d.push(x)).collect()
}

fn frames_of(r: &[Received]) -> Vec<ReceivedFrame> {
    r.iter().flat_map(|r| r.frames.clone()).collect()
}

fn problems_of(r: &[Received]) -> Vec<(ProblemKind, String)> {
    r.iter()
        .flat_map(|r| r.problems.iter().map(|p| (p.kind, p.detail.clone())))
        .collect()
}

/// Check a headerless performer frame `k` decoded as receiver frame `index`.
fn check_performer(f: &ReceivedFrame, k: u64, index: u64) {
    assert!(!f.with_header);
    let fr = &f.decoded.frame;
    assert_eq!(fr.index(), index);
    assert_eq!(f.sender_time, Some(k as f64 * 0.5));
    assert_eq!(fr.time(), k as f64 * 0.5);
    assert_eq!(f.shapes, ARKIT_COUNT);
    assert_eq!(f.unmapped, 0);
    // OK, T, Root/Pos, Hips, Spine.
    assert_eq!(f.ignored, 5);
    let arkit = fr.group(GroupKind::Arkit).unwrap();
    for (i, v) in arkit.iter().enumerate() {
        assert_eq!(v.to_bits(), weight(k, i).to_bits(), "{}", ARKIT_NAMES[i]);
    }
    let q = |a: [f32; 4]| Quat::from_xyzw(a[0], a[1], a[2], a[3]);
    assert_eq!(
        fr.group(GroupKind::Global).unwrap(),
        unity_rotation_to_flame(q(neck_q(k))).unwrap()
    );
    assert_eq!(
        fr.group(GroupKind::Neck).unwrap(),
        unity_rotation_to_flame(q(head_q(k))).unwrap()
    );
}

#[test]
fn vmc_bundles_without_header_are_one_frame_each() {
    let mut d = lenient(Profile::Vmc);
    let datagrams: Vec<Vec<u8>> = (0..3).map(|k| bundle(&performer_frame(k))).collect();
    let r = push_all(&mut d, &datagrams);
    assert_eq!(problems_of(&r), vec![]);
    let frames = frames_of(&r);
    assert_eq!(frames.len(), 3);
    for (k, f) in frames.iter().enumerate() {
        check_performer(f, k as u64, k as u64);
        assert_eq!(f.decoded.parts, 1);
        assert_eq!(
            f.decoded.time_tag,
            Some(NtpTime {
                seconds: 3_900_000_000,
                fraction: 7
            })
        );
    }
    let s = d.stats();
    assert_eq!((s.frames, s.with_header, s.without_header), (3, 0, 3));
    assert_eq!((s.datagrams, s.unreadable, s.ignored), (3, 0, 15));
}

#[test]
fn vmc_bare_messages_without_header_make_a_frame_at_apply() {
    let mut d = lenient(Profile::Vmc);
    let datagrams: Vec<Vec<u8>> = (0..3).flat_map(performer_frame).map(|m| bare(&m)).collect();
    let r = push_all(&mut d, &datagrams);
    assert_eq!(problems_of(&r), vec![]);
    // Frames complete exactly on the Apply datagrams.
    let per_frame = performer_frame(0).len();
    for (j, r) in r.iter().enumerate() {
        assert_eq!(
            r.frames.len(),
            usize::from(j % per_frame == per_frame - 1),
            "{j}"
        );
    }
    let frames = frames_of(&r);
    assert_eq!(frames.len(), 3);
    for (k, f) in frames.iter().enumerate() {
        check_performer(f, k as u64, k as u64);
        assert_eq!(f.decoded.time_tag, None);
        assert_eq!(f.decoded.parts as usize, per_frame);
    }
}

#[test]
fn vmc_values_split_over_bundles_wait_for_apply() {
    let mut d = lenient(Profile::Vmc);
    let m = performer_frame(4);
    let (a, b) = m.split_at(30);
    let r = push_all(&mut d, &[bundle(a), bundle(b)]);
    assert!(r[0].frames.is_empty() && r[0].problems.is_empty());
    assert_eq!(r[1].frames.len(), 1);
    check_performer(&r[1].frames[0], 4, 0);
    assert_eq!(r[1].frames[0].decoded.parts, 2);
}

#[test]
fn vmc_bones_without_blendshapes_end_with_the_bundle_or_a_repeated_bone() {
    let mut d = lenient(Profile::Vmc);
    let root = msg(
        "/VMC/Ext/Root/Pos",
        std::iter::once(OscType::String("root".into()))
            .chain([0.0; 7].map(OscType::Float))
            .collect(),
    );
    let b = bundle(&[
        root.clone(),
        bone("Neck", neck_q(3)),
        bone("Head", head_q(3)),
    ]);
    let r = d.push(&b);
    assert_eq!(r.problems, vec![]);
    assert_eq!(r.frames.len(), 1);
    let f = &r.frames[0].decoded.frame;
    assert!(!f.layout().contains(GroupKind::Arkit));
    assert_eq!(f.layout().len(), 6);
    assert_eq!(r.frames[0].sender_time, None);
    assert_eq!(f.time(), 0.0);
    // Only a Head bone: the Neck is identity.
    let r = d.push(&bundle(&[bone("head", head_q(5))]));
    assert_eq!(
        r.frames[0].decoded.frame.group(GroupKind::Global).unwrap(),
        [0.0; 3]
    );
    assert_eq!(r.frames[0].decoded.frame.index(), 1);
    // Bare bones: the second Neck starts the next frame.
    let mut d = lenient(Profile::Vmc);
    let mut n = 0;
    for k in 0..4 {
        n += d.push(&bare(&bone("Neck", neck_q(k)))).frames.len();
        n += d.push(&bare(&bone("Head", head_q(k)))).frames.len();
    }
    assert_eq!(n, 3);
    // A root-only bundle is no frame and no problem; its messages are counted as ignored.
    let mut d = lenient(Profile::Vmc);
    let r = d.push(&bundle(&[root]));
    assert!(r.frames.is_empty() && r.problems.is_empty());
    assert_eq!(d.stats().ignored, 1);
}

#[test]
fn vmc_vrm0_names_map_to_arkit_slots_and_other_presets_are_unmapped() {
    let mut d = lenient(Profile::Vmc);
    let mut m = vec![
        blend("Neutral", 0.0),
        blend("A", 0.5),
        blend("I", 0.25),
        blend("U", 0.125),
        blend("E", 0.75),
        blend("O", 0.375),
        blend("Blink_L", 1.0),
        blend("blink_r", 0.5),
        blend("Blink", 0.5),
        blend("Joy", 0.5),
        blend("Joy", 0.25),
        blend("LookUp", 0.1),
        blend("MyCustomClip", 0.1),
        apply(),
    ];
    let r = d.push(&bundle(&m));
    assert_eq!(r.problems, vec![]);
    let f = &r.frames[0];
    assert_eq!((f.shapes, f.unmapped), (7, 6));
    let w = f.decoded.frame.group(GroupKind::Arkit).unwrap();
    let at = |n: &str| w[facecast_protocol::arkit_index(n).unwrap()];
    assert_eq!(at("jawOpen"), 0.5);
    assert_eq!(at("mouthStretchLeft"), 0.25);
    assert_eq!(at("mouthPucker"), 0.125);
    assert_eq!(at("mouthStretchRight"), 0.75);
    assert_eq!(at("mouthFunnel"), 0.375);
    assert_eq!(at("eyeBlinkLeft"), 1.0);
    assert_eq!(at("eyeBlinkRight"), 0.5);
    assert_eq!(w.iter().filter(|v| **v != 0.0).count(), 7);
    let names: Vec<(&str, u64)> = d
        .unmapped_names()
        .iter()
        .map(|(n, c)| (n.as_str(), *c))
        .collect();
    assert_eq!(
        names,
        [
            ("Neutral", 1),
            ("Blink", 1),
            ("Joy", 2),
            ("LookUp", 1),
            ("MyCustomClip", 1)
        ]
    );
    assert_eq!(d.stats().unmapped, 6);

    // A shape's own name wins over a VRM0 alias, whichever comes first.
    for first_alias in [true, false] {
        m = vec![blend("JawOpen", 0.9), blend("A", 0.1)];
        if !first_alias {
            m.reverse();
        }
        m.push(apply());
        let r = d.push(&bundle(&m));
        let w = r.frames[0].decoded.frame.group(GroupKind::Arkit).unwrap();
        assert_eq!(w[17], 0.9);
        assert_eq!(r.frames[0].shapes, 1);
    }

    // Told the names are ARKit's only, the VRM0 presets are unmapped, not errors.
    let mut c = DecoderConfig::any(Profile::Vmc);
    c.names = NameTable::Arkit.shape_names();
    let mut d = LenientDecoder::new(c, NameMatching::Configured).unwrap();
    let r = d.push(&bundle(&[blend("A", 0.5), blend("jawopen", 0.25), apply()]));
    assert_eq!(r.problems, vec![]);
    assert_eq!((r.frames[0].shapes, r.frames[0].unmapped), (1, 1));
    assert_eq!(
        r.frames[0].decoded.frame.group(GroupKind::Arkit).unwrap()[17],
        0.25
    );
}

#[test]
fn vmc_problems_are_reported_and_the_rest_is_read() {
    let mut d = lenient(Profile::Vmc);
    let mut m = performer_frame(2);
    // Blend/Val of jawOpen with an int value, a NaN for mouthClose, a bone with 6 floats, an
    // unknown non-VMC address and a non-unit Head quaternion.
    let jaw = m
        .iter()
        .position(|x| x.args.first() == Some(&OscType::String("JawOpen".into())))
        .unwrap();
    m[jaw].args[1] = OscType::Int(1);
    m[jaw + 1].args[1] = OscType::Float(f32::NAN);
    m.insert(3, msg("/tracking/face", vec![OscType::Float(1.0)]));
    m.insert(3, msg("/VMC/Ext/Unknown/Thing", vec![OscType::Float(1.0)]));
    m.insert(
        3,
        msg("/VMC/Ext/Bone/Pos", vec![OscType::String("Neck".into()); 1]),
    );
    let head = m
        .iter()
        .position(|x| x.args.first() == Some(&OscType::String("Head".into())))
        .unwrap();
    m[head].args[7] = OscType::Float(2.0);
    let r = d.push(&bundle(&m));
    let kinds: Vec<ProblemKind> = r.problems.iter().map(|p| p.kind).collect();
    assert_eq!(
        kinds,
        [
            ProblemKind::BadArguments,
            ProblemKind::UnknownAddress,
            ProblemKind::BadRotation,
            ProblemKind::BadArguments,
            ProblemKind::NonFinite,
        ],
        "{:?}",
        r.problems
    );
    let details: Vec<&str> = r.problems.iter().map(|p| p.detail.as_str()).collect();
    assert!(
        details[0].contains("/VMC/Ext/Bone/Pos `Neck`"),
        "{}",
        details[0]
    );
    assert!(details[1].contains("/tracking/face"), "{}", details[1]);
    assert!(
        details[2].contains("Head") && details[2].contains("unit"),
        "{}",
        details[2]
    );
    assert!(
        details[3].contains("argument 1") && details[3].contains("JawOpen"),
        "{}",
        details[3]
    );
    assert!(
        details[4].contains("NaN") && details[4].contains("MouthClose"),
        "{}",
        details[4]
    );
    // The frame still comes: 50 shapes, the Neck bone, Head as identity.
    assert_eq!(r.frames.len(), 1);
    let f = &r.frames[0];
    assert_eq!(f.shapes, 50);
    assert_eq!(f.decoded.frame.group(GroupKind::Neck).unwrap(), [0.0; 3]);
    assert_eq!(f.ignored, 6);
    let s = d.stats();
    assert_eq!(s.unreadable, 1);
    assert_eq!(s.problem_count(ProblemKind::BadArguments), 2);
    assert_eq!(s.problem_count(ProblemKind::NonFinite), 1);
    // Apply with nothing before it.
    let r = d.push(&bare(&apply()));
    assert_eq!(r.problems[0].kind, ProblemKind::EmptyFrame);
    assert!(r.frames.is_empty());
    // Doubles are read as floats.
    let r = d.push(&bundle(&[
        msg(
            "/VMC/Ext/Blend/Val",
            vec![OscType::String("jawOpen".into()), OscType::Double(0.5)],
        ),
        apply(),
    ]));
    assert_eq!(
        r.frames[0].decoded.frame.group(GroupKind::Arkit).unwrap()[17],
        0.5
    );
}

#[test]
fn problems_per_datagram_are_capped_and_counted() {
    let mut d = lenient(Profile::Vmc);
    let m: Vec<OscMessage> = (0..100)
        .map(|i| msg(&format!("/other/{i}"), vec![]))
        .collect();
    let r = d.push(&bundle(&m));
    assert_eq!(r.problems.len(), MAX_PROBLEMS_PER_DATAGRAM);
    assert_eq!(r.more_problems, 100 - MAX_PROBLEMS_PER_DATAGRAM);
    assert_eq!(d.stats().problem_count(ProblemKind::UnknownAddress), 100);
    assert_eq!(d.stats().unreadable, 1);
}

fn arkit_array(ns: &str, k: u64) -> OscMessage {
    msg(
        &format!("{ns}/arkit"),
        (0..ARKIT_COUNT)
            .map(|i| OscType::Float(weight(k, i)))
            .collect(),
    )
}

fn arkit_shape(ns: &str, i: usize, v: f32) -> OscMessage {
    msg(
        &format!("{ns}/arkit/{}", arkit_pascal_name(i).unwrap()),
        vec![OscType::Float(v)],
    )
}

fn check_arkit(f: &ReceivedFrame, k: u64, index: u64, ns: &str) {
    assert!(!f.with_header);
    assert_eq!(f.decoded.frame.index(), index);
    assert_eq!(f.decoded.namespace.as_deref(), Some(ns));
    assert_eq!(f.shapes, ARKIT_COUNT);
    assert_eq!(f.decoded.frame.layout().len(), ARKIT_COUNT);
    for (i, v) in f.decoded.frame.values().iter().enumerate() {
        assert_eq!(v.to_bits(), weight(k, i).to_bits(), "{}", ARKIT_NAMES[i]);
    }
}

#[test]
fn arkit_array_without_header_is_one_frame() {
    let mut d = lenient(Profile::Arkit);
    let mut datagrams: Vec<Vec<u8>> = (0..3).map(|k| bare(&arkit_array("/app/face", k))).collect();
    datagrams.push(bundle(&[arkit_array("/x", 3), arkit_array("/x", 4)]));
    let r = push_all(&mut d, &datagrams);
    assert_eq!(problems_of(&r), vec![]);
    let frames = frames_of(&r);
    assert_eq!(frames.len(), 5);
    for (k, f) in frames.iter().enumerate().take(3) {
        check_arkit(f, k as u64, k as u64, "/app/face");
    }
    check_arkit(&frames[3], 3, 3, "/x");
    check_arkit(&frames[4], 4, 4, "/x");
    // A sender's own `/frame` message is not facecast's header: reported, the rest read.
    let r = d.push(&bundle(&[
        msg("/x/frame", vec![OscType::Int(5)]),
        arkit_array("/x", 5),
    ]));
    assert_eq!(r.problems.len(), 1);
    assert_eq!(r.problems[0].kind, ProblemKind::UnknownAddress);
    check_arkit(&r.frames[0], 5, 5, "/x");
    // Wrong count, wrong type.
    let r = d.push(&bare(&msg("/app/arkit", vec![OscType::Float(0.0); 51])));
    assert_eq!(r.problems[0].kind, ProblemKind::BadArguments);
    assert!(
        r.problems[0].detail.contains("51 arguments"),
        "{}",
        r.problems[0].detail
    );
    let mut m = arkit_array("/app", 0);
    m.args[9] = OscType::String("x".into());
    let r = d.push(&bare(&m));
    assert!(
        r.problems[0].detail.contains("argument 9"),
        "{}",
        r.problems[0].detail
    );
    assert!(r.frames.is_empty());
}

#[test]
fn arkit_per_shape_without_header_accumulates() {
    // Bundled: one frame per bundle, partial bundles too.
    let mut d = lenient(Profile::Arkit);
    let full: Vec<OscMessage> = (0..ARKIT_COUNT)
        .map(|i| arkit_shape("/lf", i, weight(7, i)))
        .collect();
    let r = d.push(&bundle(&full));
    assert_eq!(r.problems, vec![]);
    check_arkit(&r.frames[0], 7, 0, "/lf");
    let r = d.push(&bundle(&full[..10]));
    assert_eq!(r.frames[0].shapes, 10);
    assert_eq!(r.frames[0].decoded.frame.values()[9], weight(7, 9));
    assert_eq!(r.frames[0].decoded.frame.values()[10], 0.0);
    // A bundle carrying two frames: the repeated shape starts the second.
    let two: Vec<OscMessage> = full.iter().chain(&full).cloned().collect();
    assert_eq!(d.push(&bundle(&two)).frames.len(), 2);

    // Bare: a frame when all 52 arrived, camelCase or any case.
    let mut d = lenient(Profile::Arkit);
    let mut frames = Vec::new();
    for k in 0..3u64 {
        for (i, canonical) in ARKIT_NAMES.iter().enumerate() {
            let name = if k == 1 {
                canonical.to_ascii_lowercase()
            } else {
                canonical.to_string()
            };
            let m = msg(
                &format!("/p/arkit/{name}"),
                vec![OscType::Float(weight(k, i))],
            );
            let r = d.push(&bare(&m));
            assert_eq!(r.problems, vec![]);
            assert_eq!(r.frames.len(), usize::from(i == ARKIT_COUNT - 1));
            frames.extend(r.frames);
        }
    }
    for (k, f) in frames.iter().enumerate() {
        check_arkit(f, k as u64, k as u64, "/p");
        assert_eq!(f.decoded.parts as usize, ARKIT_COUNT);
    }
    // Bare, but a shape repeats before all arrived: the partial frame is emitted.
    for i in 0..5 {
        assert!(d.push(&bare(&arkit_shape("/p", i, 0.5))).frames.is_empty());
    }
    let r = d.push(&bare(&arkit_shape("/p", 0, 0.5)));
    assert_eq!(r.frames[0].shapes, 5);
    // VRM0 names and unknown names in per-shape mode.
    let mut d = lenient(Profile::Arkit);
    let r = d.push(&bundle(&[
        msg("/p/arkit/A", vec![OscType::Float(0.5)]),
        msg("/p/arkit/Joy", vec![OscType::Float(0.5)]),
    ]));
    assert_eq!((r.frames[0].shapes, r.frames[0].unmapped), (1, 1));
    let r = d.push(&bundle(&[msg("/p/arkit/Joy", vec![OscType::Float(0.5)])]));
    assert!(r.frames.is_empty());
    assert_eq!(r.problems[0].kind, ProblemKind::EmptyFrame);
    // Unknown addresses and a namespace filter.
    let r = d.push(&bare(&msg("/p/jaw", vec![OscType::Float(0.5)])));
    assert_eq!(r.problems[0].kind, ProblemKind::UnknownAddress);
    let mut c = DecoderConfig::any(Profile::Arkit);
    c.namespace = Some("/mine".into());
    let mut d = LenientDecoder::new(c, NameMatching::AnySet).unwrap();
    let r = d.push(&bare(&arkit_array("/theirs", 0)));
    assert!(r.problems[0].detail.contains("outside the namespace /mine"));
    assert_eq!(d.push(&bare(&arkit_array("/mine", 0))).frames.len(), 1);
}

fn configs() -> Vec<OscConfig> {
    let mut out = Vec::new();
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        for packing in [Packing::Bundled, Packing::Unbundled] {
            for max in [576, 1472] {
                let mut c = OscConfig::new(profile);
                c.packing = packing;
                c.max_datagram = max;
                out.push(c);
            }
        }
    }
    let mut c = OscConfig::arkit();
    if let ProfileOptions::Arkit(a) = &mut c.profile {
        a.mode = facecast_protocol::osc::ArkitMode::PerShape;
    }
    out.push(c);
    out
}

#[test]
fn facecast_streams_decode_exactly_as_the_strict_decoder_does() {
    for config in configs() {
        let enc = Encoder::new(config.clone()).unwrap();
        let mut datagrams = Vec::new();
        for k in [0u64, 1, 2, 5, 6, 7] {
            let d = enc
                .encode(&sample_frame(full_layout(), k), NtpTime::IMMEDIATELY)
                .unwrap();
            datagrams.extend(d);
        }
        // Some broken facecast datagrams: truncated, and a part sent twice.
        let n = datagrams.len();
        let mut cut = datagrams[n / 2].clone();
        cut.truncate((cut.len() / 2) & !3);
        datagrams.insert(n / 3, cut);
        if config.packing == Packing::Bundled {
            // (A bare message repeated after its frame is, without a header, a third-party
            // message for the lenient decoder.)
            let dup = datagrams[n - 1].clone();
            datagrams.push(dup);
        }
        for matching in [NameMatching::Configured, NameMatching::AnySet] {
            let mut strict = Decoder::new(config.decoder()).unwrap();
            let mut lenient = LenientDecoder::new(config.decoder(), matching).unwrap();
            for (j, d) in datagrams.iter().enumerate() {
                let want = strict.push(d);
                let got = lenient.push(d);
                let ctx = format!(
                    "{:?} {:?} {matching:?} datagram {j}",
                    config.profile.profile(),
                    config.packing
                );
                match want {
                    Ok(Some(f)) => {
                        assert_eq!(got.problems, vec![], "{ctx}");
                        assert_eq!(got.frames.len(), 1, "{ctx}");
                        assert!(got.frames[0].with_header);
                        assert_eq!(got.frames[0].decoded, f, "{ctx}");
                        assert_eq!(got.frames[0].sender_time, Some(f.frame.time()));
                    }
                    Ok(None) => assert_eq!(got, Received::default(), "{ctx}"),
                    Err(e) => {
                        assert!(got.frames.is_empty(), "{ctx}");
                        assert_eq!(got.problems.len(), 1, "{ctx}");
                        assert!(
                            matches!(
                                got.problems[0].kind,
                                ProblemKind::NotOsc | ProblemKind::FacecastFrame
                            ),
                            "{ctx}"
                        );
                        assert!(
                            e.to_string().ends_with(&got.problems[0].detail),
                            "{ctx}: {e}"
                        );
                    }
                }
            }
            let (s, l) = (strict.stats(), lenient.stats());
            assert_eq!(
                (l.frames, l.with_header, l.without_header),
                (s.frames, s.frames, 0)
            );
            assert_eq!(l.incomplete, s.incomplete);
            assert_eq!(l.unreadable, s.malformed);
        }
    }
}

#[test]
fn facecast_vmc_stream_with_vrm0_names_decodes_when_told_or_in_auto_mode() {
    let mut config = OscConfig::vmc();
    if let ProfileOptions::Vmc(v) = &mut config.profile {
        v.names = NameTable::Vrm0.shape_names();
    }
    let enc = Encoder::new(config.clone()).unwrap();
    let frames: Vec<_> = (0..4).map(|k| sample_frame(full_layout(), k)).collect();
    let datagrams: Vec<Vec<u8>> = frames
        .iter()
        .flat_map(|f| enc.encode(f, NtpTime::IMMEDIATELY).unwrap())
        .collect();
    let want: Vec<_> = common::decode_all(&config, &datagrams);
    assert_eq!(want.len(), 4);
    // Auto: default names configured, every name set accepted.
    let auto = LenientDecoder::new(DecoderConfig::any(Profile::Vmc), NameMatching::AnySet);
    // Told: --names vrm0.
    let mut told = DecoderConfig::any(Profile::Vmc);
    told.names = NameTable::Vrm0.shape_names();
    let told = LenientDecoder::new(told, NameMatching::Configured);
    for mut d in [auto.unwrap(), told.unwrap()] {
        let r = push_all(&mut d, &datagrams);
        assert_eq!(problems_of(&r), vec![]);
        let got: Vec<_> = frames_of(&r).into_iter().map(|f| f.decoded).collect();
        assert_eq!(got, want);
    }
    // Only the default names: every frame is rejected, naming the VRM0 shape.
    let mut d =
        LenientDecoder::new(DecoderConfig::any(Profile::Vmc), NameMatching::Configured).unwrap();
    let r = push_all(&mut d, &datagrams);
    assert!(frames_of(&r).is_empty());
    let p = problems_of(&r);
    assert_eq!(p.len(), 4);
    assert!(p.iter().all(|(k, d)| *k == ProblemKind::FacecastFrame && d.contains("unknown shape `Blink_L`")), "{p:?}");
}

#[test]
fn garbage_between_valid_packets_is_reported_and_skipped() {
    let mut d = lenient(Profile::Vmc);
    let facecast = Encoder::new(OscConfig::vmc()).unwrap();
    let mut datagrams = Vec::new();
    let mut garbage = 0;
    for k in 0..6u64 {
        datagrams.push(bundle(&performer_frame(k)));
        datagrams.extend(
            facecast
                .encode(&sample_frame(full_layout(), 100 + k), NtpTime::IMMEDIATELY)
                .unwrap(),
        );
        for g in [
            b"garbage!".to_vec(),
            vec![0u8; 3],
            vec![],
            b"#bundle\0\0\0\0\0\0\0\0\x01\xff\xff\xff\xff".to_vec(),
            bare(&msg("/not/vmc", vec![])),
        ] {
            datagrams.push(g);
            garbage += 1;
        }
    }
    let r = push_all(&mut d, &datagrams);
    let frames = frames_of(&r);
    assert_eq!(frames.len(), 12);
    let mut headerless = 0;
    for f in &frames {
        if f.with_header {
            assert!(f.decoded.frame.index() >= 100);
        } else {
            check_performer(f, headerless, f.decoded.frame.index());
            headerless += 1;
        }
    }
    // Receiver indices count every frame: performer frames are 0, 2, 4, ...
    let idx: Vec<u64> = frames
        .iter()
        .filter(|f| !f.with_header)
        .map(|f| f.decoded.frame.index())
        .collect();
    assert_eq!(idx, [0, 2, 4, 6, 8, 10]);
    let s = d.stats();
    assert_eq!(s.unreadable, garbage);
    assert_eq!(s.problem_count(ProblemKind::NotOsc), 4 * 6);
    assert_eq!(s.problem_count(ProblemKind::UnknownAddress), 6);
    assert_eq!((s.with_header, s.without_header), (6, 6));
}

/// xorshift64*: deterministic bytes without a dependency.
struct Rng(u64);
impl Rng {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 >> 12;
        self.0 ^= self.0 << 25;
        self.0 ^= self.0 >> 27;
        self.0.wrapping_mul(0x2545_f491_4f6c_dd1d)
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

#[test]
fn random_bytes_and_mutations_never_panic_and_memory_stays_bounded() {
    let mut rng = Rng(0x9e37_79b9_7f4a_7c15);
    let mut seeds: Vec<Vec<u8>> = vec![
        bundle(&performer_frame(1)),
        bare(&blend("JawOpen", 0.5)),
        bare(&bone("Neck", neck_q(2))),
        bundle(
            &(0..ARKIT_COUNT)
                .map(|i| arkit_shape("/a", i, 0.5))
                .collect::<Vec<_>>(),
        ),
        bare(&arkit_array("/a", 1)),
    ];
    for c in configs() {
        seeds.extend(
            Encoder::new(c)
                .unwrap()
                .encode(&sample_frame(full_layout(), 9), NtpTime::IMMEDIATELY)
                .unwrap(),
        );
    }
    for profile in [Profile::Vmc, Profile::Arkit, Profile::Flame] {
        let mut d = lenient(profile);
        for round in 0..20_000 {
            let datagram = if round % 3 == 0 {
                let n = rng.below(300);
                (0..n).map(|_| rng.next() as u8).collect::<Vec<u8>>()
            } else {
                let mut s = seeds[rng.below(seeds.len())].clone();
                for _ in 0..1 + rng.below(4) {
                    let i = rng.below(s.len());
                    s[i] = rng.next() as u8;
                }
                if rng.below(8) == 0 {
                    s.truncate(rng.below(s.len() + 1));
                }
                s
            };
            let r = d.push(&datagram);
            assert!(r.problems.len() <= MAX_PROBLEMS_PER_DATAGRAM);
            for f in &r.frames {
                assert!(f.decoded.frame.values().iter().all(|v| v.is_finite()));
            }
        }
        // Thousands of distinct unknown names: only the first MAX_UNMAPPED_NAMES are kept.
        for i in 0..2_000 {
            let long = format!("{i}-{}", "x".repeat(i % 300));
            d.push(&bundle(&[blend(&long, 0.5), apply()]));
            d.push(&bare(&msg(
                &format!("/a/arkit/{long}"),
                vec![OscType::Float(0.5)],
            )));
        }
        let names = d.unmapped_names();
        assert!(names.len() <= MAX_UNMAPPED_NAMES, "{}", names.len());
        assert!(names
            .iter()
            .all(|(n, _)| n.len() <= MAX_NAME_BYTES + '…'.len_utf8()));
        if profile != Profile::Flame {
            assert_eq!(names.len(), MAX_UNMAPPED_NAMES, "{profile}");
            assert!(d.unmapped_forgotten() > 0);
        }
        assert_eq!(d.stats().datagrams, 20_000 + 4_000);
    }
}
