//! The holistic pipeline (Wav2Vec2 → face diffusion ‖ head SGDiff) on the fixtures' small random
//! models, offline and streaming. Parity of each network is tested in the *_parity tests; these
//! tests check how the pieces are put together.

mod common;
use common::{data, max_abs};

use std::path::{Path, PathBuf};
use std::sync::atomic::AtomicBool;

use facecast_engine::run::{run_to_end, Runner, StreamOptions};
use facecast_engine::source::file::FileSource;
use facecast_engine::{Preset, Scheduler, WindowModel, WindowPlan};
use facecast_model::diffusion::{
    DiffusionConfig, NoiseConfig, NoiseSchedule, Sampling, StepSubset, VarianceType,
};
use facecast_model::models::manifest::{
    face_config_from_args, head_config_from_args, read_tensors, ModelKind, ModelManifest,
    MANIFEST_FORMAT, MANIFEST_VERSION,
};
use facecast_model::synth::bundle::{
    Bundle, BUNDLE_FORMAT, BUNDLE_VERSION, HDTF_HEAD_MEAN, HDTF_HEAD_STD,
};
use facecast_model::synth::render::{render, Keep, RenderOptions};
use facecast_model::synth::streaming::{FeatureOptions, StreamingSynth};
use facecast_model::synth::{Holistic, SynthOptions};
use facecast_protocol::{Group, Layout};

fn diffusion() -> DiffusionConfig {
    DiffusionConfig {
        noise_schedule: NoiseSchedule::Cosine,
        diffusion_steps: 10,
        model_var_type: VarianceType::FixedSmall,
        clip_denoised: true,
        clip_range: None,
    }
}

/// A bundle of the face model `m12` (with its tiny Wav2Vec2) and the head model `m124`.
fn bundle(dir: &Path, with_head: bool) -> PathBuf {
    std::fs::create_dir_all(dir).unwrap();
    let cfg: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("face/config.json")).unwrap()).unwrap();
    std::fs::copy(
        data("face/m12.weights.safetensors"),
        dir.join("face.safetensors"),
    )
    .unwrap();
    let face = ModelManifest {
        format: MANIFEST_FORMAT.into(),
        version: MANIFEST_VERSION,
        kind: ModelKind::Face,
        weights: "face.safetensors".into(),
        face: Some(face_config_from_args(&cfg["m12"], 32).unwrap()),
        head: None,
        diffusion: Some(diffusion()),
        noise: Some(NoiseConfig::Gaussian { std: 1.0 }),
        has_audio_encoder: true,
        config_source: "tests/data/face/config.json".into(),
    };
    face.write(&dir.join("face.json")).unwrap();
    std::fs::copy(data("face/w2v_tiny_config.json"), dir.join("w2v.json")).unwrap();
    let mut head_path = None;
    if with_head {
        let hcfg: serde_json::Value =
            serde_json::from_str(&std::fs::read_to_string(data("head/config.json")).unwrap())
                .unwrap();
        std::fs::copy(
            data("head/m124.weights.safetensors"),
            dir.join("head.safetensors"),
        )
        .unwrap();
        let head = ModelManifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            kind: ModelKind::Head,
            weights: "head.safetensors".into(),
            face: None,
            head: Some(head_config_from_args(&hcfg["m124"]).unwrap()),
            diffusion: Some(diffusion()),
            noise: Some(NoiseConfig::Gaussian { std: 1.0 }),
            has_audio_encoder: false,
            config_source: "tests/data/head/config.json".into(),
        };
        head.write(&dir.join("head.json")).unwrap();
        head_path = Some("head.json".into());
    }
    let b = Bundle {
        format: BUNDLE_FORMAT.into(),
        version: BUNDLE_VERSION,
        face: "face.json".into(),
        audio_encoder: "w2v.json".into(),
        face_layout: Layout::new(vec![Group::Vertices { count: 10 }]).unwrap(),
        face_template: None,
        head: head_path,
        head_mean: with_head.then_some(HDTF_HEAD_MEAN),
        head_std: with_head.then_some(HDTF_HEAD_STD),
        identity: 2,
        guidance: 0.5,
        description: "fixture models with random weights".into(),
        stream_window: None,
        offline_steps: None,
        head_sampler: Default::default(),
        head_context_pull: None,
    };
    let p = dir.join("holistic.json");
    b.write(&p).unwrap();
    p
}

fn tmp(name: &str) -> PathBuf {
    std::env::temp_dir().join(format!("facecast-synth-{}-{name}", std::process::id()))
}

fn opts(seed: u64) -> SynthOptions {
    SynthOptions {
        sampling: Sampling::Full,
        guidance: 0.5,
        seed,
        identity: 2,
        head: true,
    }
}

