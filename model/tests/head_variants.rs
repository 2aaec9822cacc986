//! Head denoiser configurations beyond the official fixtures (Layer / batchfalse / instancefalse
//! norms, relu / no activation, identity one-hot, final activation, zeros padding, uneven
//! ch_multi), against torch layers (tests/data/variants, scripts/fixtures/make_unet_variants.py).
//! One of them is stored as a torch `.pt` and goes through the PyTorch reader and `convert`.

mod common;
use common::{data, load, max_abs};

use candle_core::Device;
use facecast_model::models::head_unet::HeadUnet;
use facecast_model::models::manifest::{
    convert_checkpoint, head_config_from_args, load_manifest, read_tensors, LoadedModel, ModelKind,
};
use facecast_model::models::unet_blocks::WeightMap;

fn run(model: &HeadUnet, name: &str) -> f32 {
    let io = load(&format!("variants/{name}.io.safetensors"));
    let t: Vec<usize> = io["t"]
        .to_vec1::<i64>()
        .unwrap()
        .iter()
        .map(|&v| v as usize)
        .collect();
    let oh = model.config().use_identity.then_some(&io["one_hot"]);
    let out = model
        .forward(&io["x_t"], &t, &io["audio_feat"], oh)
        .unwrap();
    max_abs(&out, &io["out"])
}

fn config(name: &str) -> facecast_model::models::head_unet::HeadUnetConfig {
    let all: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(data("variants/configs.json")).unwrap())
            .unwrap();
    head_config_from_args(&all[name]).unwrap()
}

fn check(name: &str) {
    let cfg = config(name);
    let w = WeightMap::new(load(&format!("variants/{name}.weights.safetensors")));
    cfg.cross_check(&w).unwrap();
    let model = HeadUnet::load(&cfg, &w, &Device::Cpu).unwrap();
    let e = run(&model, name);
    println!("{name}: max abs error {e:.3e}");
    assert!(e <= 1e-5, "{name}: {e}");
}

#[test]
fn head_batchfalse_norm_zeros_padding_one_level() {
    check("head_batchfalse_swish_zeros");
}

#[test]
fn head_instancefalse_norm_no_activation() {
    check("head_instancefalse_noact_reflect");
}

#[test]
fn head_pt_checkpoint_layer_norm_relu_identity_final_activation() {
    let name = "head_layer_relu_identity_finalact";
    // candle's PyTorch reader: flat state dict, shared PE storage, int64 counters absent here.
    let w = WeightMap::new(read_tensors(&data(&format!("variants/{name}.pt"))).unwrap());
    assert!(w.contains("decoder.style_map.weight"));
    assert!(w.contains("decoder.out_embed.0.weight"));
    let cfg = config(name);
    cfg.cross_check(&w).unwrap();
    let model = HeadUnet::load(&cfg, &w, &Device::Cpu).unwrap();
    let e = run(&model, name);
    println!("{name} (.pt): max abs error {e:.3e}");
    assert!(e <= 1e-5, "{name}: {e}");
}

