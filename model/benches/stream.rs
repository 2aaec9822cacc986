//! The streaming engine's table: real-time factor, per-frame latency, first-frame latency (from
//! the stream's start to its first frame leaving) and seams for each preset, on the official
//! model size (random weights: 15069-output face with its base-size Wav2Vec2, width 64, and the
//! head) and on the embedded default model. The load average before and after tells a quiet
//! run from a busy one. `assets/speech/hello.wav` is fed
//! at its real-time pace, as a microphone would deliver it, with adaptation on (as `facecast
//! stream` runs). Run with `cargo xtask bench stream` (or `cargo bench -p facecast-model
//! --bench stream`); `--quick` runs the first 4 s of the clip only,
//! `--rows TEXT` only the models whose name contains TEXT.
//!
//! The official-size models are written to a temporary folder and go through `convert` and the
//! bundle loader, the same path a user's downloaded checkpoint takes.

use std::collections::HashMap;
use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use candle_core::Tensor;
use facecast_engine::audio::{load_for_model, ChannelSelect};
use facecast_engine::metrics::seam_ratio;
use facecast_engine::run::{
    add_send_report, load_average, run_to_end, Runner, StreamOptions, StreamStats,
};
use facecast_engine::sink::osc::{OscDestination, OscSender};
use facecast_engine::sink::recorder::Recorder;
use facecast_engine::sink::SendMode;
use facecast_engine::source::ring::RingSource;
use facecast_engine::{Preset, Scheduler, WindowModel, WindowPlan, CROSSFADE_FRAMES};
use facecast_model::diffusion::Sampling;
use facecast_model::models::manifest::convert_checkpoint;
use facecast_model::models::random_unet::{
    official_size_face_config, official_size_head_config, random_face_checkpoint,
    random_head_checkpoint,
};
use facecast_model::models::wav2vec2::{random_checkpoint, Wav2Vec2Config};
use facecast_model::synth::bundle::{
    Bundle, BUNDLE_FORMAT, BUNDLE_VERSION, HDTF_HEAD_MEAN, HDTF_HEAD_STD,
};
use facecast_model::synth::streaming::{FeatureOptions, StageTimes, StreamingSynth};
use facecast_model::synth::{Holistic, SynthOptions};
use facecast_protocol::layout::{Group, Layout};
use facecast_protocol::osc::{OscConfig, Profile};

const DIFFUSION: &str = "diffusion:\n  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion\n  params:\n    noise_schedule: cosine\n    diffusion_steps: 500\n    model_mean_type: START_X\n    model_var_type: FIXED_SMALL\n";

fn root() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

/// Official-size random face (with `audio_encoder.*` at wav2vec2-base size) and head, converted
/// and bundled in `dir`.
fn official_bundle(dir: &Path) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let face = official_size_face_config(&[1, 2]);
    let mut w: HashMap<String, Tensor> = random_face_checkpoint(&face, 11).unwrap();
    for (k, v) in random_checkpoint(&Wav2Vec2Config::base(), 12).unwrap() {
        w.insert(format!("audio_encoder.{k}"), v);
    }
    let face_ckpt = dir.join("face_random.safetensors");
    candle_core::safetensors::save(&w, &face_ckpt).unwrap();
    let face_args = dir.join("face_args.yml");
    std::fs::write(&face_args, format!("motion_model:\n  target: model.cond_model_for_win30.diffnoise_2_motion_concat_w_audio_cond.unet_w_cond_mask\n  params:\n    in_channel: 15069\n    out_channel: 15069\n    ch: 64\n    ch_multi: [1, 2]\n    activation: swish\n    norm: None\n    padding_type: reflect\n    num_identity_classes: 8\n{DIFFUSION}")).unwrap();
    convert_checkpoint(&face_ckpt, Some(&face_args), &dir.join("face")).unwrap();

    let head = official_size_head_config(&[1, 1, 1, 1]);
    let head_ckpt = dir.join("head_random.safetensors");
    candle_core::safetensors::save(&random_head_checkpoint(&head, 13).unwrap(), &head_ckpt)
        .unwrap();
    let head_args = dir.join("head_args.yml");
    std::fs::write(&head_args, format!("motion_model:\n  target: model.conv_head_model.conv_concat_w_audio_cond_skip.in_to_motion_unet_w_audio_cond_with_cond_mask\n  params:\n    in_channel: 4\n    out_channel: 3\n    ch: 64\n    ch_multi: [1, 1, 1, 1]\n    activation: swish\n    norm: None\n    padding_type: reflect\n    use_identity: False\n{DIFFUSION}")).unwrap();
    convert_checkpoint(&head_ckpt, Some(&head_args), &dir.join("head")).unwrap();
    // An empty config.json is wav2vec2-base (the transformers defaults).
    std::fs::write(dir.join("wav2vec2_config.json"), "{}").unwrap();
    std::fs::remove_file(&face_ckpt).unwrap();
    std::fs::remove_file(&head_ckpt).unwrap();

    let bundle = Bundle {
        format: BUNDLE_FORMAT.into(),
        version: BUNDLE_VERSION,
        face: "face/manifest.json".into(),
        audio_encoder: "wav2vec2_config.json".into(),
        face_layout: Layout::new(vec![Group::Vertices { count: 5023 }]).unwrap(),
        face_template: None,
        head: Some("head/manifest.json".into()),
        head_mean: Some(HDTF_HEAD_MEAN),
        head_std: Some(HDTF_HEAD_STD),
        identity: 0,
        guidance: 0.5,
        description: "random weights at the official size (stream benchmark)".into(),
        // The presets' own windows, as a bundle made by `facecast bundle` without the option.
        stream_window: None,
        offline_steps: None,
        head_sampler: Default::default(),
        head_context_pull: None,
    };
    let path = dir.join("holistic.json");
    bundle.write(&path).unwrap();
    path
}