fn wav_raw() -> Vec<f32> {
    let t = read_tensors(&data("face/inputs.safetensors")).unwrap();
    t["wav_raw"]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap()
}

#[test]
fn clip_features_match_the_authors_audio_chain() {
    let synth = Holistic::load(&bundle(&tmp("feat"), false), opts(0)).unwrap();
    let inputs = read_tensors(&data("face/inputs.safetensors")).unwrap();
    let io = read_tensors(&data("face/m12.io.safetensors")).unwrap();
    let audio = inputs["audio"]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let feat = synth.clip_features_normalised(&audio, 32).unwrap();
    let want = &io["audio_feat"];
    let d = max_abs(&feat, want);
    assert!(d <= 2e-5, "audio_feat differs by {d}");
}

#[test]
fn render_is_seeded_keeps_edits_and_covers_every_frame() {
    let synth = Holistic::load(&bundle(&tmp("render"), true), opts(7)).unwrap();
    let layout = synth.layout();
    assert_eq!(layout.len(), 30 + 3);
    let audio = wav_raw(); // 2.2 s at 16 kHz
    let frames = 66;
    let a = render(&synth, &audio, None, RenderOptions::default(), None).unwrap();
    assert_eq!(a.len(), frames * 33);
    assert!(a.iter().all(|v| v.is_finite()));
    let b = render(&synth, &audio, None, RenderOptions::default(), None).unwrap();
    assert_eq!(a, b, "same seed, same motion");
    let other = Holistic::load(&bundle(&tmp("render2"), true), opts(8)).unwrap();
    let c = render(&other, &audio, None, RenderOptions::default(), None).unwrap();
    assert_ne!(a, c, "another seed gives another sample");

    // Edit: keep frames 0-19 and 50-65 of the face, head keyframes every 10 frames.
    let keep = Keep {
        face: (0..frames).map(|f| !(20..50).contains(&f)).collect(),
        head: (0..frames).map(|f| f % 10 == 0).collect(),
    };
    let e = render(
        &other,
        &audio,
        Some((&a, &keep)),
        RenderOptions::default(),
        None,
    )
    .unwrap();
    for f in 0..frames {
        let (x, y) = (&a[f * 33..(f + 1) * 33], &e[f * 33..(f + 1) * 33]);
        if keep.face[f] {
            assert_eq!(&x[..30], &y[..30], "kept face frame {f} changed");
        }
        if keep.head[f] {
            assert_eq!(&x[30..], &y[30..], "head keyframe {f} changed");
        }
    }
    assert_ne!(
        &a[25 * 33..26 * 33],
        &e[25 * 33..26 * 33],
        "frame 25 was not regenerated"
    );
}

#[test]
fn clips_shorter_than_the_shortest_window_render_their_own_frames() {
    let synth = Holistic::load(&bundle(&tmp("short"), true), opts(3)).unwrap();
    let audio = wav_raw();
    assert!(synth.min_window() > 2);
    // One and two frames of speech (a click, a syllable), and one frame under the minimum.
    for frames in [1, 2, synth.min_window() - 1] {
        let n = frames * 16_000 / 30;
        let v = render(&synth, &audio[..n], None, RenderOptions::default(), None).unwrap();
        assert_eq!(v.len(), frames * 33, "{frames} frames");
        assert!(v.iter().all(|x| x.is_finite()));
        // Kept frames of an edit stay as they were.
        let keep = Keep {
            face: vec![true; frames],
            head: vec![true; frames],
        };
        let e = render(
            &synth,
            &audio[..n],
            Some((&v, &keep)),
            RenderOptions::default(),
            None,
        )
        .unwrap();
        assert_eq!(e, v, "{frames} frames, all kept");
    }
}

#[test]
fn long_clips_render_in_overlapping_windows() {
    let synth = Holistic::load(&bundle(&tmp("long"), true), opts(3)).unwrap();
    let audio = wav_raw();
    // Windows of 32 frames sharing 8: 66 frames need 3 windows.
    let o = RenderOptions {
        max_window: 32,
        overlap: 8,
    };
    let mut calls = vec![];
    let v = render(
        &synth,
        &audio,
        None,
        o,
        Some(&mut |d, n| calls.push((d, n))),
    )
    .unwrap();
    assert_eq!(v.len(), 66 * 33);
    assert_eq!(calls, vec![(1, 3), (2, 3), (3, 3)]);
    assert!(v.iter().all(|x| x.is_finite()));
}