#[test]
fn convert_pt_with_args_yml_writes_safetensors_and_manifest() {
    let name = "head_layer_relu_identity_finalact";
    let dir = std::env::temp_dir().join(format!("facecast-convert-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&dir);
    std::fs::create_dir_all(&dir).unwrap();
    let args = dir.join("args.yml");
    // The layout of an OmegaConf dump of the training args (only the sections read).
    std::fs::write(
        &args,
        "motion_model:\n  target: model.conv_head_model.conv_concat_w_audio_cond_skip.in_to_motion_unet_w_audio_cond_with_cond_mask\n  params:\n    in_channel: 4\n    out_channel: 3\n    ch: 8\n    ch_multi:\n    - 1\n    - 2\n    - 2\n    - 3\n    activation: relu\n    norm: Layer\n    padding_type: reflect\n    use_identity: true\n    num_identity_classes: 8\n    final_activation: swish\n    num_compression: 1\ndiffusion:\n  target: diffusion.masked_head_diffuse_w_cust_noise_losses_noclamp.GaussianDiffusion\n  params:\n    noise_schedule: cosine\n    diffusion_steps: 500\n    model_mean_type: START_X\n    model_var_type: FIXED_SMALL\n    rescale_timesteps: false\n    noise_cfg:\n      target: diffusion.Disp_noise_sampler.random_Noise\n      params:\n        std_scale: 0.02\nbatch_size: 64\n",
    )
    .unwrap();
    let out = dir.join("out");
    let m = convert_checkpoint(&data(&format!("variants/{name}.pt")), Some(&args), &out).unwrap();
    assert_eq!(m.kind, ModelKind::Head);
    let d = m.diffusion.clone().unwrap();
    assert_eq!(d.diffusion_steps, 500);
    assert!(!d.clip_denoised, "noclamp target");
    assert_eq!(
        m.noise,
        Some(facecast_model::diffusion::NoiseConfig::Uniform { std_scale: 0.02 })
    );
    let (m2, _w, model) = load_manifest(&out.join("manifest.json"), &Device::Cpu).unwrap();
    assert_eq!(m2, m);
    let LoadedModel::Head(model) = model else {
        panic!("expected a head model")
    };
    let e = run(&model, name);
    assert!(e <= 1e-5, "converted model: {e}");

    // A wrong args.yml is refused, naming the mismatch.
    let bad = std::fs::read_to_string(&args)
        .unwrap()
        .replace("    ch: 8\n", "    ch: 16\n");
    std::fs::write(&args, bad).unwrap();
    let err = convert_checkpoint(
        &data(&format!("variants/{name}.pt")),
        Some(&args),
        &dir.join("bad"),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("ch (width)"), "{err}");
    assert!(!dir.join("bad/manifest.json").exists());

    // Without args.yml the norm kind of this checkpoint (GroupNorm with 1 group) cannot be read
    // from the shapes: refused, asking for args.yml.
    let err = convert_checkpoint(
        &data(&format!("variants/{name}.pt")),
        None,
        &dir.join("inferred"),
    )
    .unwrap_err()
    .to_string();
    assert!(err.contains("args.yml"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn missing_and_corrupt_checkpoints_are_clear_errors() {
    let err = read_tensors(&data("variants/does_not_exist.pt"))
        .unwrap_err()
        .to_string();
    assert!(err.contains("does_not_exist.pt"), "{err}");
    let dir = std::env::temp_dir().join(format!("facecast-corrupt-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let p = dir.join("model.pt");
    std::fs::write(&p, b"not a zip").unwrap();
    let err = read_tensors(&p).unwrap_err().to_string();
    assert!(err.contains("PyTorch checkpoint"), "{err}");
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn convert_without_args_yml_uses_shapes_and_official_defaults() {
    // The official head fixture m124 (swish, no norm, reflect: the official defaults).
    let src = data("head");
    let dir =
        std::env::temp_dir().join(format!("facecast-convert-inferred-{}", std::process::id()));
    let m = convert_checkpoint(&src.join("m124.weights.safetensors"), None, &dir).unwrap();
    assert!(m.config_source.contains("inferred"));
    let h = m.head.clone().unwrap();
    assert_eq!(
        (h.ch, h.ch_multi.clone(), h.in_channel, h.use_identity),
        (16, vec![1, 2, 4], 4, false)
    );
    let (_, _, model) = load_manifest(&dir.join("manifest.json"), &Device::Cpu).unwrap();
    let LoadedModel::Head(model) = model else {
        panic!("expected a head model")
    };
    let inp = load("head/inputs.safetensors");
    let io = load("head/m124.io.safetensors");
    let out = model
        .forward(&inp["x_t"], &[123], &inp["audio_feat"], None)
        .unwrap();
    assert!(max_abs(&out, &io["out_cond"]) <= 1e-5);
    let _ = std::fs::remove_dir_all(&dir);
}
