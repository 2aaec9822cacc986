//! nice-plug's own check: in a debug build with the `assert_process_allocs` feature the wrapper
//! runs every CLAP `process` call under `assert_no_alloc`, and any allocation aborts this test
//! binary. The debug library is built here (the release tests use the bundled one); the host
//! drives every path of `process`: transport play, jump and stop, parameter automation, a preset
//! change (latency report), mono and stereo, odd and large blocks.

mod clap_util;
mod common;

use std::process::Command;
use std::time::Duration;

use clap_util::*;
use common::*;
use facecast_protocol::osc::Profile;

#[test]
fn debug_build_with_assert_process_allocs_never_allocates_in_process() {
    let status = Command::new(env!("CARGO"))
        .args([
            "build",
            "-p",
            "facecast-plugin",
            "--lib",
            "--features",
            "assert_process_allocs",
        ])
        .current_dir(root())
        .status()
        .expect("run cargo");
    assert!(status.success(), "debug build failed");
    let target = std::env::current_exe()
        .unwrap()
        .ancestors()
        .nth(3)
        .unwrap()
        .to_path_buf();
    let entry = entry_at(&target.join("debug/libfacecast_plugin.so"));

    for (rate, block) in [(48_000u32, 512usize), (44_100, 17), (96_000, 8192)] {
        let rx = Receiver::start(Profile::Arkit, "alloc");
        let mut p = Plugin::new(&entry);
        with_text(&mut p, "alloc", "");
        p.set(&[("OSC port", port_norm(rx.port)), ("Preset", 1.0)]);
        let input = stereo(&speech(rate, 3.0));
        let second = rate as usize;
        let out = run_automated(
            &mut p,
            rate,
            block,
            &input,
            &|at| match at / second {
                0 => Some(at as i64),
                1 => Some(5 * second as i64 + at as i64),
                _ => None,
            },
            &|at| {
                if at == 0 {
                    vec![("Expressiveness", 0.75), ("Head motion", 0.0)]
                } else if at / (second / 2) == 3 && (at - block) / (second / 2) == 2 {
                    // Half way: the preset (and with it the latency) changes while processing.
                    vec![("Preset", 0.5), ("Enable", 0.0), ("Enable", 1.0)]
                } else {
                    Vec::new()
                }
            },
        );
        // Reaching here means no abort; the audio went through.
        assert_eq!(out[0].len(), input[0].len());
        assert!(
            out[0].iter().any(|x| *x != 0.0),
            "{rate} Hz: silence came out"
        );
        let frames = rx.wait_for(1, Duration::from_secs(60));
        assert!(
            !frames.is_empty(),
            "{rate} Hz: no animation from the debug build"
        );
    }
}
