//! The bundled `facecast.clap` in a headless CLAP host (clack-host): descriptor, ports, params,
//! latency, state; speech processed at several rates and block sizes with the animation received
//! on a UDP socket; an offline bounce; transport jumps; a model that fails to load; blinks from
//! the engine's rig chain.

mod clap_util;
mod common;

use std::time::Duration;

use clack_extensions::audio_ports::{AudioPortInfoBuffer, PluginAudioPorts};
use clack_host::prelude::*;
use clap_util::*;
use common::*;
use facecast_engine::Preset;
use facecast_plugin::latency_samples;
use facecast_protocol::osc::{DecodedFrame, NtpTime, Profile};

fn entry() -> PluginEntry {
    entry_at(&clap_bundle())
}

#[test]
fn clap_descriptor_ports_params_latency_and_state() {
    let entry = entry();
    let factory = entry.get_plugin_factory().expect("plugin factory");
    let descriptors: Vec<_> = factory.plugin_descriptors().collect();
    assert_eq!(descriptors.len(), 1);
    let d = &descriptors[0];
    assert_eq!(d.id().unwrap(), ID);
    assert_eq!(d.name().unwrap().to_str().unwrap(), "facecast");
    let features: Vec<String> = d
        .features()
        .map(|f| f.to_string_lossy().into_owned())
        .collect();
    assert!(
        features.contains(&"audio-effect".to_string()),
        "{features:?}"
    );

    let mut p = Plugin::new(&entry);
    {
        let handle = p.instance.plugin_handle();
        let ports = handle
            .get_extension::<PluginAudioPorts>()
            .expect("audio ports");
        assert_eq!(ports.count(&handle, true), 1);
        assert_eq!(ports.count(&handle, false), 1);
        let mut buf = AudioPortInfoBuffer::new();
        let info = ports.get(&handle, 0, false, &mut buf).unwrap();
        assert_eq!(info.channel_count, 2, "stereo by default");
    }
    let mut names: Vec<&str> = p.params.keys().map(|s| s.as_str()).collect();
    names.sort();
    assert_eq!(
        names,
        [
            "Blinks",
            "Diffusion steps",
            "Enable",
            "Expressiveness",
            "Gaze",
            "Guidance scale",
            "Head amount",
            "Head motion",
            "OSC port",
            "Precision bf16 (AMX)",
            "Preset",
            "Profile",
            "Seed",
            "Send only while playing",
            "Smoothing",
            "Style"
        ]
    );
    // Every value of the steps range loads: "preset", then 2 (the fewest a diffusion takes) to
    // 100. nice-plug shows CLAP hosts the step index, 0 ("preset") to 99 (100 steps).
    let (_, min, max) = p.params["Diffusion steps"];
    assert_eq!((min, max), (0.0, 99.0));

    // The latency is the preset's motion latency at the activation's rate.
    for (norm, preset) in [
        (0.0, Preset::Quality),
        (0.5, Preset::Balanced),
        (1.0, Preset::LowLatency),
    ] {
        p.set(&[("Preset", norm)]);
        for rate in [44_100u32, 48_000, 96_000] {
            let config = PluginAudioConfiguration {
                sample_rate: rate as f64,
                min_frames_count: 1,
                max_frames_count: 512,
            };
            let proc = p.instance.activate(|_, _| (), config).expect("activate");
            let got = p.latency();
            eprintln!("{preset:?} at {rate} Hz: latency {got} samples");
            assert_eq!(got, latency_samples(preset, rate as f32));
            p.instance.deactivate(proc);
        }
    }
    assert_eq!(latency_samples(Preset::Balanced, 48_000.0), 9600);

    // State: every parameter and text setting round-trips exactly.
    p.set(&[
        ("Preset", 1.0),
        ("Profile", 1.0 / 3.0), // FLAME, the second of four choices
        ("Seed", 1234.0 / 9999.0),
        ("OSC port", port_norm(39539)),
        ("Guidance scale", 0.35),
        ("Head motion", 0.0),
        ("Head amount", 0.3),
        ("Expressiveness", 0.75),
        ("Diffusion steps", 6.0 / 99.0), // 1 (the preset's) to 100
    ]);
    with_text(&mut p, "ada", "/models/ada/holistic.json");
    let saved = p.save();
    let v = state_json(&saved);
    assert_eq!(v["params"]["seed"]["i32"], 1234);
    assert_eq!(v["params"]["port"]["i32"], 39539);
    assert_eq!(v["params"]["steps"]["i32"], 7);
    assert!(v["fields"]["text"].as_str().unwrap().contains("\"ada\""));

    let mut q = Plugin::new(&entry);
    assert_ne!(q.save(), saved, "a fresh instance has other settings");
    q.load(&saved);
    assert_eq!(q.save(), saved, "state did not round-trip");
    // The restored latency follows the restored preset.
    let proc = q
        .instance
        .activate(
            |_, _| (),
            PluginAudioConfiguration {
                sample_rate: 48_000.0,
                min_frames_count: 1,
                max_frames_count: 64,
            },
        )
        .unwrap();
    assert_eq!(q.latency(), latency_samples(Preset::LowLatency, 48_000.0));
    q.instance.deactivate(proc);
}

