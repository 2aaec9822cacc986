//! The differentiable Wav2Vec2 and the encoder pre-training: parity with the inference model
//! and the HF fixtures, gradient flow, save/load round trip, determinism, frame labels.

#[path = "../../model/tests/common/mod.rs"]
mod common;
use common::{data, load, max_abs};

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facecast_model::models::wav2vec2::{Wav2Vec2Config, Wav2Vec2Model};
use facecast_train::encoder::{
    bilabial_runs, frame_accuracy, frame_labels, hf_config_json, interpolated_labels, measure,
    sample_batch, small_config, video_frames, EncoderTrainer, OptimOptions, PhonemeCorpus,
    Utterance, PHONEMES,
};
use facecast_train::encoder_augment::EncoderAugment;
use facecast_train::wav2vec2_grad::Wav2Vec2Grad;
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const TOL: f32 = 1e-4;

fn check(name: &str, got: &Tensor, want: &Tensor) {
    let d = max_abs(got, want);
    println!("{name}: max abs diff {d:.3e}");
    assert!(d <= TOL, "{name}: max abs diff {d} > {TOL}");
}

/// Every stage of the candle-ops forward against the f32-kernel inference model (and,
/// where given, the PyTorch fixture).
fn compare(
    grad: &Wav2Vec2Grad,
    inf: &Wav2Vec2Model,
    audio: &Tensor,
    fixture: Option<&HashMap<String, Tensor>>,
) {
    let g = grad.forward(audio).unwrap();
    let r = inf.forward(audio).unwrap();
    check("cnn_features", &g.cnn_features, &r.cnn_features);
    check("extract_features", &g.extract_features, &r.extract_features);
    check("projected", &g.projected, &r.projected);
    assert_eq!(g.hidden_states.len(), r.hidden_states.len());
    for (i, (a, b)) in g.hidden_states.iter().zip(&r.hidden_states).enumerate() {
        check(&format!("hidden_states.{i}"), a, b);
    }
    check(
        "last_hidden_state",
        &g.last_hidden_state,
        &r.last_hidden_state,
    );
    if let Some(io) = fixture {
        check(
            "fixture extract_features",
            &g.extract_features,
            &io["extract_features"],
        );
        for i in 0..g.hidden_states.len() {
            check(
                &format!("fixture hidden_states.{i}"),
                &g.hidden_states[i],
                &io[&format!("hidden_states.{i}")],
            );
        }
        check(
            "fixture last_hidden_state",
            &g.last_hidden_state,
            &io["last_hidden_state"],
        );
    }
}

#[test]
fn grad_forward_matches_inference_and_hf_on_tiny_group() {
    let dir = data("wav2vec2/tiny_group");
    let cfg = Wav2Vec2Config::from_hf_json(dir.join("config.json")).unwrap();
    let grad = Wav2Vec2Grad::from_tensors(&load("wav2vec2/tiny_group/model.safetensors"), "", &cfg)
        .unwrap();
    let inf = Wav2Vec2Model::from_pretrained_dir(&dir).unwrap();
    let io = load("wav2vec2/tiny_group/fixture_io.safetensors");
    compare(&grad, &inf, &io["input_values"], Some(&io));
}

#[test]
fn grad_forward_matches_inference_on_face_audio_encoder_legacy_keys() {
    let cfg = Wav2Vec2Config::from_hf_json(data("face/w2v_tiny_config.json")).unwrap();
    let w = load("face/m1.weights.safetensors");
    let grad = Wav2Vec2Grad::from_tensors(&w, "audio_encoder", &cfg).unwrap();
    let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
    let inf = Wav2Vec2Model::load(vb.pp("audio_encoder"), &cfg).unwrap();
    let inputs = load("face/inputs.safetensors");
    let audio = &inputs["audio"];
    let audio = if audio.rank() == 1 {
        audio.unsqueeze(0).unwrap()
    } else {
        audio.clone()
    };
    compare(&grad, &inf, &audio, None);
}

