//! `facecast monitor` on streams that are not facecast's own, end to end: the real binary listens
//! on a free loopback port while a python-osc VMC Performer (scripts/vmc_sender.py, bundled and
//! one message per datagram) and a raw-socket ARKit sender (array and per-shape messages) send to
//! it without facecast's frame header; and facecast's own VMC stream with VRM0 clip names. Frames
//! counted must equal frames sent and every value must be what was sent.
//!
//! Needs python3 with python-osc (scripts/install-deps.sh installs it); without them the python
//! test fails and says so.

use std::io::{BufRead, BufReader};
use std::net::UdpSocket;
use std::path::PathBuf;
use std::process::{Child, Command, Stdio};
use std::sync::mpsc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use facecast_protocol::osc::{Encoder, NameTable, NtpTime, OscConfig, ProfileOptions};
use facecast_protocol::{arkit_pascal_name, Frame, Group, Layout, ARKIT_COUNT, ARKIT_NAMES};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

/// A running `facecast monitor --values`: its stdout lines as they come, its stderr at the end.
struct Monitor {
    child: Child,
    port: u16,
    lines: mpsc::Receiver<String>,
    stderr: JoinHandle<String>,
}

/// What the monitor printed: frame lines, the summary line, stderr.
struct Seen {
    frames: Vec<String>,
    summary: String,
    stderr: String,
}

fn start_monitor(profile: &str, extra: &[&str]) -> Monitor {
    let port = free_port();
    let mut child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "monitor",
            "--bind",
            "127.0.0.1",
            "--port",
            &port.to_string(),
        ])
        .args(["--profile", profile, "--values", "--timeout", "120"])
        .args(extra)
        .env_remove("RUST_BACKTRACE")
        .stdout(Stdio::piped())
        .stderr(Stdio::piped())
        .spawn()
        .expect("run facecast monitor");
    let mut stderr = BufReader::new(child.stderr.take().unwrap());
    let mut first = String::new();
    stderr.read_line(&mut first).unwrap();
    assert!(first.contains("listening on 127.0.0.1"), "{first}");
    let stderr = std::thread::spawn(move || {
        let mut s = String::new();
        std::io::Read::read_to_string(&mut stderr, &mut s).unwrap();
        s
    });
    let stdout = BufReader::new(child.stdout.take().unwrap());
    let (tx, lines) = mpsc::channel();
    std::thread::spawn(move || {
        for l in stdout.lines() {
            if tx.send(l.unwrap()).is_err() {
                break;
            }
        }
    });
    Monitor {
        child,
        port,
        lines,
        stderr,
    }
}

impl Monitor {
    /// Wait for `frames` frame lines (at most 60 s), a little longer for any extra frame, then
    /// stop the monitor with SIGINT (it then prints its summary and exits 0).
    fn stop_after(mut self, frames: usize) -> Seen {
        let mut out = Vec::new();
        let deadline = Instant::now() + Duration::from_secs(60);
        while out
            .iter()
            .filter(|l: &&String| l.starts_with("frame"))
            .count()
            < frames
            && Instant::now() < deadline
        {
            if let Ok(l) = self.lines.recv_timeout(Duration::from_millis(100)) {
                out.push(l);
            }
        }
        // Anything still in flight (an extra frame would be a bug) arrives meanwhile.
        std::thread::sleep(Duration::from_millis(400));
        let ok = Command::new("kill")
            .args(["-INT", &self.child.id().to_string()])
            .status()
            .expect("run kill")
            .success();
        assert!(ok, "kill -INT failed");
        let status = self.child.wait().unwrap();
        out.extend(self.lines.iter());
        let stderr = self.stderr.join().unwrap();
        assert!(status.success(), "monitor failed: {stderr}");
        let summary = out
            .iter()
            .find(|l| l.starts_with("summary:"))
            .unwrap_or_else(|| panic!("no summary in {out:?}"))
            .clone();
        Seen {
            frames: out.into_iter().filter(|l| l.starts_with("frame")).collect(),
            summary,
            stderr,
        }
    }
}

/// The values a `--values` frame line printed, and its receiver index.
fn values_of(line: &str) -> Vec<f32> {
    let v = line
        .split("values=[")
        .nth(1)
        .unwrap_or_else(|| panic!("no values in {line}"))
        .trim_end_matches(']');
    v.split(',').map(|x| x.parse().unwrap()).collect()
}

fn index_of(line: &str) -> u64 {
    line["frame".len()..]
        .split_whitespace()
        .next()
        .unwrap()
        .parse()
        .unwrap()
}

fn require_python_osc() {
    let ok = Command::new("python3")
        .args(["-c", "import pythonosc"])
        .output();
    match ok {
        Ok(o) if o.status.success() => {}
        Ok(o) => panic!(
            "this test needs python-osc for python3 (pip install python-osc; scripts/install-deps.sh installs it): {}",
            String::from_utf8_lossy(&o.stderr)
        ),
        Err(e) => panic!("this test needs python3 with python-osc, and python3 did not run: {e}"),
    }
}

