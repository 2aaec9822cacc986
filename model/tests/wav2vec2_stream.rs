//! Streaming Wav2Vec2 against the offline model.
//!
//! * CNN frames: with running statistics over all history, each pushed chunk's frames equal
//!   the offline frames of the audio received so far (≤ 1e-5 relative), on the tiny
//!   fixtures and on a real-sized random base model fed espeak-ng speech.
//! * 30 fps frames sit at the fixed positions k·5/3 and the windows carry their indices.
//! * With floors (`StatsFloor`), a −60 dBFS noise floor before and long after speech stays as
//!   far under the speech as offline sees it, and the speech's own frames are left alone.
//! * `window_edge_error_report` (ignored; run by hand) prints the transformer's error
//!   against window length and the effect of the statistics span.

mod common;
use common::{data, max_abs};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facecast_engine::audio::{load_for_model, pink_noise, ChannelSelect};
use facecast_model::models::wav2vec2::{
    normalize_audio, random_checkpoint, resample_fixed_positions, FrameRate, StatsFloor,
    StreamConfig, Wav2Vec2Config, Wav2Vec2Model, Wav2Vec2Stream,
};

fn rel_err(got: &[f32], want: &[f32]) -> f32 {
    assert_eq!(got.len(), want.len());
    let d = got
        .iter()
        .zip(want)
        .fold(0f32, |m, (a, b)| m.max((a - b).abs()));
    let r = want.iter().fold(0f32, |m, b| m.max(b.abs()));
    d / r.max(1e-30)
}

fn exact_cfg(window: usize, hop: usize, rate: FrameRate) -> StreamConfig {
    StreamConfig {
        window,
        hop,
        rate,
        stats_span_s: None,
        normalize_input: false,
        floor: None,
    }
}

/// Pushes `audio` in the given block sizes (cycled) and checks every new CNN chunk against
/// the offline CNN of the prefix the stream has consumed; returns (worst rel error, all
/// streamed CNN frames, the stream).
fn check_cnn_chunks(
    model: &Wav2Vec2Model,
    audio: &[f32],
    blocks: &[usize],
    cfg: StreamConfig,
    check_every: usize,
) -> (
    f32,
    Vec<f32>,
    Vec<facecast_model::models::wav2vec2::StreamStep>,
) {
    let mc = model.config();
    let (stride, extra) = (mc.total_stride(), mc.receptive_field() - mc.total_stride());
    let c = model.cnn_dim();
    let mut st = Wav2Vec2Stream::new(model, cfg).unwrap();
    let mut pos = 0;
    let mut worst = 0f32;
    let mut all = Vec::new();
    let mut steps = Vec::new();
    let mut checked = 0;
    let mut i = 0;
    while pos < audio.len() {
        let n = blocks[i % blocks.len()].min(audio.len() - pos);
        i += 1;
        let step = st.push(model, &audio[pos..pos + n]).unwrap();
        pos += n;
        assert_eq!(
            step.cnn_first * c,
            all.len(),
            "CNN frames must be contiguous"
        );
        all.extend_from_slice(&step.cnn);
        let t1 = st.cnn_frames();
        if !step.cnn.is_empty() && (i % check_every == 0 || pos == audio.len()) {
            let (off, l) = model
                .cnn_features_slice(&audio[..stride * t1 + extra])
                .unwrap();
            assert_eq!(l, t1);
            let e = rel_err(&step.cnn, &off[step.cnn_first * c..]);
            worst = worst.max(e);
            checked += 1;
        }
        steps.push(step);
    }
    assert!(checked >= 2, "too few checks");
    assert_eq!(st.cnn_frames(), mc.num_frames(audio.len()));
    (worst, all, steps)
}

