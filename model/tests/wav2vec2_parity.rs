//! Parity of the candle Wav2Vec2 with the PyTorch/Hugging Face fixtures in
//! `tests/data/wav2vec2/` (HF 50 Hz forward, both norm kinds, both weight-norm spellings)
//! and `tests/data/face/` (3DiFACE order inside the face model), plus loading and error
//! paths.

mod common;
use common::{data, load, max_abs};

use std::collections::HashMap;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facecast_model::models::wav2vec2::{normalize_audio, Wav2Vec2Config, Wav2Vec2Model};
use facecast_model::Error;

/// The face issue asks for 2e-5 per stage; the wav2vec2 issue for 1e-4.
const TOL: f32 = 2e-5;

fn check(name: &str, got: &Tensor, want: &Tensor) -> f32 {
    let d = max_abs(got, want);
    println!("{name}: max abs diff {d:.3e}");
    assert!(d <= TOL, "{name}: max abs diff {d} > {TOL}");
    d
}

fn hf_fixture(model_dir: &str, io_dir: &str) {
    let model = Wav2Vec2Model::from_pretrained_dir(data(&format!("wav2vec2/{model_dir}"))).unwrap();
    let io = load(&format!("wav2vec2/{io_dir}/fixture_io.safetensors"));
    let out = model.forward(&io["input_values"]).unwrap();
    check(
        &format!("{model_dir} extract_features"),
        &out.extract_features,
        &io["extract_features"],
    );
    let n = model.config().num_hidden_layers;
    assert_eq!(out.hidden_states.len(), n + 1);
    for i in 0..=n {
        check(
            &format!("{model_dir} hidden_states.{i}"),
            &out.hidden_states[i],
            &io[&format!("hidden_states.{i}")],
        );
    }
    check(
        &format!("{model_dir} last_hidden_state"),
        &out.last_hidden_state,
        &io["last_hidden_state"],
    );
}

#[test]
fn tiny_group_matches_hf() {
    hf_fixture("tiny_group", "tiny_group");
}

#[test]
fn tiny_group_legacy_weight_norm_keys_match_hf() {
    hf_fixture("tiny_group_legacy", "tiny_group");
}

#[test]
fn tiny_layer_stable_matches_hf() {
    hf_fixture("tiny_layer_stable", "tiny_layer_stable");
}

#[test]
fn tiny_layer_stable_legacy_weight_norm_keys_match_hf() {
    hf_fixture("tiny_layer_stable_legacy", "tiny_layer_stable");
}

/// `pytorch_model.bin` (torch.save of the legacy-spelled state dict, made by
/// scripts/fixtures/wav2vec2_fixtures.py --bin-only) through candle's PyTorch reader.
#[test]
fn tiny_group_pytorch_bin_matches_hf() {
    hf_fixture("tiny_group_bin", "tiny_group");
}

fn face_fixture(tag: &str) {
    let cfg = Wav2Vec2Config::from_hf_json(data("face/w2v_tiny_config.json")).unwrap();
    let vb = VarBuilder::from_tensors(
        load(&format!("face/{tag}.weights.safetensors")),
        DType::F32,
        &Device::Cpu,
    );
    let model = Wav2Vec2Model::load(vb.pp("audio_encoder"), &cfg).unwrap();
    let inputs = load("face/inputs.safetensors");
    let io = load(&format!("face/{tag}.io.safetensors"));
    let frame_num = io["w2v.interpolated"].dims()[1];
    let out = model.forward_3diface(&inputs["audio"], frame_num).unwrap();
    check(
        &format!("{tag} w2v.cnn_features"),
        &out.cnn_features,
        &io["w2v.cnn_features"],
    );
    check(
        &format!("{tag} w2v.interpolated"),
        out.interpolated.as_ref().unwrap(),
        &io["w2v.interpolated"],
    );
    check(
        &format!("{tag} w2v.projected"),
        &out.projected,
        &io["w2v.projected"],
    );
    for i in 0..=cfg.num_hidden_layers {
        check(
            &format!("{tag} w2v.hidden_states.{i}"),
            &out.hidden_states[i],
            &io[&format!("w2v.hidden_states.{i}")],
        );
    }
    check(
        &format!("{tag} w2v.last_hidden_state"),
        &out.last_hidden_state,
        &io["w2v.last_hidden_state"],
    );
    // The separately exposed CNN gives the same frames.
    check(
        &format!("{tag} cnn_features()"),
        &model.cnn_features(&inputs["audio"]).unwrap(),
        &io["w2v.cnn_features"],
    );
}