/// Speech through the plugin: audio comes back delayed by exactly the reported latency, and the
/// receiver decodes every frame, in order, on the host's timeline.
#[test]
fn clap_speech_at_several_rates_and_block_sizes() {
    let entry = entry();
    for (rate, block, start) in [
        (48_000u32, 512usize, 0i64),
        (44_100, 1, 0),
        (22_050, 8192, 44_100),
        (96_000, 333, 0),
        (192_000, 4096, 0),
    ] {
        let what = format!("{rate} Hz, blocks of {block}");
        let rx = Receiver::start(Profile::Arkit, "hosttest");
        let mut p = Plugin::new(&entry);
        with_text(&mut p, "hosttest", "");
        p.set(&[("OSC port", port_norm(rx.port)), ("Preset", 1.0)]);
        let input = stereo(&speech(rate, 2.0));
        let n = input[0].len();
        let out = run(&mut p, rate, block, &input, &|at| Some(start + at as i64));
        let latency = latency_samples(Preset::LowLatency, rate as f32) as usize;
        assert_eq!(p.latency() as usize, latency);
        for c in 0..2 {
            assert_delayed(&input[c], &out[c], latency, &what);
        }
        let want = frames_for(n, rate) as usize;
        let frames = rx.wait_for(want, Duration::from_secs(60));
        assert_eq!(frames.len(), want, "{what}: frames received");
        let first = (start as f64 / rate as f64 * 30.0).round() as u64;
        assert_consecutive(&frames, first, &what);
        for f in &frames {
            let t = (f.frame.index() - first) as f64 / 30.0 + start as f64 / rate as f64;
            // Times travel as f32.
            assert!(
                (f.frame.time() - t).abs() < 1e-6 * t.max(1.0),
                "{what}: time {}",
                f.frame.time()
            );
            assert!(
                f.time_tag.is_some(),
                "{what}: frames are bundled with a time tag"
            );
        }
        // Some motion came through: the jaw moves with the speech.
        let jaw: Vec<f32> = frames
            .iter()
            .filter_map(|f| {
                f.frame
                    .group_by_name("arkit")
                    .map(|g| g[facecast_protocol::arkit_index("jawOpen").unwrap()])
            })
            .collect();
        let spread = jaw.iter().cloned().fold(f32::MIN, f32::max)
            - jaw.iter().cloned().fold(f32::MAX, f32::min);
        assert!(spread > 0.0, "{what}: jawOpen never moved");
        assert!(rx.errors().is_empty(), "{what}: {:?}", rx.errors());
    }
}