/// FLAME axis-angle of a Unity quaternion whose vector part lies on one axis (FLAME mirrors
/// Unity's y and z; PROTOCOL.md §6), computed here independently of the decoder.
fn flame_axis_angle(q: [f64; 4]) -> [f64; 3] {
    let s = (q[0] * q[0] + q[1] * q[1] + q[2] * q[2]).sqrt();
    let angle = 2.0 * s.atan2(q[3]);
    let f = if s > 0.0 { angle / s } else { 0.0 };
    [q[0] * f, -q[1] * f, -q[2] * f]
}

fn sender_script() -> PathBuf {
    PathBuf::from(env!("CARGO_MANIFEST_DIR")).join("../scripts/vmc_sender.py")
}

#[test]
fn python_osc_vmc_performer_without_header_bundled_and_unbundled() {
    require_python_osc();
    const N: usize = 20;
    for unbundled in [false, true] {
        let mon = start_monitor("vmc", &[]);
        let mut cmd = Command::new("python3");
        cmd.arg(sender_script())
            .args(["--port", &mon.port.to_string(), "--frames", &N.to_string()])
            .arg("--extra-presets");
        if unbundled {
            cmd.args(["--unbundled", "--interval", "0.01"]);
        }
        let sent = cmd.output().expect("run scripts/vmc_sender.py");
        assert!(
            sent.status.success(),
            "vmc_sender.py failed: {}",
            String::from_utf8_lossy(&sent.stderr)
        );
        let records: Vec<serde_json::Value> = String::from_utf8(sent.stdout)
            .unwrap()
            .lines()
            .map(|l| serde_json::from_str(l).unwrap())
            .collect();
        assert_eq!(records.len(), N);
        let seen = mon.stop_after(N);
        let ctx = if unbundled { "unbundled" } else { "bundled" };
        assert_eq!(seen.frames.len(), N, "{ctx}: {:?}", seen.frames);
        for (k, (line, rec)) in seen.frames.iter().zip(&records).enumerate() {
            assert!(line.contains("(receiver's count)"), "{line}");
            assert_eq!(index_of(line), k as u64, "{line}");
            assert!(line.contains("unmapped=3"), "{line}");
            let t = rec["time"].as_f64().unwrap();
            assert!(line.contains(&format!("t={t:>9.3}s")), "{line}");
            let v = values_of(line);
            assert_eq!(v.len(), 6 + ARKIT_COUNT, "{line}");
            let q = |key: &str| -> [f64; 4] {
                let a = rec[key].as_array().unwrap();
                // As sent: float32.
                std::array::from_fn(|i| a[i].as_f64().unwrap() as f32 as f64)
            };
            let want: Vec<f64> = flame_axis_angle(q("neck"))
                .into_iter()
                .chain(flame_axis_angle(q("head")))
                .collect();
            for (i, (got, want)) in v[..6].iter().zip(&want).enumerate() {
                assert!(
                    (*got as f64 - want).abs() < 1e-5,
                    "{ctx} frame {k} rotation {i}: {got} != {want}"
                );
            }
            let blend = rec["blend"].as_array().unwrap();
            for i in 0..ARKIT_COUNT {
                let want = blend[i].as_f64().unwrap() as f32;
                assert_eq!(
                    v[6 + i].to_bits(),
                    want.to_bits(),
                    "{ctx} frame {k} {}: {} != {want}",
                    ARKIT_NAMES[i],
                    v[6 + i]
                );
            }
        }
        for want in [
            format!("summary: frames {N} (indices none)"),
            format!("with facecast's header 0, without {N} (numbered by this receiver"),
            "malformed 0".to_string(),
            "unmapped names 3 (Neutral, Joy, Blink)".to_string(),
            "unreadable none".to_string(),
            // OK, T, Root/Pos, Hips per frame.
            format!("ignored messages {}", 4 * N),
        ] {
            assert!(
                seen.summary.contains(&want),
                "{ctx}: {want}: {}",
                seen.summary
            );
        }
        assert!(!seen.stderr.contains("malformed"), "{}", seen.stderr);
    }
}

/// A bare OSC message of float arguments.
fn osc_floats(addr: &str, values: &[f32]) -> Vec<u8> {
    let pad = |out: &mut Vec<u8>, s: &str| {
        out.extend_from_slice(s.as_bytes());
        out.push(0);
        while !out.len().is_multiple_of(4) {
            out.push(0);
        }
    };
    let mut out = Vec::new();
    pad(&mut out, addr);
    pad(&mut out, &format!(",{}", "f".repeat(values.len())));
    for v in values {
        out.extend_from_slice(&v.to_be_bytes());
    }
    out
}