#[test]
fn grad_3diface_order_matches_inference_and_pytorch_fixture() {
    let cfg = Wav2Vec2Config::from_hf_json(data("face/w2v_tiny_config.json")).unwrap();
    for tag in ["m1", "m12"] {
        let w = load(&format!("face/{tag}.weights.safetensors"));
        let grad = Wav2Vec2Grad::from_tensors(&w, "audio_encoder", &cfg).unwrap();
        let vb = VarBuilder::from_tensors(w, DType::F32, &Device::Cpu);
        let inf = Wav2Vec2Model::load(vb.pp("audio_encoder"), &cfg).unwrap();
        let audio = load("face/inputs.safetensors")["audio"].clone();
        let io = load(&format!("face/{tag}.io.safetensors"));
        let f = io["w2v.interpolated"].dims()[1];
        let g = grad.forward_3diface(&audio, f).unwrap();
        let r = inf.forward_3diface(&audio, f).unwrap();
        check(
            "interpolated",
            &g.cnn_features,
            r.interpolated.as_ref().unwrap(),
        );
        check(
            "fixture interpolated",
            &g.cnn_features,
            &io["w2v.interpolated"],
        );
        check("fixture projected", &g.projected, &io["w2v.projected"]);
        for i in 0..g.hidden_states.len() {
            check(
                &format!("hidden_states.{i}"),
                &g.hidden_states[i],
                &r.hidden_states[i],
            );
            check(
                &format!("fixture hidden_states.{i}"),
                &g.hidden_states[i],
                &io[&format!("w2v.hidden_states.{i}")],
            );
        }
        check(
            "last_hidden_state",
            &g.last_hidden_state,
            &io["w2v.last_hidden_state"],
        );
    }
}

fn tiny_cfg() -> Wav2Vec2Config {
    Wav2Vec2Config {
        hidden_size: 16,
        num_hidden_layers: 2,
        num_attention_heads: 2,
        intermediate_size: 32,
        conv_dim: vec![8, 8],
        conv_kernel: vec![10, 3],
        conv_stride: vec![5, 2],
        num_feat_extract_layers: Some(2),
        num_conv_pos_embeddings: 8,
        num_conv_pos_embedding_groups: 2,
        ..Wav2Vec2Config::base()
    }
}

/// A fixed batch: two tones with labels that depend on which tone is on.
fn fixed_batch(cfg: &Wav2Vec2Config) -> (Tensor, Tensor) {
    let n = 1610;
    let t = cfg.num_frames(n);
    let mut audio = Vec::new();
    let mut labels = Vec::new();
    for b in 0..2 {
        for i in 0..n {
            let f = if (i / 400 + b) % 2 == 0 { 0.05 } else { 0.31 };
            audio.push((i as f32 * f).sin() + 0.1 * ((i * 7919 % 101) as f32 / 101.0 - 0.5));
        }
        for j in 0..t {
            labels.push((((j * 10 + 10) / 400 + b) % 2) as u32 * 7);
        }
    }
    (
        Tensor::from_vec(audio, (2, n), &Device::Cpu).unwrap(),
        Tensor::from_vec(labels, (2, t), &Device::Cpu).unwrap(),
    )
}

fn opts() -> OptimOptions {
    OptimOptions {
        lr: 3e-3,
        warmup_steps: 1,
        total_steps: 100,
        ..OptimOptions::default()
    }
}

