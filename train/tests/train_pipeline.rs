//! Training on a tiny dataset written by the tests (3 clips: speech-like tones whose envelope
//! drives jawOpen, and a nodding head): the dataset reader, gradients, overfitting a fixed
//! batch, determinism, checkpoint/resume, AdamW, the model folder and personalisation.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use candle_core::{Device, Tensor, Var};
use candle_nn::{Optimizer, ParamsAdamW};
use facecast_engine::audio::write_wav_mono;
use facecast_model::diffusion::{NoiseSchedule, Sampling, Schedule};
use facecast_model::models::face_unet::FaceUnet;
use facecast_model::synth::render::{render, RenderOptions};
use facecast_model::synth::{Holistic, SynthOptions};
use facecast_protocol::{
    Frame, Group, GroupKind, Layout, LipChannels, Recording, RecordingHeader, CLOSED_LIP_GAP,
};
use facecast_train::checkpoint::{load_tensors, AdamW, ParamSet};
use facecast_train::dataset::{channels_of, frames_for_samples, Dataset, Split};
use facecast_train::diffusion_train::{
    face_config, face_loss, finetune, head_config, head_loss, tempering, train, train_batch,
    train_model, validation_batches, Encoder, FinetuneConfig, Part, Prepared, RunPaths,
    TrainConfig, FINETUNE_PREFIXES,
};

