//! Head denoiser parity against the official PyTorch code (fixtures in tests/data/head/).

mod common;
use common::{data, load, max_abs};

use candle_core::{Device, Tensor};
use facecast_model::models::head_unet::{HeadUnet, HeadUnetConfig};
use facecast_model::models::manifest::head_config_from_args;
use facecast_model::models::unet_blocks::WeightMap;

fn config(tag: &str) -> HeadUnetConfig {
    let all: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("head/config.json")).unwrap()).unwrap();
    head_config_from_args(&all[tag]).expect("config")
}

fn check_model(tag: &str) {
    let dev = Device::Cpu;
    let w = WeightMap::new(load(&format!("head/{tag}.weights.safetensors")));
    let cfg = config(tag);
    cfg.cross_check(&w).expect("config matches weights");
    let model = HeadUnet::load(&cfg, &w, &dev).expect("load");
    let inp = load("head/inputs.safetensors");
    let io = load(&format!("head/{tag}.io.safetensors"));
    let t = inp["t"].to_vec1::<i64>().unwrap()[0] as usize;
    let feat = &inp["audio_feat"];
    let zeros = feat.zeros_like().unwrap();
    let mut report = Vec::new();
    for (branch, a) in [("cond", feat), ("uncond", &zeros)] {
        let (out, tr) = model.forward_traced(&inp["x_t"], &[t], a, None).unwrap();
        for (name, got) in [
            ("enc_out", tr.enc_out.unwrap()),
            ("dec_pre_out", tr.dec_pre_out.unwrap()),
        ] {
            let e = max_abs(&got, &io[&format!("{branch}.{name}")]);
            report.push(format!("{branch}.{name}={e:.3e}"));
            assert!(e <= 1e-5, "{tag} {branch}.{name}: {e}");
        }
        let e = max_abs(&out, &io[&format!("out_{branch}")]);
        report.push(format!("out_{branch}={e:.3e}"));
        assert!(e <= 1e-5, "{tag} out_{branch}: {e}");
    }
    // Batch of 2 (cond + uncond together) gives the same per-item results.
    let x2 = Tensor::cat(&[&inp["x_t"], &inp["x_t"]], 0).unwrap();
    let a2 = Tensor::cat(&[feat, &zeros], 0).unwrap();
    let out2 = model.forward(&x2, &[t, t], &a2, None).unwrap();
    let e = max_abs(&out2.narrow(0, 1, 1).unwrap(), &io["out_uncond"]);
    assert!(e <= 1e-5, "{tag} batched uncond: {e}");
    println!("{tag}: {}", report.join(" "));
}

#[test]
fn head_m111_matches_pytorch() {
    check_model("m111");
}

#[test]
fn head_m124_matches_pytorch() {
    check_model("m124");
}

#[test]
fn head_config_mismatch_is_a_clear_error() {
    let w = WeightMap::new(load("head/m124.weights.safetensors"));
    let mut cfg = config("m124");
    cfg.ch_multi = vec![1, 2, 2];
    let err = cfg.cross_check(&w).unwrap_err().to_string();
    assert!(err.contains("ch_multi"), "{err}");
    assert!(HeadUnet::load(&cfg, &w, &Device::Cpu).is_err());
    let mut cfg = config("m124");
    cfg.use_identity = true;
    let err = cfg.cross_check(&w).unwrap_err().to_string();
    assert!(err.contains("use_identity"), "{err}");
    let err = HeadUnet::load(&cfg, &w, &Device::Cpu)
        .err()
        .unwrap()
        .to_string();
    assert!(err.contains("decoder.style_map.weight"), "{err}");
    let mut cfg = config("m124");
    cfg.activation = None;
    assert!(cfg
        .cross_check(&w)
        .unwrap_err()
        .to_string()
        .contains("activation"));
    let mut cfg = config("m124");
    cfg.in_channel = 3;
    assert!(cfg
        .cross_check(&w)
        .unwrap_err()
        .to_string()
        .contains("in_channel"));
}

#[test]
fn head_rejects_bad_inputs() {
    let w = WeightMap::new(load("head/m124.weights.safetensors"));
    let model = HeadUnet::load(&config("m124"), &w, &Device::Cpu).unwrap();
    let inp = load("head/inputs.safetensors");
    // 30 frames: not a multiple of 4 for two levels.
    let x = inp["x_t"].narrow(1, 0, 30).unwrap();
    let a = inp["audio_feat"].narrow(1, 0, 30).unwrap();
    let err = model.forward(&x, &[3], &a, None).unwrap_err().to_string();
    assert!(err.contains("multiple of 4"), "{err}");
    let x3 = inp["x_t"].narrow(2, 0, 3).unwrap();
    let err = model
        .forward(&x3, &[3], &inp["audio_feat"], None)
        .unwrap_err()
        .to_string();
    assert!(err.contains("x_t"), "{err}");
}