/// An offline render calls `process` back to back, far faster than real time: every frame still
/// arrives, in order, with time tags exactly one frame apart on the host's timeline; a jump starts
/// a new run of frames and nothing stale from before it follows.
#[test]
fn clap_offline_bounce_sends_every_frame_in_order() {
    let entry = entry();
    let rate = 48_000u32;
    let rx = Receiver::start(Profile::Arkit, "bounce");
    let mut p = Plugin::new(&entry);
    with_text(&mut p, "bounce", "");
    p.set(&[("OSC port", port_norm(rx.port)), ("Preset", 0.0)]);
    p.set_offline(true);
    let speech = speech(rate, 12.0);
    let n = speech.len();
    let input = stereo(&speech);
    let jump_at = 8 * rate as usize;
    let out = run(&mut p, rate, 4096, &input, &|at| {
        Some(if at < jump_at {
            at as i64
        } else {
            100 * rate as i64 + (at - jump_at) as i64
        })
    });
    let latency = latency_samples(Preset::Quality, rate as f32) as usize;
    assert_delayed(&input[0], &out[0], latency, "bounce");

    // Blocks of 4096 do not fall on the jump exactly: the second run starts at the block after it.
    let jump_block = jump_at.div_ceil(4096) * 4096;
    let second = frames_for(n - jump_block, rate) as usize;
    let second_first =
        ((100.0 + (jump_block - jump_at) as f64 / rate as f64) * 30.0).round() as u64;
    // Frames leave in order, so once the last one is in, all are.
    let last = second_first + second as u64 - 1;
    let frames = rx.wait_until(
        |f| f.last().is_some_and(|f| f.frame.index() >= last),
        Duration::from_secs(60),
    );
    assert!(
        frames.last().is_some_and(|f| f.frame.index() >= last),
        "{} frames came, the last {:?}; expected through {last}; receiver errors {:?}",
        frames.len(),
        frames.last().map(|f| f.frame.index()),
        rx.errors()
    );
    let split = frames
        .iter()
        .position(|f| f.frame.index() >= second_first)
        .expect("frames after the jump");
    let (before, after) = frames.split_at(split);
    assert!(
        before.len() > 200,
        "frames before the jump: {}",
        before.len()
    );
    assert_consecutive(before, 0, "before the jump");
    assert!(
        before.last().unwrap().frame.time() < jump_block as f64 / rate as f64,
        "a frame from before the jump came after it"
    );
    assert_eq!(after.len(), second, "frames after the jump");
    assert_consecutive(after, second_first, "after the jump");
    // Offline no wall-clock time belongs to a frame (the render runs faster than real time):
    // frames leave at once, tagged "immediately"; the header's time is the timeline's.
    for f in &frames {
        assert_eq!(
            f.time_tag,
            Some(NtpTime::IMMEDIATELY),
            "frame {}",
            f.frame.index()
        );
    }
}

/// A 60 s bounce from a host that never said it renders offline (the mode a wrapper may keep from
/// an earlier activation): `process` comes back to back, far faster than real time, and every
/// frame 0..N−1 still arrives once, in order, none skipped to catch up.
#[test]
fn clap_long_bounce_in_real_time_mode_sends_every_frame() {
    let entry = entry();
    let rate = 48_000u32;
    let rx = Receiver::start(Profile::Arkit, "long");
    let mut p = Plugin::new(&entry);
    with_text(&mut p, "long", "");
    p.set(&[("OSC port", port_norm(rx.port)), ("Preset", 0.5)]);
    let speech = long_speech(rate, 60.0);
    let input = stereo(&speech);
    run(&mut p, rate, 1024, &input, &|at| Some(at as i64));
    // Unloaded as soon as the render is done, as a headless export does (Ardour's
    // `ardour7-export`): the engine is still working through the queued audio.
    drop(p);
    let want = frames_for(speech.len(), rate) as usize;
    let frames = rx.wait_for(want, Duration::from_secs(120));
    assert_eq!(
        frames.len(),
        want,
        "frames; receiver errors {:?}",
        rx.errors()
    );
    assert_consecutive(&frames, 0, "long bounce");
}