#[test]
fn gradients_reach_every_parameter_and_steps_lower_the_loss() {
    let cfg = tiny_cfg();
    let (a, l) = fixed_batch(&cfg);
    let mut tr = EncoderTrainer::new(&cfg, opts(), 3).unwrap();
    let loss = tr.loss(&a, &l, None).unwrap();
    let grads = loss.backward().unwrap();
    for (name, v) in tr.model.named_vars() {
        let g = grads
            .get(v.as_tensor())
            .unwrap_or_else(|| panic!("no gradient for {name}"));
        let n = g
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap();
        assert!(n.is_finite() && n > 0.0, "{name}: gradient norm² {n}");
    }
    let (l0, _) = tr.step(&a, &l, None).unwrap();
    let l1 = tr.loss(&a, &l, None).unwrap().to_scalar::<f32>().unwrap();
    println!("loss before {l0:.5}, after one step {l1:.5}");
    assert!(l1 < l0, "one step did not lower the loss: {l0} -> {l1}");
    let mut last = l1;
    for _ in 0..20 {
        last = tr.step(&a, &l, None).unwrap().0;
    }
    println!("after 21 steps {last:.5}");
    // The 3DiFACE order (interpolated frames) trains too.
    let f = 100;
    let lv: Vec<u32> = (0..2 * f)
        .map(|i| ((i % f) * 160 / 400 + i / f) as u32 % 2 * 7)
        .collect();
    let lv = Tensor::from_vec(lv, (2, f), &Device::Cpu).unwrap();
    let v0 = tr
        .loss(&a, &lv, Some(f))
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    tr.step(&a, &lv, Some(f)).unwrap();
    let v1 = tr
        .loss(&a, &lv, Some(f))
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    println!("3DiFACE order: loss {v0:.5} -> {v1:.5}");
    assert!(
        v1 < v0,
        "3DiFACE-order step did not lower the loss: {v0} -> {v1}"
    );
    assert!(last < 0.6 * l0, "loss {l0} -> {last} after 21 steps");
}

