//! Live Link Face packets (`facecast_protocol::livelink`): the byte layout against committed
//! fixtures cross-checked with pylivelinkface 0.1 (`scripts/livelink_fixture.py`; no Python at
//! test time), error reporting, robustness against hostile input, and the mapping from facecast
//! frames.
//!
//! To change the facecast fixture: `FACECAST_WRITE_LIVELINK_FIXTURES=1 cargo test -p
//! facecast-protocol --test livelink`, then `python3 scripts/livelink_fixture.py` so
//! pylivelinkface decodes the new bytes, then run the tests again.

use std::f32::consts::{FRAC_PI_2, PI};
use std::sync::Arc;

use facecast_protocol::livelink::{
    axis_angle_to_ypr, device_id_for, ypr_to_axis_angle, LiveLinkPacket, CURVE_COUNT, CURVE_NAMES,
    MAX_NAME_BYTES, MAX_PACKET_SIZE, MIN_PACKET_SIZE, PACKET_VERSION,
};
use facecast_protocol::{Error, Frame, Group, GroupKind, Layout, ARKIT_COUNT};
use glam::{Quat, Vec3};
use serde_json::{json, Value};

const DATA: &str = concat!(env!("CARGO_MANIFEST_DIR"), "/tests/data/livelink");
const WRITE_ENV: &str = "FACECAST_WRITE_LIVELINK_FIXTURES";

fn read(name: &str) -> Vec<u8> {
    let path = format!("{DATA}/{name}");
    std::fs::read(&path).unwrap_or_else(|e| panic!("{path}: {e}"))
}

fn read_json(name: &str) -> Value {
    serde_json::from_slice(&read(name)).unwrap_or_else(|e| panic!("{name}: {e}"))
}

/// A JSON number that must be exactly an f32 (the fixtures hold f32 values widened to f64).
fn exact_f32(v: &Value, what: &str) -> f32 {
    let x = v
        .as_f64()
        .unwrap_or_else(|| panic!("{what}: {v} is not a number"));
    let f = x as f32;
    assert_eq!(f as f64, x, "{what}: {x} is not an f32 value");
    f
}

fn json_curves(v: &Value, what: &str) -> Vec<f32> {
    let a = v
        .as_array()
        .unwrap_or_else(|| panic!("{what} is not an array"));
    a.iter()
        .enumerate()
        .map(|(i, x)| exact_f32(x, &format!("{what}[{i}]")))
        .collect()
}

/// Bit-exact comparison, so −0.0 and 0.0 differ and a rounding slip shows.
fn assert_bits(got: &[f32], want: &[f32], what: &str) {
    assert_eq!(got.len(), want.len(), "{what}: length");
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert_eq!(
            g.to_bits(),
            w.to_bits(),
            "{what}[{i}] ({}): {g} != {w}",
            CURVE_NAMES.get(i).unwrap_or(&"?")
        );
    }
}

fn hex(bytes: &[u8]) -> String {
    bytes.iter().map(|b| format!("{b:02x}")).collect()
}

fn malformed(bytes: &[u8]) -> String {
    match LiveLinkPacket::decode(bytes) {
        Err(Error::Malformed(m)) => m,
        Err(e) => panic!("expected a Malformed error, got {e}"),
        Ok(p) => panic!("expected an error, decoded {p:?}"),
    }
}

/// The packet committed as `facecast_encoded.bin`: a two-byte UTF-8 character in the subject,
/// distinct curves (0 and 1 exactly among them), signed angles and a negative zero.
fn facecast_fixture() -> LiveLinkPacket {
    let subject = "facecast-Zoë";
    let mut curves = [0.0f32; CURVE_COUNT];
    for (i, c) in curves.iter_mut().enumerate().take(ARKIT_COUNT) {
        *c = ((i * 37) % ARKIT_COUNT) as f32 / (ARKIT_COUNT - 1) as f32;
    }
    curves[ARKIT_COUNT..].copy_from_slice(&[0.1, -0.2, 0.3, -0.05, 0.15, 0.0, 0.07, -0.12, -0.0]);
    LiveLinkPacket {
        device_id: device_id_for(subject),
        subject: subject.into(),
        frame: 1_234_567,
        subframe: 0.25,
        rate: (30, 1),
        curves,
    }
}