fn tmp(name: &str) -> PathBuf {
    let p = std::env::temp_dir().join(format!("facecast-train-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&p);
    std::fs::create_dir_all(&p).unwrap();
    p
}

fn layout() -> Layout {
    Layout::new(vec![Group::Neck, Group::Jaw, Group::Arkit]).unwrap()
}

/// Writes one clip: `seconds` of a 200 Hz tone with a syllable-rate envelope; jawOpen follows the
/// envelope, the neck pitch nods slowly.
fn write_clip(dir: &Path, id: &str, seconds: f64, phase: f64, frames_delta: isize) -> usize {
    let n = (seconds * 16000.0) as usize;
    let env = |t: f64| (0.5 + 0.5 * (t * 2.0 * std::f64::consts::PI * 3.0 + phase).sin()).powi(2);
    let audio: Vec<f32> = (0..n)
        .map(|i| {
            let t = i as f64 / 16000.0;
            (0.3 * env(t) * (t * 2.0 * std::f64::consts::PI * 200.0).sin()) as f32
        })
        .collect();
    write_wav_mono(&dir.join(format!("clips/{id}.wav")), &audio, 16000).unwrap();
    let lay = Arc::new(layout());
    let mut h = RecordingHeader::new(layout(), 30.0);
    h.sample_rate = Some(16000);
    let mut rec = Recording::new(h).unwrap();
    let frames = (frames_for_samples(n) as isize + frames_delta) as usize;
    // Neck (3), jaw (3), then the ARKit shapes, where mouthClose follows jawOpen.
    let jaw_open = 3 + 3 + facecast_protocol::arkit_index("jawOpen").unwrap();
    for k in 0..frames {
        let t = k as f64 / 30.0;
        let mut v = vec![0f32; 58];
        v[0] = (0.1 * (t * 2.0 + phase).sin()) as f32;
        v[1] = (0.05 * (t * 1.3).cos()) as f32;
        let o = env(t) as f32 * 0.6;
        v[3] = 0.3 * o;
        v[jaw_open] = o;
        v[jaw_open + 1] = 0.2 * (1.0 - o); // mouthClose: the lips close where the jaw is nearly shut
        rec.push(Frame::new(lay.clone(), k as u64, t, v).unwrap())
            .unwrap();
    }
    rec.save(&dir.join(format!("clips/{id}.motion.json")))
        .unwrap();
    frames
}

/// A dataset folder with 2 train clips (styles 0 and 1), 1 validation clip and a test clip.
fn tiny_dataset(name: &str) -> PathBuf {
    let dir = tmp(name);
    std::fs::create_dir_all(dir.join("clips")).unwrap();
    let clips = [
        ("a-train", "train", 0, 3.0, 0.0),
        ("b-train", "train", 1, 2.5, 1.0),
        ("c-val", "validation", 0, 2.2, 2.0),
        ("d-test", "test", 1, 2.1, 3.0),
    ];
    let mut entries = Vec::new();
    for (id, split, style, secs, ph) in clips {
        let frames = write_clip(&dir, id, secs, ph, 0);
        entries.push(serde_json::json!({
            "id": id, "split": split, "style": style, "frames": frames,
            "audio": format!("clips/{id}.wav"), "motion": format!("clips/{id}.motion.json"),
        }));
    }
    std::fs::write(
        dir.join("clips/a-train.phonemes.json"),
        r#"{"format":"facecast-phonemes","version":1,"phonemes":[{"phoneme":"SIL","start":0.0,"end":0.5},{"phoneme":"P","start":0.5,"end":3.0}]}"#,
    )
    .unwrap();
    entries[0]["phonemes"] = "clips/a-train.phonemes.json".into();
    let manifest = serde_json::json!({
        "format": "facecast-dataset", "version": 1, "sample_rate": 16000, "fps": 30.0,
        "layout": layout(), "styles": [{"id": 0}, {"id": 1}],
        "splits": {"train": 2, "validation": 1, "test": 1}, "clips": entries,
    });
    std::fs::write(
        dir.join("manifest.json"),
        serde_json::to_string_pretty(&manifest).unwrap(),
    )
    .unwrap();
    dir
}

fn tiny_cfg() -> TrainConfig {
    TrainConfig {
        seed: 7,
        face_steps: 6,
        head_steps: 4,
        batch: 4,
        lr: 1e-3,
        diffusion_steps: 50,
        ch: 16,
        window: 30,
        head_window: 60,
        checkpoint_every: 3,
        val_every: 3,
        ..TrainConfig::default()
    }
}

fn quiet() -> impl FnMut(&str) {
    |_: &str| {}
}

fn snapshot(p: &ParamSet) -> HashMap<String, Vec<f32>> {
    p.snapshot()
        .unwrap()
        .into_iter()
        .map(|(k, t)| (k, t.flatten_all().unwrap().to_vec1::<f32>().unwrap()))
        .collect()
}

#[test]
fn dataset_reader_reads_splits_audio_motion_and_groups() {
    let dir = tiny_dataset("reader");
    let ds = Dataset::open(&dir).unwrap();
    assert_eq!(ds.num_styles, 2);
    assert_eq!(ds.split(Split::Train, true).len(), 2);
    assert_eq!(ds.split(Split::Validation, true).len(), 1);
    assert_eq!(ds.split(Split::Test, true).len(), 1);
    let face = channels_of(&ds.layout, &[GroupKind::Jaw, GroupKind::Arkit]).unwrap();
    assert_eq!(face, (3..58).collect::<Vec<_>>());
    let c = ds.split(Split::Train, false)[0];
    let d = ds.load(c).unwrap();
    assert_eq!(d.audio.len(), 48000);
    assert_eq!(d.frames, frames_for_samples(48000));
    assert_eq!(d.motion.len(), d.frames * 58);
    // The jaw rotation (channel 3) is 0.3 × jawOpen (neck 3, jaw 3, ARKit index 17).
    assert!((d.motion[3] - 0.3 * d.motion[3 + 3 + 17]).abs() < 1e-6);
    let ph = ds.phonemes(c).unwrap().unwrap();
    assert_eq!(ph[1].phoneme, "P");
    assert!(ds
        .phonemes(ds.split(Split::Train, false)[1])
        .unwrap()
        .is_none());
    // A layout without the group asked for names it.
    let e = channels_of(&Layout::arkit(), &[GroupKind::Neck]).unwrap_err();
    assert!(e.to_string().contains("neck"), "{e}");

    // A motion file one frame short is refused with both counts named.
    let bad = tiny_dataset("reader-bad");
    write_clip(&bad, "a-train", 3.0, 0.0, -1);
    let ds = Dataset::open(&bad).unwrap();
    let e = ds
        .load(ds.split(Split::Train, false)[0])
        .unwrap_err()
        .to_string();
    assert!(e.contains("motion frames") && e.contains("expected"), "{e}");
    std::fs::write(bad.join("manifest.json"), "{\"format\":\"x\"}").unwrap();
    let e = Dataset::open(&bad).unwrap_err().to_string();
    assert!(e.contains("manifest"), "{e}");

    // The real-voice test speaker never reaches training: neither the face and head trainer's
    // reader nor the encoder's corpus loader opens a manifest with one of her clips, by voice or
    // by the recordings' folder, whatever the split.
    let test_only = tiny_dataset("reader-test-only");
    let path = test_only.join("manifest.json");
    let good: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    for (field, value) in [
        ("voice", "asterisk:en_US_f_Allison"),
        ("audio", "/usr/share/asterisk/sounds/es_MX_f_Allison/x.wav"),
    ] {
        let mut m = good.clone();
        m["clips"][3][field] = value.into();
        std::fs::write(&path, m.to_string()).unwrap();
        let e = Dataset::open(&test_only).unwrap_err().to_string();
        assert!(
            e.contains("d-test") && e.contains("Allison") && e.contains("testing only"),
            "{e}"
        );
        let e = facecast_train::encoder::load_corpus(
            &test_only,
            &facecast_model::models::wav2vec2::Wav2Vec2Config::base(),
            None,
        )
        .err()
        .expect("the encoder's loader refuses it")
        .to_string();
        assert!(e.contains("testing only"), "{e}");
    }
}

fn prepared(name: &str, cfg: &TrainConfig) -> (Prepared, Encoder) {
    let dir = tiny_dataset(name);
    let ds = Dataset::open(&dir).unwrap();
    let enc = Encoder::random(3).unwrap();
    let prep = Prepared::load(&ds, &enc, cfg, &mut quiet()).unwrap();
    (prep, enc)
}

#[test]
fn face_gradients_match_finite_differences() {
    let cfg = TrainConfig {
        cond_drop: 0.0,
        ..tiny_cfg()
    };
    let (prep, _) = prepared("grad", &cfg);
    let fcfg = face_config(&prep, &cfg);
    let dev = Device::Cpu;
    let params = ParamSet::init_face(&fcfg, cfg.diffusion_steps, 1, &dev).unwrap();
    let sched = Schedule::new(NoiseSchedule::Cosine, cfg.diffusion_steps).unwrap();
    let batch = train_batch(&prep, &cfg, Part::Face, 0, None, &dev).unwrap();
    assert_eq!(batch.x0.dims(), &[4, 30, 55]);
    let loss_of = |p: &ParamSet| {
        let m = FaceUnet::load(&fcfg, &p.weights(), &dev).unwrap();
        face_loss(&m, &sched, &batch, cfg.vel_weight).unwrap()
    };
    // PyTorch's default init shrinks activations layer by layer, which leaves the first layers'
    // gradients below what f32 finite differences resolve: check at doubled weights.
    let doubled: HashMap<String, Tensor> = params
        .snapshot()
        .unwrap()
        .into_iter()
        .map(|(k, t)| (k, (t * 2.0).unwrap()))
        .collect();
    params.assign(&doubled).unwrap();
    let grads = loss_of(&params).total.backward().unwrap();
    // The training path (unfolded convolutions, taken under autograd) computes what inference
    // (conv1d on plain tensors) computes.
    let detached: HashMap<String, Tensor> = params.snapshot().unwrap();
    let m = FaceUnet::load(
        &fcfg,
        &facecast_model::models::unet_blocks::WeightMap::new(detached),
        &dev,
    )
    .unwrap();
    let inf = face_loss(&m, &sched, &batch, cfg.vel_weight)
        .unwrap()
        .value()
        .unwrap();
    let tr = loss_of(&params).value().unwrap();
    assert!(
        (inf - tr).abs() <= 1e-5 * tr.abs().max(1.0),
        "inference {inf} vs training {tr}"
    );
    // Tensors before and inside the U-Net: their gradients flow through convolutions of every
    // batch item, the infusion concatenations, the transposed conv and the timestep MLP.
    // Each is checked as the directional derivative along its own gradient, d = |g|².
    for name in [
        "encoder.in_embed.0.weight",
        "encoder.in_infuse.0.weight",
        "encoder.mle_layers.0.mle_layer.0.weight",
        "decoder.mle_layers.0.mle_layer.0.weight",
        "decoder.infusion_layers.0.0.weight",
        "encoder.embed_timestep.time_embed.0.weight",
        "audio_feature_map.weight",
    ] {
        let var = params.var(name).unwrap();
        let g = grads.get(var).unwrap().clone();
        let g2: f64 = g
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
            .to_scalar::<f32>()
            .unwrap() as f64;
        let norm = g2.sqrt();
        assert!(
            norm > 1e-4,
            "{name}: gradient norm {norm} too small to check"
        );
        let orig = var.as_tensor().copy().unwrap();
        let eps = 1e-2 / norm;
        let at = |d: f64| {
            var.set(&(&orig + (&g * d).unwrap()).unwrap()).unwrap();
            loss_of(&params).value().unwrap() as f64
        };
        let fd = (at(eps) - at(-eps)) / (2.0 * eps);
        var.set(&orig).unwrap();
        let rel = (fd - g2).abs() / g2;
        assert!(
            rel < 0.05,
            "{name}: autograd |g|² {g2}, finite difference {fd}"
        );
    }
}

#[test]
fn window_min_draws_each_steps_face_window_from_the_range() {
    let cfg = TrainConfig {
        window_min: 8,
        ..tiny_cfg()
    };
    let (prep, _) = prepared("window-min", &cfg);
    let dev = Device::Cpu;
    let lens: Vec<usize> = (0..40)
        .map(|step| {
            let b = train_batch(&prep, &cfg, Part::Face, step, None, &dev).unwrap();
            let (n, w, c) = b.x0.dims3().unwrap();
            assert_eq!((n, c), (4, 55));
            assert_eq!(b.hidden.dim(1).unwrap(), w, "audio as long as the motion");
            w
        })
        .collect();
    // Multiples of the face's 2 (two levels) from 8 to 30, and more than a few of them.
    assert!(
        lens.iter().all(|&w| (8..=30).contains(&w) && w % 2 == 0),
        "{lens:?}"
    );
    let distinct: std::collections::BTreeSet<_> = lens.iter().collect();
    assert!(distinct.len() >= 6, "{lens:?}");
    assert!(lens.contains(&8) || lens.contains(&30), "{lens:?}");
    // The same step draws the same window; the head keeps its own.
    let again = train_batch(&prep, &cfg, Part::Face, 3, None, &dev).unwrap();
    assert_eq!(again.x0.dim(1).unwrap(), lens[3]);
    let head = train_batch(&prep, &cfg, Part::Head, 3, None, &dev).unwrap();
    assert_eq!(head.x0.dim(1).unwrap(), 60);
    // Bad ranges are refused with both lengths named.
    for bad in [1, 7, 32] {
        let e = TrainConfig {
            window_min: bad,
            ..tiny_cfg()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains(&format!("{bad}")) && e.contains("30"), "{e}");
    }
}

/// The head's streaming-shaped training: windows drawn from `head_window_min..=head_window` and,
/// with `head_prefix_share`, in-painting masks that are a known prefix before a noisy rest.
#[test]
fn head_window_min_and_prefix_masks_shape_the_head_batches() {
    let cfg = TrainConfig {
        head_window_min: 16,
        head_prefix_share: 1.0,
        guide_prob: 1.0,
        ..tiny_cfg()
    };
    cfg.validate().unwrap();
    let (prep, _) = prepared("head-window-min", &cfg);
    let dev = Device::Cpu;
    let mut lens = Vec::new();
    for step in 0..30 {
        let b = train_batch(&prep, &cfg, Part::Head, step, None, &dev).unwrap();
        let (n, w, c) = b.x0.dims3().unwrap();
        assert_eq!((n, c), (4, 3));
        assert_eq!(b.hidden.dim(1).unwrap(), w);
        lens.push(w);
        // Every sample: 1 … w−1 known frames, all before the first noisy one.
        let known: Vec<Vec<f32>> = b.known.squeeze(2).unwrap().to_vec2().unwrap();
        for k in &known {
            let first_noisy = k.iter().position(|&v| v == 0.0).unwrap();
            assert!(first_noisy >= 1, "{k:?}");
            assert!(k[first_noisy..].iter().all(|&v| v == 0.0), "{k:?}");
        }
    }
    assert!(
        lens.iter().all(|&w| (16..=60).contains(&w) && w % 2 == 0),
        "{lens:?}"
    );
    let distinct: std::collections::BTreeSet<_> = lens.iter().collect();
    assert!(distinct.len() >= 6, "{lens:?}");
    // Without the options the head's batches are exactly the authors' (same draws).
    let plain = TrainConfig {
        guide_prob: 1.0,
        ..tiny_cfg()
    };
    let shared = TrainConfig {
        head_prefix_share: 0.0,
        ..plain.clone()
    };
    let a = train_batch(&prep, &plain, Part::Head, 5, None, &dev).unwrap();
    let b = train_batch(&prep, &shared, Part::Head, 5, None, &dev).unwrap();
    assert_eq!(a.x0.dim(1).unwrap(), 60);
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    assert_eq!(v(&a.known), v(&b.known));
    // Bad settings are refused by name.
    for (bad, name) in [
        (
            TrainConfig {
                head_window_min: 7,
                ..tiny_cfg()
            },
            "7",
        ),
        (
            TrainConfig {
                head_window_min: 62,
                ..tiny_cfg()
            },
            "62",
        ),
        (
            TrainConfig {
                head_prefix_share: 1.5,
                ..tiny_cfg()
            },
            "head_prefix_share",
        ),
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
    }
}

#[test]
fn posterior_tempering_draws_a_temperature_per_face_sample_on_its_own_stream() {
    let plain = tiny_cfg();
    let cfg = TrainConfig {
        audio_posteriors: true,
        posterior_tempering: 2.5,
        batch: 8,
        ..tiny_cfg()
    };
    cfg.validate().unwrap();
    let (prep, _) = prepared("tempering", &plain);
    let dev = Device::Cpu;
    assert!(tempering(&plain, 0).is_none(), "1 is off");
    let all: Vec<f32> = (0..200).flat_map(|s| tempering(&cfg, s).unwrap()).collect();
    assert_eq!(all.len(), 200 * 8);
    // 1/τ with τ in [1, 2.5]; about half the samples tempered, over the whole range.
    assert!(
        all.iter().all(|&v| (0.4 - 1e-6..=1.0).contains(&v)),
        "{all:?}"
    );
    let tempered: Vec<f32> = all.iter().copied().filter(|&v| v < 1.0).collect();
    let share = tempered.len() as f64 / all.len() as f64;
    assert!((0.45..0.55).contains(&share), "tempered share {share}");
    let lo = tempered.iter().copied().fold(1f32, f32::min);
    let hi = tempered.iter().copied().fold(0f32, f32::max);
    assert!(lo < 0.42 && hi > 0.95, "1/τ from {lo} to {hi}");
    let shares = |p: f64| {
        let c = TrainConfig {
            posterior_tempering_share: p,
            ..cfg.clone()
        };
        (0..50)
            .flat_map(|s| tempering(&c, s).unwrap())
            .filter(|&v| v < 1.0)
            .count()
    };
    assert_eq!((shares(0.0), shares(1.0)), (0, 50 * 8));
    // Deterministic per step and seed; another step or seed draws others.
    assert_eq!(tempering(&cfg, 3), tempering(&cfg, 3));
    assert_ne!(tempering(&cfg, 3), tempering(&cfg, 4));
    let other = TrainConfig {
        seed: 8,
        ..cfg.clone()
    };
    assert_ne!(tempering(&cfg, 3), tempering(&other, 3));
    // The batch carries it for the face only, and everything else is the untempered batch.
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let untempered = TrainConfig {
        posterior_tempering: 1.0,
        ..cfg.clone()
    };
    for step in [0, 5] {
        let a = train_batch(&prep, &cfg, Part::Face, step, None, &dev).unwrap();
        let b = train_batch(&prep, &untempered, Part::Face, step, None, &dev).unwrap();
        assert_eq!(
            v(a.inv_tau.as_ref().unwrap()),
            tempering(&cfg, step).unwrap()
        );
        assert!(b.inv_tau.is_none());
        for (x, y) in [
            (&a.x0, &b.x0),
            (&a.noise, &b.noise),
            (&a.hidden, &b.hidden),
            (&a.keep_audio, &b.keep_audio),
        ] {
            assert_eq!(v(x), v(y), "step {step}");
        }
        assert_eq!(a.t, b.t);
        assert!(train_batch(&prep, &cfg, Part::Head, step, None, &dev)
            .unwrap()
            .inv_tau
            .is_none());
    }
    let val = validation_batches(&prep, &cfg, Part::Face, None, &dev).unwrap();
    assert!(!val.is_empty() && val.iter().all(|b| b.inv_tau.is_none()));
    // Bad settings are refused by name.
    for (bad, name) in [
        (
            TrainConfig {
                posterior_tempering: 0.5,
                ..cfg.clone()
            },
            "posterior tempering 0.5",
        ),
        (
            TrainConfig {
                posterior_tempering: f64::NAN,
                ..cfg.clone()
            },
            "posterior tempering NaN",
        ),
        (
            TrainConfig {
                posterior_tempering_share: 1.5,
                ..cfg.clone()
            },
            "posterior_tempering_share 1.5",
        ),
        (
            TrainConfig {
                audio_posteriors: false,
                ..cfg.clone()
            },
            "audio_posteriors",
        ),
    ] {
        let e = bad.validate().unwrap_err().to_string();
        assert!(e.contains(name), "{e}");
    }
}

#[test]
fn closure_weight_weights_the_x0_loss_at_the_targets_closed_lip_frames() {
    let cfg = TrainConfig {
        closure_weight: 4.0,
        cond_drop: 0.0,
        ..tiny_cfg()
    };
    cfg.validate().unwrap();
    let (prep, _) = prepared("closure-weight", &cfg);
    let lips = LipChannels::of(&prep.face_layout).unwrap();
    let fc = prep.face_channels();
    let closed_row = |row: &[f32]| {
        let abs: Vec<f32> = row
            .iter()
            .zip(&prep.face_template)
            .map(|(v, t)| v + t)
            .collect();
        lips.gap(&abs) < CLOSED_LIP_GAP
    };
    // Per clip frame: the target's lips (motion = template + stored displacement), both kinds
    // present.
    for c in prep.train.iter().chain(&prep.val) {
        let want: Vec<bool> = c.face.chunks(fc).map(closed_row).collect();
        assert_eq!(c.closed, want, "{}", c.id);
        let n = want.iter().filter(|&&x| x).count();
        assert!(
            n > 5 && n < c.frames - 5,
            "{}: {n} of {} closed",
            c.id,
            c.frames
        );
    }
    let dev = Device::Cpu;
    let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
    let b = train_batch(&prep, &cfg, Part::Face, 2, None, &dev).unwrap();
    let w = v(b.frame_weight.as_ref().unwrap());
    let frames: Vec<bool> = v(&b.x0).chunks(fc).map(closed_row).collect();
    assert_eq!(w.len(), frames.len());
    for (w, closed) in w.iter().zip(&frames) {
        assert_eq!(*w, if *closed { 4.0 } else { 1.0 });
    }
    let plain = TrainConfig {
        closure_weight: 1.0,
        ..cfg.clone()
    };
    assert!(train_batch(&prep, &plain, Part::Face, 2, None, &dev)
        .unwrap()
        .frame_weight
        .is_none());
    assert!(train_batch(&prep, &cfg, Part::Head, 2, None, &dev)
        .unwrap()
        .frame_weight
        .is_none());
    assert!(validation_batches(&prep, &cfg, Part::Face, None, &dev)
        .unwrap()
        .iter()
        .all(|b| b.frame_weight.is_none()));
    // The weighted mean: all-ones weights are the plain mean, weight on item 0 only is item
    // 0's own loss, the closure weights change it.
    let fcfg = face_config(&prep, &cfg);
    let params = ParamSet::init_face(&fcfg, cfg.diffusion_steps, 1, &dev).unwrap();
    let m = FaceUnet::load(&fcfg, &params.weights(), &dev).unwrap();
    let sched = Schedule::new(NoiseSchedule::Cosine, cfg.diffusion_steps).unwrap();
    let simple = |b: &facecast_train::diffusion_train::Batch| {
        face_loss(&m, &sched, b, cfg.vel_weight).unwrap().simple
    };
    let weighted = simple(&b);
    let with = |w: Tensor| {
        let mut b2 = train_batch(&prep, &cfg, Part::Face, 2, None, &dev).unwrap();
        b2.frame_weight = Some(w);
        simple(&b2)
    };
    let (n, t, _) = b.x0.dims3().unwrap();
    let unweighted = with(Tensor::ones((n, t, 1), candle_core::DType::F32, &dev).unwrap());
    let mut b0 = train_batch(&prep, &plain, Part::Face, 2, None, &dev).unwrap();
    assert!((unweighted - simple(&b0)).abs() <= 1e-6 * unweighted);
    assert!((weighted - unweighted).abs() > 1e-3 * unweighted);
    let mut first = vec![0f32; n * t];
    first[..t].fill(1.0);
    let only_first = with(Tensor::from_vec(first, (n, t, 1), &dev).unwrap());
    let one = |x: &Tensor| x.narrow(0, 0, 1).unwrap();
    (
        b0.x0,
        b0.noise,
        b0.hidden,
        b0.one_hot,
        b0.keep_audio,
        b0.known,
    ) = (
        one(&b0.x0),
        one(&b0.noise),
        one(&b0.hidden),
        one(&b0.one_hot),
        one(&b0.keep_audio),
        one(&b0.known),
    );
    b0.t.truncate(1);
    let item0 = simple(&b0);
    assert!(
        (only_first - item0).abs() <= 1e-4 * item0,
        "weights on item 0 only: {only_first}, item 0 alone: {item0}"
    );
    for bad in [0.5, f64::NAN] {
        let e = TrainConfig {
            closure_weight: bad,
            ..cfg.clone()
        }
        .validate()
        .unwrap_err()
        .to_string();
        assert!(e.contains("closure weight"), "{e}");
    }
}

#[test]
fn training_steps_overfit_a_fixed_batch() {
    let cfg = TrainConfig {
        cond_drop: 0.0,
        lr: 3e-3,
        ..tiny_cfg()
    };
    let (prep, _) = prepared("overfit", &cfg);
    let dev = Device::Cpu;
    let sched = Schedule::new(NoiseSchedule::Cosine, cfg.diffusion_steps).unwrap();
    let fcfg = face_config(&prep, &cfg);
    let face = ParamSet::init_face(&fcfg, cfg.diffusion_steps, 1, &dev).unwrap();
    let mut opt = AdamW::new(
        face.select(&[]),
        ParamsAdamW {
            lr: cfg.lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let b = train_batch(&prep, &cfg, Part::Face, 0, None, &dev).unwrap();
    let mut first = 0.0;
    let mut last = 0.0;
    for s in 0..50 {
        let m = FaceUnet::load(&fcfg, &face.weights(), &dev).unwrap();
        let l = face_loss(&m, &sched, &b, cfg.vel_weight).unwrap();
        if s == 0 {
            first = l.value().unwrap();
        }
        last = l.value().unwrap();
        opt.backward_step(&l.total).unwrap();
    }
    assert!(
        last < 0.3 * first,
        "face loss {first} → {last} after 50 steps"
    );

    let face_model = FaceUnet::load(&fcfg, &face.weights(), &dev).unwrap();
    let hcfg = head_config(&cfg);
    let head = ParamSet::init_head(&hcfg, cfg.diffusion_steps, 2, &dev).unwrap();
    let mut opt = AdamW::new(
        head.select(&[]),
        ParamsAdamW {
            lr: cfg.lr,
            weight_decay: 0.0,
            ..Default::default()
        },
    )
    .unwrap();
    let b = train_batch(&prep, &cfg, Part::Head, 0, None, &dev).unwrap();
    assert_eq!(b.x0.dims(), &[4, 60, 3]);
    let known: f32 = b.known.sum_all().unwrap().to_scalar().unwrap();
    assert!(known > 0.0, "some head samples carry keyframes");
    let mut first = 0.0;
    let mut last = 0.0;
    for s in 0..50 {
        let m = facecast_model::models::head_unet::HeadUnet::load(&hcfg, &head.weights(), &dev)
            .unwrap();
        let l = head_loss(&m, &face_model, &sched, &b, &cfg).unwrap();
        if s == 0 {
            first = l.value().unwrap();
        }
        last = l.value().unwrap();
        opt.backward_step(&l.total).unwrap();
    }
    assert!(
        last < 0.5 * first,
        "head loss {first} → {last} after 50 steps"
    );
}

#[test]
fn adamw_matches_candle_nn_and_restores_its_state() {
    let dev = Device::Cpu;
    let init = Tensor::new(&[[1.0f32, -2.0], [0.5, 3.0]], &dev).unwrap();
    let target = Tensor::new(&[[0.0f32, 1.0], [2.0, -1.0]], &dev).unwrap();
    let p = ParamsAdamW {
        lr: 0.05,
        weight_decay: 0.01,
        ..Default::default()
    };
    let a = Var::from_tensor(&init).unwrap();
    let b = Var::from_tensor(&init).unwrap();
    let mut ours = AdamW::new(vec![("w".into(), a.clone())], p.clone()).unwrap();
    let mut theirs = candle_nn::AdamW::new(vec![b.clone()], p.clone()).unwrap();
    let loss = |v: &Var| {
        (v.as_tensor() - &target)
            .unwrap()
            .sqr()
            .unwrap()
            .sum_all()
            .unwrap()
    };
    for _ in 0..5 {
        ours.backward_step(&loss(&a)).unwrap();
        theirs.backward_step(&loss(&b)).unwrap();
    }
    let va = a
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let vb = b
        .as_tensor()
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    assert_eq!(va, vb);
    // A fresh optimiser restored from the state continues identically.
    let c = Var::from_tensor(a.as_tensor()).unwrap();
    let mut restored = AdamW::new(vec![("w".into(), c.clone())], p).unwrap();
    restored.restore(&ours.state().unwrap()).unwrap();
    assert_eq!(restored.steps_taken(), 5);
    ours.backward_step(&loss(&a)).unwrap();
    restored.backward_step(&loss(&c)).unwrap();
    assert_eq!(
        a.as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap(),
        c.as_tensor()
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap()
    );
}

#[test]
fn training_is_deterministic_and_resume_equals_an_uninterrupted_run() {
    let cfg = tiny_cfg();
    let (prep, _) = prepared("determinism", &cfg);
    let run =
        |name: &str, cfg: &TrainConfig, stop: Option<usize>, resume: bool, out: Option<PathBuf>| {
            let out = out.unwrap_or_else(|| tmp(name));
            let t = train(
                &prep,
                cfg,
                &RunPaths {
                    out: out.clone(),
                    resume,
                    stop_after: stop,
                },
                &mut quiet(),
            )
            .unwrap();
            (t, out)
        };
    let (a, _) = run("det-a", &cfg, None, false, None);
    let (b, _) = run("det-b", &cfg, None, false, None);
    assert!(a.complete && b.complete);
    let (fa, fb) = (snapshot(&a.face), snapshot(&b.face));
    assert_eq!(fa, fb, "same seed, same face weights");
    assert_eq!(
        snapshot(a.head.as_ref().unwrap()),
        snapshot(b.head.as_ref().unwrap())
    );
    let other = TrainConfig {
        seed: 8,
        ..cfg.clone()
    };
    let (c, _) = run("det-c", &other, None, false, None);
    assert_ne!(fa, snapshot(&c.face), "another seed, other weights");
    // Histories include validation losses.
    assert!(a
        .history
        .iter()
        .any(|h| h.part == "face" && h.val.is_some()));
    assert!(a
        .history
        .iter()
        .any(|h| h.part == "head" && h.val.is_some()));

    // Interrupted in the face phase (step 4 of 6, past the checkpoint at 3) and in the head
    // phase, then resumed: the same weights as the uninterrupted run.
    for stop in [4usize, 8] {
        let (d, out) = run(&format!("det-stop{stop}"), &cfg, Some(stop), false, None);
        assert!(!d.complete);
        let (e, _) = run("", &cfg, None, true, Some(out.clone()));
        assert!(e.complete);
        assert_eq!(
            fa,
            snapshot(&e.face),
            "face after resuming from step {stop}"
        );
        assert_eq!(
            snapshot(a.head.as_ref().unwrap()),
            snapshot(e.head.as_ref().unwrap()),
            "head after resuming from step {stop}"
        );
        // Resuming with other settings is refused.
        let e = train(
            &prep,
            &TrainConfig {
                lr: 0.5,
                ..cfg.clone()
            },
            &RunPaths {
                out,
                resume: true,
                stop_after: None,
            },
            &mut quiet(),
        );
        assert!(e.err().unwrap().to_string().contains("different settings"));
    }
}

/// `ema_decay`: the written face is the moving average of the weights, not the last ones (the
/// optimisation itself is unchanged), validation reads the average, and a run resumed mid-phase
/// continues the same average.
#[test]
fn the_ema_run_writes_the_average_and_resumes_it() {
    let plain = TrainConfig {
        face_steps: 1,
        head_steps: 0,
        ..tiny_cfg()
    };
    let (prep, _) = prepared("ema", &plain);
    let run = |name: &str, cfg: &TrainConfig, stop: Option<usize>, resume: bool| {
        train(
            &prep,
            cfg,
            &RunPaths {
                out: if resume {
                    std::env::temp_dir()
                        .join(format!("facecast-train-{}-{name}", std::process::id()))
                } else {
                    tmp(name)
                },
                resume,
                stop_after: stop,
            },
            &mut quiet(),
        )
        .unwrap()
    };
    let ema = TrainConfig {
        ema_decay: 0.999,
        ..plain.clone()
    };
    // One step: the average is 0.1·initial + 0.9·the step's weights (the warm-up's first decay).
    let (a, b) = (
        run("ema-plain", &plain, None, false),
        run("ema-one", &ema, None, false),
    );
    let init = snapshot(
        &ParamSet::init_face(
            &face_config(&prep, &plain),
            plain.diffusion_steps,
            plain.seed,
            &Device::Cpu,
        )
        .unwrap(),
    );
    let (last, avg) = (snapshot(&a.face), snapshot(&b.face));
    let mut moved = 0usize;
    for (k, w1) in &last {
        let w0 = &init[k];
        for ((x0, x1), e) in w0.iter().zip(w1).zip(&avg[k]) {
            assert!(
                (e - (0.1 * x0 + 0.9 * x1)).abs() < 1e-6,
                "{k}: {e} vs {x0}, {x1}"
            );
            moved += usize::from(x0 != x1);
        }
    }
    assert!(moved > 100, "the step moved {moved} weights");
    assert_ne!(last, avg);
    let val = |t: &facecast_train::diffusion_train::Trained| {
        t.history.iter().find_map(|h| h.val).unwrap()
    };
    assert_ne!(val(&a), val(&b), "validation reads the average");

    // Six steps with a checkpoint at 3, interrupted at 4 and resumed: the same average.
    let six = TrainConfig {
        face_steps: 6,
        ..ema.clone()
    };
    let whole = run("ema-six", &six, None, false);
    let _ = run("ema-stop", &six, Some(4), false);
    let resumed = run("ema-stop", &six, None, true);
    assert_eq!(snapshot(&whole.face), snapshot(&resumed.face));
    let plain_six = run(
        "ema-plain-six",
        &TrainConfig {
            ema_decay: 0.0,
            ..six.clone()
        },
        None,
        false,
    );
    assert_ne!(snapshot(&whole.face), snapshot(&plain_six.face));
    assert!(train(
        &prep,
        &TrainConfig {
            ema_decay: 1.0,
            ..plain.clone()
        },
        &RunPaths {
            out: tmp("ema-bad"),
            resume: false,
            stop_after: None,
        },
        &mut quiet(),
    )
    .err()
    .unwrap()
    .to_string()
    .contains("EMA decay 1"));
}

/// `head_ema_decay`: the head keeps its own average, or none (0), while the face is averaged
/// either way; absent, the head uses the face's decay.
#[test]
fn the_head_ema_decay_is_the_heads_own() {
    let both = TrainConfig {
        face_steps: 1,
        head_steps: 1,
        ema_decay: 0.999,
        ..tiny_cfg()
    };
    let (prep, _) = prepared("head-ema", &both);
    let run = |name: &str, cfg: &TrainConfig| {
        let t = train(
            &prep,
            cfg,
            &RunPaths {
                out: tmp(name),
                resume: false,
                stop_after: None,
            },
            &mut quiet(),
        )
        .unwrap();
        (snapshot(&t.face), snapshot(t.head.as_ref().unwrap()))
    };
    let face_only = TrainConfig {
        head_ema_decay: Some(0.0),
        ..both.clone()
    };
    let (face_a, head_a) = run("head-ema-both", &both);
    let (face_b, head_last) = run("head-ema-face-only", &face_only);
    assert_eq!(
        face_a, face_b,
        "the face's average does not depend on the head's"
    );
    // The head's initial weights, drawn from the seed as `train` draws them.
    let init = snapshot(
        &ParamSet::init_head(
            &head_config(&both),
            both.diffusion_steps,
            both.seed ^ 0x4845_4144,
            &Device::Cpu,
        )
        .unwrap(),
    );
    let mut moved = 0usize;
    for (k, w1) in &head_last {
        for ((x0, x1), e) in init[k].iter().zip(w1).zip(&head_a[k]) {
            assert!(
                (e - (0.1 * x0 + 0.9 * x1)).abs() < 1e-6,
                "{k}: {e} vs {x0}, {x1}"
            );
            moved += usize::from(x0 != x1);
        }
    }
    // The head's zero-initialised output layer leaves most gradients of its first step at 0.
    assert!(moved > 10, "the head's step moved {moved} weights");
    // Its own decay, refused by name as the face's is.
    let e = TrainConfig {
        head_ema_decay: Some(1.5),
        ..both.clone()
    }
    .validate()
    .unwrap_err()
    .to_string();
    assert!(e.contains("the head's EMA decay 1.5"), "{e}");
}

#[test]
fn trained_model_folder_renders_and_finetune_changes_only_style_and_output() {
    for extensions in [false, true] {
        trained_model_renders_and_finetunes(extensions);
    }
}

/// With `extensions`, the face has facecast's style input, frame-aligned audio and phoneme
/// posteriors.
fn trained_model_renders_and_finetunes(extensions: bool) {
    let tag = if extensions { "-ext" } else { "" };
    let data = tiny_dataset(&format!("model-data{tag}"));
    let out = tmp(&format!("model{tag}"));
    let mut enc = Encoder::random(3).unwrap();
    let cfg = TrainConfig {
        style_input: extensions,
        aligned_audio: extensions,
        audio_posteriors: extensions,
        posterior_tempering: if extensions { 2.5 } else { 1.0 },
        ..tiny_cfg()
    };
    if extensions {
        // The random encoder has no phoneme head: refused by name, then given one.
        let e = train_model(&data, &out, &enc, &cfg, false, &mut quiet())
            .err()
            .unwrap()
            .to_string();
        assert!(e.contains("lm_head.weight"), "{e}");
        let dev = candle_core::Device::Cpu;
        let w: Vec<f32> = (0..6 * 32)
            .map(|i| ((i * 37 % 23) as f32 - 11.0) / 8.0)
            .collect();
        enc.tensors.insert(
            "lm_head.weight".into(),
            candle_core::Tensor::from_vec(w, (6, 32), &dev).unwrap(),
        );
        enc.tensors.insert(
            "lm_head.bias".into(),
            candle_core::Tensor::zeros(6, candle_core::DType::F32, &dev).unwrap(),
        );
    }
    let bundle = train_model(&data, &out, &enc, &cfg, false, &mut quiet()).unwrap();
    let opts = SynthOptions {
        sampling: Sampling::Full,
        guidance: 1.0,
        seed: 1,
        identity: 1,
        head: true,
    };
    let manifest = std::fs::read_to_string(out.join("face/manifest.json")).unwrap();
    for flag in [
        "\"style_input\": true",
        "\"aligned_audio\": true",
        "\"posterior_classes\": 6",
    ] {
        assert_eq!(manifest.contains(flag), extensions, "{flag} in {manifest}");
    }
    // The head is written to sample as streaming needs: the x0 clamp at four standard
    // deviations, DDIM steps and a pulled context (models/default/TRAINING.md).
    let head: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(out.join("head/manifest.json")).unwrap())
            .unwrap();
    assert_eq!(head["diffusion"]["clip_denoised"], true, "{head}");
    assert_eq!(head["diffusion"]["clip_range"], 4.0, "{head}");
    let face: serde_json::Value = serde_json::from_str(&manifest).unwrap();
    assert!(face["diffusion"].get("clip_range").is_none(), "{face}");
    let written: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&bundle).unwrap()).unwrap();
    assert_eq!(written["head_sampler"], "ddim", "{written}");
    assert!((written["head_context_pull"].as_f64().unwrap() - 0.05).abs() < 1e-6);
    let synth = Holistic::load(&bundle, opts.clone()).unwrap();
    let lay = synth.layout();
    assert_eq!(lay.len(), 58);
    assert!(lay.contains(GroupKind::Neck) && lay.contains(GroupKind::Arkit));
    let audio: Vec<f32> = (0..24000)
        .map(|i| ((i as f32) * 0.08).sin() * 0.2)
        .collect();
    let v = render(&synth, &audio, None, RenderOptions::default(), None).unwrap();
    assert_eq!(v.len(), frames_for_samples(24000) * 58);
    assert!(v.iter().all(|x| x.is_finite()));
    let v2 = render(&synth, &audio, None, RenderOptions::default(), None).unwrap();
    assert_eq!(v, v2, "seeded render");

    let tuned = tmp(&format!("tuned{tag}"));
    let fc = FinetuneConfig {
        steps: 5,
        batch: 2,
        lr: 1e-2,
        seed: 1,
        identity: 1,
        window: 30,
        vel_weight: 10.0,
        cond_drop: 0.1,
    };
    let tb = finetune(&bundle, &data, &tuned, &fc, &mut quiet()).unwrap();
    let before = load_tensors(&out.join("face/model.safetensors")).unwrap();
    let after = load_tensors(&tuned.join("face/model.safetensors")).unwrap();
    assert_eq!(before.len(), after.len());
    // The posterior head is the encoder's, unchanged by training and by finetune.
    assert_eq!(before.contains_key("audio_posterior.weight"), extensions);
    if extensions {
        let v = |t: &candle_core::Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(
            v(&before["audio_posterior.weight"]),
            v(&enc.tensors["lm_head.weight"])
        );
    }
    let mut changed = Vec::new();
    for (k, t) in &before {
        let a = t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let b = after[k].flatten_all().unwrap().to_vec1::<f32>().unwrap();
        if a != b {
            changed.push(k.clone());
        }
    }
    changed.sort();
    let mut expected = vec![
        "decoder.out_embed.bias".to_string(),
        "decoder.out_embed.weight".into(),
        "decoder.style_map.weight".into(),
    ];
    if extensions {
        expected.push("encoder.style_embed.weight".into());
    }
    assert_eq!(changed, expected);
    assert!(changed
        .iter()
        .all(|k| FINETUNE_PREFIXES.iter().any(|p| k.starts_with(p))));
    let synth = Holistic::load(
        &tb,
        SynthOptions {
            identity: 1,
            ..opts
        },
    )
    .unwrap();
    let v = render(&synth, &audio, None, RenderOptions::default(), None).unwrap();
    assert!(v.iter().all(|x| x.is_finite()));
}