#[test]
fn tiny_stream_cnn_chunks_equal_offline_prefixes() {
    for dir in ["tiny_group", "tiny_layer_stable"] {
        let model = Wav2Vec2Model::from_pretrained_dir(data(&format!("wav2vec2/{dir}"))).unwrap();
        let io = candle_core::safetensors::load(
            data(&format!("wav2vec2/{dir}/fixture_io.safetensors")),
            &Device::Cpu,
        )
        .unwrap();
        let audio = io["input_values"]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let (worst, all, _) = check_cnn_chunks(
            &model,
            &audio,
            &[1, 7, 33, 100, 250, 13, 999, 20],
            exact_cfg(50, 10, FrameRate::Cnn),
            1,
        );
        println!("{dir}: worst rel error of streamed CNN chunks {worst:.2e}");
        assert!(worst <= 1e-5, "{dir}: {worst}");
        assert_eq!(all.len(), 399 * 32);
        // A hop longer than the clip: no window, and buffers are trimmed without running
        // past the frames produced.
        let (_, _, steps) = check_cnn_chunks(
            &model,
            &audio,
            &[300],
            exact_cfg(50, 1_000_000, FrameRate::Cnn),
            3,
        );
        assert!(steps.iter().all(|s| s.windows.is_empty()));
    }
}

#[test]
fn face_tiny_stream_video_frames_sit_at_fixed_positions() {
    let cfg = Wav2Vec2Config::from_hf_json(data("face/w2v_tiny_config.json")).unwrap();
    let ts =
        candle_core::safetensors::load(data("face/m1.weights.safetensors"), &Device::Cpu).unwrap();
    let vb = VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu);
    let model = Wav2Vec2Model::load(vb.pp("audio_encoder"), &cfg).unwrap();
    let inputs =
        candle_core::safetensors::load(data("face/inputs.safetensors"), &Device::Cpu).unwrap();
    let audio = inputs["audio"]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let (worst, all, steps) = check_cnn_chunks(
        &model,
        &audio,
        &[2000, 317, 4000, 1111],
        exact_cfg(12, 4, FrameRate::Video { fps: 30 }),
        1,
    );
    assert!(worst <= 1e-5, "{worst}");
    let c = model.cnn_dim();
    let l = all.len() / c;
    let want = resample_fixed_positions(&all, l, c, 320, 30);
    let mut frames = Vec::new();
    let mut windows = Vec::new();
    for s in steps {
        assert_eq!(s.frames_first * c, frames.len());
        frames.extend_from_slice(&s.frames);
        windows.extend(s.windows);
    }
    // 53 CNN frames: video frame k needs CNN frame floor(5k/3)+1 ≤ 52, so k ≤ 31.
    assert_eq!(frames.len() / c, 32);
    assert_eq!(frames, want);
    assert!(!windows.is_empty());
    for w in &windows {
        let n = w.frame_indices.len();
        assert!(n <= 12 && w.frame_indices[0] == w.start_frame);
        assert_eq!(w.frame_indices.last().copied(), Some(w.start_frame + n - 1));
        let f = Tensor::from_vec(
            frames[w.start_frame * c..(w.start_frame + n) * c].to_vec(),
            (1, n, c),
            &Device::Cpu,
        )
        .unwrap();
        let off = model
            .encode_cnn_features(&f)
            .unwrap()
            .last_hidden_state
            .squeeze(0)
            .unwrap();
        assert!(max_abs(&off, &w.last_hidden_state) <= 1e-5);
    }
    // Hop 4: windows end at frames 4, 8, …, 32.
    let ends: Vec<usize> = windows
        .iter()
        .map(|w| w.start_frame + w.frame_indices.len())
        .collect();
    assert_eq!(ends, (1..=8).map(|i| 4 * i).collect::<Vec<_>>());
}

/// espeak-ng speech at 16 kHz (CI installs `espeak-ng`).
/// espeak-ng saying `text`, at 16 kHz as recorded.
fn espeak_raw(text: &str, name: &str) -> Vec<f32> {
    let path = std::env::temp_dir().join(format!("facecast_w2v_{name}_{}.wav", std::process::id()));
    let st = std::process::Command::new("espeak-ng")
        .arg("-w")
        .arg(&path)
        .arg(text)
        .status()
        .expect("espeak-ng is needed for this test (Debian package espeak-ng)");
    assert!(st.success(), "espeak-ng failed");
    let a = load_for_model(&path, ChannelSelect::Downmix).unwrap();
    let _ = std::fs::remove_file(&path);
    a
}

/// The same, normalised as the processor does.
fn espeak(text: &str, name: &str) -> Vec<f32> {
    normalize_audio(&espeak_raw(text, name)).unwrap()
}