/// Stop and play: the frames for the audio heard before the stop all go out; with "send only
/// while playing" nothing is sent while stopped; playing again starts at the new position.
#[test]
fn clap_transport_stop_and_play() {
    let entry = entry();
    let rate = 44_100u32;
    let rx = Receiver::start(Profile::Flame, "transport");
    let mut p = Plugin::new(&entry);
    with_text(&mut p, "transport", "");
    p.set(&[
        ("OSC port", port_norm(rx.port)),
        ("Profile", 1.0 / 3.0), // FLAME, the second of four choices
        ("Preset", 1.0),
        ("Send only while playing", 1.0),
    ]);
    let speech = speech(rate, 4.0);
    let input = stereo(&speech);
    let (stop, play) = (rate as usize * 3 / 2, rate as usize * 2);
    let resume = 20 * rate as i64;
    run(&mut p, rate, 441, &input, &|at| {
        if at < stop {
            Some(at as i64)
        } else if at < play {
            None
        } else {
            Some(resume + (at - play) as i64)
        }
    });
    let first = frames_for(stop, rate) as usize;
    let second = frames_for(speech.len() - play, rate) as usize;
    let frames = rx.wait_for(first + second, Duration::from_secs(60));
    assert_eq!(frames.len(), first + second);
    assert_consecutive(&frames[..first], 0, "before the stop");
    assert_consecutive(&frames[first..], 600, "after playing again");
    assert!(rx.errors().is_empty(), "{:?}", rx.errors());
}

/// A model that does not load: the plugin stays usable, passes the audio delayed as reported,
/// sends nothing, and its state says what went wrong.
#[test]
fn clap_model_failure_passes_audio_and_reports() {
    let entry = entry();
    let rate = 48_000u32;
    let rx = Receiver::start(Profile::Arkit, "broken");
    let mut p = Plugin::new(&entry);
    with_text(&mut p, "broken", "/nonexistent/facecast/holistic.json");
    p.set(&[("OSC port", port_norm(rx.port))]);
    let input = stereo(&speech(rate, 1.0));
    let out = run(&mut p, rate, 256, &input, &|at| Some(at as i64));
    let latency = latency_samples(Preset::Balanced, rate as f32) as usize;
    for c in 0..2 {
        assert_delayed(&input[c], &out[c], latency, "failed model");
    }
    // The engine thread reports within moments of the activation.
    let mut error = String::new();
    for _ in 0..500 {
        let v = state_json(&p.save());
        error = serde_json::from_str::<String>(v["fields"]["error"].as_str().unwrap()).unwrap();
        if !error.is_empty() {
            break;
        }
        std::thread::sleep(Duration::from_millis(10));
    }
    assert!(
        error.contains("/nonexistent/facecast/holistic.json"),
        "{error}"
    );
    assert!(rx
        .settle(Duration::from_millis(300), Duration::from_secs(5))
        .is_empty());
}

