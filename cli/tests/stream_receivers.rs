//! What receivers get from `facecast stream` with the embedded default model: ARKit weights in
//! [0, 1], immediate time tags for `--fast`, Live Link Face packets equal to the recording, the
//! documented packing options, and map/name combinations that would mislabel shapes refused.

mod common;

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use common::facecast;
use facecast_protocol::livelink::LiveLinkPacket;
use facecast_protocol::osc::{
    decode_packet, ArkitMode, DecodedFrame, Decoder, NameTable, NtpTime, OscConfig, ProfileOptions,
};
use facecast_protocol::{GroupKind, Recording};
use rosc::OscPacket;

/// The first 3 s of the repository's speech sample, in a fresh folder.
fn speech(name: &str) -> (PathBuf, PathBuf) {
    common::speech_dir("rx", name, 3.0)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

fn socket() -> (UdpSocket, u16) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let port = rx.local_addr().unwrap().port();
    (rx, port)
}

/// Every datagram until the sender has been quiet for 5 s.
fn datagrams(rx: UdpSocket) -> std::thread::JoinHandle<Vec<Vec<u8>>> {
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            got.push(buf[..n].to_vec());
        }
        got
    })
}

fn decode(cfg: &OscConfig, data: &[Vec<u8>]) -> Vec<DecodedFrame> {
    let mut dec = Decoder::new(cfg.decoder()).unwrap();
    data.iter()
        .filter_map(|d| dec.push(d).expect("facecast's own datagram decodes"))
        .collect()
}

/// Every message of a datagram, bundles flattened: (address, arguments as text).
fn messages(d: &[u8]) -> Vec<(String, Vec<String>)> {
    fn walk(p: &OscPacket, out: &mut Vec<(String, Vec<String>)>) {
        match p {
            OscPacket::Message(m) => out.push((
                m.addr.clone(),
                m.args.iter().map(|a| format!("{a:?}")).collect(),
            )),
            OscPacket::Bundle(b) => b.content.iter().for_each(|e| walk(e, out)),
        }
    }
    let mut out = vec![];
    walk(&decode_packet(d).unwrap(), &mut out);
    out
}

#[test]
fn arkit_weights_reach_every_receiver_in_range_and_fast_tags_are_immediate() {
    let (dir, wav) = speech("range");
    let (rx_a, pa) = socket();
    let (rx_v, pv) = socket();
    let (ta, tv) = (datagrams(rx_a), datagrams(rx_v));
    let rec = dir.join("r.json");
    facecast(&[
        "stream",
        s(&wav),
        "--fast",
        "--quiet",
        "--to",
        &format!("arkit@127.0.0.1:{pa}"),
        "--to",
        &format!("vmc@127.0.0.1:{pv}"),
        "--record",
        s(&rec),
    ]);
    let recorded = Recording::load(&rec).unwrap();
    let n = recorded.frames().len();
    assert_eq!(n, 90);
    let arkit = decode(&OscConfig::arkit(), &ta.join().unwrap());
    let vmc = decode(&OscConfig::vmc(), &tv.join().unwrap());
    assert_eq!((arkit.len(), vmc.len()), (n, n));
    let mut values = 0;
    for f in arkit.iter().chain(&vmc) {
        // No wall-clock time belongs to a file read as fast as possible.
        assert_eq!(f.time_tag, Some(NtpTime::IMMEDIATELY));
        for v in f.frame.group(GroupKind::Arkit).unwrap() {
            assert!((0.0..=1.0).contains(v), "frame {}: {v}", f.frame.index());
            values += 1;
        }
    }
    assert_eq!(values, 2 * 52 * n);
    for f in recorded.frames() {
        assert!(f
            .group(GroupKind::Arkit)
            .unwrap()
            .iter()
            .all(|v| (0.0..=1.0).contains(v)));
    }
    // The offline render clamps the same way.
    let out = dir.join("render.json");
    facecast(&["render", s(&wav), "-o", s(&out)]);
    for f in Recording::load(&out).unwrap().frames() {
        assert!(f
            .group(GroupKind::Arkit)
            .unwrap()
            .iter()
            .all(|v| (0.0..=1.0).contains(v)));
    }
}

#[test]
fn live_link_face_packets_carry_the_recorded_curves() {
    let (dir, wav) = speech("livelink");
    let (rx, port) = socket();
    let t = datagrams(rx);
    let rec = dir.join("r.json");
    facecast(&[
        "stream",
        s(&wav),
        "--fast",
        "--quiet",
        "--gaze",
        "--character",
        "Ada",
        "--to",
        &format!("livelink@127.0.0.1:{port}"),
        "--record",
        s(&rec),
    ]);
    let recorded = Recording::load(&rec).unwrap();
    let packets: Vec<LiveLinkPacket> = t
        .join()
        .unwrap()
        .iter()
        .map(|d| LiveLinkPacket::decode(d).unwrap())
        .collect();
    assert_eq!(packets.len(), recorded.frames().len());
    for (p, f) in packets.iter().zip(recorded.frames()) {
        assert_eq!(p.subject, "Ada");
        assert_eq!(p.frame as u64, f.index());
        assert_eq!(p.rate, (30, 1));
        assert_eq!(&p.arkit()[..], f.group(GroupKind::Arkit).unwrap());
    }
    // The head turns and the eyes move (the default model has a neck; --gaze adds eyes).
    let moves = |i: usize| packets.iter().any(|p| p.angles()[i].abs() > 1e-3);
    assert!(
        moves(0) && moves(3),
        "head yaw and left-eye yaw should vary"
    );
}

