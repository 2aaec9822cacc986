//! Sizes read from headers and manifests are checked before anything is built from them: each
//! limit gives an error naming the field, the value and the accepted range, instead of an
//! allocation that aborts the process (or a model that silently computes something else).

mod common;

use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use common::data;
use facecast_model::diffusion::{NoiseConfig, NoiseSchedule};
use facecast_model::models::manifest::{
    convert_checkpoint, load_manifest, read_tensors, ModelManifest,
};
use facecast_model::models::unet_blocks::WeightMap;
use facecast_model::models::wav2vec2::Wav2Vec2Config;
use facecast_model::synth::Bundle;
use serde_json::{json, Value};

fn dir(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("facecast-limits-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d
}

const FACE_PARAMS: &str = "motion_model:\n  target: model.cond_model_for_win30.diffnoise_2_motion_concat_w_audio_cond.unet_w_cond_mask\n  params:\n    in_channel: 30\n    out_channel: 30\n    ch: CH\n    ch_multi: [1, 2]\n    activation: swish\n    norm: None\n    padding_type: reflect\n    num_identity_classes: 8\n";

fn diffusion(steps: &str, noise: &str) -> String {
    format!("diffusion:\n  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion\n  params:\n    noise_schedule: cosine\n    diffusion_steps: {steps}\n    model_mean_type: START_X\n    model_var_type: FIXED_SMALL\n{noise}")
}

fn face_args(d: &Path, name: &str, ch: &str, steps: &str, noise: &str) -> PathBuf {
    let p = d.join(name);
    let text = FACE_PARAMS.replace("CH", ch) + &diffusion(steps, noise);
    std::fs::write(&p, text).unwrap();
    p
}

fn message(r: facecast_model::Result<impl Sized>) -> String {
    match r {
        Ok(_) => panic!("accepted"),
        Err(e) => e.to_string(),
    }
}

fn check(msg: &str, want: &str) {
    assert!(msg.contains(want), "expected `{want}` in: {msg}");
}

/// The fixture face model converted into `d/face`; its manifest path.
fn converted_face(d: &Path) -> PathBuf {
    let args = face_args(d, "face_args.yml", "16", "10", "");
    convert_checkpoint(
        &data("face/m12.weights.safetensors"),
        Some(&args),
        &d.join("face"),
    )
    .unwrap();
    d.join("face/manifest.json")
}

#[test]
fn manifest_sizes_are_bounded() {
    let d = dir("manifest");
    let path = converted_face(&d);
    let good: Value = serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
    assert!(ModelManifest::read(&path).is_ok());
    let cases: Vec<(&str, Value, &str)> = vec![
        (
            "/diffusion/diffusion_steps",
            json!(1_000_000_000u64),
            "`diffusion_steps` is 1000000000, outside the accepted 2..=10000",
        ),
        (
            "/face/in_channel",
            json!(1_000_000_000u64),
            "`face in_channel` is 1000000000, outside the accepted 1..=65536",
        ),
        (
            "/face/out_channel",
            json!(0),
            "`face out_channel` is 0, outside the accepted 1..=65536",
        ),
        (
            "/face/ch",
            json!(1_000_000),
            "`face ch` is 1000000, outside the accepted 1..=4096",
        ),
        (
            "/face/ch_multi",
            json!(vec![1; 100]),
            "`face ch_multi length` is 100, outside the accepted 1..=8",
        ),
        (
            "/face/ch_multi",
            json!([1, 1000]),
            "`face ch_multi[1]` is 1000, outside the accepted 1..=64",
        ),
        (
            "/face/num_identity_classes",
            json!(1u64 << 40),
            "`face num_identity_classes` is 1099511627776, outside the accepted 0..=4096",
        ),
        (
            "/face/audio_dim",
            json!(0),
            "`face audio_dim` is 0, outside the accepted 1..=8192",
        ),
        (
            "/noise",
            serde_json::to_value(NoiseConfig::Gaussian { std: 1e6 }).unwrap(),
            "`noise std` is 1000000, outside the accepted 0..=100",
        ),
    ];
    for (pointer, value, want) in cases {
        let mut m = good.clone();
        match m.pointer_mut(pointer) {
            Some(v) => *v = value,
            None => m["noise"] = value,
        }
        std::fs::write(&path, serde_json::to_string(&m).unwrap()).unwrap();
        let e = message(ModelManifest::read(&path));
        check(&e, want);
        check(&e, "manifest.json");
        check(&message(load_manifest(&path, &Device::Cpu)), want);
    }
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn args_yml_sizes_are_bounded() {
    let d = dir("args");
    let w = data("face/m12.weights.safetensors");
    let convert = |args: &Path| message(convert_checkpoint(&w, Some(args), &d.join("out")));
    let e = convert(&face_args(&d, "a.yml", "16", "1000000000", ""));
    check(
        &e,
        "`diffusion_steps` is 1000000000, outside the accepted 2..=10000",
    );
    check(&e, "a.yml");
    check(
        &convert(&face_args(&d, "b.yml", "16", "1e9", "")),
        "`diffusion_steps` is 1000000000.0, not a non-negative integer",
    );
    check(
        &convert(&face_args(&d, "c.yml", "100000", "10", "")),
        "`face ch` is 100000, outside the accepted 1..=4096",
    );
    let noise = "    noise_cfg:\n      target: utils.noise.random_Noise\n      params:\n        std_scale: 1e300\n";
    check(
        &convert(&face_args(&d, "d.yml", "16", "10", noise)),
        "`noise std_scale` is inf, outside the accepted 0..=100",
    );
    let many = face_args(&d, "e.yml", "16", "10", "")
        .to_string_lossy()
        .to_string();
    let text = std::fs::read_to_string(&many)
        .unwrap()
        .replace("ch_multi: [1, 2]", &format!("ch_multi: {:?}", vec![1; 50]));
    std::fs::write(&many, text).unwrap();
    check(
        &convert(Path::new(&many)),
        "`ch_multi` has 50 entries, outside the accepted 1..=8",
    );
    assert!(!d.join("out/manifest.json").exists());
    std::fs::remove_dir_all(&d).unwrap();
}

#[test]
fn a_schedule_of_a_billion_steps_is_refused_before_it_is_allocated() {
    for s in [NoiseSchedule::Cosine, NoiseSchedule::Linear] {
        check(
            &message(s.betas(1_000_000_000)),
            "`diffusion_steps` is 1000000000, outside the accepted 2..=10000",
        );
    }
    assert_eq!(NoiseSchedule::Cosine.betas(10_000).unwrap().len(), 10_000);
}

/// `src` with the stored dtype of tensor `name` changed from F32 to `to` in the header (same
/// byte length, so the data is reinterpreted, as a damaged or hostile file would be).
fn retyped(src: &Path, name: &str, to: &str, out: &Path) {
    let mut bytes = std::fs::read(src).unwrap();
    let n = u64::from_le_bytes(bytes[..8].try_into().unwrap()) as usize;
    let header = std::str::from_utf8(&bytes[8..8 + n]).unwrap();
    let from = format!("\"{name}\":{{\"dtype\":\"F32\"");
    let at = header
        .find(&from)
        .unwrap_or_else(|| panic!("{name} in {header}"));
    let new = format!("\"{name}\":{{\"dtype\":\"{to}\"");
    assert_eq!(from.len(), new.len());
    bytes[8 + at..8 + at + new.len()].copy_from_slice(new.as_bytes());
    std::fs::write(out, bytes).unwrap();
}

#[test]
fn a_weight_stored_with_an_integer_dtype_is_an_error_naming_it() {
    let d = dir("dtype");
    let manifest = converted_face(&d);
    let weights = d.join("face/model.safetensors");
    let original = d.join("original.safetensors");
    std::fs::copy(&weights, &original).unwrap();
    assert!(load_manifest(&manifest, &Device::Cpu).is_ok());
    let name = "decoder.out_embed.weight";
    // The bytes are F32 values; declared I32 they would be read as integers and converted.
    retyped(&original, name, "I32", &weights);
    let t = read_tensors(&weights).unwrap();
    assert_eq!(t[name].dtype(), DType::I32);
    let e = message(load_manifest(&manifest, &Device::Cpu));
    check(&e, &format!("tensor `{name}` is stored as I32"));
    check(&e, "model.safetensors");
    let e = message(convert_checkpoint(&weights, None, &d.join("again")));
    check(&e, &format!("tensor `{name}` is stored as I32"));
    // An audio encoder tensor (read through candle's VarBuilder, not the U-Net loader).
    let w2v = t
        .keys()
        .find(|k| k.starts_with("audio_encoder.") && k.ends_with("weight"))
        .unwrap()
        .clone();
    retyped(&original, &w2v, "I32", &weights);
    check(
        &message(load_manifest(&manifest, &Device::Cpu)),
        &format!("tensor `{w2v}` is stored as I32"),
    );
    // The U-Net loader itself refuses one too.
    let w = WeightMap::from_vec(vec![(
        "x".to_string(),
        Tensor::zeros((2, 2), DType::U32, &Device::Cpu).unwrap(),
    )]);
    check(
        &message(w.get("x", &[2, 2], &Device::Cpu)),
        "tensor `x` is stored as U32",
    );
    std::fs::remove_dir_all(&d).unwrap();
}

fn wav2vec2_config(change: impl Fn(&mut Value)) -> String {
    let mut v: Value =
        serde_json::from_str(&std::fs::read_to_string(data("face/w2v_tiny_config.json")).unwrap())
            .unwrap();
    change(&mut v);
    message(Wav2Vec2Config::from_hf_json_str(&v.to_string()))
}

#[test]
fn wav2vec2_config_sizes_are_bounded() {
    assert!(Wav2Vec2Config::from_hf_json(data("face/w2v_tiny_config.json")).is_ok());
    let cases: Vec<(&str, Value, &str)> = vec![
        (
            "num_hidden_layers",
            json!(1_000_000_000u64),
            "`num_hidden_layers` is 1000000000, outside the accepted 1..=128",
        ),
        (
            "hidden_size",
            json!(1_000_000),
            "`hidden_size` is 1000000, outside the accepted 1..=8192",
        ),
        (
            "intermediate_size",
            json!(1u64 << 40),
            "`intermediate_size` is 1099511627776, outside the accepted 1..=65536",
        ),
        (
            "num_attention_heads",
            json!(100_000),
            "`num_attention_heads` is 100000, outside the accepted 1..=256",
        ),
        (
            "conv_dim",
            json!(vec![32; 100]),
            "`conv_dim length` is 100, outside the accepted 1..=16",
        ),
        (
            "conv_stride",
            json!([5, 2, 2, 2, 2, 2, 1_000_000]),
            "`conv_stride[6]` is 1000000, outside the accepted 1..=64",
        ),
        (
            "conv_stride",
            json!([64, 64, 64, 2, 2, 2, 2]),
            "`total conv_stride` is 4194304, outside the accepted 1..=16000",
        ),
        (
            "conv_kernel",
            json!([10, 3, 3, 3, 3, 2, 100_000]),
            "`conv_kernel[6]` is 100000, outside the accepted 1..=1024",
        ),
        (
            "num_conv_pos_embeddings",
            json!(1_000_000_000u64),
            "`num_conv_pos_embeddings` is 1000000000, outside the accepted 1..=1024",
        ),
        (
            "layer_norm_eps",
            json!(1e30),
            "`layer_norm_eps` is 1000000000000000000000000000000, outside the accepted (0, 1]",
        ),
    ];
    for (field, value, want) in cases {
        check(&wav2vec2_config(|v| v[field] = value.clone()), want);
    }
}

#[test]
fn bundle_guidance_and_identity_are_bounded() {
    let d = dir("bundle");
    let path = d.join("holistic.json");
    let write = |guidance: f64, identity: u64| {
        let b = json!({"format": "facecast-holistic", "version": 1, "face": "f.json",
            "audio_encoder": "w.json", "face_layout": {"groups": [{"kind": "jaw"}]},
            "guidance": guidance, "identity": identity});
        std::fs::write(&path, b.to_string()).unwrap();
    };
    write(0.5, 2);
    assert!(Bundle::read(&path).is_ok());
    write(1e30, 2);
    check(
        &message(Bundle::read(&path)),
        "`guidance` is 1000000000000000000000000000000, outside the accepted 0..=10",
    );
    write(-1.0, 2);
    check(&message(Bundle::read(&path)), "`guidance` is -1");
    write(1.0, 1 << 40);
    check(
        &message(Bundle::read(&path)),
        "`identity` is 1099511627776, outside the accepted 0..=4095",
    );
    std::fs::remove_dir_all(&d).unwrap();
}

// ---------------------------------------------------------------------------------------------
// PyTorch checkpoints: a minimal zip (stored, no compression) holding one tensor's pickle.

fn crc32(data: &[u8]) -> u32 {
    let mut crc = !0u32;
    for b in data {
        crc ^= *b as u32;
        for _ in 0..8 {
            crc = if crc & 1 != 0 {
                (crc >> 1) ^ 0xEDB8_8320
            } else {
                crc >> 1
            };
        }
    }
    !crc
}

fn zip(entries: &[(&str, Vec<u8>)]) -> Vec<u8> {
    let mut out = Vec::new();
    let mut central = Vec::new();
    for (name, data) in entries {
        let offset = out.len() as u32;
        let crc = crc32(data);
        let common = |v: &mut Vec<u8>| {
            v.extend(20u16.to_le_bytes()); // version needed
            v.extend(0u16.to_le_bytes()); // flags
            v.extend(0u16.to_le_bytes()); // stored
            v.extend(0u16.to_le_bytes()); // time
            v.extend(0x21u16.to_le_bytes()); // date
            v.extend(crc.to_le_bytes());
            v.extend((data.len() as u32).to_le_bytes());
            v.extend((data.len() as u32).to_le_bytes());
            v.extend((name.len() as u16).to_le_bytes());
            v.extend(0u16.to_le_bytes()); // extra
        };
        out.extend(0x0403_4b50u32.to_le_bytes());
        common(&mut out);
        out.extend(name.as_bytes());
        out.extend(data);
        central.extend(0x0201_4b50u32.to_le_bytes());
        central.extend(20u16.to_le_bytes()); // made by
        common(&mut central);
        central.extend(0u16.to_le_bytes()); // comment
        central.extend(0u16.to_le_bytes()); // disk
        central.extend(0u16.to_le_bytes()); // internal attributes
        central.extend(0u32.to_le_bytes()); // external attributes
        central.extend(offset.to_le_bytes());
        central.extend(name.as_bytes());
    }
    let cd_offset = out.len() as u32;
    out.extend(&central);
    out.extend(0x0605_4b50u32.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out.extend((entries.len() as u16).to_le_bytes());
    out.extend((entries.len() as u16).to_le_bytes());
    out.extend((central.len() as u32).to_le_bytes());
    out.extend(cd_offset.to_le_bytes());
    out.extend(0u16.to_le_bytes());
    out
}

/// `torch.save({"w": tensor})` of a float tensor of `shape` whose storage holds `storage` floats
/// (pickle protocol 2, as torch writes it).
fn pth(shape: [u32; 2], storage: u16, values: &[f32]) -> Vec<u8> {
    let text = |p: &mut Vec<u8>, s: &str| {
        p.push(b'X');
        p.extend((s.len() as u32).to_le_bytes());
        p.extend(s.as_bytes());
    };
    let int = |p: &mut Vec<u8>, v: u32| {
        p.push(b'J');
        p.extend((v as i32).to_le_bytes());
    };
    let mut p = vec![0x80, 2, b'}', b'('];
    text(&mut p, "w");
    p.extend(b"ctorch._utils\n_rebuild_tensor_v2\n((");
    text(&mut p, "storage");
    p.extend(b"ctorch\nFloatStorage\n");
    text(&mut p, "0");
    text(&mut p, "cpu");
    p.push(b'M');
    p.extend(storage.to_le_bytes());
    p.extend(b"tQK\x00"); // TUPLE, BINPERSID, offset 0
    int(&mut p, shape[0]);
    int(&mut p, shape[1]);
    p.push(0x86); // TUPLE2
    int(&mut p, shape[1]);
    int(&mut p, 1);
    p.push(0x86);
    p.push(0x89); // False
    p.extend(b"ccollections\nOrderedDict\n)RtRu.");
    let data: Vec<u8> = values.iter().flat_map(|v| v.to_le_bytes()).collect();
    zip(&[
        ("t/data.pkl", p),
        ("t/byteorder", b"little".to_vec()),
        ("t/data/0", data),
        ("t/version", b"3\n".to_vec()),
    ])
}

#[test]
fn a_checkpoint_declaring_more_than_its_storage_is_refused_before_reading() {
    let d = dir("pth");
    let good = d.join("good.pt");
    std::fs::write(&good, pth([2, 2], 4, &[1.0, 2.0, 3.0, 4.0])).unwrap();
    let t = read_tensors(&good).unwrap();
    assert_eq!(
        t["w"].to_vec2::<f32>().unwrap(),
        vec![vec![1.0, 2.0], vec![3.0, 4.0]]
    );
    // 65535 × 65535 floats (17 GB) over a storage of 4: reading it would allocate all of it.
    let huge = d.join("huge.pt");
    std::fs::write(&huge, pth([65_535, 65_535], 4, &[1.0, 2.0, 3.0, 4.0])).unwrap();
    let e = message(read_tensors(&huge));
    check(&e, "tensor `w`: shape [65535, 65535]");
    check(&e, "huge.pt");
    // A storage that claims more than the file holds.
    let long = d.join("long.pt");
    std::fs::write(&long, pth([2, 2], 60_000, &[1.0, 2.0, 3.0, 4.0])).unwrap();
    check(&message(read_tensors(&long)), "tensor `w`: shape [2, 2]");
    std::fs::remove_dir_all(&d).unwrap();
}

// ---------------------------------------------------------------------------------------------
// WAV headers

/// A 16-bit PCM WAV file whose header declares `rate` Hz and `channels` channels over `frames`
/// frames of silence.
fn wav(path: &Path, rate: u32, channels: u16, frames: usize) {
    let data_len = frames * channels as usize * 2;
    let mut b = Vec::new();
    b.extend(b"RIFF");
    b.extend(((36 + data_len) as u32).to_le_bytes());
    b.extend(b"WAVEfmt ");
    b.extend(16u32.to_le_bytes());
    b.extend(1u16.to_le_bytes());
    b.extend(channels.to_le_bytes());
    b.extend(rate.to_le_bytes());
    b.extend((rate * channels as u32 * 2).to_le_bytes());
    b.extend((channels * 2).to_le_bytes());
    b.extend(16u16.to_le_bytes());
    b.extend(b"data");
    b.extend((data_len as u32).to_le_bytes());
    b.resize(b.len() + data_len, 0);
    std::fs::write(path, b).unwrap();
}

#[test]
fn wav_sample_rates_and_channel_counts_are_bounded() {
    use facecast_engine::audio::read_audio;
    let d = dir("wav");
    let p = d.join("a.wav");
    // 80 kB declaring 1 Hz: 40 000 s of audio after resampling to 16 kHz.
    wav(&p, 1, 1, 40_000);
    let e = read_audio(&p).unwrap_err().to_string();
    check(
        &e,
        "the WAV header declares a sample rate of 1 Hz, outside the accepted 4000..=768000 Hz",
    );
    wav(&p, 3_999, 1, 100);
    check(&read_audio(&p).unwrap_err().to_string(), "3999 Hz");
    wav(&p, 1_000_000, 1, 100);
    check(&read_audio(&p).unwrap_err().to_string(), "1000000 Hz");
    for channels in [27, 100, 30_000] {
        wav(&p, 16_000, channels, 10);
        let e = read_audio(&p).unwrap_err().to_string();
        check(
            &e,
            &format!("the WAV header declares {channels} channels, outside the accepted 1..=26"),
        );
    }
    for (rate, channels) in [(4_000, 1), (768_000, 2), (16_000, 26)] {
        wav(&p, rate, channels, 10);
        let c = read_audio(&p).unwrap();
        assert_eq!((c.sample_rate, c.channels), (rate, channels as usize));
    }
    std::fs::remove_dir_all(&d).unwrap();
}