fn packet_json(p: &LiveLinkPacket) -> Value {
    json!({
        "device_id": p.device_id,
        "subject": p.subject,
        "frame": p.frame,
        "subframe": p.subframe as f64,
        "rate": [p.rate.0, p.rate.1],
        "curves": p.curves.iter().map(|&c| c as f64).collect::<Vec<_>>(),
    })
}

fn assert_packet_matches_json(p: &LiveLinkPacket, v: &Value, what: &str) {
    assert_eq!(p.device_id, v["device_id"], "{what}: device id");
    assert_eq!(p.subject, v["subject"], "{what}: subject");
    assert_eq!(
        p.frame as i64,
        v["frame"].as_i64().unwrap(),
        "{what}: frame"
    );
    assert_bits(
        &[p.subframe],
        &[exact_f32(&v["subframe"], "subframe")],
        &format!("{what}: subframe"),
    );
    assert_eq!(
        [p.rate.0 as i64, p.rate.1 as i64],
        [
            v["rate"][0].as_i64().unwrap(),
            v["rate"][1].as_i64().unwrap()
        ],
        "{what}: rate"
    );
    assert_bits(&p.curves, &json_curves(&v["curves"], what), what);
}

#[test]
fn decodes_pylivelinkface_packet_and_reencodes_it_byte_for_byte() {
    let bytes = read("pylivelinkface_encoded.bin");
    let want = read_json("pylivelinkface_encoded.json");
    let p = LiveLinkPacket::decode(&bytes).unwrap();
    assert_packet_matches_json(&p, &want, "pylivelinkface packet");
    // Its FaceBlendShape enum names the 61 slots as we do.
    let names: Vec<&str> = want["curve_names"]
        .as_array()
        .unwrap()
        .iter()
        .map(|n| n.as_str().unwrap())
        .collect();
    assert_eq!(names, CURVE_NAMES);
    // The values the script gave pylivelinkface: curve i = i/100, then signed angles.
    assert_eq!(p.curves[17], 0.17);
    assert_eq!(p.angles()[1], -0.2);
    assert_eq!(&p.arkit()[..], &p.curves[..ARKIT_COUNT]);
    assert_eq!(&p.angles()[..], &p.curves[ARKIT_COUNT..]);
    // An independent encoder and ours agree on every byte.
    assert_eq!(hex(&p.encode().unwrap()), hex(&bytes));
}

#[test]
fn facecast_fixture_is_what_we_encode() {
    let p = facecast_fixture();
    let bytes = p.encode().unwrap();
    assert_eq!(bytes.len(), 270 + 36 + 13);
    if std::env::var_os(WRITE_ENV).is_some() {
        std::fs::create_dir_all(DATA).unwrap();
        std::fs::write(format!("{DATA}/facecast_encoded.bin"), &bytes).unwrap();
        let text = serde_json::to_string_pretty(&packet_json(&p)).unwrap() + "\n";
        std::fs::write(format!("{DATA}/facecast_encoded.json"), text).unwrap();
        eprintln!(
            "wrote {DATA}/facecast_encoded.{{bin,json}}; now run scripts/livelink_fixture.py"
        );
        return;
    }
    assert_eq!(
        hex(&bytes),
        hex(&read("facecast_encoded.bin")),
        "the encoder's output changed; regenerate the fixtures (see this file's docs)"
    );
    assert_packet_matches_json(&p, &read_json("facecast_encoded.json"), "facecast json");
    assert_eq!(LiveLinkPacket::decode(&bytes).unwrap(), p);
}

#[test]
fn pylivelinkface_decoded_our_packet_to_our_values() {
    let p = facecast_fixture();
    let rec = read_json("pylivelinkface_decoded.json");
    assert_eq!(
        rec["packet_hex"].as_str().unwrap(),
        hex(&p.encode().unwrap()),
        "the record is for other bytes; rerun scripts/livelink_fixture.py"
    );
    // pylivelinkface reads bytes 0..4 as a little-endian version (06 00 00 00: our version
    // byte and the top three bytes of the 36-byte device id length) and the uuid from bytes
    // 4..41, which starts with the length's low byte 0x24, `$`.
    assert_eq!(rec["version"], PACKET_VERSION as i64);
    assert_eq!(rec["uuid"], format!("${}", p.device_id));
    assert_eq!(rec["name"], p.subject);
    assert_eq!(rec["frame"], p.frame as i64);
    assert_bits(
        &[exact_f32(&rec["subframe"], "subframe")],
        &[p.subframe],
        "subframe",
    );
    assert_eq!(rec["fps"], p.rate.0 as i64);
    assert_eq!(rec["denominator"], p.rate.1 as i64);
    assert_bits(&json_curves(&rec["curves"], "curves"), &p.curves, "curves");
}

