//! `facecast monitor` end to end: the real binary listens on loopback, frames of each profile
//! (and some garbage) are sent to it, and its output and exit status are checked.

use std::io::{BufRead, BufReader, Read};
use std::net::UdpSocket;
use std::process::{Command, Stdio};
use std::sync::Arc;

use facecast_protocol::osc::{Encoder, NtpTime, OscConfig, Profile};
use facecast_protocol::{Frame, Group, Layout};

fn free_port() -> u16 {
    UdpSocket::bind("127.0.0.1:0")
        .unwrap()
        .local_addr()
        .unwrap()
        .port()
}

#[test]
fn monitor_prints_frames_counts_malformed_and_summarises() {
    let layout = Arc::new(Layout::new(vec![Group::Arkit, Group::Jaw, Group::Neck]).unwrap());
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        let port = free_port();
        let mut child = Command::new(env!("CARGO_BIN_EXE_facecast"))
            .args([
                "monitor",
                "--bind",
                "127.0.0.1",
                "--port",
                &port.to_string(),
            ])
            .args([
                "--profile",
                profile.name(),
                "--count",
                "4",
                "--timeout",
                "20",
            ])
            .stdout(Stdio::piped())
            .stderr(Stdio::piped())
            .spawn()
            .unwrap();
        let mut stderr = BufReader::new(child.stderr.take().unwrap());
        let mut first = String::new();
        stderr.read_line(&mut first).unwrap();
        assert!(first.contains("listening on 127.0.0.1"), "{first}");

        let enc = Encoder::new(OscConfig::new(profile)).unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        for k in [0u64, 1, 3, 4] {
            if k == 1 {
                tx.send_to(b"\0\0\0\0not osc", ("127.0.0.1", port)).unwrap();
            }
            let mut f = Frame::zeros(layout.clone(), k, k as f64 / 30.0).unwrap();
            f.values_mut()[17] = 0.5;
            for d in enc.encode(&f, NtpTime::now().unwrap()).unwrap() {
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
        assert!(status.success(), "{profile}: {err}");
        let frames: Vec<&str> = out.lines().filter(|l| l.starts_with("frame")).collect();
        assert_eq!(frames.len(), 4, "{profile}: {out}");
        assert!(frames[0].contains("jawOpen=0.50"), "{}", frames[0]);
        let summary = out.lines().last().unwrap();
        assert!(
            summary.contains("frames 4")
                && summary.contains("malformed 1")
                && summary.contains("gaps 1 (1 frames missing)"),
            "{profile}: {summary}"
        );
        assert!(err.contains("malformed datagram"), "{err}");
    }
}

#[test]
fn monitor_times_out_with_an_error_when_frames_are_missing() {
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "monitor",
            "--bind",
            "127.0.0.1",
            "--port",
            &free_port().to_string(),
        ])
        .args(["--count", "1", "--timeout", "0.3"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("timed out") && err.contains("0 of 1 frames"),
        "{err}"
    );
    let stdout = String::from_utf8_lossy(&out.stdout);
    assert!(stdout.contains("summary: frames 0"), "{stdout}");
}

#[test]
fn help_lists_monitor_and_bad_arguments_are_errors() {
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .arg("--help")
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stdout).contains("monitor"));
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["monitor", "--port", "0", "--profile", "osc"])
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("profile `osc`") && err.contains("livelink"),
        "{err}"
    );
}