struct Row {
    stats: StreamStats,
    times: StageTimes,
    seams: Option<f64>,
    steps: usize,
}

/// A local receiver that reads and discards datagrams, so sends are real and never refused.
fn sink_socket() -> String {
    let sock = UdpSocket::bind("127.0.0.1:0").unwrap();
    let addr = sock.local_addr().unwrap().to_string();
    std::thread::spawn(move || {
        let mut buf = vec![0u8; 65536];
        while sock.recv(&mut buf).is_ok() {}
    });
    addr
}

fn stream(
    bundle: &Path,
    preset: Preset,
    profile: Profile,
    (crossfade, bf16): (usize, bool),
    audio: &[f32],
) -> Row {
    let b = Bundle::read(bundle).unwrap();
    let steps = preset.steps();
    let opts = SynthOptions {
        sampling: Sampling::respaced(steps),
        guidance: b.guidance,
        seed: 10,
        identity: b.identity,
        head: true,
    };
    let mut synth = Holistic::load(bundle, opts).unwrap();
    if bf16 {
        assert!(synth.use_bf16(), "bf16 rows need AMX-BF16");
    }
    let model = StreamingSynth::new(synth, FeatureOptions::default()).unwrap();
    let plan = WindowPlan::from_preset(preset, model.frame_multiple()).unwrap();
    let layout = model.layout();
    let mut sched = Scheduler::new(model, plan).unwrap();
    sched.set_crossfade(crossfade);
    let rec = Recorder::for_layout((*layout).clone()).unwrap();
    let mut source = RingSource::paced_file(audio.to_vec(), 16_000).unwrap();
    let stop = AtomicBool::new(false);
    // Latency is measured as `facecast stream` reports it: audio arrived → OSC bundle sent.
    let dest = OscDestination::new(&sink_socket(), OscConfig::new(profile)).unwrap();
    let osc = OscSender::start(vec![dest], SendMode::Paced).unwrap();
    let mut runner = Runner::new(Some(sched), StreamOptions::default());
    runner.set_osc(Some(osc));
    runner.set_recorder(Some(rec));
    let (mut stats, parts) = run_to_end(runner, &mut source, &stop).unwrap();
    add_send_report(&mut stats, parts.osc.unwrap().finish().unwrap());
    let rec = parts.recorder.unwrap();
    let mut sched = parts.scheduler.unwrap();
    let r = rec.recording();
    let ch = layout.len();
    let values: Vec<f32> = r
        .frames()
        .iter()
        .flat_map(|f| f.values().to_vec())
        .collect();
    let starts: Vec<usize> = rec.chunk_starts().iter().map(|&s| s as usize).collect();
    Row {
        times: sched.model_mut().times,
        seams: seam_ratio(&values, ch, &starts),
        stats,
        steps,
    }
}

