//! A microphone's noise floor is not speech: with −60 dBFS pink noise before and after a
//! sentence, the streamed jaw stays shut at the start of the stream and 30 s into the noise that
//! follows (the running statistics once scaled such noise up to speech level), and so does the
//! offline render's before the sentence.

mod common;
use common::{facecast, hello_clip, scratch};

use std::path::Path;

use facecast_engine::audio::pink_noise;

const RATE: usize = 16_000;
const LEAD_S: f64 = 2.0;
const SPEECH_S: f64 = 4.0;
const TAIL_S: f64 = 35.0;

/// Noise, the first seconds of hello.wav with the noise under it, noise: a 16 kHz WAV.
fn noisy_sentence(dir: &Path) -> std::path::PathBuf {
    let clip = hello_clip(dir, SPEECH_S);
    let mut r = hound::WavReader::open(&clip).unwrap();
    assert_eq!(
        r.spec().sample_rate as usize,
        RATE,
        "hello.wav is at 16 kHz"
    );
    let speech: Vec<f64> = r
        .samples::<i16>()
        .map(|v| f64::from(v.unwrap()) / 32_768.0)
        .collect();
    let lead = (LEAD_S * RATE as f64) as usize;
    let floor = 10f64.powf(-60.0 / 20.0);
    let mut x: Vec<f64> = pink_noise(lead + speech.len() + (TAIL_S * RATE as f64) as usize, 1)
        .iter()
        .map(|v| f64::from(*v) * floor)
        .collect();
    for (a, s) in x[lead..].iter_mut().zip(&speech) {
        *a += s;
    }
    let path = dir.join("noise-speech-noise.wav");
    let spec = hound::WavSpec {
        channels: 1,
        sample_rate: RATE as u32,
        bits_per_sample: 16,
        sample_format: hound::SampleFormat::Int,
    };
    let mut w = hound::WavWriter::create(&path, spec).unwrap();
    for v in x {
        w.write_sample((v.clamp(-1.0, 1.0) * 32_767.0).round() as i16)
            .unwrap();
    }
    w.finalize().unwrap();
    path
}

/// jawOpen's mean over frames whose time lies in `[from_s, to_s)`.
fn jaw_mean(rec: &Path, from_s: f64, to_s: f64) -> f64 {
    let r: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(rec).unwrap()).unwrap();
    let groups = r["layout"]["groups"].as_array().unwrap();
    // jawOpen is ARKit shape 17; the ARKit group follows the others' values.
    let offset: usize = groups
        .iter()
        .take_while(|g| g["kind"] != "arkit")
        .map(|g| match g["kind"].as_str().unwrap() {
            "neck" | "jaw" | "global" => 3,
            k => panic!("unexpected group {k}"),
        })
        .sum();
    let v: Vec<f64> = r["frames"]
        .as_array()
        .unwrap()
        .iter()
        .filter(|f| (from_s..to_s).contains(&f["time"].as_f64().unwrap()))
        .map(|f| f["values"][offset + 17].as_f64().unwrap())
        .collect();
    assert!(v.len() > 30, "{} frames in {from_s}..{to_s} s", v.len());
    v.iter().sum::<f64>() / v.len() as f64
}

#[test]
fn the_jaw_stays_shut_in_a_noise_floor_before_and_long_after_speech() {
    let dir = scratch("noise-floor", "jaw");
    let wav = noisy_sentence(&dir);
    let s = |p: &Path| p.to_str().unwrap().to_string();
    let (streamed, offline) = (dir.join("stream.json"), dir.join("render.json"));
    facecast(&[
        "stream",
        &s(&wav),
        "--fast",
        "-q",
        "--record",
        &s(&streamed),
    ]);
    facecast(&["render", &s(&wav), "-o", &s(&offline)]);
    let end = LEAD_S + SPEECH_S;
    let before = (0.0, LEAD_S - 0.1);
    let after_30s = (end + 30.0, end + TAIL_S);
    let speech = (LEAD_S, end);
    let st = |(a, b)| jaw_mean(&streamed, a, b);
    let off = |(a, b)| jaw_mean(&offline, a, b);
    println!(
        "jawOpen mean, streamed / offline: before {:.3} / {:.3}, speech {:.3} / {:.3}, 30-35 s after {:.3} / {:.3}",
        st(before),
        off(before),
        st(speech),
        off(speech),
        st(after_30s),
        off(after_30s)
    );
    assert!(
        st(before) <= 0.05,
        "streamed, before speech: {}",
        st(before)
    );
    assert!(
        st(after_30s) <= 0.05,
        "streamed, 30 s after: {}",
        st(after_30s)
    );
    assert!(
        off(before) <= 0.05,
        "offline, before speech: {}",
        off(before)
    );
    // The sentence itself still moves the jaw.
    assert!(
        st(speech) > 2.0 * st(before),
        "{} vs {}",
        st(speech),
        st(before)
    );
}
