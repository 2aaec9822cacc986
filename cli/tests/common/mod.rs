//! Shared by the binary's end-to-end tests: the fixtures (model/tests/common), the fixtures' small
//! random models converted and bundled with `facecast convert` / `facecast bundle`, and a
//! speech-like WAV file.
#![allow(dead_code)]

use std::path::{Path, PathBuf};
use std::process::Command;

#[path = "../../../model/tests/common/mod.rs"]
mod fixtures;
pub use fixtures::*;

pub fn facecast(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("run facecast");
    if !out.status.success() {
        panic!(
            "facecast {args:?} failed:\n{}",
            String::from_utf8_lossy(&out.stderr)
        );
    }
    out
}

/// `facecast ARGS`, whatever its exit status.
pub fn facecast_output(args: &[&str]) -> std::process::Output {
    Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(args)
        .env_remove("RUST_BACKTRACE")
        .output()
        .expect("run facecast")
}

/// `facecast ARGS`, which must fail without a panic; its stderr.
pub fn facecast_fails(args: &[&str]) -> String {
    let o = facecast_output(args);
    let err = String::from_utf8_lossy(&o.stderr).into_owned();
    assert!(!o.status.success(), "facecast {args:?} succeeded:\n{err}");
    assert!(!err.contains("panicked"), "{err}");
    err
}

const DIFFUSION: &str = "diffusion:\n  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion\n  params:\n    noise_schedule: cosine\n    diffusion_steps: 10\n    model_mean_type: START_X\n    model_var_type: FIXED_SMALL\n";

/// Converted fixture models and their bundle in a fresh folder, and `speech.wav` (2.2 s, 44.1 kHz stereo).
pub fn model_dir(name: &str) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("facecast-cli-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let face_args = dir.join("face_args.yml");
    std::fs::write(&face_args, format!("motion_model:\n  target: model.cond_model_for_win30.diffnoise_2_motion_concat_w_audio_cond.unet_w_cond_mask\n  params:\n    in_channel: 30\n    out_channel: 30\n    ch: 16\n    ch_multi: [1, 2]\n    activation: swish\n    norm: None\n    padding_type: reflect\n    num_identity_classes: 8\n{DIFFUSION}")).unwrap();
    let head_args = dir.join("head_args.yml");
    std::fs::write(&head_args, format!("motion_model:\n  target: model.conv_head_model.conv_concat_w_audio_cond_skip.in_to_motion_unet_w_audio_cond_with_cond_mask\n  params:\n    in_channel: 4\n    out_channel: 3\n    ch: 16\n    ch_multi: [1, 2, 4]\n    activation: swish\n    norm: None\n    padding_type: reflect\n    use_identity: False\n{DIFFUSION}")).unwrap();
    let d = |p: &Path| p.to_str().unwrap().to_string();
    facecast(&[
        "convert",
        &d(&data("face/m12.weights.safetensors")),
        "--args",
        &d(&face_args),
        "-o",
        &d(&dir.join("face")),
    ]);
    facecast(&[
        "convert",
        &d(&data("head/m124.weights.safetensors")),
        "--args",
        &d(&head_args),
        "-o",
        &d(&dir.join("head")),
    ]);
    let bundle = dir.join("holistic.json");
    facecast(&[
        "bundle",
        "--face",
        &d(&dir.join("face/manifest.json")),
        "--audio-encoder",
        &d(&data("face/w2v_tiny_config.json")),
        "--head",
        &d(&dir.join("head/manifest.json")),
        "--identity",
        "2",
        "-o",
        &d(&bundle),
    ]);
    // 2.2 s of the fixtures' speech-like signal, as a 44.1 kHz stereo file (exercises resampling).
    let t =
        facecast_model::models::manifest::read_tensors(&data("face/inputs.safetensors")).unwrap();
    let mono = t["wav_raw"]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let up = facecast_engine::audio::resample_offline(&mono, 16_000, 44_100).unwrap();
    let wav = dir.join("speech.wav");
    let spec = hound::WavSpec {
        channels: 2,
        sample_rate: 44_100,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&wav, spec).unwrap();
    for s in up {
        let v = (s.clamp(-1.0, 1.0) * 32_767.0) as i16;
        w.write_sample(v).unwrap();
        w.write_sample(v).unwrap();
    }
    w.finalize().unwrap();
    (bundle, wav)
}

/// The first `seconds` of `assets/speech/hello.wav` (12 s of real speech) as a WAV in `dir`.
pub fn hello_clip(dir: &Path, seconds: f64) -> PathBuf {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/speech/hello.wav");
    let mut r = hound::WavReader::open(&src).unwrap();
    let spec = r.spec();
    let n = (seconds * spec.sample_rate as f64) as usize * spec.channels as usize;
    let out = dir.join(format!("speech-{seconds}s.wav"));
    let mut w = hound::WavWriter::create(&out, spec).unwrap();
    for v in r.samples::<i16>().take(n) {
        w.write_sample(v.unwrap()).unwrap();
    }
    w.finalize().unwrap();
    out
}

/// A fresh folder `facecast-<tag>-<pid>-<name>` in the temp dir holding [`hello_clip`] of
/// `seconds`: (folder, WAV).
pub fn speech_dir(tag: &str, name: &str, seconds: f64) -> (PathBuf, PathBuf) {
    let dir = std::env::temp_dir().join(format!("facecast-{tag}-{}-{name}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let wav = hello_clip(&dir, seconds);
    (dir, wav)
}

/// A fresh folder for one test, removed when the test passes (kept to look at when it fails).
pub struct Scratch(PathBuf);

impl std::ops::Deref for Scratch {
    type Target = Path;
    fn deref(&self) -> &Path {
        &self.0
    }
}

impl Drop for Scratch {
    fn drop(&mut self) {
        if !std::thread::panicking() {
            let _ = std::fs::remove_dir_all(&self.0);
        }
    }
}

/// `facecast-<suite>-<pid>-<name>` in the temp folder, empty.
pub fn scratch(suite: &str, name: &str) -> Scratch {
    let d = std::env::temp_dir().join(format!("facecast-{suite}-{}-{name}", std::process::id()));
    let _ = std::fs::remove_dir_all(&d);
    std::fs::create_dir_all(&d).unwrap();
    Scratch(d)
}