fn names(device: &str, subject: &str) -> LiveLinkPacket {
    LiveLinkPacket {
        device_id: device.into(),
        subject: subject.into(),
        ..facecast_fixture()
    }
}

#[test]
fn round_trips_at_the_size_bounds() {
    let longest = "é".repeat(MAX_NAME_BYTES / 2);
    let mut odd = facecast_fixture();
    odd.frame = -7;
    odd.subframe = f32::from_bits(1.0f32.to_bits() - 1); // largest f32 below 1
    odd.rate = (30_000, 1001);
    odd.curves[3] = f32::from_bits(1); // subnormal
    odd.curves[4] = -0.0;
    odd.curves[60] = -1e30;
    let cases = [
        (names("a", "b"), MIN_PACKET_SIZE),
        (
            names(&longest, &"s".repeat(MAX_NAME_BYTES)),
            MAX_PACKET_SIZE,
        ),
        (odd, 270 + 36 + 13),
    ];
    for (p, size) in cases {
        let bytes = p.encode().unwrap();
        assert_eq!(bytes.len(), size);
        let back = LiveLinkPacket::decode(&bytes).unwrap();
        assert_eq!(back.device_id, p.device_id);
        assert_eq!(back.subject, p.subject);
        assert_eq!((back.frame, back.rate), (p.frame, p.rate));
        assert_bits(&[back.subframe], &[p.subframe], "subframe");
        assert_bits(&back.curves, &p.curves, "curves");
    }
    assert_eq!((MIN_PACKET_SIZE, MAX_PACKET_SIZE), (272, 774));
}

#[test]
fn encode_rejects_what_a_receiver_cannot_take() {
    let too_long = "x".repeat(MAX_NAME_BYTES + 1);
    let err = |p: LiveLinkPacket| p.encode().unwrap_err().to_string();
    assert!(err(names("", "s")).contains("device id `` is 0 bytes"));
    let e = err(names("d", &too_long));
    assert!(e.contains("subject") && e.contains("253 bytes"), "{e}");
    for (subframe, shown) in [(1.0, "1"), (-0.5, "-0.5"), (f32::NAN, "NaN")] {
        let e = err(LiveLinkPacket {
            subframe,
            ..facecast_fixture()
        });
        assert!(e.contains(&format!("sub-frame {shown} is outside")), "{e}");
    }
    for rate in [(30, 0), (0, 1), (-30, 1)] {
        let e = err(LiveLinkPacket {
            rate,
            ..facecast_fixture()
        });
        assert!(e.contains("is not positive"), "{e}");
    }
    let mut p = facecast_fixture();
    p.curves[17] = f32::INFINITY;
    assert!(err(p).contains("curve JawOpen is inf"));
}

/// A good packet's bytes, with the offsets of the fields the tests corrupt.
struct GoodPacket {
    bytes: Vec<u8>,
    subject_len: usize,
    subject: usize,
    subframe: usize,
    rate: usize,
    count: usize,
    curves: usize,
}

fn good() -> GoodPacket {
    let p = names("dev", "subj");
    let bytes = p.encode().unwrap();
    let subject_len = 1 + 4 + 3;
    let subject = subject_len + 4;
    let subframe = subject + 4 + 4;
    let rate = subframe + 4;
    let count = rate + 8;
    GoodPacket {
        bytes,
        subject_len,
        subject,
        subframe,
        rate,
        count,
        curves: count + 1,
    }
}

