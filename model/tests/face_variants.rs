//! Face denoiser configurations beyond the official fixtures (norm kinds, no activation, zeros /
//! replicate / circular padding, three levels, other sizes), against torch layers
//! (tests/data/variants, made by scripts/fixtures/make_unet_variants.py).

mod common;
use common::{data, load, max_abs};

use candle_core::Device;
use facecast_model::models::face_unet::FaceUnet;
use facecast_model::models::manifest::face_config_from_args;
use facecast_model::models::unet_blocks::WeightMap;

fn check(name: &str) {
    let all: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("variants/configs.json")).unwrap())
            .unwrap();
    let p = &all[name];
    let cfg = face_config_from_args(p, p["audio_dim"].as_u64().unwrap() as usize).unwrap();
    let w = WeightMap::new(load(&format!("variants/{name}.weights.safetensors")));
    cfg.cross_check(&w).unwrap();
    let model = FaceUnet::load(&cfg, &w, &Device::Cpu).unwrap();
    let io = load(&format!("variants/{name}.io.safetensors"));
    let t: Vec<usize> = io["t"]
        .to_vec1::<i64>()
        .unwrap()
        .iter()
        .map(|&v| v as usize)
        .collect();
    let out = model
        .forward(&io["x_t"], &t, &io["audio_feat"], &io["one_hot"])
        .unwrap();
    let e = max_abs(&out, &io["out"]);
    println!("{name}: max abs error {e:.3e}");
    assert!(e <= 1e-5, "{name}: {e}");
}

#[test]
fn face_group_norm_leakyrelu_zeros_padding_three_levels() {
    check("face_group_leaky_zeros");
}

#[test]
fn face_batch_norm_no_activation_replicate_padding() {
    check("face_batch_noact_replicate");
}

#[test]
fn face_instance_norm_sigmoid_circular_padding() {
    check("face_instance_sigmoid_circular");
}
