//! Face denoiser parity against the official PyTorch code (fixtures in tests/data/face/).

mod common;
use common::{data, load, max_abs};

use candle_core::Device;
use facecast_model::models::face_unet::{FaceUnet, FaceUnetConfig};
use facecast_model::models::manifest::face_config_from_args;
use facecast_model::models::unet_blocks::WeightMap;

fn config(tag: &str, w: &WeightMap) -> FaceUnetConfig {
    let all: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("face/config.json")).unwrap()).unwrap();
    // The fixture's audio_feature_map input width (32, tiny wav2vec2) comes from the weights,
    // as for an official checkpoint (where it is 768).
    let audio_dim = w.shape("audio_feature_map.weight").unwrap()[1];
    face_config_from_args(&all[tag], audio_dim).expect("config")
}

fn check_model(tag: &str) {
    let dev = Device::Cpu;
    let w = WeightMap::new(load(&format!("face/{tag}.weights.safetensors")));
    let cfg = config(tag, &w);
    cfg.cross_check(&w).expect("config matches weights");
    let model = FaceUnet::load(&cfg, &w, &dev).expect("load");
    let inp = load("face/inputs.safetensors");
    let io = load(&format!("face/{tag}.io.safetensors"));
    let t = inp["t"].to_vec1::<i64>().unwrap()[0] as usize;
    let x_t = &inp["x_t"];
    let one_hot = &inp["one_hot"];
    let feat = &io["audio_feat"];
    let zeros = feat.zeros_like().unwrap();
    let tol = 1e-5;
    let mut report = Vec::new();
    for (branch, a) in [("cond", feat), ("uncond", &zeros)] {
        let (out, tr) = model.forward_traced(x_t, &[t], a, one_hot).unwrap();
        let pairs = [
            ("enc_in_embed", tr.enc_in_embed.unwrap()),
            ("enc_in_infuse", tr.enc_in_infuse.unwrap()),
            ("enc_out", tr.enc_out.unwrap()),
            ("dec_pre_out", tr.dec_pre_out.unwrap()),
        ];
        for (name, got) in pairs {
            let e = max_abs(&got, &io[&format!("{branch}.{name}")]);
            report.push(format!("{branch}.{name}={e:.3e}"));
            assert!(e <= tol, "{tag} {branch}.{name}: {e}");
        }
        let e = max_abs(&out, &io[&format!("x0_{branch}")]);
        report.push(format!("x0_{branch}={e:.3e}"));
        assert!(e <= tol, "{tag} x0_{branch}: {e}");
    }
    // CFG as one batch of 2.
    let (c, u, g) = model.forward_cfg(x_t, t, feat, one_hot, 0.5).unwrap();
    for (name, got) in [("x0_cond", c), ("x0_uncond", u), ("x0_cfg_scale0.5", g)] {
        let e = max_abs(&got, &io[name]);
        report.push(format!("batched {name}={e:.3e}"));
        assert!(e <= tol, "{tag} batched {name}: {e}");
    }
    println!("{tag}: {}", report.join(" "));
}

#[test]
fn face_m1_matches_pytorch() {
    check_model("m1");
}

#[test]
fn face_m12_matches_pytorch() {
    check_model("m12");
}

#[test]
fn face_config_mismatch_is_a_clear_error() {
    let w = WeightMap::new(load("face/m12.weights.safetensors"));
    let mut cfg = config("m12", &w);
    cfg.ch_multi = vec![1];
    let err = cfg.cross_check(&w).unwrap_err().to_string();
    assert!(err.contains("ch_multi"), "{err}");
    let err = FaceUnet::load(&cfg, &w, &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("not used"), "{err}");
    let mut cfg = config("m12", &w);
    cfg.ch = 32;
    let err = cfg.cross_check(&w).unwrap_err().to_string();
    assert!(err.contains("ch (width)"), "{err}");
    let mut cfg = config("m12", &w);
    cfg.num_identity_classes = 5;
    assert!(cfg
        .cross_check(&w)
        .unwrap_err()
        .to_string()
        .contains("num_identity_classes"));
    let mut cfg = config("m12", &w);
    cfg.norm = Some(facecast_model::models::unet_blocks::NormKind::Layer);
    assert!(cfg
        .cross_check(&w)
        .unwrap_err()
        .to_string()
        .contains("norm"));
    let err = FaceUnet::load(&cfg, &w, &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("missing"), "{err}");
    // ch_multi the official code cannot run.
    let mut cfg = config("m12", &w);
    cfg.ch_multi = vec![1, 1];
    assert!(cfg.validate().is_err());
}