#[test]
fn decode_errors_name_the_field_and_its_offset() {
    let g = good();
    let patch = |at: usize, with: &[u8]| {
        let mut b = g.bytes.clone();
        b[at..at + with.len()].copy_from_slice(with);
        b
    };
    let check = |bytes: &[u8], want: &str| {
        let m = malformed(bytes);
        assert!(m.contains(want), "`{m}` lacks `{want}`");
    };
    check(
        &[],
        "byte 0: packet version needs 1 byte but the 0-byte packet has 0 left",
    );
    check(&patch(0, &[5]), "byte 0: packet version is 5, expected 6");
    check(
        &patch(1, &(-1i32).to_be_bytes()),
        "byte 1: device id length -1 is negative",
    );
    check(
        &patch(1, &i32::MAX.to_be_bytes()),
        "byte 1: device id length 2147483647 runs past the end",
    );
    check(
        &patch(1, &0i32.to_be_bytes()),
        "byte 1: device id length 0 is outside 1..=252",
    );
    let mut long = g.bytes.clone();
    long.splice(5..8, vec![b'd'; 253]);
    long[1..5].copy_from_slice(&253i32.to_be_bytes());
    check(&long, "byte 1: device id length 253 is outside 1..=252");
    check(
        &patch(g.subject_len, &(-5i32).to_be_bytes()),
        &format!("byte {}: subject length -5 is negative", g.subject_len),
    );
    check(
        &patch(g.subject + 2, &[0xff]),
        &format!("byte {}: subject is not valid UTF-8", g.subject + 2),
    );
    check(
        &patch(g.subframe, &f32::NAN.to_be_bytes()),
        &format!("byte {}: sub-frame NaN is outside [0, 1)", g.subframe),
    );
    check(
        &patch(g.rate + 4, &0i32.to_be_bytes()),
        &format!("byte {}: rate 30/0 is not positive", g.rate),
    );
    check(
        &patch(g.count, &[60]),
        &format!("byte {}: curve count is 60, expected 61", g.count),
    );
    check(
        &patch(g.curves + 4 * 17, &f32::NEG_INFINITY.to_be_bytes()),
        &format!("byte {}: curve JawOpen is -inf", g.curves + 4 * 17),
    );
    let mut extra = g.bytes.clone();
    extra.extend_from_slice(&[0, 0]);
    check(
        &extra,
        &format!(
            "byte {}: 2 trailing byte(s) after the last curve",
            g.bytes.len()
        ),
    );
    // The error type says which protocol it is about.
    assert!(LiveLinkPacket::decode(&[6])
        .unwrap_err()
        .to_string()
        .contains("Live Link packet, byte 1: device id length needs 4 bytes"));
}

/// xorshift64: a fixed-seed generator, so a failure reproduces.
struct XorShift(u64);

impl XorShift {
    fn next(&mut self) -> u64 {
        self.0 ^= self.0 << 13;
        self.0 ^= self.0 >> 7;
        self.0 ^= self.0 << 17;
        self.0
    }
    fn below(&mut self, n: usize) -> usize {
        (self.next() % n as u64) as usize
    }
}

#[test]
fn never_panics_on_truncated_or_corrupted_input() {
    let g = good();
    // Every truncation fails, at an offset inside what is there.
    for n in 0..g.bytes.len() {
        let m = malformed(&g.bytes[..n]);
        let offset: usize = m
            .strip_prefix("Live Link packet, byte ")
            .and_then(|s| s.split(':').next())
            .and_then(|s| s.parse().ok())
            .unwrap_or_else(|| panic!("no offset in `{m}`"));
        assert!(offset <= n, "truncation to {n}: `{m}`");
    }

    let mut rng = XorShift(0x9e37_79b9_7f4a_7c15);
    // Random buffers, half of them with the right version byte so parsing gets further.
    for i in 0..5000 {
        let len = rng.below(MAX_PACKET_SIZE + 64);
        let mut b: Vec<u8> = (0..len).map(|_| rng.next() as u8).collect();
        if i % 2 == 0 && !b.is_empty() {
            b[0] = PACKET_VERSION;
        }
        let _ = LiveLinkPacket::decode(&b);
    }
    // Bit flips and random length fields in a good packet. A corrupted packet that still
    // decodes must re-encode to exactly its bytes (the decoder accepts only what we write).
    let (mut ok, mut rejected) = (0, 0);
    for i in 0..10_000 {
        let mut b = g.bytes.clone();
        for _ in 0..1 + rng.below(4) {
            let bit = rng.below(b.len() * 8);
            b[bit / 8] ^= 1 << (bit % 8);
        }
        if i % 10 == 0 {
            let at = if rng.below(2) == 0 { 1 } else { g.subject_len };
            b[at..at + 4].copy_from_slice(&(rng.next() as u32 as i32 % 300).to_be_bytes());
        }
        match LiveLinkPacket::decode(&b) {
            Ok(p) => {
                ok += 1;
                assert_eq!(p.encode().unwrap(), b, "flip {i}");
            }
            Err(Error::Malformed(_)) => rejected += 1,
            Err(e) => panic!("flip {i}: wrong error kind {e}"),
        }
    }
    assert!(ok > 1000 && rejected > 1000, "ok {ok}, rejected {rejected}");
}