const TEXT: &str =
    "The quick brown fox jumps over the lazy dog. Streaming speech features must line up \
                    with the offline ones, frame by frame, for the face to move with the voice.";

fn base_model(seed: u64) -> Wav2Vec2Model {
    let cfg = Wav2Vec2Config::base();
    let vb = VarBuilder::from_tensors(
        random_checkpoint(&cfg, seed).unwrap(),
        DType::F32,
        &Device::Cpu,
    );
    Wav2Vec2Model::load(vb, &cfg).unwrap()
}

#[test]
fn base_size_stream_on_speech_matches_offline_cnn() {
    let model = base_model(11);
    let audio = espeak(TEXT, "stream");
    assert!(
        audio.len() > 16000 * 5,
        "espeak clip too short: {}",
        audio.len()
    );
    // 0.25 s blocks with an odd one in between, checked every ~2 s and at the end.
    let (worst, all, steps) = check_cnn_chunks(
        &model,
        &audio,
        &[4000, 4000, 1234, 4000],
        exact_cfg(60, 15, FrameRate::Video { fps: 30 }),
        8,
    );
    println!(
        "base: worst rel error of streamed CNN chunks {worst:.2e} ({} samples)",
        audio.len()
    );
    assert!(worst <= 1e-5, "{worst}");
    let c = model.cnn_dim();
    let want = resample_fixed_positions(&all, all.len() / c, c, 320, 30);
    let frames: Vec<f32> = steps
        .iter()
        .flat_map(|s| s.frames.iter().copied())
        .collect();
    assert_eq!(frames, want);
    // The last full window equals the encoder run offline on the same frames.
    let w = steps.iter().flat_map(|s| s.windows.iter()).last().unwrap();
    assert_eq!(w.frame_indices.len(), 60);
    let f = Tensor::from_vec(
        frames[w.start_frame * c..(w.start_frame + 60) * c].to_vec(),
        (1, 60, c),
        &Device::Cpu,
    )
    .unwrap();
    let off = model
        .encode_cnn_features(&f)
        .unwrap()
        .last_hidden_state
        .squeeze(0)
        .unwrap();
    assert!(max_abs(&off, &w.last_hidden_state) <= 1e-5);
}

/// The stream's CNN frames of `audio` pushed in 0.1 s blocks, 10 s statistics span.
fn streamed_cnn(model: &Wav2Vec2Model, audio: &[f32], floor: Option<StatsFloor>) -> Vec<f32> {
    let cfg = StreamConfig {
        window: 1,
        hop: 1,
        rate: FrameRate::Cnn,
        stats_span_s: Some(10.0),
        normalize_input: true,
        floor,
    };
    let mut st = Wav2Vec2Stream::new(model, cfg).unwrap();
    audio
        .chunks(1600)
        .flat_map(|b| st.push_features(model, b).unwrap().cnn)
        .collect()
}