#[test]
fn documented_packing_options_change_what_is_sent() {
    let (_dir, wav) = speech("packing");
    let (rx0, p0) = socket();
    let (rx1, p1) = socket();
    let (rx2, p2) = socket();
    let (rx3, p3) = socket();
    let (t0, t1, t2, t3) = (
        datagrams(rx0),
        datagrams(rx1),
        datagrams(rx2),
        datagrams(rx3),
    );
    let run = |port: u16, extra: &[&str]| {
        let to = format!("127.0.0.1:{port}");
        let mut args = vec!["stream", s(&wav), "--fast", "--quiet", "--to", &to];
        args.extend_from_slice(extra);
        facecast(&args);
    };
    run(p0, &["--profile", "arkit", "--arkit-mode", "per-shape"]);
    run(p1, &["--profile", "arkit", "--packing", "unbundled"]);
    run(
        p2,
        &[
            "--profile",
            "vmc",
            "--max-datagram",
            "4096",
            "--vmc-neck-position",
            "0,0.25,0.01",
        ],
    );
    run(p3, &["--profile", "vmc"]);
    // Per shape: one `<ns>/arkit/<name>` message per shape.
    let d0 = t0.join().unwrap();
    let m: Vec<_> = d0.iter().flat_map(|d| messages(d)).collect();
    let per_shape = m
        .iter()
        .filter(|(a, _)| a.starts_with("/facecast/default/arkit/"));
    assert_eq!(per_shape.count(), 90 * 52);
    assert!(m
        .iter()
        .any(|(a, _)| a == "/facecast/default/arkit/jawOpen"));
    let mut cfg = OscConfig::arkit();
    if let ProfileOptions::Arkit(a) = &mut cfg.profile {
        a.mode = ArkitMode::PerShape;
    }
    assert_eq!(decode(&cfg, &d0).len(), 90);
    // Unbundled: the header and the array, each a bare message.
    let d1 = t1.join().unwrap();
    assert_eq!(d1.len(), 90 * 2);
    assert!(d1.iter().all(|d| !d.starts_with(b"#bundle")));
    let mut cfg = OscConfig::arkit();
    cfg.packing = facecast_protocol::osc::Packing::Unbundled;
    assert_eq!(decode(&cfg, &d1).len(), 90);
    // 4096-byte datagrams carry a VMC frame in one; the default 1472 needs two.
    let (d2, d3) = (t2.join().unwrap(), t3.join().unwrap());
    assert_eq!((d2.len(), d3.len()), (90, 180));
    let neck = messages(&d2[0])
        .into_iter()
        .find(|(a, args)| a == "/VMC/Ext/Bone/Pos" && args[0].contains("Neck"))
        .unwrap();
    assert_eq!(&neck.1[1..4], ["Float(0.0)", "Float(0.25)", "Float(0.01)"]);
}

#[test]
fn a_vrm0_map_selects_vrm0_names_or_is_refused_where_shapes_go_by_position() {
    let (_dir, wav) = speech("names");
    let (rx, port) = socket();
    let t = datagrams(rx);
    facecast(&[
        "stream",
        s(&wav),
        "--fast",
        "--quiet",
        "--map",
        "builtin:arkit-vrm0",
        "--to",
        &format!("vmc@127.0.0.1:{port}"),
    ]);
    let d = t.join().unwrap();
    let names: Vec<String> = d
        .iter()
        .flat_map(|d| messages(d))
        .filter(|(a, _)| a == "/VMC/Ext/Blend/Val")
        .map(|(_, args)| args[0].clone())
        .collect();
    assert!(
        names.iter().any(|n| n.contains("\"A\"")),
        "{:?}",
        &names[..60]
    );
    assert!(!names.iter().any(|n| n.contains("JawOpen")));
    let mut cfg = OscConfig::vmc();
    if let ProfileOptions::Vmc(v) = &mut cfg.profile {
        v.names = NameTable::Vrm0.shape_names();
    }
    assert_eq!(decode(&cfg, &d).len(), 90);

    let refused = |args: &[&str], why: &str| {
        let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
            .args(["stream", s(&wav), "--fast", "--quiet"])
            .args(args)
            .output()
            .unwrap();
        let err = String::from_utf8_lossy(&out.stderr);
        assert!(!out.status.success(), "{args:?} should be refused");
        assert!(err.contains(why), "{args:?}: {err}");
    };
    let to = "127.0.0.1:9";
    refused(
        &[
            "--map",
            "builtin:arkit-vrm0",
            "--to",
            &format!("arkit@{to}"),
        ],
        "takes shapes by position",
    );
    refused(
        &[
            "--map",
            "builtin:arkit-vrm0",
            "--to",
            &format!("livelink@{to}"),
        ],
        "takes shapes by position",
    );
    refused(
        &[
            "--map",
            "builtin:arkit-vrm0",
            "--names",
            "perfect-sync",
            "--to",
            &format!("vmc@{to}"),
        ],
        "use the vrm0 names or none",
    );
    refused(
        &["--names", "vrm0", "--to", &format!("vmc@{to}")],
        "add the map builtin:arkit-vrm0",
    );
    refused(&["--send", "later", "--to", to], "expected paced or burst");
    refused(
        &["--max-datagram", "100", "--to", to],
        "max datagram size 100 is outside 576..=65507",
    );
    refused(
        &["--vmc-neck-position", "0,1", "--to", to],
        "expected three finite numbers",
    );
}