#[test]
fn streaming_keeps_context_frames_and_sends_every_frame() {
    let synth = Holistic::load(&bundle(&tmp("stream"), true), opts(1)).unwrap();
    let model = StreamingSynth::new(synth, FeatureOptions::default()).unwrap();
    let plan = WindowPlan::from_preset(Preset::Balanced, model.frame_multiple()).unwrap();
    let sched = Scheduler::new(model, plan).unwrap();
    let rec =
        facecast_engine::sink::Recorder::for_layout((*sched.layout().clone()).clone()).unwrap();
    let mut runner = Runner::new(Some(sched), StreamOptions::default());
    runner.set_recorder(Some(rec));
    let mut source = FileSource::new(&wav_raw(), 16_000).unwrap();
    let (st, parts) = run_to_end(runner, &mut source, &AtomicBool::new(false)).unwrap();
    let rec = parts.recorder.unwrap();
    assert_eq!(st.frames, 66);
    assert_eq!(
        st.max_context_deviation, 0.0,
        "the model changed frames already sent"
    );
    let idx: Vec<u64> = rec.recording().frames().iter().map(|f| f.index()).collect();
    assert_eq!(idx, (0..66).collect::<Vec<_>>());
}

#[test]
fn a_bundle_stream_window_lengthens_the_context_not_the_latency() {
    let dir = tmp("stream-window");
    let path = bundle(&dir, true);
    let mut b = Bundle::read(&path).unwrap();
    b.stream_window = Some(30);
    b.write(&path).unwrap();
    let synth = Holistic::load(&path, opts(1)).unwrap();
    assert_eq!(
        synth.stream_window(),
        32,
        "30 rounded up to the models' multiple"
    );
    assert!(
        synth.min_window() < 16,
        "the padding's minimum is unchanged"
    );
    let model = StreamingSynth::new(synth, FeatureOptions::default()).unwrap();
    let plan = WindowPlan::from_preset(Preset::Balanced, model.frame_multiple()).unwrap();
    let sched = Scheduler::new(model, plan).unwrap();
    let p = sched.plan();
    assert_eq!((p.hop, p.lookahead), (plan.hop, plan.lookahead));
    assert_eq!(p.context + p.hop + p.lookahead, 32);
    // Out-of-range values are refused with the field named.
    for bad in [0, 1, 100_000] {
        b.stream_window = Some(bad);
        b.write(&path).unwrap();
        let e = Holistic::load(&path, opts(1)).err().unwrap().to_string();
        assert!(e.contains("stream_window"), "{e}");
    }
}

/// A bundle's `offline_steps` is the sampling of an offline render without `--steps`; a value
/// that is not a step setting is refused on reading, with the field named.
#[test]
fn a_bundle_offline_steps_sets_the_render_steps() {
    let dir = tmp("offline-steps");
    let path = bundle(&dir, true);
    let b0 = Bundle::read(&path).unwrap();
    assert_eq!(b0.offline_sampling(0.0).unwrap(), Sampling::Full);
    let mut b = b0.clone();
    b.offline_steps = Some("4".into());
    b.write(&path).unwrap();
    let b4 = Bundle::read(&path).unwrap();
    let sampling = b4.offline_sampling(0.0).unwrap();
    assert_eq!(sampling, Sampling::parse("4", 0.0).unwrap());
    // The same seed at 4 of the 10 steps renders another animation than all 10.
    let audio = wav_raw();
    let full = Holistic::load(&path, opts(3)).unwrap();
    let four = Holistic::load(
        &path,
        SynthOptions {
            sampling,
            ..opts(3)
        },
    )
    .unwrap();
    let a = render(&full, &audio, None, RenderOptions::default(), None).unwrap();
    let c = render(&four, &audio, None, RenderOptions::default(), None).unwrap();
    assert_eq!(a.len(), c.len());
    let diff = a
        .iter()
        .zip(&c)
        .map(|(x, y)| (x - y).abs())
        .fold(0.0, f32::max);
    assert!(diff > 1e-3, "4 steps rendered what 10 steps did");
    for bad in ["fast", "ddim0", "0"] {
        b.offline_steps = Some(bad.into());
        b.write(&path).unwrap();
        let e = Bundle::read(&path).unwrap_err().to_string();
        assert!(e.contains("offline_steps") && e.contains(bad), "{e}");
        assert!(e.contains("holistic.json"), "the file is named: {e}");
    }
}

