//! Every stop of a real `facecast stream` child process (SIGINT, SIGTERM, SIGHUP) is seen within
//! a window or so, and the run ends with its recording and stats complete.

mod common;

use std::path::PathBuf;
use std::process::{Command, Stdio};
use std::time::{Duration, Instant};

use facecast_protocol::Recording;

/// The first 8 s of the repository's speech sample, in a fresh folder.
fn speech(name: &str) -> (PathBuf, PathBuf) {
    common::speech_dir("sig", name, 8.0)
}

/// Streams the clip at its real-time pace, sends `signal` after `after`, and returns how long
/// the process took to end after it, its exit status, the recording, the stats and stderr.
fn stop_with(
    signal: &str,
    after: Duration,
    extra: &[&str],
) -> (Duration, i32, Recording, serde_json::Value, String) {
    let (dir, wav) = speech(&format!("{signal}{}", extra.len()));
    let (rec, stats) = (dir.join("r.json"), dir.join("s.json"));
    let mut child = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["stream", wav.to_str().unwrap(), "--quiet", "--record"])
        .arg(&rec)
        .arg("--stats")
        .arg(&stats)
        .args(extra)
        .stderr(Stdio::piped())
        .spawn()
        .unwrap();
    std::thread::sleep(after);
    let sent = Instant::now();
    let ok = Command::new("kill")
        .args([&format!("-{signal}"), &child.id().to_string()])
        .status()
        .unwrap();
    assert!(ok.success(), "kill -{signal}");
    let status = loop {
        if let Some(s) = child.try_wait().unwrap() {
            break s;
        }
        assert!(
            sent.elapsed() < Duration::from_secs(20),
            "facecast still running 20 s after SIG{signal}"
        );
        std::thread::sleep(Duration::from_millis(20));
    };
    let took = sent.elapsed();
    let recording = Recording::load(&rec)
        .unwrap_or_else(|e| panic!("SIG{signal}: the recording {}: {e}", rec.display()));
    let stats: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    let mut stderr = String::new();
    std::io::Read::read_to_string(&mut child.stderr.take().unwrap(), &mut stderr).unwrap();
    (took, status.code().unwrap_or(-1), recording, stats, stderr)
}

#[test]
fn int_term_and_hup_stop_the_stream_and_keep_the_recording_and_stats() {
    for signal in ["INT", "TERM", "HUP"] {
        let (took, code, rec, stats, _) = stop_with(signal, Duration::from_secs(4), &[]);
        assert_eq!(code, 0, "SIG{signal}: exit status");
        // A balanced window is 16 frames (0.53 s) of audio; the model takes a fraction of it.
        assert!(
            took < Duration::from_secs(3),
            "SIG{signal}: ended {took:?} after"
        );
        let n = rec.frames().len();
        // About 4 s of the 8 s clip were heard: the frames owed for them, not the whole clip.
        assert!((60..=210).contains(&n), "SIG{signal}: {n} frames");
        let indices: Vec<u64> = rec.frames().iter().map(|f| f.index()).collect();
        assert_eq!(indices, (0..n as u64).collect::<Vec<_>>(), "SIG{signal}");
        assert_eq!(stats["frames"], n as u64, "SIG{signal}");
        assert_eq!(stats["stopped_by"], "stopped by the user", "SIG{signal}");
    }
}

#[test]
fn a_stream_far_behind_real_time_still_stops_at_once() {
    // A window per frame at the model's full step count, never made cheaper: several times
    // slower than real time, so seconds of audio wait in the input ring.
    let slow = ["--hop", "1", "--steps", "full", "--no-adapt"];
    let (took, code, rec, stats, _) = stop_with("INT", Duration::from_secs(4), &slow);
    assert_eq!(code, 0);
    // The stop is seen between two calls of the source, each at most 0.1 s of audio: 3 frames,
    // 3 windows at hop 1. Then the frames owed for the audio already in (a few windows more)
    // and the outputs. The old code ran on for 91 s.
    let window_s = stats["compute_s"].as_f64().unwrap() / stats["windows"].as_f64().unwrap();
    assert!(
        took.as_secs_f64() < 8.0 * window_s + 1.5,
        "ended {took:?} after SIGINT, windows take {window_s:.2} s"
    );
    assert_eq!(stats["stopped_by"], "stopped by the user");
    assert_eq!(stats["frames"], rec.frames().len() as u64);
}

#[test]
fn audio_lost_under_load_is_a_warning_with_the_amount() {
    // As above, for 7 s: the input ring overflows (or the engine skips what waits). Even with
    // --quiet the summary says how much audio was lost and how, as the stats do.
    let slow = ["--hop", "1", "--steps", "full", "--no-adapt"];
    let (_, code, _, stats, stderr) = stop_with("INT", Duration::from_secs(7), &slow);
    assert_eq!(code, 0);
    let lost = stats["lost_audio_s"].as_f64().unwrap();
    assert!(lost > 0.0, "nothing lost; stderr: {stderr}");
    let parts = stats["silence_filled_s"].as_f64().unwrap()
        + stats["ahead_discarded_s"].as_f64().unwrap()
        + stats["skipped_audio_samples"].as_u64().unwrap() as f64 / 16_000.0;
    assert!(
        (lost - parts).abs() < 1e-3,
        "lost {lost} s, its parts {parts} s"
    );
    let want = format!("warning: {lost:.1} s of audio lost (");
    assert!(stderr.contains(&want), "no `{want}` in: {stderr}");
    for how in [
        "sent as silence",
        "ran ahead of real time",
        "skipped to catch up",
    ] {
        assert!(stderr.contains(how), "no `{how}` in: {stderr}");
    }
}
