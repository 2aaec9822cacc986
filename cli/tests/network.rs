//! `facecast stream` and the network: IPv4 and IPv6 receivers served together, and send failures
//! (a closed port, a broadcast address without permission, port 0) counted per destination,
//! named in the summary and in `--stats`, with a non-zero exit when a receiver got nothing,
//! while a healthy receiver beside the failing one still gets every frame; and `facecast
//! monitor` on loopback by default, not held up by stale parts of earlier frames.

mod common;

use std::io::{BufRead, BufReader, Read};
use std::net::{SocketAddr, UdpSocket};
use std::path::{Path, PathBuf};
use std::process::{Command, Output, Stdio};
use std::sync::Arc;
use std::time::Duration;

use facecast_protocol::osc::{Decoder, Encoder, NtpTime, OscConfig};
use facecast_protocol::{Frame, Group, Layout, Recording};
use rosc::{OscBundle, OscMessage, OscPacket, OscTime, OscType};

/// The first 3 s of the repository's speech sample, in a fresh folder.
fn speech(name: &str) -> (PathBuf, PathBuf) {
    common::speech_dir("net", name, 3.0)
}

fn s(p: &Path) -> &str {
    p.to_str().unwrap()
}

/// `facecast stream` with these arguments, whatever its exit status.
fn stream(args: &[&str]) -> Output {
    Command::new(env!("CARGO_BIN_EXE_facecast"))
        .arg("stream")
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("run facecast")
}

/// A receiver on `addr` and a thread that collects its datagrams until it is quiet for 5 s.
fn receiver(addr: &str) -> (SocketAddr, std::thread::JoinHandle<Vec<Vec<u8>>>) {
    let rx = UdpSocket::bind(addr).unwrap_or_else(|e| {
        panic!(
            "cannot bind a UDP receiver on {addr}: {e}. This test needs the loopback address \
             of that family (for [::1]: IPv6 enabled on `lo`, e.g. \
             `sysctl net.ipv6.conf.lo.disable_ipv6=0`)"
        )
    });
    rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let local = rx.local_addr().unwrap();
    let t = std::thread::spawn(move || {
        let mut buf = vec![0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            got.push(buf[..n].to_vec());
        }
        got
    });
    (local, t)
}

/// Frames decoded from an `arkit` receiver's datagrams (indices in order).
fn frames(data: &[Vec<u8>]) -> Vec<u64> {
    let mut dec = Decoder::new(OscConfig::arkit().decoder()).unwrap();
    data.iter()
        .filter_map(|d| dec.push(d).expect("facecast's own datagram decodes"))
        .map(|f| f.frame.index())
        .collect()
}

/// A localhost port with nothing listening on it (bound, then released).
fn closed_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

fn recorded_indices(p: &Path) -> Vec<u64> {
    Recording::load(p)
        .unwrap()
        .frames()
        .iter()
        .map(|f| f.index())
        .collect()
}