/// A tiny encoder trained `steps` steps on the fixed batch, saved as train-encoder saves
/// it (config.json, model.safetensors with the head) in a fresh temporary folder.
fn saved_encoder(name: &str, steps: usize) -> (std::path::PathBuf, EncoderTrainer) {
    let cfg = tiny_cfg();
    let (a, l) = fixed_batch(&cfg);
    let mut tr = EncoderTrainer::new(&cfg, opts(), 5).unwrap();
    for _ in 0..steps {
        tr.step(&a, &l, None).unwrap();
    }
    let dir = std::env::temp_dir().join(format!("facecast_{name}_{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    std::fs::write(
        dir.join("config.json"),
        serde_json::to_string(&hf_config_json(&cfg)).unwrap(),
    )
    .unwrap();
    tr.model
        .save(&dir.join("model.safetensors"), &tr.head_tensors())
        .unwrap();
    (dir, tr)
}

#[test]
fn saved_weights_load_into_inference_model_with_identical_outputs() {
    let cfg = tiny_cfg();
    let (a, _) = fixed_batch(&cfg);
    let (dir, tr) = saved_encoder("train_encoder", 3);
    let inf = Wav2Vec2Model::from_pretrained_dir(&dir).unwrap();
    let back = Wav2Vec2Config::from_hf_json(dir.join("config.json")).unwrap();
    assert_eq!(back.conv_dim, cfg.conv_dim);
    assert_eq!(back.hidden_size, cfg.hidden_size);
    compare(&tr.model, &inf, &a, None);
    let saved =
        candle_core::safetensors::load(dir.join("model.safetensors"), &Device::Cpu).unwrap();
    assert_eq!(saved["lm_head.weight"].dims(), &[PHONEMES.len(), 16]);
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn training_continues_from_a_saved_encoder_and_weighs_bilabials() {
    let cfg = tiny_cfg();
    let (a, l) = fixed_batch(&cfg);
    let (dir, tr) = saved_encoder("continue", 3);
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    // --init: the saved weights and phoneme head, so the same loss as the trainer that saved them.
    let mut back = EncoderTrainer::from_dir(&dir, opts(), 9).unwrap();
    let (l0, l1) = (
        tr.loss(&a, &l, None).unwrap().to_scalar::<f32>().unwrap(),
        back.loss(&a, &l, None).unwrap().to_scalar::<f32>().unwrap(),
    );
    assert!((l0 - l1).abs() < 1e-5, "{l0} vs {l1}");
    assert_eq!(
        v(&back.head_tensors()["lm_head.weight"]),
        v(&tr.head_tensors()["lm_head.weight"])
    );
    // Half the frames labelled B: the weighted loss is Σ w·nll / Σ w over the frames.
    let b = PHONEMES.iter().position(|p| *p == "B").unwrap() as u32;
    let (bt, t) = l.dims2().unwrap();
    let mixed: Vec<u32> = (0..bt * t)
        .map(|i| if i % 2 == 0 { b } else { 0 })
        .collect();
    let mixed = Tensor::from_vec(mixed, (bt, t), &Device::Cpu).unwrap();
    let (m, w, bias) = back.inference_model().unwrap();
    let h = m.forward(&a).unwrap().last_hidden_state;
    let logits = h
        .broadcast_matmul(&w.t().unwrap())
        .unwrap()
        .broadcast_add(&bias)
        .unwrap();
    let logp = v(&candle_nn::ops::log_softmax(&logits, candle_core::D::Minus1).unwrap());
    let n = PHONEMES.len();
    let nll: Vec<f64> = (0..bt * t)
        .map(|i| -(logp[i * n + if i % 2 == 0 { b as usize } else { 0 }] as f64))
        .collect();
    let want = |wb: f64| {
        let ws: Vec<f64> = (0..bt * t)
            .map(|i| if i % 2 == 0 { wb } else { 1.0 })
            .collect();
        nll.iter().zip(&ws).map(|(x, w)| x * w).sum::<f64>() / ws.iter().sum::<f64>()
    };
    for wb in [1.0, 4.0] {
        back.set_bilabial_weight(wb).unwrap();
        let got = back
            .loss(&a, &mixed, None)
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64;
        assert!(
            (got - want(wb)).abs() < 1e-4 * want(wb),
            "weight {wb}: {got} vs {}",
            want(wb)
        );
    }
    assert!(
        (want(4.0) - want(1.0)).abs() > 1e-3 * want(1.0),
        "the weight changed nothing"
    );
    // It trains, and a bad weight or a folder without the head is refused by name.
    let before = back
        .loss(&a, &mixed, None)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    for _ in 0..5 {
        back.step(&a, &mixed, None).unwrap();
    }
    let after = back
        .loss(&a, &mixed, None)
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    assert!(after < before, "{before} -> {after}");
    for bad in [0.5, f64::NAN] {
        let e = back.set_bilabial_weight(bad).unwrap_err().to_string();
        assert!(e.contains("bilabial weight"), "{e}");
    }
    tr.model
        .save(&dir.join("model.safetensors"), &HashMap::new())
        .unwrap();
    let e = EncoderTrainer::from_dir(&dir, opts(), 9)
        .err()
        .unwrap()
        .to_string();
    assert!(e.contains("lm_head.weight"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn training_is_deterministic_for_a_seed() {
    let cfg = tiny_cfg();
    let (a, l) = fixed_batch(&cfg);
    let run = |seed: u64| {
        let mut tr = EncoderTrainer::new(&cfg, opts(), seed).unwrap();
        let losses: Vec<f32> = (0..3).map(|_| tr.step(&a, &l, None).unwrap().0).collect();
        let t = tr.model.tensors("");
        (losses, t)
    };
    let (l1, t1) = run(11);
    let (l2, t2) = run(11);
    let (l3, _) = run(12);
    assert_eq!(l1, l2);
    for (k, v) in &t1 {
        assert_eq!(max_abs(v, &t2[k]), 0.0, "{k} differs between runs");
    }
    assert_ne!(l1, l3, "a different seed gave the same losses");
}

#[test]
fn frame_labels_take_the_phoneme_at_each_frame_centre() {
    let cfg = small_config();
    // Frame t's centre is at (320 t + 200) / 16000 s: 12.5 ms, 32.5 ms, 52.5 ms, ...
    let spans = [(0, 0.0, 0.03), (7, 0.03, 0.05), (27, 0.05, 0.1)];
    let labels = frame_labels(&spans, 1600, &cfg).unwrap();
    assert_eq!(labels, vec![0, 7, 27, 27]);
    // 3DiFACE order: 1600 samples -> 3 video frames at 30 fps, at CNN positions 0, 1.5, 3.
    let v = interpolated_labels(&spans, 1600, 0.0, video_frames(1600, 30.0), &cfg).unwrap();
    assert_eq!(v, vec![0, 7, 27]);
    let v = interpolated_labels(&spans, 1600, 0.02, 3, &cfg).unwrap();
    assert_eq!(v, vec![7, 27, 27]);
    let gap = [(0, 0.0, 0.02), (7, 0.04, 0.1)];
    let err = frame_labels(&gap, 1600, &cfg).unwrap_err().to_string();
    assert!(err.contains("no phoneme covers"), "{err}");
}

#[test]
fn bilabial_runs_count_each_run_once_with_one_frame_of_tolerance() {
    // Classes: 0 SIL, 1 AA, 7 B, 22 M, 27 P. Runs of P/B/M labels: frames 1-2 (P then B
    // is one run), 6, 11.
    let labels = [0, 27, 7, 1, 1, 1, 22, 1, 1, 1, 1, 27];
    // A bilabial predicted one frame after the first run, none near the second, and a
    // different bilabial class (M for P) on the last one.
    let pred = [0, 0, 0, 22, 1, 1, 1, 1, 27, 1, 1, 22];
    assert_eq!(bilabial_runs(&pred, &labels), (3, 2));
    // Two frames away is not found.
    let pred = [0, 0, 0, 1, 27, 1, 1, 1, 1, 1, 1, 1];
    assert_eq!(bilabial_runs(&pred, &labels), (3, 0));
    assert_eq!(bilabial_runs(&[], &[]), (0, 0));
}

#[test]
fn measure_reads_a_saved_encoder_and_splits_test_voice_by_voice() {
    let cfg = tiny_cfg();
    let (dir, tr) = saved_encoder("measure_encoder", 5);
    let utt = |id: &str, voice: &str, f: f32| {
        let n = 1610;
        let audio: Vec<f32> = (0..n).map(|i| (i as f32 * f).sin()).collect();
        let spans = vec![(0, 0.0, 0.03), (27, 0.03, 0.06), (1, 0.06, 0.2)];
        Utterance {
            id: id.into(),
            labels: frame_labels(&spans, n, &cfg).unwrap(),
            audio,
            spans,
            voice: voice.into(),
        }
    };
    let corpus = PhonemeCorpus {
        train: vec![utt("t", "v", 0.05)],
        validation: vec![utt("v", "v", 0.05)],
        test: vec![utt("s", "v", 0.31)],
        test_voice: vec![
            utt("b1", "voice-b", 0.05),
            utt("a1", "voice-a", 0.31),
            utt("b2", "voice-b", 0.2),
        ],
    };
    let f = measure(&dir, &corpus, None).unwrap();
    let voices: Vec<(&str, usize)> = f
        .test_voice_by_voice
        .iter()
        .map(|v| (v.voice.as_str(), v.clips))
        .collect();
    assert_eq!(voices, [("voice-a", 1), ("voice-b", 2)]);
    // The voices add up to the split: frames, correct frames, one P run per clip.
    let inf = Wav2Vec2Model::from_pretrained_dir(&dir).unwrap();
    let saved =
        candle_core::safetensors::load(dir.join("model.safetensors"), &Device::Cpu).unwrap();
    let (c, t) = frame_accuracy(
        &inf,
        &saved["lm_head.weight"],
        &saved["lm_head.bias"],
        &corpus.test_voice,
        None,
    )
    .unwrap();
    let by = &f.test_voice_by_voice;
    assert_eq!(by.iter().map(|v| v.frames).sum::<usize>(), t);
    let correct: f64 = by.iter().map(|v| v.accuracy * v.frames as f64).sum();
    assert!((correct - c as f64).abs() < 1e-6, "{correct} vs {c}");
    assert!((f.test_voice_accuracy - c as f64 / t as f64).abs() < 1e-12);
    assert_eq!(
        by.iter().map(|v| v.bilabial_runs).collect::<Vec<_>>(),
        [1, 2]
    );
    assert!(f.video_fps.is_none() && f.test_voice_accuracy_video.is_none());
    // A folder without the head is refused by name.
    tr.model
        .save(&dir.join("model.safetensors"), &HashMap::new())
        .unwrap();
    let err = measure(&dir, &corpus, None).unwrap_err().to_string();
    assert!(err.contains("lm_head"), "{err}");
    std::fs::remove_dir_all(&dir).unwrap();
}

#[test]
fn time_masks_change_the_training_and_stay_deterministic() {
    let cfg = tiny_cfg();
    let (a, l) = fixed_batch(&cfg);
    let losses = |mask: f64| {
        let mut tr = EncoderTrainer::new(&cfg, opts(), 5).unwrap();
        tr.set_augment(EncoderAugment {
            time_mask_prob: mask,
            time_mask_len: 4,
            ..Default::default()
        })
        .unwrap();
        (0..3)
            .map(|_| tr.step(&a, &l, None).unwrap().0)
            .collect::<Vec<f32>>()
    };
    let (plain, masked) = (losses(0.0), losses(0.3));
    // The first loss is before any step: masked frames already change it.
    assert_ne!(plain[0], masked[0]);
    assert_eq!(masked, losses(0.3), "same seed, same masks");
    // The evaluation loss is never masked.
    let tr = EncoderTrainer::new(&cfg, opts(), 5).unwrap();
    assert_eq!(
        tr.loss(&a, &l, None).unwrap().to_scalar::<f32>().unwrap(),
        plain[0]
    );
    let mut tr = EncoderTrainer::new(&cfg, opts(), 5).unwrap();
    let bad = EncoderAugment {
        time_mask_prob: -0.1,
        ..Default::default()
    };
    assert!(tr.set_augment(bad).is_err());
}

#[test]
fn the_equaliser_changes_the_audio_of_the_same_crops() {
    let cfg = tiny_cfg();
    let n = 4000;
    let spans = vec![(0, 0.0, 0.1), (27, 0.1, 0.3)];
    let u = Utterance {
        id: "u".into(),
        audio: (0..n)
            .map(|i| ((i * 7919 % 113) as f32 / 113.0) - 0.5)
            .collect(),
        labels: frame_labels(&spans, n, &cfg).unwrap(),
        spans,
        voice: String::new(),
    };
    let batch = |eq: f64| {
        let mut rng = ChaCha8Rng::seed_from_u64(1);
        let mut eq_rng = ChaCha8Rng::seed_from_u64(2);
        let e = (eq > 0.0).then_some((eq, &mut eq_rng));
        let (a, l, _) = sample_batch(&[&u], &cfg, 4, 20, None, &mut rng, e).unwrap();
        (
            a.flatten_all().unwrap().to_vec1::<f32>().unwrap(),
            l.flatten_all().unwrap().to_vec1::<u32>().unwrap(),
        )
    };
    let (a0, l0) = batch(0.0);
    let (a1, l1) = batch(1.0);
    assert_eq!(
        l0, l1,
        "the equaliser must not change which crops are drawn"
    );
    assert!(a0.iter().zip(&a1).any(|(x, y)| (x - y).abs() > 1e-3));
    assert!(a1.iter().all(|x| x.is_finite()));
}

#[test]
fn unsupported_configs_are_refused_with_a_reason() {
    let cfg = Wav2Vec2Config {
        do_stable_layer_norm: true,
        ..tiny_cfg()
    };
    let err = Wav2Vec2Grad::new_random(&cfg, 0).err().unwrap().to_string();
    assert!(err.contains("do_stable_layer_norm"), "{err}");
    let w = load("wav2vec2/tiny_group/model.safetensors");
    let err = Wav2Vec2Grad::from_tensors(&w, "", &tiny_cfg())
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("shape") || err.contains("conv"), "{err}");
}