/// The bundle's head loop: `head_sampler: ddim` samples the head (not the face) with DDIM on the
/// face's steps, and `head_context_pull` changes what follows the frames a window continues from
/// (a long render's overlap), not what follows a user's keyframes, while kept frames stay exact;
/// a pull outside 0..=0.5 is refused by name.
#[test]
fn the_bundle_chooses_the_heads_loop_and_pulls_its_context() {
    use facecast_model::synth::bundle::HeadSampler;
    let dir = tmp("head-loop");
    let path = bundle(&dir, true);
    let b0 = Bundle::read(&path).unwrap();
    assert_eq!(b0.head_sampler, HeadSampler::Ancestral);
    let ten = Sampling::parse("10", 0.0).unwrap();
    assert_eq!(HeadSampler::Ancestral.sampling(&ten, 500), ten);
    assert_eq!(
        HeadSampler::Ddim.sampling(&ten, 500),
        Sampling::Ddim {
            steps: StepSubset::Count(10),
            eta: 0.0
        }
    );
    assert_eq!(
        HeadSampler::Ddim.sampling(&Sampling::Full, 500),
        Sampling::Ddim {
            steps: StepSubset::Count(500),
            eta: 0.0
        }
    );
    let audio = wav_raw();
    let frames = 66;
    let head_of = |v: &[f32]| -> Vec<f32> { v.chunks(33).flat_map(|f| f[30..].to_vec()).collect() };
    let face_of = |v: &[f32]| -> Vec<f32> { v.chunks(33).flat_map(|f| f[..30].to_vec()).collect() };
    let run_in = |b: &Bundle, edit: Option<(&[f32], &Keep)>, o: RenderOptions| {
        b.write(&path).unwrap();
        let synth = Holistic::load(&path, opts(3)).unwrap();
        render(&synth, &audio, edit, o, None).unwrap()
    };
    let run = |b: &Bundle, edit| run_in(b, edit, RenderOptions::default());
    let ancestral = run(&b0, None);
    let mut b = b0.clone();
    b.head_sampler = HeadSampler::Ddim;
    let ddim = run(&b, None);
    assert_eq!(
        face_of(&ancestral),
        face_of(&ddim),
        "the face's loop is its own"
    );
    assert_ne!(head_of(&ancestral), head_of(&ddim), "the head ran DDIM");
    // Head keyframes every 10 frames (one window): kept exactly and followed as they are, with
    // and without the pull.
    let keep = Keep {
        face: vec![false; frames],
        head: (0..frames).map(|f| f % 10 == 0).collect(),
    };
    let plain = run(&b, Some((&ancestral, &keep)));
    b.head_context_pull = Some(0.5);
    let pulled = run(&b, Some((&ancestral, &keep)));
    for f in (0..frames).step_by(10) {
        assert_eq!(
            &pulled[f * 33 + 30..f * 33 + 33],
            &ancestral[f * 33 + 30..f * 33 + 33]
        );
        assert_eq!(
            &plain[f * 33 + 30..f * 33 + 33],
            &ancestral[f * 33 + 30..f * 33 + 33]
        );
    }
    assert_eq!(
        head_of(&plain),
        head_of(&pulled),
        "keyframes are not pulled"
    );
    // Windows of 32 frames overlapping by 8: each continues from the last, pulled.
    let short = RenderOptions {
        max_window: 32,
        overlap: 8,
    };
    let pulled = run_in(&b, None, short);
    b.head_context_pull = None;
    let plain = run_in(&b, None, short);
    assert_eq!(face_of(&plain), face_of(&pulled));
    assert_ne!(head_of(&plain), head_of(&pulled), "the overlap is pulled");
    b.head_context_pull = Some(0.5);
    for bad in [0.7f32, -0.1] {
        b.head_context_pull = Some(bad);
        b.write(&path).unwrap();
        let e = Bundle::read(&path).unwrap_err().to_string();
        assert!(
            e.contains("head_context_pull") && e.contains(&bad.to_string()),
            "{e}"
        );
    }
}

/// `--precision bf16`: the same seed renders nearly the same motion with the encoder and the
/// face projections in bfloat16 (the sampler's noise is identical, so only rounding differs).
#[test]
fn bf16_render_stays_close_to_f32() {
    let audio = wav_raw();
    let f32_synth = Holistic::load(&bundle(&tmp("bf16a"), true), opts(5)).unwrap();
    let mut bf16_synth = Holistic::load(&bundle(&tmp("bf16b"), true), opts(5)).unwrap();
    if !bf16_synth.use_bf16() {
        eprintln!("AMX-BF16 not available on this CPU: bf16 render not exercised");
        return;
    }
    let a = render(&f32_synth, &audio, None, RenderOptions::default(), None).unwrap();
    let b = render(&bf16_synth, &audio, None, RenderOptions::default(), None).unwrap();
    assert_eq!(a.len(), b.len());
    let rms = |v: &[f32]| (v.iter().map(|x| (x * x) as f64).sum::<f64>() / v.len() as f64).sqrt();
    let diff: Vec<f32> = a.iter().zip(&b).map(|(x, y)| x - y).collect();
    let rel = rms(&diff) / rms(&a);
    eprintln!("bf16 vs f32 render, relative RMS difference {rel:.2e}");
    assert!(rel > 0.0, "bf16 not in use");
    assert!(rel < 5e-2, "bf16 render moved {rel:.2e} (relative RMS)");
}