#[test]
fn ipv4_and_ipv6_receivers_both_get_every_frame() {
    let (dir, wav) = speech("dual");
    let (a4, t4) = receiver("127.0.0.1:0");
    let (a6, t6) = receiver("[::1]:0");
    let rec = dir.join("r.json");
    let stats = dir.join("stats.json");
    let out = stream(&[
        s(&wav),
        "--fast",
        "--quiet",
        "--to",
        &a4.to_string(),
        "--to",
        &a6.to_string(),
        "--record",
        s(&rec),
        "--stats",
        s(&stats),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(out.status.success(), "{err}");
    let want = recorded_indices(&rec);
    assert_eq!(want.len(), 90);
    assert_eq!(frames(&t4.join().unwrap()), want, "IPv4 receiver {a4}");
    assert_eq!(frames(&t6.join().unwrap()), want, "IPv6 receiver {a6}");
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    let d = st["osc"]["destinations"].as_array().unwrap();
    assert_eq!(d.len(), 2);
    for (d, a) in d.iter().zip([a4, a6]) {
        assert_eq!(d["address"], a.to_string());
        assert_eq!(
            (d["frames"].as_u64(), d["frames_failed"].as_u64()),
            (Some(90), Some(0))
        );
    }
    assert_eq!(st["osc"]["send_errors"], 0);
    std::fs::remove_dir_all(&dir).unwrap();
}

/// Streams to a healthy receiver and `bad`; checks the exit status, the messages naming `bad`
/// and its counts in `--stats`, and that the healthy receiver got every frame.
fn healthy_beside(name: &str, bad: &str, reason: &str) {
    let (dir, wav) = speech(name);
    let (good, t) = receiver("127.0.0.1:0");
    let rec = dir.join("r.json");
    let stats = dir.join("stats.json");
    let out = stream(&[
        s(&wav),
        "--fast",
        "--quiet",
        "--to",
        &good.to_string(),
        "--to",
        bad,
        "--record",
        s(&rec),
        "--stats",
        s(&stats),
    ]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        !out.status.success(),
        "exit 0 although {bad} got nothing:\n{err}"
    );
    let line = format!("receiver {bad} (arkit): 90 of 90 frames failed: {reason}");
    assert!(err.contains(&line), "no `{line}` in:\n{err}");
    assert!(
        err.contains(&format!("no frame reached receiver {bad} (arkit")),
        "{err}"
    );
    assert!(!err.contains(&format!("receiver {good}")), "{err}");
    // What was produced is kept, and the healthy receiver is unaffected.
    let want = recorded_indices(&rec);
    assert_eq!(want.len(), 90);
    assert_eq!(frames(&t.join().unwrap()), want);
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    let d = &st["osc"]["destinations"];
    assert_eq!(d[0]["address"], good.to_string());
    assert_eq!(d[0]["frames_failed"], 0);
    assert_eq!(d[0]["frames"], 90);
    assert_eq!(d[1]["address"], bad);
    assert_eq!(d[1]["profile"], "arkit");
    assert_eq!(d[1]["frames"], 90);
    assert_eq!(d[1]["frames_failed"], 90);
    assert!(d[1]["last_error"].as_str().unwrap().contains(reason), "{d}");
    assert!(st["osc"]["send_errors"].as_u64().unwrap() >= 90);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn a_closed_port_is_counted_and_fails_the_run() {
    // The connected socket sees the ICMP port-unreachable answer (on loopback at once).
    healthy_beside(
        "closed",
        &format!("127.0.0.1:{}", closed_port()),
        "Connection refused",
    );
}

#[test]
fn broadcast_without_permission_is_counted_and_fails_the_run() {
    healthy_beside("broadcast", "255.255.255.255:9000", "Permission denied");
}

#[test]
fn port_zero_is_refused_before_the_stream_starts() {
    let (dir, wav) = speech("zero");
    let out = stream(&[s(&wav), "--fast", "--quiet", "--to", "127.0.0.1:0"]);
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(!out.status.success(), "{err}");
    assert!(
        err.contains("destination `127.0.0.1:0`: port 0 is not a port a receiver can listen on"),
        "{err}"
    );
    std::fs::remove_dir_all(&dir).unwrap();
}

/// A bundled part `part` of `parts` of frame `index` under `/facecast/default` (arkit), as
/// stale or hostile senders leave them.
fn stale_part(index: i32, part: i32, parts: i32) -> Vec<u8> {
    let header = OscMessage {
        addr: "/facecast/default/frame".into(),
        args: vec![
            OscType::Int(index),
            OscType::Float(index as f32 / 30.0),
            OscType::Int(part),
            OscType::Int(parts),
            OscType::Int(1),
        ],
    };
    let body = OscMessage {
        addr: "/facecast/default/arkit".into(),
        args: vec![OscType::Float(0.5); 52],
    };
    rosc::encoder::encode(&OscPacket::Bundle(OscBundle {
        timetag: OscTime::from((0, 1)),
        content: vec![OscPacket::Message(header), OscPacket::Message(body)],
    }))
    .unwrap()
}

#[test]
fn monitor_listens_on_loopback_and_stale_parts_do_not_block_new_frames() {
    let port = closed_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["monitor", "--port", &port.to_string(), "--profile", "arkit"])
        .args(["--count", "8", "--timeout", "20"])
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    stderr.read_line(&mut first).unwrap();
    // No --bind: loopback only.
    assert!(
        first.contains(&format!("listening on 127.0.0.1:{port} ")),
        "{first}"
    );
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    // Frames 0–7 of an earlier stream, each missing its last part (and one that announces more
    // parts than a frame may have).
    for index in 0..8 {
        for part in 0..2 {
            tx.send_to(&stale_part(index, part, 3), ("127.0.0.1", port))
                .unwrap();
        }
    }
    tx.send_to(&stale_part(0, 0, 4096), ("127.0.0.1", port))
        .unwrap();
    // Then frames 0–7 of a new stream, one part each.
    let layout = Arc::new(Layout::new(vec![Group::Arkit]).unwrap());
    let enc = Encoder::new(OscConfig::arkit()).unwrap();
    for k in 0..8u64 {
        std::thread::sleep(Duration::from_millis(5));
        let f = Frame::new(layout.clone(), k, k as f64 / 30.0, vec![0.25; 52]).unwrap();
        for d in enc.encode(&f, NtpTime::IMMEDIATELY).unwrap() {
            tx.send_to(&d, ("127.0.0.1", port)).unwrap();
        }
    }
    let status = child.wait().unwrap();
    let mut out = String::new();
    child
        .stdout
        .take()
        .unwrap()
        .read_to_string(&mut out)
        .unwrap();
    let mut err = String::new();
    stderr.read_to_string(&mut err).unwrap();
    assert!(status.success(), "{err}\n{out}");
    let frames: Vec<&str> = out.lines().filter(|l| l.starts_with("frame")).collect();
    assert_eq!(frames.len(), 8, "{out}\n{err}");
    let summary = out.lines().last().unwrap();
    assert!(summary.contains("indices 0..=7"), "{summary}");
    assert!(err.contains("4096 parts") && err.contains("320"), "{err}");
}

#[test]
fn monitor_help_says_how_to_listen_on_the_lan() {
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["monitor", "--help"])
        .output()
        .unwrap();
    let help = String::from_utf8_lossy(&out.stdout);
    assert!(help.contains("--bind 0.0.0.0"), "{help}");
    assert!(help.contains("[default: 127.0.0.1]"), "{help}");
}