/// The highest eyeBlinkLeft weight and the number of blinks (rises through 0.5) in a bounce of
/// `seconds` of speech with the Blinks switch as given.
fn bounce_blinks(entry: &PluginEntry, blinks: bool, seconds: f64) -> (f32, usize, usize) {
    let rate = 48_000u32;
    let character = if blinks { "blinks-on" } else { "blinks-off" };
    let rx = Receiver::start(Profile::Arkit, character);
    let mut p = Plugin::new(entry);
    with_text(&mut p, character, "");
    p.set(&[
        ("OSC port", port_norm(rx.port)),
        ("Preset", 1.0),
        ("Blinks", if blinks { 1.0 } else { 0.0 }),
    ]);
    p.set_offline(true);
    let speech = speech(rate, seconds);
    let expected = frames_for(speech.len(), rate);
    run(&mut p, rate, 4096, &stereo(&speech), &|at| Some(at as i64));
    let frames = rx.wait_until(
        |f| f.last().is_some_and(|f| f.frame.index() + 1 >= expected),
        Duration::from_secs(60),
    );
    let blink = facecast_protocol::arkit_index("eyeBlinkLeft").unwrap();
    let weights: Vec<f32> = frames
        .iter()
        .map(|f| {
            f.frame
                .group(facecast_protocol::GroupKind::Arkit)
                .expect("an ARKit group")[blink]
        })
        .collect();
    let rises = weights
        .windows(2)
        .filter(|w| w[0] < 0.5 && w[1] >= 0.5)
        .count();
    let max = weights.iter().copied().fold(0.0f32, f32::max);
    (max, rises, frames.len())
}

#[test]
fn clap_blinks_come_from_the_engines_rig_chain() {
    let entry = entry();
    let seconds = 12.0;
    let (off_max, off_blinks, off_frames) = bounce_blinks(&entry, false, seconds);
    let (on_max, on_blinks, on_frames) = bounce_blinks(&entry, true, seconds);
    let expected = frames_for((seconds * 48_000.0) as usize, 48_000) as usize;
    assert_eq!((off_frames, on_frames), (expected, expected));
    // The model alone never closes the eyes; the rig chain's blinks (17 a minute at rest, more
    // at phrase ends) close them fully, a few times in 12 s.
    assert!(
        off_max < 0.3 && off_blinks == 0,
        "off: max {off_max}, {off_blinks} blinks"
    );
    assert!(on_max > 0.9, "on: max {on_max}");
    assert!(
        (1..=12).contains(&on_blinks),
        "on: {on_blinks} blinks in {seconds} s"
    );
}

/// Head amount scales the head's rotations the plugin sends and nothing else: an offline bounce
/// of the same speech at amounts 1 and 0.5 (same seed, so the same motion) sends exactly half
/// the neck pose and the same ARKit weights.
#[test]
fn head_amount_scales_the_neck_it_sends() {
    let entry = entry();
    let rate = 48_000u32;
    let input = stereo(&speech(rate, 3.0));
    let n = input[0].len();
    let bounce = |amount: f64| {
        let rx = Receiver::start(Profile::Flame, "head-amount");
        let mut p = Plugin::new(&entry);
        with_text(&mut p, "head-amount", "");
        p.set(&[
            ("OSC port", port_norm(rx.port)),
            ("Profile", 1.0 / 3.0), // FLAME: the neck travels as it is
            ("Preset", 0.5),
            ("Head amount", amount / 2.0), // 0 to 2
        ]);
        p.set_offline(true);
        run(&mut p, rate, 4096, &input, &|at| Some(at as i64));
        let want = frames_for(n, rate) as usize;
        let frames = rx.wait_for(want, Duration::from_secs(60));
        assert_eq!(frames.len(), want, "amount {amount}: frames received");
        frames
    };
    let (full, half) = (bounce(1.0), bounce(0.5));
    let group = |f: &DecodedFrame, name: &str| f.frame.group_by_name(name).unwrap().to_vec();
    let mut moved = 0.0f32;
    for (a, b) in full.iter().zip(&half) {
        assert_eq!(a.frame.index(), b.frame.index());
        let (na, nb) = (group(a, "neck"), group(b, "neck"));
        for (x, y) in na.iter().zip(&nb) {
            assert_eq!(*y, 0.5 * x, "frame {}", a.frame.index());
        }
        moved = moved.max(na.iter().fold(0.0, |m, v| m.max(v.abs())));
        assert_eq!(group(a, "arkit"), group(b, "arkit"), "the face is the same");
    }
    assert!(moved > 1e-3, "the head moved: {moved}");
}
