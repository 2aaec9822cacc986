//! The `facecast` binary end to end on the fixtures' small random models: convert the checkpoints,
//! bundle them, render, edit, and stream to a UDP socket in the test.

use std::net::UdpSocket;
use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Duration;

use facecast_protocol::osc::{Decoder, OscConfig};
use facecast_protocol::Recording;

fn data(p: &str) -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data")
        .join(p)
}

fn facecast(args: &[&str]) -> std::process::Output {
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

const DIFFUSION: &str = "diffusion:\n  target: diffusion.motiondiffuse_w_cust_noise_losses.GaussianDiffusion\n  params:\n    noise_schedule: cosine\n    diffusion_steps: 10\n    model_mean_type: START_X\n    model_var_type: FIXED_SMALL\n";

/// Converted fixture models and their bundle, made once per test binary run.
fn model_dir(name: &str) -> (PathBuf, PathBuf) {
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
        facecast_runtime::models::manifest::read_tensors(&data("face/inputs.safetensors")).unwrap();
    let mono = t["wav_raw"]
        .flatten_all()
        .unwrap()
        .to_vec1::<f32>()
        .unwrap();
    let up = facecast_runtime::audio::resample_offline(&mono, 16_000, 44_100).unwrap();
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

#[test]
fn render_then_edit_keeps_the_kept_frames() {
    let (bundle, wav) = model_dir("render");
    let dir = bundle.parent().unwrap();
    let a = dir.join("a.json");
    let (b, w, s) = (
        bundle.to_str().unwrap(),
        wav.to_str().unwrap(),
        a.to_str().unwrap(),
    );
    facecast(&[
        "render",
        w,
        "-o",
        s,
        "--model",
        b,
        "--seed",
        "3",
        "--csv",
        dir.join("a.csv").to_str().unwrap(),
    ]);
    let rec = Recording::load(&a).unwrap();
    assert_eq!(rec.frames().len(), 66);
    assert_eq!(rec.layout().len(), 33);
    assert_eq!(rec.header().seed, Some(3));
    let csv =
        Recording::from_csv_str(&std::fs::read_to_string(dir.join("a.csv")).unwrap()).unwrap();
    assert_eq!(csv.frames(), rec.frames());

    let e = dir.join("e.json");
    facecast(&[
        "edit",
        s,
        "--audio",
        w,
        "--keep",
        "0-0.5,1.8-2.2",
        "--part",
        "both",
        "-o",
        e.to_str().unwrap(),
        "--model",
        b,
        "--seed",
        "4",
    ]);
    let ed = Recording::load(&e).unwrap();
    assert_eq!(ed.frames().len(), 66);
    for f in 0..66 {
        let same = ed.frames()[f].values() == rec.frames()[f].values();
        if f <= 15 || f >= 54 {
            assert!(same, "kept frame {f} changed");
        }
    }
    assert_ne!(ed.frames()[30].values(), rec.frames()[30].values());
}

#[test]
fn stream_sends_every_frame_over_osc() {
    let (bundle, wav) = model_dir("stream");
    let dir = bundle.parent().unwrap();
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    let port = rx.local_addr().unwrap().port();
    let receiver = std::thread::spawn(move || {
        let mut dec = Decoder::new(OscConfig::flame().decoder()).unwrap();
        let mut buf = vec![0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(Some(f)) = dec.push(&buf[..n]) {
                got.push(f.frame);
            }
        }
        got
    });
    let (rec, stats) = (dir.join("r.json"), dir.join("s.json"));
    facecast(&[
        "stream",
        wav.to_str().unwrap(),
        "--fast",
        "--quiet",
        "--to",
        &format!("flame@127.0.0.1:{port}"),
        "--model",
        bundle.to_str().unwrap(),
        "--record",
        rec.to_str().unwrap(),
        "--stats",
        stats.to_str().unwrap(),
    ]);
    let got = receiver.join().unwrap();
    let recorded = Recording::load(&rec).unwrap();
    assert_eq!(recorded.frames().len(), 66);
    assert_eq!(got.len(), 66, "frames received over OSC");
    for (i, f) in got.iter().enumerate() {
        assert_eq!(f.index(), i as u64);
        assert_eq!(
            f.values(),
            recorded.frames()[i].values(),
            "frame {i} differs from the recording"
        );
    }
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(st["frames"], 66);
    assert_eq!(st["osc"]["frames_sent"], 66);
}

#[test]
fn bad_input_is_a_clear_error_not_a_panic() {
    let (bundle, _) = model_dir("bad");
    let dir = bundle.parent().unwrap();
    let junk = dir.join("junk.wav");
    std::fs::write(&junk, b"definitely not audio").unwrap();
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "render",
            junk.to_str().unwrap(),
            "-o",
            "/dev/null",
            "--model",
            bundle.to_str().unwrap(),
        ])
        .env_remove("RUST_BACKTRACE")
        .output()
        .unwrap();
    assert!(!out.status.success());
    let err = String::from_utf8_lossy(&out.stderr);
    assert!(
        err.contains("junk.wav") && err.contains("not a readable WAV"),
        "{err}"
    );
    assert!(!err.contains("panicked"), "{err}");
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(["render", "x.wav", "-o", "/dev/null"])
        .output()
        .unwrap();
    assert!(String::from_utf8_lossy(&out.stderr).contains("--model"));
}