#[test]
fn face_m1_audio_stages_match_3diface_order() {
    face_fixture("m1");
}

#[test]
fn face_m12_audio_stages_match_3diface_order() {
    face_fixture("m12");
}

#[test]
fn processor_normalisation_matches_hf() {
    for dir in ["tiny_group", "tiny_layer_stable"] {
        let io = load(&format!("wav2vec2/{dir}/fixture_io.safetensors"));
        let raw = io["wav_raw"]
            .flatten_all()
            .unwrap()
            .to_vec1::<f32>()
            .unwrap();
        let got = normalize_audio(&raw).unwrap();
        let got = Tensor::from_vec(got, io["input_values"].dims(), &Device::Cpu).unwrap();
        check(&format!("{dir} input_values"), &got, &io["input_values"]);
    }
}

fn tiny_tensors() -> HashMap<String, Tensor> {
    load("wav2vec2/tiny_group/model.safetensors")
}

fn tiny_cfg() -> Wav2Vec2Config {
    Wav2Vec2Config::from_hf_json(data("wav2vec2/tiny_group/config.json")).unwrap()
}

#[test]
fn ctc_checkpoint_keys_with_wav2vec2_prefix_and_lm_head_load() {
    let io = load("wav2vec2/tiny_group/fixture_io.safetensors");
    let mut ts: HashMap<String, Tensor> = tiny_tensors()
        .into_iter()
        .map(|(k, v)| (format!("wav2vec2.{k}"), v))
        .collect();
    ts.insert(
        "lm_head.weight".into(),
        Tensor::zeros((32, 32), DType::F32, &Device::Cpu).unwrap(),
    );
    ts.insert(
        "lm_head.bias".into(),
        Tensor::zeros(32, DType::F32, &Device::Cpu).unwrap(),
    );
    let vb = VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu);
    let model = Wav2Vec2Model::load(vb, &tiny_cfg()).unwrap();
    let out = model.forward(&io["input_values"]).unwrap();
    check(
        "prefixed last_hidden_state",
        &out.last_hidden_state,
        &io["last_hidden_state"],
    );
}

#[test]
fn batched_input_gives_per_item_results() {
    let io = load("wav2vec2/tiny_group/fixture_io.safetensors");
    let model = Wav2Vec2Model::from_pretrained_dir(data("wav2vec2/tiny_group")).unwrap();
    let x = &io["input_values"];
    let batch = Tensor::cat(&[x, &x.affine(0.5, 0.1).unwrap()], 0).unwrap();
    let out = model.forward(&batch).unwrap();
    assert_eq!(out.last_hidden_state.dims(), &[2, 399, 32]);
    check(
        "batch item 0",
        &out.last_hidden_state.get(0).unwrap().unsqueeze(0).unwrap(),
        &io["last_hidden_state"],
    );
    let single = model.forward(&x.affine(0.5, 0.1).unwrap()).unwrap();
    check(
        "batch item 1",
        &out.last_hidden_state.get(1).unwrap(),
        &single.last_hidden_state.get(0).unwrap(),
    );
}

#[test]
fn missing_tensor_is_named() {
    let mut ts: HashMap<String, Tensor> = tiny_tensors()
        .into_iter()
        .map(|(k, v)| (format!("audio_encoder.{k}"), v))
        .collect();
    ts.remove("audio_encoder.encoder.layers.1.feed_forward.output_dense.weight");
    let vb = VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu);
    match Wav2Vec2Model::load(vb.pp("audio_encoder"), &tiny_cfg()) {
        Err(Error::MissingTensor { name }) => {
            assert_eq!(
                name,
                "audio_encoder.encoder.layers.1.feed_forward.output_dense.weight"
            )
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("loaded without a tensor"),
    }
    let mut ts = tiny_tensors();
    ts.remove("encoder.layers.1.feed_forward.output_dense.weight");
    let vb = VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu);
    let err = Wav2Vec2Model::load(vb, &tiny_cfg()).err().unwrap();
    assert_eq!(
        err.to_string(),
        "tensor `encoder.layers.1.feed_forward.output_dense.weight` is missing from the checkpoint"
    );
}