#[test]
fn floors_keep_a_noise_floor_as_far_under_speech_as_offline() {
    // The default encoder: group norm, trained weights.
    let model = Wav2Vec2Model::from_pretrained_dir(
        std::path::Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default/wav2vec2"),
    )
    .unwrap();
    let speech = espeak_raw(TEXT, "floor");
    // Speech at −23 dBFS RMS over 3 s of noise before it and 25 s after, all at −60 dBFS.
    let rms = (speech.iter().map(|v| (v * v) as f64).sum::<f64>() / speech.len() as f64).sqrt();
    let g = (10f64.powf(-23.0 / 20.0) / rms) as f32;
    let (lead, tail) = (3 * 16_000, 25 * 16_000);
    let floor = 10f32.powf(-60.0 / 20.0);
    let mut audio: Vec<f32> = pink_noise(lead + speech.len() + tail, 1)
        .iter()
        .map(|v| v * floor)
        .collect();
    for (a, s) in audio[lead..].iter_mut().zip(&speech) {
        *a += s * g;
    }
    let (offline, frames) = model
        .cnn_features_slice(&normalize_audio(&audio).unwrap())
        .unwrap();
    // The speech's own reference: the utterance offline, its lead and half a second after it
    // (a long noise tail dilutes the whole clip's statistics).
    let utterance = &audio[..lead + speech.len() + 8000];
    let (spoken, _) = model
        .cnn_features_slice(&normalize_audio(utterance).unwrap())
        .unwrap();
    let c = model.cnn_dim();
    let floored = streamed_cnn(&model, &audio, Some(StatsFloor::default()));
    let plain = streamed_cnn(&model, &audio, None);
    assert_eq!((floored.len(), plain.len()), (frames * c, frames * c));
    // Median per-frame relative distance to a reference over a span of seconds (50 Hz).
    let err = |x: &[f32], reference: &[f32], from_s: f64, to_s: f64| {
        let (a, b) = ((from_s * 50.0) as usize * c, (to_s * 50.0) as usize * c);
        median(
            row_stats(&x[a..b], &reference[a..b], c)
                .iter()
                .map(|r| r.0)
                .collect(),
        )
    };
    let end = 3.0 + speech.len() as f64 / 16_000.0;
    let spans = [
        ("before", 0.5, 3.0, &offline),
        ("speech", 3.0, end, &spoken),
        ("late tail", end + 12.0, end + 25.0, &offline),
    ];
    let mut e = Vec::new();
    for (name, a, b, reference) in spans {
        let (f, p) = (err(&floored, reference, a, b), err(&plain, reference, a, b));
        println!("{name}: distance to offline, floored {f:.3}, plain {p:.3}");
        e.push((f, p));
    }
    // Without floors the noise is normalised up to speech level; with them it stays close to
    // what offline makes of it.
    assert!(e[0].0 < 0.5 * e[0].1, "before speech: {:?}", e[0]);
    assert!(e[2].0 < 0.5 * e[2].1, "long after speech: {:?}", e[2]);
    // The speech itself is as close to offline as without floors.
    assert!(e[1].0 <= e[1].1 + 0.02, "speech: {:?}", e[1]);
}

fn row_stats(a: &[f32], b: &[f32], c: usize) -> Vec<(f32, f32)> {
    a.chunks(c)
        .zip(b.chunks(c))
        .map(|(x, y)| {
            let (mut d, mut n, mut dot, mut nx) = (0f64, 0f64, 0f64, 0f64);
            for (p, q) in x.iter().zip(y) {
                d += ((p - q) as f64).powi(2);
                n += (*q as f64).powi(2);
                dot += (*p as f64) * (*q as f64);
                nx += (*p as f64).powi(2);
            }
            ((d / n).sqrt() as f32, (dot / (n * nx).sqrt()) as f32)
        })
        .collect()
}