#[test]
fn face_rejects_bad_inputs() {
    let dev = Device::Cpu;
    let w = WeightMap::new(load("face/m12.weights.safetensors"));
    let model = FaceUnet::load(&config("m12", &w), &w, &dev).unwrap();
    let inp = load("face/inputs.safetensors");
    let io = load("face/m12.io.safetensors");
    // 31 frames: not a multiple of 2 for one level.
    let x = inp["x_t"].narrow(1, 0, 31).unwrap();
    let a = io["audio_feat"].narrow(1, 0, 31).unwrap();
    let err = model
        .forward(&x, &[1], &a, &inp["one_hot"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("multiple of 2"), "{err}");
    let err = model
        .forward(
            &inp["x_t"],
            &[1],
            &io["audio_feat"].narrow(1, 0, 16).unwrap(),
            &inp["one_hot"],
        )
        .unwrap_err()
        .to_string();
    assert!(err.contains("audio features"), "{err}");
    let err = model
        .forward(&inp["x_t"], &[6000], &io["audio_feat"], &inp["one_hot"])
        .unwrap_err()
        .to_string();
    assert!(err.contains("timestep"), "{err}");
}

#[test]
fn face_convert_with_args_yml_and_manifest_load() {
    use facecast_model::models::manifest::{convert_checkpoint, load_manifest, LoadedModel};
    let dir = std::env::temp_dir().join(format!("facecast-face-convert-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let args = dir.join("args.yml");
    std::fs::write(
        &args,
        "motion_model:\n  target: model.cond_model_for_win30.diffnoise_2_motion_concat_w_audio_cond.unet_w_cond_mask\n  params:\n    in_channel: 30\n    out_channel: 30\n    ch: 16\n    ch_multi: [1, 2]\n    activation: swish\n    norm: None\n    padding_type: reflect\n    num_identity_classes: 8\n    dec_model: decoder_2layer_block_w_audio_new_layers\n    cond_mode: cond\n    cond_mask_prob: 0.1\n    dataset: vocaset\ndiffusion:\n  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion\n  params:\n    noise_schedule: linear\n    diffusion_steps: 1000\n    model_mean_type: START_X\n    model_var_type: FIXED_LARGE\n    noise_cfg:\n      target: diffusion.Disp_noise_sampler.random_Noise_neg_one_2_pos_one\n      params:\n        std_scale: 0.5\n",
    )
    .unwrap();
    let out = dir.join("out");
    let m = convert_checkpoint(&data("face/m12.weights.safetensors"), Some(&args), &out).unwrap();
    assert!(m.has_audio_encoder);
    let d = m.diffusion.clone().unwrap();
    assert!(d.clip_denoised);
    assert_eq!(
        d.model_var_type,
        facecast_model::diffusion::VarianceType::FixedLarge
    );
    let (_, w, model) = load_manifest(&out.join("manifest.json"), &Device::Cpu).unwrap();
    // The embedded wav2vec2 travels with the converted weights.
    assert!(w.contains("audio_encoder.feature_projection.projection.weight"));
    let LoadedModel::Face(model) = model else {
        panic!("expected a face model")
    };
    let inp = load("face/inputs.safetensors");
    let io = load("face/m12.io.safetensors");
    let x0 = model
        .forward(&inp["x_t"], &[123], &io["audio_feat"], &inp["one_hot"])
        .unwrap();
    assert!(max_abs(&x0, &io["x0_cond"]) <= 1e-5);
    // A ch_multi the weights contradict is refused before anything is written.
    let bad = std::fs::read_to_string(&args)
        .unwrap()
        .replace("ch_multi: [1, 2]", "ch_multi: [1]");
    std::fs::write(&args, bad).unwrap();
    let err = convert_checkpoint(
        &data("face/m12.weights.safetensors"),
        Some(&args),
        &dir.join("bad"),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("ch_multi"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

/// The full chain as the authors run it: processor-normalised audio → the checkpoint's own
/// wav2vec2 (3DiFACE order) → audio_feature_map → denoiser, cond / uncond / CFG.
fn check_chain(tag: &str) {
    use facecast_model::models::wav2vec2::Wav2Vec2Config;
    let dev = Device::Cpu;
    let w = WeightMap::new(load(&format!("face/{tag}.weights.safetensors")));
    let model = FaceUnet::load(&config(tag, &w), &w, &dev).unwrap();
    let w2v_cfg = Wav2Vec2Config::from_hf_json(data("face/w2v_tiny_config.json")).unwrap();
    let w2v = model.load_audio_encoder(&w, &w2v_cfg, &dev).unwrap();
    let inp = load("face/inputs.safetensors");
    let io = load(&format!("face/{tag}.io.safetensors"));
    let feat = model.encode_audio(&w2v, &inp["audio"], 32).unwrap();
    let e_feat = max_abs(&feat, &io["audio_feat"]);
    assert!(e_feat <= 2e-5, "{tag} audio_feat: {e_feat}");
    let (c, u, g) = model
        .forward_cfg(&inp["x_t"], 123, &feat, &inp["one_hot"], 0.5)
        .unwrap();
    let ec = max_abs(&c, &io["x0_cond"]);
    let eu = max_abs(&u, &io["x0_uncond"]);
    let eg = max_abs(&g, &io["x0_cfg_scale0.5"]);
    println!(
        "{tag} chain: audio_feat={e_feat:.3e} x0_cond={ec:.3e} x0_uncond={eu:.3e} cfg={eg:.3e}"
    );
    assert!(
        ec <= 1e-5 && eu <= 1e-5 && eg <= 1e-5,
        "{tag}: {ec} {eu} {eg}"
    );
    let mut bad = w2v_cfg.clone();
    bad.hidden_size = 64;
    assert!(model.load_audio_encoder(&w, &bad, &dev).is_err());
}

#[test]
fn face_m1_audio_to_x0_chain_matches_pytorch() {
    check_chain("m1");
}

#[test]
fn face_m12_audio_to_x0_chain_matches_pytorch() {
    check_chain("m12");
}