fn ms(v: Option<f64>) -> String {
    v.map_or("-".into(), |x| format!("{x:.0}"))
}

fn main() {
    facecast_model::kernels::pin_thread_count();
    let quick = std::env::args().any(|a| a == "--quick");
    let mut audio = load_for_model(
        &root().join("assets/speech/hello.wav"),
        ChannelSelect::Downmix,
    )
    .unwrap();
    if quick {
        audio.truncate(4 * 16_000);
    }
    let secs = audio.len() as f64 / 16_000.0;
    let dir = std::env::temp_dir().join(format!("facecast-bench-stream-{}", std::process::id()));
    let official = official_bundle(&dir);
    let default = root().join("models/default/holistic.json");
    println!(
        "facecast streaming benchmark: assets/speech/hello.wav ({secs:.2} s) paced in real time, \
         adaptation on, {} threads",
        candle_core::utils::get_num_threads()
    );
    println!(
        "load average before: {}",
        load_average().unwrap_or_default()
    );
    println!(
        "{:<22} {:<12} {:>5} {:>6} {:>7} {:>7} {:>7} {:>8} {:>6} {:>7} {:>16}  adaptations",
        "model",
        "preset",
        "steps",
        "RTF",
        "p50 ms",
        "p95 ms",
        "max ms",
        "first ms",
        "seams",
        "frames",
        "cnn/enc/motion"
    );
    // `--precision bf16` rows where the CPU has AMX (after their f32 baseline); the last rows are
    // the baselines of the seam figures: the same runs cross-faded over the whole lookahead, and
    // without the cross-fade.
    let amx = facecast_model::kernels::amx::available();
    let fade = CROSSFADE_FRAMES;
    let mut runs = vec![(
        "official size (random)",
        &official,
        Profile::Flame,
        (fade, false),
    )];
    if amx {
        runs.push((
            "official size, bf16",
            &official,
            Profile::Flame,
            (fade, true),
        ));
    }
    runs.push(("embedded default", &default, Profile::Arkit, (fade, false)));
    if amx {
        runs.push(("default, bf16", &default, Profile::Arkit, (fade, true)));
    }
    runs.push((
        "default, fade over L",
        &default,
        Profile::Arkit,
        (usize::MAX, false),
    ));
    runs.push((
        "default, no crossfade",
        &default,
        Profile::Arkit,
        (0, false),
    ));
    if !amx {
        println!("(no AMX-BF16 on this CPU: the bf16 encoder rows are not run)");
    }
    // `--rows TEXT`: only the rows whose model name contains TEXT.
    let args: Vec<String> = std::env::args().collect();
    if let Some(i) = args.iter().position(|a| a == "--rows") {
        let want = args.get(i + 1).cloned().unwrap_or_default();
        runs.retain(|r| r.0.contains(want.as_str()));
    }
    for (name, bundle, profile, crossfade) in runs {
        for preset in Preset::ALL {
            let r = stream(bundle, preset, profile, crossfade, &audio);
            let s = &r.stats;
            let adapt: Vec<String> = s
                .adaptations
                .iter()
                .map(|a| format!("@{} {}", a.at_frame, a.action))
                .collect();
            // Stage costs as compute seconds per audio second.
            let t = &r.times;
            let split = format!(
                "{:.3}/{:.3}/{:.3}",
                t.cnn_s / secs,
                t.encoder_s / secs,
                t.motion_s / secs
            );
            println!(
                "{name:<22} {:<12} {:>5} {:>6.3} {:>7} {:>7} {:>7} {:>8} {:>6} {:>7} {split:>16}  {}",
                preset.name(),
                r.steps,
                s.real_time_factor,
                ms(s.latency_ms_p50),
                ms(s.latency_ms_p95),
                ms(s.latency_ms_max),
                ms(s.first_frame_ms),
                r.seams.map_or("-".into(), |v| format!("{v:.2}")),
                s.frames,
                if adapt.is_empty() {
                    "none".into()
                } else {
                    adapt.join(", ")
                }
            );
        }
    }
    println!("load average after: {}", load_average().unwrap_or_default());
    let _ = std::fs::remove_dir_all(&dir);
}