#[test]
fn missing_pos_conv_weight_names_both_spellings() {
    let mut ts = tiny_tensors();
    ts.retain(|k, _| !k.contains("pos_conv_embed.conv.parametrizations"));
    let vb = VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu);
    let msg = Wav2Vec2Model::load(vb, &tiny_cfg())
        .err()
        .unwrap()
        .to_string();
    assert!(
        msg.contains("weight_g") && msg.contains("original0"),
        "{msg}"
    );
}

#[test]
fn misshaped_tensor_reports_both_shapes() {
    let mut ts = tiny_tensors();
    ts.insert(
        "feature_projection.projection.weight".into(),
        Tensor::zeros((32, 31), DType::F32, &Device::Cpu).unwrap(),
    );
    let vb = VarBuilder::from_tensors(ts, DType::F32, &Device::Cpu);
    match Wav2Vec2Model::load(vb, &tiny_cfg()) {
        Err(Error::TensorShape {
            name,
            expected,
            found,
        }) => {
            assert_eq!(name, "feature_projection.projection.weight");
            assert_eq!(expected, vec![32, 32]);
            assert_eq!(found, vec![32, 31]);
        }
        Err(e) => panic!("wrong error {e}"),
        Ok(_) => panic!("loaded a mis-shaped tensor"),
    }
}

#[test]
fn unsupported_config_values_are_rejected() {
    let text = std::fs::read_to_string(data("wav2vec2/tiny_group/config.json")).unwrap();
    let mut v: serde_json::Value = serde_json::from_str(&text).unwrap();
    for (key, val, needle) in [
        (
            "feat_extract_norm",
            serde_json::json!("batch"),
            "feat_extract_norm",
        ),
        ("hidden_act", serde_json::json!("mish"), "hidden_act"),
        (
            "num_attention_heads",
            serde_json::json!(3),
            "num_attention_heads",
        ),
        ("add_adapter", serde_json::json!(true), "add_adapter"),
        ("model_type", serde_json::json!("hubert"), "model_type"),
        ("conv_kernel", serde_json::json!([10]), "conv_kernel"),
    ] {
        let old = v[key].clone();
        v[key] = val;
        let err = Wav2Vec2Config::from_hf_json_str(&v.to_string())
            .err()
            .unwrap();
        assert!(matches!(err, Error::Config(_)), "{key}: {err}");
        assert!(err.to_string().contains(needle), "{key}: {err}");
        v[key] = old;
    }
    assert!(Wav2Vec2Config::from_hf_json_str(&v.to_string()).is_ok());
}

#[test]
fn bad_audio_is_rejected_with_a_clear_error() {
    let model = Wav2Vec2Model::from_pretrained_dir(data("wav2vec2/tiny_group")).unwrap();
    let mut x = vec![0.1f32; 4000];
    x[1234] = f32::NAN;
    let err = model
        .forward(&Tensor::from_vec(x.clone(), (1, 4000), &Device::Cpu).unwrap())
        .err()
        .unwrap();
    assert!(
        err.to_string().contains("sample 1234") && err.to_string().contains("NaN"),
        "{err}"
    );
    x[1234] = f32::INFINITY;
    let err = model
        .forward(&Tensor::from_vec(x, 4000, &Device::Cpu).unwrap())
        .err()
        .unwrap();
    assert!(err.to_string().contains("inf"), "{err}");
    let err = model
        .forward(&Tensor::zeros((1, 10), DType::F32, &Device::Cpu).unwrap())
        .err()
        .unwrap();
    assert!(err.to_string().contains("at least 20"), "{err}");
    assert!(model
        .forward_3diface(
            &Tensor::zeros((1, 4000), DType::F32, &Device::Cpu).unwrap(),
            0
        )
        .is_err());
    assert!(model
        .forward(&Tensor::zeros((1, 1, 4000), DType::F32, &Device::Cpu).unwrap())
        .is_err());
}