#[test]
fn device_ids_are_stable_uuid_shaped_and_distinct() {
    let id = device_id_for("facecast");
    // Pinned: receivers remember devices by this id, so the derivation must not drift.
    // (Computed independently with a Python FNV-1a-128.)
    assert_eq!(id, "9a2b4e5d-3c3f-8794-b71d-767767a18b16");
    assert_eq!(
        device_id_for("facecast-Zoë"),
        "9440dab5-2ec9-8c79-9f40-372a4c056148"
    );
    for s in ["", "default", "facecast", "facecast2", &"x".repeat(1000)] {
        let id = device_id_for(s);
        assert_eq!(id.len(), 36, "{id}");
        let parts: Vec<&str> = id.split('-').collect();
        assert_eq!(
            parts.iter().map(|p| p.len()).collect::<Vec<_>>(),
            [8, 4, 4, 4, 12]
        );
        assert!(parts.iter().all(|p| p
            .bytes()
            .all(|c| c.is_ascii_hexdigit() && !c.is_ascii_uppercase())));
        // RFC 9562 version 8, variant 10.
        assert!(parts[2].starts_with('8'));
        assert!(
            matches!(parts[3].as_bytes()[0], b'8' | b'9' | b'a' | b'b'),
            "{id}"
        );
        assert_eq!(device_id_for(s), id);
    }
    assert_ne!(device_id_for("facecast"), device_id_for("facecast2"));
}

// ---- from_frame ----------------------------------------------------------------------------

fn frame_with(groups: Vec<Group>, index: u64, set: &[(GroupKind, &[f32])]) -> Frame {
    let mut f = Frame::zeros(Arc::new(Layout::new(groups).unwrap()), index, 0.0).unwrap();
    for (k, v) in set {
        f.set_group(*k, v).unwrap();
    }
    f
}

fn from_frame(f: &Frame) -> LiveLinkPacket {
    LiveLinkPacket::from_frame(f, "subj", &device_id_for("subj")).unwrap()
}

fn assert_close(got: &[f32], want: &[f32], tol: f32, what: &str) {
    assert_eq!(got.len(), want.len());
    for (i, (g, w)) in got.iter().zip(want).enumerate() {
        assert!((g - w).abs() <= tol, "{what}[{i}]: {got:?} != {want:?}");
    }
}

#[test]
fn from_frame_maps_arkit_and_clock() {
    let mut w: Vec<f32> = (0..ARKIT_COUNT).map(|i| i as f32 / 51.0).collect();
    w[0] = -0.25;
    w[1] = 1.5;
    let f = frame_with(
        vec![Group::Jaw, Group::Arkit],
        4321,
        &[(GroupKind::Arkit, &w)],
    );
    let p = from_frame(&f);
    assert_eq!(p.arkit()[0], 0.0);
    assert_eq!(p.arkit()[1], 1.0);
    assert_eq!(&p.arkit()[2..], &w[2..]);
    assert_eq!(
        p.angles(),
        [0.0; 9],
        "no rotation groups: neutral head and eyes"
    );
    assert_eq!((p.frame, p.subframe, p.rate), (4321, 0.0, (30, 1)));
    assert_eq!((p.subject.as_str(), p.device_id.len()), ("subj", 36));
    assert_eq!(LiveLinkPacket::decode(&p.encode().unwrap()).unwrap(), p);

    let no_arkit = frame_with(vec![Group::Neck], 0, &[]);
    assert_eq!(from_frame(&no_arkit).arkit(), [0.0; ARKIT_COUNT]);
}

