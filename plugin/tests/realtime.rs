//! `process` is real-time safe: it never allocates (every call runs under `assert_no_alloc`, which
//! aborts this test binary on any allocation, in release builds too), and a stalled worker never
//! stalls it: the ring fills, samples are dropped and counted, the audio still comes out exactly
//! delayed, and the engine picks up again when the worker does.

mod common;
mod direct;

use std::sync::atomic::Ordering;
use std::time::Duration;

use common::*;
use direct::*;
use facecast_engine::Preset;
use facecast_plugin::{latency_samples, Facecast, FacecastParams, TextSettings, RING_SECONDS};
use facecast_protocol::osc::Profile;
use nice_assert_no_alloc::{assert_no_alloc, AllocDisabler};
use nice_plug::prelude::*;

#[global_allocator]
static A: AllocDisabler = AllocDisabler;

fn plugin(character: &str, port: u16) -> Facecast {
    let params = FacecastParams::with_text(TextSettings {
        osc_host: "127.0.0.1".into(),
        character: character.into(),
        model_path: String::new(),
        map: String::new(),
    });
    set_param(&params, "port", port as f32);
    Facecast::with_params(params)
}

fn transport(rate: f32, pos: Option<i64>) -> Transport {
    let mut t = Transport::new(rate);
    t.playing = pos.is_some();
    t.pos_samples = pos;
    t
}

#[test]
fn process_never_allocates_and_a_stalled_worker_never_stalls_it() {
    let rate = 48_000.0f32;
    let block = 512usize;
    let rx = Receiver::start(Profile::Arkit, "rt");
    let mut p = plugin("rt", rx.port);
    // The worker reads nothing from the start: a stuck thread, as far as `process` can tell.
    p.shared().pause_ingest.store(true, Ordering::Release);
    let latency = activate(&mut p, 2, rate, block as u32, ProcessMode::Realtime) as usize;
    assert_eq!(latency as u32, latency_samples(Preset::Balanced, rate));

    let speech = speech(rate as u32, 8.0);
    let n = speech.len() / block * block;
    let input = vec![
        speech[..n].to_vec(),
        speech[..n].iter().map(|x| -x).collect(),
    ];
    let mut audio = input.clone();
    let mut ctx = Process::new(PluginApi::Clap, transport(rate, Some(0)));
    let paused_until = 6 * rate as usize / block * block;
    let mut at = 0;
    while at < n {
        // Play, jump at 2 s, stop at 3 s, play again at 3.5 s: every path of `process`.
        let pos = match at {
            a if a < 2 * rate as usize => Some(a as i64),
            a if a < 3 * rate as usize => Some(10 * rate as i64 + a as i64),
            a if a < 7 * rate as usize / 2 => None,
            a => Some(a as i64),
        };
        ctx.transport = transport(rate, pos);
        if at == paused_until {
            let dropped = p.shared().dropped_samples.load(Ordering::Relaxed);
            let ring = (rate * RING_SECONDS) as u64;
            assert_eq!(dropped, paused_until as u64 - ring, "drops while stalled");
            p.shared().pause_ingest.store(false, Ordering::Release);
        }
        let range = at..at + block;
        process_block(&mut p, &mut ctx, &mut audio, range, &mut |f| {
            assert_no_alloc(f)
        });
        at += block;
        if at > paused_until {
            // After the stall, time runs at its real pace again.
            std::thread::sleep(Duration::from_secs_f64(block as f64 / rate as f64));
        }
    }
    for c in 0..2 {
        assert_delayed(&input[c], &audio[c], latency, "through the stall");
    }
    assert_eq!(
        p.shared().lost_controls.load(Ordering::Relaxed),
        0,
        "controls lost"
    );
    p.deactivate();
    // The engine came back and kept the host's time through the drops: the last run of frames
    // is unbroken and ends with the audio, 8 s into the timeline (within a frame: the run starts
    // wherever the engine caught up).
    let end = frames_for(n, rate as u32);
    let frames = rx.wait_until(
        |f| f.last().is_some_and(|f| f.frame.index() + 1 >= end),
        Duration::from_secs(120),
    );
    eprintln!(
        "state {:?}, frames sent {}, skipped {}, error `{}`",
        p.shared().state(),
        p.shared().frames_sent.load(Ordering::Relaxed),
        p.shared().skipped_samples.load(Ordering::Relaxed),
        p.facecast_params().error()
    );
    let last = frames.last().expect("no frame after the worker resumed");
    assert!(
        (end - 1..=end).contains(&last.frame.index()),
        "last frame {} for {end} frames of timeline",
        last.frame.index()
    );
    let run = frames
        .windows(2)
        .rposition(|w| w[1].frame.index() != w[0].frame.index() + 1)
        .map_or(0, |i| i + 1);
    assert!(
        frames.len() - run >= 30,
        "the last run is only {} frames",
        frames.len() - run
    );
    drop(p);
}

/// VST3 hosts re-read the latency when told: the new delay applies at once. CLAP allows a
/// latency change only in `activate`: the plugin asks for a restart, keeps the old delay until
/// then, and the next activation reports the new latency.
#[test]
fn a_preset_change_in_process_updates_the_latency() {
    let rate = 44_100.0f32;
    let rx = Receiver::start(Profile::Arkit, "preset");
    for api in [PluginApi::Vst3, PluginApi::Clap] {
        let mut p = plugin("preset", rx.port);
        let before = activate(&mut p, 1, rate, 1024, ProcessMode::Realtime) as usize;
        assert_eq!(before as u32, latency_samples(Preset::Balanced, rate));
        let input: Vec<f32> = speech(rate as u32, 1.0);
        let n = input.len() / 1000 * 1000;
        let mut audio = vec![input[..n].to_vec()];
        let mut ctx = Process::new(api, transport(rate, None));
        let change = n / 2;
        for at in (0..n).step_by(1000) {
            if at == change {
                set_param(p.facecast_params(), "preset", 2.0);
            }
            process_block(&mut p, &mut ctx, &mut audio, at..at + 1000, &mut |f| {
                assert_no_alloc(f)
            });
        }
        let after = latency_samples(Preset::LowLatency, rate) as usize;
        assert_delayed(&input[..change], &audio[0][..change], before, "before");
        if api == PluginApi::Vst3 {
            assert_eq!(ctx.latency.get(), Some(after as u32));
            assert_eq!(ctx.restarts.get(), 0);
            for i in change..n {
                assert_eq!(audio[0][i], input[i - after], "sample {i} after the change");
            }
        } else {
            assert_eq!(
                ctx.latency.get(),
                None,
                "CLAP: no latency change outside activate"
            );
            assert_eq!(ctx.restarts.get(), 1, "CLAP: one restart requested");
            assert_delayed(&input[..n], &audio[0], before, "until the restart");
            p.deactivate();
            let again = activate(&mut p, 1, rate, 1024, ProcessMode::Realtime);
            assert_eq!(again as usize, after, "the restart reports the new latency");
        }
        p.deactivate();
    }
}
