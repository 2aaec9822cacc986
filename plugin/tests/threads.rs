//! Inside a host the plugin fixes the model's thread count without touching the process
//! environment, and its inference never re-reads `/proc/cpuinfo`: candle's matmul counts the
//! physical cores from it on every call when `RAYON_NUM_THREADS` is unset, as it is in a host.
//!
//! The test runs `child` (this binary, again) under `strace -f -e trace=openat` with the
//! thread variables removed, and counts the opens of `/proc/cpuinfo` between two marker opens
//! that bracket ten seconds of audio processed offline. Needs strace (scripts/install-deps.sh).

mod common;
mod direct;

use std::path::Path;
use std::process::Command;
use std::time::{Duration, Instant};

use common::*;
use direct::*;
use facecast_engine::Preset;
use facecast_plugin::{Facecast, FacecastParams, TextSettings};
use facecast_protocol::osc::Profile;
use nice_plug::prelude::*;

/// The variables candle reads for its thread count; the child runs without them, as in a host.
const THREAD_VARS: [&str; 3] = ["RAYON_NUM_THREADS", "CANDLE_NUM_THREADS", "CANDLE_CPU_MASK"];
/// Opened (and not found) by the child around the measured processing, so the trace shows it.
const BEGIN: &str = "/facecast-threads-test/begin";
const END: &str = "/facecast-threads-test/end";
/// Audio processed before the measurement (the model loads and runs its first windows)...
const WARM_S: f64 = 3.0;
/// ...and measured.
const MEASURED_S: f64 = 10.0;

#[test]
fn inference_reads_no_cpu_info_and_leaves_the_environment_alone() {
    let ok = Command::new("strace")
        .arg("-V")
        .output()
        .is_ok_and(|o| o.status.success());
    assert!(
        ok,
        "this test needs strace on PATH: install it (Debian/Ubuntu: apt-get install strace, or \
         scripts/install-deps.sh)"
    );
    let trace =
        std::env::temp_dir().join(format!("facecast-threads-{}.strace", std::process::id()));
    let mut cmd = Command::new("strace");
    cmd.args(["-f", "-qq", "--seccomp-bpf", "-e", "trace=openat", "-o"])
        .arg(&trace)
        .arg(std::env::current_exe().unwrap())
        .args(["child", "--exact", "--ignored", "--nocapture"]);
    for v in THREAD_VARS {
        cmd.env_remove(v);
    }
    let out = cmd.output().expect("run strace");
    let log = std::fs::read_to_string(&trace).expect("read the trace");
    let _ = std::fs::remove_file(&trace);
    let stderr = String::from_utf8_lossy(&out.stderr);
    assert!(
        out.status.success(),
        "the child failed:\n{}\n{stderr}",
        String::from_utf8_lossy(&out.stdout)
    );

    let lines: Vec<&str> = log.lines().collect();
    let at = |mark: &str| {
        lines
            .iter()
            .position(|l| l.contains(&format!("\"{mark}\"")))
            .unwrap_or_else(|| panic!("no {mark} in the trace"))
    };
    let (begin, end) = (at(BEGIN), at(END));
    let cpuinfo = |ls: &[&str]| {
        ls.iter()
            .filter(|l| l.contains("\"/proc/cpuinfo\""))
            .count()
    };
    let before = cpuinfo(&lines[..begin]);
    let during = cpuinfo(&lines[begin..end]);
    eprintln!(
        "/proc/cpuinfo opened {before} times before the measurement (loading, first windows) and \
         {during} times during it; child: {}",
        stderr
            .lines()
            .filter(|l| l.starts_with("measured"))
            .collect::<Vec<_>>()
            .join("; ")
    );
    assert_eq!(during, 0, "/proc/cpuinfo read while processing");
}

/// The plugin as a host runs it: activated offline, audio handed to `process` in blocks, frames
/// out over OSC. Prints the processing time per window; `inference_reads_no_cpu_info_...` runs it
/// under strace, and by hand (`-- --ignored child`, thread variables unset) it times the plugin.
#[test]
#[ignore = "run by inference_reads_no_cpu_info_and_leaves_the_environment_alone"]
fn child() {
    let unset = || THREAD_VARS.iter().all(|v| std::env::var_os(v).is_none());
    assert!(unset(), "run with {THREAD_VARS:?} unset");
    let rate = 48_000.0f32;
    let block = 1024usize;
    let rx = Receiver::start(Profile::Arkit, "threads");
    let params = FacecastParams::with_text(TextSettings {
        osc_host: "127.0.0.1".into(),
        character: "threads".into(),
        model_path: String::new(),
        map: String::new(),
    });
    set_param(&params, "port", rx.port as f32);
    let mut p = Facecast::with_params(params);
    activate(&mut p, 1, rate, block as u32, ProcessMode::Offline);

    let audio = long_speech(rate as u32, WARM_S + MEASURED_S);
    let warm = (WARM_S * rate as f64) as usize / block * block;
    let n = audio.len() / block * block;
    let mut buf = vec![audio[..n].to_vec()];
    let mut ctx = Process::new(PluginApi::Clap, Transport::new(rate));
    let mut run = |range: std::ops::Range<usize>| {
        for at in range.step_by(block) {
            process_block(&mut p, &mut ctx, &mut buf, at..at + block, &mut |f| f());
        }
    };
    run(0..warm);
    // Past the start: the model is loaded and has run windows with and without context.
    let ready = frames_for(warm, rate as u32) - 30;
    rx.wait_until(|f| f.len() as u64 >= ready, Duration::from_secs(300));
    mark(BEGIN);
    let t0 = Instant::now();
    let sent0 = rx.wait_for(0, Duration::ZERO).len();
    run(warm..n);
    p.deactivate();
    let total = frames_for(n, rate as u32);
    let frames = rx.wait_until(|f| f.len() as u64 >= total, Duration::from_secs(600));
    let wall = t0.elapsed();
    mark(END);
    assert_eq!(frames.len() as u64, total, "frames received");
    let (_, hop, _) = Preset::Balanced.frames();
    let windows = (frames.len() - sent0) as f64 / hop as f64;
    eprintln!(
        "measured {:.1} s of audio in {:.2} s: {windows:.0} windows, {:.1} ms per window",
        (n - warm) as f64 / rate as f64,
        wall.as_secs_f64(),
        wall.as_secs_f64() * 1e3 / windows
    );
    assert!(unset(), "the plugin changed the environment");
}

/// An open the trace records (the path does not exist).
fn mark(path: &str) {
    assert!(std::fs::File::open(Path::new(path)).is_err());
}