fn osc_bundle(messages: &[Vec<u8>]) -> Vec<u8> {
    let mut out = b"#bundle\0\0\0\0\0\0\0\0\x01".to_vec();
    for m in messages {
        out.extend_from_slice(&(m.len() as u32).to_be_bytes());
        out.extend_from_slice(m);
    }
    out
}

fn weight(k: usize, i: usize) -> f32 {
    ((k * 11 + i * 5) % 97) as f32 / 97.0
}

#[test]
fn raw_socket_arkit_sender_without_header() {
    const N: usize = 8;
    let mon = start_monitor("arkit", &[]);
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let to = ("127.0.0.1", mon.port);
    let ns = "/app/face";
    // N frames as one 52-float message, N as bundles of per-shape messages (Perfect Sync
    // names), N as bare per-shape messages (camelCase), frame k of each part is frame k+N*part.
    for k in 0..N {
        let w: Vec<f32> = (0..ARKIT_COUNT).map(|i| weight(k, i)).collect();
        tx.send_to(&osc_floats(&format!("{ns}/arkit"), &w), to)
            .unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    for k in N..2 * N {
        let m: Vec<Vec<u8>> = (0..ARKIT_COUNT)
            .map(|i| {
                let name = arkit_pascal_name(i).unwrap();
                osc_floats(&format!("{ns}/arkit/{name}"), &[weight(k, i)])
            })
            .collect();
        tx.send_to(&osc_bundle(&m), to).unwrap();
        std::thread::sleep(Duration::from_millis(2));
    }
    for k in 2 * N..3 * N {
        for (i, name) in ARKIT_NAMES.iter().enumerate() {
            tx.send_to(
                &osc_floats(&format!("{ns}/arkit/{name}"), &[weight(k, i)]),
                to,
            )
            .unwrap();
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    let seen = mon.stop_after(3 * N);
    assert_eq!(seen.frames.len(), 3 * N, "{:?}", seen.frames);
    for (k, line) in seen.frames.iter().enumerate() {
        assert_eq!(index_of(line), k as u64, "{line}");
        assert!(
            line.contains("(receiver's count)") && line.contains("ns=/app/face"),
            "{line}"
        );
        let v = values_of(line);
        assert_eq!(v.len(), ARKIT_COUNT);
        for (i, got) in v.iter().enumerate() {
            assert_eq!(
                got.to_bits(),
                weight(k, i).to_bits(),
                "frame {k} {}",
                ARKIT_NAMES[i]
            );
        }
    }
    for want in [
        format!("summary: frames {} (indices none)", 3 * N),
        format!("datagrams {}", 2 * N + N * ARKIT_COUNT),
        "malformed 0".to_string(),
        "unreadable none".to_string(),
        "unmapped names none".to_string(),
    ] {
        assert!(seen.summary.contains(&want), "{want}: {}", seen.summary);
    }
}

#[test]
fn facecast_vmc_stream_with_vrm0_names_is_read_in_auto_mode_and_when_told() {
    const N: u64 = 6;
    let layout = std::sync::Arc::new(Layout::new(vec![Group::Neck, Group::Arkit]).unwrap());
    let mut cfg = OscConfig::vmc();
    if let ProfileOptions::Vmc(v) = &mut cfg.profile {
        v.names = NameTable::Vrm0.shape_names();
    }
    let enc = Encoder::new(cfg).unwrap();
    for names in [None, Some("vrm0")] {
        let extra: Vec<&str> = names.map(|n| vec!["--names", n]).unwrap_or_default();
        let mon = start_monitor("vmc", &extra);
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for k in 0..N {
            let mut f = Frame::zeros(layout.clone(), k, k as f64 / 30.0).unwrap();
            for (i, v) in f.values_mut()[3..].iter_mut().enumerate() {
                *v = weight(k as usize, i);
            }
            for d in enc.encode(&f, NtpTime::now().unwrap()).unwrap() {
                tx.send_to(&d, ("127.0.0.1", mon.port)).unwrap();
            }
        }
        let seen = mon.stop_after(N as usize);
        assert_eq!(seen.frames.len(), N as usize, "{names:?}: {}", seen.stderr);
        for (k, line) in seen.frames.iter().enumerate() {
            assert!(!line.contains("receiver's count"), "{line}");
            assert_eq!(index_of(line), k as u64);
            let v = values_of(line);
            for i in 0..ARKIT_COUNT {
                assert_eq!(
                    v[6 + i],
                    weight(k, i),
                    "{names:?} frame {k} {}",
                    ARKIT_NAMES[i]
                );
            }
        }
        for want in [
            format!("summary: frames {N} (indices 0..={})", N - 1),
            format!("with facecast's header {N}, without 0;"),
            "malformed 0".to_string(),
            "unreadable none".to_string(),
        ] {
            assert!(
                seen.summary.contains(&want),
                "{names:?}: {want}: {}",
                seen.summary
            );
        }
    }
}
