//! Independent decoders agree with ours: liblo's `oscdump` (Debian `liblo-tools`) receives our
//! datagrams over UDP, and python-osc parses them from bytes. Each test skips (and says so)
//! only when its tool is missing.
//!
//! Run with `--nocapture` to see what the tools printed.

mod common;

use std::io::{BufRead, BufReader, Write};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::mpsc;
use std::time::{Duration, Instant};

use common::{full_layout, sample_frame};
use facecast_protocol::osc::{
    decode_packet, ArkitMode, Encoder, NtpTime, OscConfig, Packing, Profile, ProfileOptions,
};
use rosc::{OscMessage, OscPacket, OscType};

struct Case {
    name: String,
    datagrams: Vec<Vec<u8>>,
    tag: NtpTime,
    packing: Packing,
}

fn cases() -> Vec<Case> {
    let tag = NtpTime::from_unix_secs_f64(1_765_000_000.25).unwrap();
    let mut out = Vec::new();
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        for per_shape in [false, true] {
            if per_shape && profile != Profile::Arkit {
                continue;
            }
            for packing in [Packing::Bundled, Packing::Unbundled] {
                let mut c = OscConfig::new(profile);
                c.packing = packing;
                if let ProfileOptions::Arkit(o) = &mut c.profile {
                    o.mode = if per_shape {
                        ArkitMode::PerShape
                    } else {
                        ArkitMode::Array
                    };
                }
                let frame = sample_frame(full_layout(), 5);
                let datagrams = Encoder::new(c).unwrap().encode(&frame, tag).unwrap();
                let name = format!(
                    "{profile}{} {packing:?}",
                    if per_shape { " per-shape" } else { "" }
                );
                out.push(Case {
                    name,
                    datagrams,
                    tag,
                    packing,
                });
            }
        }
    }
    out
}

/// What we sent, as our decoder reads it: every message with its bundle's time tag.
fn sent(datagrams: &[Vec<u8>]) -> Vec<(Option<NtpTime>, OscMessage)> {
    let mut out = Vec::new();
    for d in datagrams {
        match decode_packet(d).unwrap() {
            OscPacket::Message(m) => out.push((None, m)),
            OscPacket::Bundle(b) => {
                for p in b.content {
                    if let OscPacket::Message(m) = p {
                        out.push((Some(b.timetag.into()), m));
                    }
                }
            }
        }
    }
    out
}

fn tags(m: &OscMessage) -> String {
    m.args
        .iter()
        .map(|a| match a {
            OscType::Int(_) => 'i',
            OscType::Float(_) => 'f',
            OscType::String(_) => 's',
            _ => '?',
        })
        .collect()
}

#[test]
fn oscdump_reads_every_profile() {
    let port = UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port();
    let child = Command::new("oscdump")
        .args(["-L", &port.to_string()])
        .stdout(Stdio::piped())
        .stderr(Stdio::null())
        .spawn();
    let mut child = match child {
        Ok(c) => c,
        Err(e) => {
            eprintln!("SKIPPED oscdump_reads_every_profile: cannot run oscdump ({e}); install liblo-tools");
            return;
        }
    };
    let stdout = child.stdout.take().unwrap();
    let (tx, rx) = mpsc::channel::<String>();
    std::thread::spawn(move || {
        for line in BufReader::new(stdout).lines().map_while(Result::ok) {
            if tx.send(line).is_err() {
                break;
            }
        }
    });
    // Unconnected on purpose: a probe sent before oscdump binds draws an ICMP "port
    // unreachable", which a connected socket would report on the next send.
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let dest = ("127.0.0.1", port);
    let probe = rosc::encoder::encode(&OscPacket::Message(OscMessage {
        addr: "/probe".into(),
        args: vec![],
    }))
    .unwrap();
    // Wait until oscdump is listening.
    let deadline = Instant::now() + Duration::from_secs(10);
    let mut ready = false;
    while Instant::now() < deadline && !ready {
        let _ = sock.send_to(&probe, dest);
        while let Ok(line) = rx.recv_timeout(Duration::from_millis(100)) {
            ready |= line.contains("/probe");
        }
    }
    assert!(ready, "oscdump did not start listening on port {port}");

    let mut failures = Vec::new();
    for case in cases() {
        for d in &case.datagrams {
            sock.send_to(d, dest).unwrap();
            // Pace the sends so oscdump's socket buffer never overflows.
            std::thread::sleep(Duration::from_millis(2));
        }
        let expected = sent(&case.datagrams);
        let mut lines = Vec::new();
        while lines.len() < expected.len() {
            match rx.recv_timeout(Duration::from_secs(5)) {
                Ok(l) if l.contains("/probe") => {}
                Ok(l) => lines.push(l),
                Err(_) => break,
            }
        }
        eprintln!("oscdump printed for {} ({} lines):", case.name, lines.len());
        for l in lines.iter().take(3) {
            eprintln!("  {}", &l[..l.len().min(160)]);
        }
        if lines.len() != expected.len() {
            failures.push(format!(
                "{}: {} lines for {} messages",
                case.name,
                lines.len(),
                expected.len()
            ));
            continue;
        }
        for ((tag, m), line) in expected.iter().zip(&lines) {
            let mut it = line.split_whitespace();
            let tt = it.next().unwrap_or_default();
            let addr = it.next().unwrap_or_default();
            // oscdump prints nothing for an empty type tag string.
            let types = if m.args.is_empty() {
                ""
            } else {
                it.next().unwrap_or_default()
            };
            if let (Some(tag), Packing::Bundled) = (tag, case.packing) {
                let want = format!("{:08x}.{:08x}", tag.seconds, tag.fraction);
                if tt != want || *tag != case.tag {
                    failures.push(format!("{}: time tag {tt}, sent {want}", case.name));
                }
            }
            if addr != m.addr || types != tags(m) {
                failures.push(format!(
                    "{}: `{addr} {types}` for `{} {}`",
                    case.name,
                    m.addr,
                    tags(m)
                ));
                continue;
            }
            for (a, s) in m.args.iter().zip(it) {
                let ok = match a {
                    // oscdump prints floats with %f (6 decimals).
                    OscType::Float(v) => s
                        .parse::<f64>()
                        .is_ok_and(|p| (p - *v as f64).abs() <= 1.5e-6),
                    OscType::Int(v) => s == v.to_string(),
                    OscType::String(v) => s == format!("\"{v}\""),
                    _ => false,
                };
                if !ok {
                    failures.push(format!("{}: {}: printed {s} for {a:?}", case.name, m.addr));
                }
            }
        }
    }
    let _ = child.kill();
    let _ = child.wait();
    assert!(failures.is_empty(), "{failures:#?}");
}