#[test]
fn from_frame_head_single_axes_with_flame_signs() {
    // One axis at a time, through either group: yaw about +Y, pitch about +X, roll about +Z.
    for kind in [GroupKind::Global, GroupKind::Neck] {
        for (aa, ypr) in [
            ([0.0, 0.3, 0.0], [0.3, 0.0, 0.0]),
            ([0.2, 0.0, 0.0], [0.0, 0.2, 0.0]),
            ([0.0, 0.0, 0.4], [0.0, 0.0, 0.4]),
            ([0.0, -0.3, 0.0], [-0.3, 0.0, 0.0]),
        ] {
            let f = frame_with(vec![Group::Global, Group::Neck], 0, &[(kind, &aa)]);
            assert_close(
                &from_frame(&f).angles()[..3],
                &ypr,
                1e-6,
                &format!("{kind:?} {aa:?}"),
            );
        }
    }
    // What the signs mean in FLAME's frame (+X subject's left, +Y up, face along +Z).
    let face = |aa: [f32; 3]| Quat::from_scaled_axis(Vec3::from(aa)) * Vec3::Z;
    let left = |aa: [f32; 3]| Quat::from_scaled_axis(Vec3::from(aa)) * Vec3::X;
    assert!(
        face([0.2, 0.0, 0.0]).y < -0.1,
        "positive pitch nods the face down"
    );
    assert!(
        face([0.0, 0.3, 0.0]).x > 0.1,
        "positive yaw turns it to the subject's left"
    );
    assert!(
        left([0.0, 0.0, 0.4]).y > 0.1,
        "positive roll raises the subject's left side"
    );
}

#[test]
fn from_frame_head_is_global_then_neck() {
    // By hand: Rz(π/2)·Rx(0.4) maps X → Y and Z → (sin 0.4, 0, cos 0.4), which is also what
    // Ry(0.4)·Rz(π/2) does, so the head is yaw 0.4, pitch 0, roll π/2. The other order,
    // Rx(0.4)·Rz(π/2), maps Z → (0, −sin 0.4, cos 0.4): pitch 0.4, yaw 0.
    let f = frame_with(
        vec![Group::Global, Group::Neck],
        0,
        &[
            (GroupKind::Global, &[0.0, 0.0, FRAC_PI_2]),
            (GroupKind::Neck, &[0.4, 0.0, 0.0]),
        ],
    );
    assert_close(
        &from_frame(&f).angles()[..3],
        &[0.4, 0.0, FRAC_PI_2],
        1e-5,
        "head",
    );

    // By hand: a turn of 0.5 about k = (0, 1, 1)/√2. Its matrix (Rodrigues,
    // R = cos·I + sin·[k]× + (1 − cos)·k kᵀ) has R[1][2] = (1 − cos 0.5)/2,
    // R[0][2] = R[1][0] = sin 0.5/√2 and R[2][2] = R[1][1] = (1 + cos 0.5)/2, while
    // Ry(yaw)·Rx(pitch)·Rz(roll) has R[1][2] = −sin pitch, R[0][2] = sin yaw cos pitch,
    // R[2][2] = cos yaw cos pitch, R[1][0] = sin roll cos pitch, R[1][1] = cos roll cos pitch.
    let (s, c) = (0.5f32.sin(), 0.5f32.cos());
    let k = s / 2f32.sqrt();
    let pitch = -((1.0 - c) / 2.0).asin();
    let yaw = k.atan2((1.0 + c) / 2.0);
    let roll = k.atan2((1.0 + c) / 2.0);
    let n = 0.5 / 2f32.sqrt();
    let f = frame_with(vec![Group::Neck], 0, &[(GroupKind::Neck, &[0.0, n, n])]);
    assert_close(
        &from_frame(&f).angles()[..3],
        &[yaw, pitch, roll],
        1e-5,
        "oblique",
    );
    assert!(
        yaw > 0.3 && roll > 0.3 && pitch < -0.05,
        "all three: {yaw} {pitch} {roll}"
    );
}