fn median(mut v: Vec<f32>) -> f32 {
    if v.is_empty() {
        return f32::NAN;
    }
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Prints the numbers for the report: run with
/// `cargo test --release -p facecast-model --test wav2vec2_stream -- --ignored --nocapture`.
#[test]
#[ignore = "measurement for the report (about a minute in release)"]
fn window_edge_error_report() {
    let model = base_model(11);
    let text = format!("{TEXT} {TEXT} {TEXT}");
    let audio = espeak(&text, "report");
    let secs = audio.len() as f32 / 16000.0;
    let c = model.cnn_dim();
    let h = model.config().hidden_size;
    let (cnn, l) = model.cnn_features_slice(&audio).unwrap();
    let frames = resample_fixed_positions(&cnn, l, c, 320, 30);
    let f = frames.len() / c;
    println!("clip {secs:.1} s, {l} CNN frames, {f} video frames");

    println!("\nGroupNorm statistics span vs whole-clip offline CNN features (rel. error, median per frame):");
    for span in [Some(1.0), Some(2.0), Some(5.0), Some(10.0), None] {
        let cfg = StreamConfig {
            window: 60,
            hop: 1_000_000,
            rate: FrameRate::Cnn,
            stats_span_s: span,
            normalize_input: false,
            floor: None,
        };
        let mut st = Wav2Vec2Stream::new(&model, cfg).unwrap();
        let mut got = Vec::new();
        for ch in audio.chunks(4000) {
            got.extend(st.push(&model, ch).unwrap().cnn);
        }
        let e: Vec<f32> = row_stats(&got, &cnn, c).into_iter().map(|x| x.0).collect();
        let tail = median(e[e.len() / 2..].to_vec());
        println!(
            "  span {span:?} s: all frames {:.2e}, second half {:.2e}",
            median(e),
            tail
        );
    }

    let full = Tensor::from_vec(frames.clone(), (1, f, c), &Device::Cpu).unwrap();
    let off = model
        .encode_cnn_features(&full)
        .unwrap()
        .last_hidden_state
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    println!(
        "\nTransformer window-edge error at 30 fps (offline = whole clip, {f} frames), hop 0.5 s:"
    );
    println!("median rel. error (cosine) by distance d (frames) to the nearest window edge");
    let buckets = [(0, 5), (5, 15), (15, 25), (25, 50), (50, 100), (100, 1000)];
    print!("| window |");
    for (a, b) in buckets {
        print!(" d {a}-{} |", b - 1);
    }
    println!();
    for w_s in [1usize, 2, 4, 8] {
        let w = 30 * w_s;
        let mut per: Vec<Vec<(f32, f32)>> = vec![Vec::new(); buckets.len()];
        let mut end = w;
        while end <= f {
            let s = end - w;
            let win =
                Tensor::from_vec(frames[s * c..end * c].to_vec(), (1, w, c), &Device::Cpu).unwrap();
            let o = model
                .encode_cnn_features(&win)
                .unwrap()
                .last_hidden_state
                .flatten_all()
                .unwrap()
                .to_vec1::<f32>()
                .unwrap();
            for (j, st) in row_stats(&o, &off[s * h..end * h], h)
                .into_iter()
                .enumerate()
            {
                let d = j.min(w - 1 - j);
                if let Some(bi) = buckets.iter().position(|(a, b)| d >= *a && d < *b) {
                    per[bi].push(st);
                }
            }
            end += 15;
        }
        print!("| {w_s} s |");
        for p in per {
            if p.is_empty() {
                print!(" – |");
            } else {
                let e = median(p.iter().map(|x| x.0).collect());
                let cs = median(p.iter().map(|x| x.1).collect());
                print!(" {e:.3} ({cs:.3}) |");
            }
        }
        println!();
    }
}

/// The opt-in bfloat16 encoder (AMX tiles) on a base-size model and real speech: CNN features
/// and every hidden state within 3 % (relative RMS) of f32, and the error does not grow through
/// the twelve layers.
#[test]
fn bf16_encoder_stays_close_to_f32() {
    let f32_model = base_model(11);
    let mut bf16_model = base_model(11);
    if !bf16_model.use_bf16() {
        eprintln!("AMX-BF16 not available on this CPU: bf16 encoder not exercised");
        return;
    }
    let audio = espeak("Bilabial closures: bob, pam, mop.", "bf16");
    let x = Tensor::from_vec(audio.clone(), (1, audio.len()), &Device::Cpu).unwrap();
    let a = f32_model.forward(&x).unwrap();
    let b = bf16_model.forward(&x).unwrap();
    let rms = |t: &Tensor| {
        t.sqr()
            .unwrap()
            .mean_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap()
            .sqrt()
    };
    let mut report = vec![];
    for (i, (ha, hb)) in a.hidden_states.iter().zip(&b.hidden_states).enumerate() {
        let rel = rms(&(ha - hb).unwrap()) / rms(ha);
        report.push(format!("{i}: {rel:.2e}"));
        assert!(rel < 3e-2, "hidden state {i}: relative RMS error {rel:.2e}");
        assert!(rel > 0.0, "hidden state {i} unchanged: bf16 not in use");
    }
    let rel_of = |x: &Tensor, y: &Tensor| rms(&(x - y).unwrap()) / rms(x);
    let first = rel_of(&a.hidden_states[0], &b.hidden_states[0]);
    let last = rel_of(&a.last_hidden_state, &b.last_hidden_state);
    let cnn = rel_of(&a.extract_features, &b.extract_features);
    eprintln!(
        "bf16 vs f32 relative RMS: CNN {cnn:.2e}; per hidden state {}; last {last:.2e}",
        report.join(", ")
    );
    assert!(cnn < 3e-2, "CNN features: {cnn:.2e}");
    // Post-LN layers renormalise: twelve layers must not multiply the first one's error.
    assert!(
        last < 2.0 * first,
        "error grew through the layers: {first:.2e} → {last:.2e}"
    );
}