const PY_PARSER: &str = r#"
import json, sys
from pythonosc.osc_packet import OscPacket
from pythonosc.osc_bundle import OscBundle
for line in sys.stdin:
    data = bytes.fromhex(line.strip())
    tt = None
    if OscBundle.dgram_is_bundle(data):
        tt = OscBundle(data).timestamp
    for m in OscPacket(data).messages:
        print(json.dumps({"tt": tt, "addr": m.message.address, "args": list(m.message.params)}))
"#;

#[test]
fn python_osc_parses_every_profile_exactly() {
    let available = Command::new("python3")
        .args(["-c", "import pythonosc"])
        .stdout(Stdio::null())
        .stderr(Stdio::null())
        .status()
        .is_ok_and(|s| s.success());
    if !available {
        eprintln!("SKIPPED python_osc_parses_every_profile_exactly: python3 with python-osc not found (pip install python-osc)");
        return;
    }
    for case in cases() {
        let mut child = Command::new("python3")
            .args(["-c", PY_PARSER])
            .stdin(Stdio::piped())
            .stdout(Stdio::piped())
            .spawn()
            .unwrap();
        {
            let mut stdin = child.stdin.take().unwrap();
            for d in &case.datagrams {
                let hex: String = d.iter().map(|b| format!("{b:02x}")).collect();
                writeln!(stdin, "{hex}").unwrap();
            }
        }
        let out = child.wait_with_output().unwrap();
        assert!(out.status.success(), "python-osc failed on {}", case.name);
        let text = String::from_utf8(out.stdout).unwrap();
        let lines: Vec<&str> = text.lines().collect();
        eprintln!(
            "python-osc printed for {} ({} messages):",
            case.name,
            lines.len()
        );
        for l in lines.iter().take(2) {
            eprintln!("  {}", &l[..l.len().min(160)]);
        }
        let expected = sent(&case.datagrams);
        assert_eq!(lines.len(), expected.len(), "{}", case.name);
        for ((tag, m), line) in expected.iter().zip(lines) {
            let v: serde_json::Value = serde_json::from_str(line).unwrap();
            assert_eq!(v["addr"], m.addr.as_str(), "{}", case.name);
            if let Some(tag) = tag {
                let tt = v["tt"].as_f64().unwrap();
                assert!(
                    (tt - tag.as_unix_secs_f64()).abs() < 1e-5,
                    "{}: tag {tt}",
                    case.name
                );
            }
            let args = v["args"].as_array().unwrap();
            assert_eq!(args.len(), m.args.len(), "{} {}", case.name, m.addr);
            for (a, p) in m.args.iter().zip(args) {
                match a {
                    // python-osc widens float32 to a double exactly; compare bit for bit.
                    OscType::Float(x) => assert_eq!(p.as_f64().unwrap(), *x as f64, "{}", m.addr),
                    OscType::Int(x) => assert_eq!(p.as_i64().unwrap(), *x as i64),
                    OscType::String(x) => assert_eq!(p.as_str().unwrap(), x),
                    other => panic!("unexpected argument {other:?}"),
                }
            }
        }
    }
}