#[test]
fn from_frame_maps_each_eye() {
    let f = frame_with(
        vec![Group::Eyes],
        0,
        &[(GroupKind::Eyes, &[0.1, 0.0, 0.0, 0.0, -0.2, 0.0])],
    );
    let a = from_frame(&f).angles();
    assert_close(&a[3..6], &[0.0, 0.1, 0.0], 1e-6, "left eye: pitch");
    assert_close(&a[6..9], &[-0.2, 0.0, 0.0], 1e-6, "right eye: yaw");
    assert_eq!(&a[..3], &[0.0; 3]);
}

#[test]
fn angles_round_trip() {
    let mut rng = XorShift(0x1234_5678_9abc_def1);
    let mut unit = || (rng.next() >> 40) as f32 / (1u64 << 24) as f32 * 2.0 - 1.0;
    for _ in 0..2000 {
        // Small angles: the two representations agree closely both ways.
        let small = [0.3 * unit(), 0.3 * unit(), 0.3 * unit()];
        assert_close(
            &ypr_to_axis_angle(axis_angle_to_ypr(small)),
            &small,
            1e-5,
            "aa",
        );
        assert_close(
            &axis_angle_to_ypr(ypr_to_axis_angle(small)),
            &small,
            1e-5,
            "ypr",
        );
        // Any rotation: the same rotation comes back (q or −q).
        let big = [2.0 * unit(), 2.0 * unit(), 2.0 * unit()];
        let q = Quat::from_scaled_axis(Vec3::from(big));
        let back = Quat::from_scaled_axis(Vec3::from(ypr_to_axis_angle(axis_angle_to_ypr(big))));
        assert!(q.dot(back).abs() > 1.0 - 1e-5, "{big:?}");
    }
    // At gimbal lock the angles stay finite and pitch is ±π/2.
    for p in [FRAC_PI_2, -FRAC_PI_2] {
        let ypr = axis_angle_to_ypr([p, 0.0, 0.0]);
        assert!(ypr.iter().all(|v| v.is_finite()), "{ypr:?}");
        assert!((ypr[1] - p).abs() < 1e-3, "{ypr:?}");
    }
    let ypr = axis_angle_to_ypr([0.0, PI, 0.0]);
    assert!((ypr[0].abs() - PI).abs() < 1e-5, "{ypr:?}");
}

#[test]
fn from_frame_errors() {
    let f = frame_with(vec![Group::Arkit], i32::MAX as u64 + 1, &[]);
    match LiveLinkPacket::from_frame(&f, "s", "d") {
        Err(Error::Encode { frame, message }) => {
            assert_eq!(frame, i32::MAX as u64 + 1);
            assert!(message.contains("int32"), "{message}");
        }
        other => panic!("{other:?}"),
    }
    let ok = frame_with(vec![Group::Arkit], i32::MAX as u64, &[]);
    assert_eq!(from_frame(&ok).frame, i32::MAX);

    let mut f = frame_with(vec![Group::Neck, Group::Vertices { count: 1 }], 3, &[]);
    f.group_mut(GroupKind::Vertices).unwrap()[0] = f32::NAN;
    assert!(
        LiveLinkPacket::from_frame(&f, "s", "d").is_ok(),
        "vertices are not sent"
    );
    f.group_mut(GroupKind::Neck).unwrap()[1] = f32::NAN;
    let e = LiveLinkPacket::from_frame(&f, "s", "d")
        .unwrap_err()
        .to_string();
    assert!(e.contains("frame 3: `neck.y` is NaN"), "{e}");

    // A finite rotation too large for f32 arithmetic is refused rather than sent as NaN.
    for kind in [GroupKind::Global, GroupKind::Neck, GroupKind::Eyes] {
        let mut f = frame_with(vec![Group::Global, Group::Neck, Group::Eyes], 0, &[]);
        f.group_mut(kind).unwrap()[..2].copy_from_slice(&[3e38, 3e38]);
        let e = LiveLinkPacket::from_frame(&f, "s", "d")
            .unwrap_err()
            .to_string();
        assert!(e.contains(&format!("`{}` rotation", kind.name())), "{e}");
        assert!(e.contains("too large"), "{e}");
    }

    let e = LiveLinkPacket::from_frame(&ok, "", "d")
        .unwrap_err()
        .to_string();
    assert!(e.contains("subject `` is 0 bytes"), "{e}");
}
