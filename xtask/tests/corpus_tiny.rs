//! Builds a tiny corpus (3 sentences) with the real synthesizers and checks every file it wrote:
//! formats, 16 kHz mono audio, exact phoneme timelines, the 30 fps frame grid, closed lips on
//! every p/b/m, jaw rotation tied to jawOpen, and the splits. Needs the Debian packages listed
//! in `REQUIRED`; fails with that list when they are missing.

use std::path::{Path, PathBuf};
use std::process::Command;

use facecast_protocol::{GroupKind, Recording};
use serde_json::Value;

const REQUIRED: &str =
    "espeak-ng festival festvox-kallpc16k festvox-kdlpc16k festvox-us-slt-hts wamerican";

fn missing_tools() -> Vec<String> {
    let mut missing = Vec::new();
    for (tool, arg) in [("espeak-ng", "--version"), ("festival", "--version")] {
        let ok = Command::new(tool)
            .arg(arg)
            .output()
            .map(|o| o.status.success())
            .unwrap_or(false);
        if !ok {
            missing.push(format!("`{tool}` not runnable"));
        }
    }
    for dir in [
        "/usr/share/festival/voices/english/kal_diphone",
        "/usr/share/festival/voices/english/ked_diphone",
        "/usr/share/festival/voices/us/cmu_us_slt_arctic_hts",
        "/usr/share/dict/american-english",
    ] {
        if !Path::new(dir).exists() {
            missing.push(format!("{dir} absent"));
        }
    }
    missing
}

fn json(path: &Path) -> Value {
    let text = std::fs::read_to_string(path).unwrap_or_else(|e| panic!("{}: {e}", path.display()));
    serde_json::from_str(&text).unwrap_or_else(|e| panic!("{}: {e}", path.display()))
}

fn lip_gap(a: &[f32], name: impl Fn(&str) -> usize) -> f64 {
    let g = |n: &str| f64::from(a[name(n)]);
    (g("jawOpen") - g("mouthClose")).max(0.0)
        + 0.25 * (g("mouthLowerDownLeft") + g("mouthLowerDownRight"))
        + 0.25 * (g("mouthUpperUpLeft") + g("mouthUpperUpRight"))
}

#[test]
fn tiny_corpus_is_complete_and_exact() {
    let missing = missing_tools();
    assert!(
        missing.is_empty(),
        "the corpus test needs the Debian packages: apt-get install -y {REQUIRED}\n(missing: {})",
        missing.join("; ")
    );
    let out: PathBuf =
        std::env::temp_dir().join(format!("facecast-corpus-test-{}", std::process::id()));
    let _ = std::fs::remove_dir_all(&out);
    let run = Command::new(env!("CARGO_BIN_EXE_xtask"))
        .args([
            "corpus",
            "--sentences",
            "3",
            "--seed",
            "7",
            "--warp",
            "2",
            "--out",
        ])
        .arg(&out)
        .output()
        .expect("running xtask");
    assert!(
        run.status.success(),
        "xtask corpus failed:\n{}\n{}",
        String::from_utf8_lossy(&run.stdout),
        String::from_utf8_lossy(&run.stderr)
    );
    let summary = String::from_utf8_lossy(&run.stdout);
    assert!(summary.contains("recall 1.000"), "{summary}");

    let m = json(&out.join("manifest.json"));
    assert_eq!(m["format"], "facecast-dataset");
    assert_eq!(m["sample_rate"], 16000);
    assert_eq!(m["fps"], 30.0);
    assert_eq!(m["styles"].as_array().map(Vec::len), Some(8));
    let clips = m["clips"].as_array().expect("clips");
    let count = |split: &str, aug: bool| {
        clips
            .iter()
            .filter(|c| c["split"] == split && c.get("augmentation").is_some() == aug)
            .count()
    };
    assert_eq!(count("train", false), 1);
    assert_eq!(
        count("train", true),
        4,
        "two augmented and two voice-warped variants of the training clip"
    );
    // The warped variants: a longer and a shorter vocal tract, each as long as its source.
    let alphas: Vec<f64> = clips
        .iter()
        .filter(|c| c["augmentation"]["kind"] == "warp")
        .map(|c| c["augmentation"]["alpha"].as_f64().unwrap())
        .collect();
    assert!(
        alphas.len() == 2 && (0.85..0.95).contains(&alphas[0]) && (1.05..1.2).contains(&alphas[1]),
        "{alphas:?}"
    );
    assert_eq!(m["generator"]["warp"], 2);
    assert_eq!(count("validation", false), 1);
    assert_eq!(count("test", false), 1);
    assert_eq!(count("test_voice", false), 1);
    // Sentence splits are disjoint; the held-out-voice clip speaks a test sentence.
    let sentence = |split: &str| -> Vec<u64> {
        clips
            .iter()
            .filter(|c| c["split"] == split)
            .filter_map(|c| c["sentence"].as_u64())
            .collect()
    };
    assert_ne!(sentence("train")[0], sentence("validation")[0]);
    assert_ne!(sentence("train")[0], sentence("test")[0]);
    assert_eq!(sentence("test"), sentence("test_voice"));
    let held: Vec<&str> = m["held_out_voices"]
        .as_array()
        .unwrap()
        .iter()
        .filter_map(Value::as_str)
        .collect();
    let engines: Vec<&str> = clips
        .iter()
        .filter_map(|c| c["voice_params"]["engine"].as_str())
        .collect();
    assert!(
        engines.contains(&"espeak") && engines.contains(&"festival"),
        "{engines:?}"
    );

    let mut bilabials = 0;
    let mut pauses_checked = 0;
    for c in clips {
        let id = c["id"].as_str().unwrap();
        let voice = c["voice"].as_str().unwrap();
        let is_held = held
            .iter()
            .any(|h| voice == *h || voice.starts_with(&format!("{h}+")));
        assert_eq!(is_held, c["split"] == "test_voice", "{id} voice {voice}");

        let wav = out.join(c["audio"].as_str().unwrap());
        let reader =
            hound::WavReader::open(&wav).unwrap_or_else(|e| panic!("{}: {e}", wav.display()));
        let spec = reader.spec();
        assert_eq!((spec.channels, spec.sample_rate), (1, 16000), "{id}");
        let samples = reader.len() as usize;
        let duration = samples as f64 / 16000.0;
        assert!(
            (duration - c["duration_s"].as_f64().unwrap()).abs() < 1e-9,
            "{id}"
        );
        assert!(duration > 0.5, "{id} lasts {duration} s");

        let p = json(&out.join(c["phonemes"].as_str().unwrap()));
        assert_eq!(p["format"], "facecast-phonemes");
        let segs = p["phonemes"].as_array().unwrap();
        let mut t = 0.0;
        for s in segs {
            let (a, b) = (s["start"].as_f64().unwrap(), s["end"].as_f64().unwrap());
            assert!(
                (a - t).abs() < 1e-12 && b >= a,
                "{id}: timeline not contiguous at {s}"
            );
            t = b;
        }
        assert!(
            (t - duration).abs() < 1e-9,
            "{id}: timeline ends at {t}, audio at {duration}"
        );
        // The synthesizer's own end agrees with the audio (exact for espeak-ng bar a variant's
        // echo; festival diphone voices add the tail of the last pitch period).
        let last = p["last_event_end_s"].as_f64().unwrap();
        assert!(
            duration - last > -0.002 && duration - last < 0.15,
            "{id}: {last} vs {duration}"
        );

        // The timeline sits on the audio: the leading pause is near-silent, the vowels are loud.
        let pcm: Vec<f64> = hound::WavReader::open(&wav)
            .unwrap()
            .samples::<i16>()
            .map(|s| f64::from(s.unwrap()) / 32768.0)
            .collect();
        let db = |a: f64, b: f64| {
            let (i, j) = (
                (a * 16000.0) as usize,
                ((b * 16000.0) as usize).min(pcm.len()),
            );
            let p = pcm[i..j].iter().map(|v| v * v).sum::<f64>() / (j - i).max(1) as f64;
            10.0 * p.max(1e-12).log10()
        };
        let vowels: Vec<f64> = segs
            .iter()
            .filter(|s| {
                [
                    "AA", "AE", "AH", "AO", "EH", "IH", "IY", "UW", "EY", "AY", "OW",
                ]
                .contains(&s["phoneme"].as_str().unwrap())
            })
            .map(|s| db(s["start"].as_f64().unwrap(), s["end"].as_f64().unwrap()))
            .collect();
        let vowel_db = vowels.iter().sum::<f64>() / vowels.len() as f64;
        if c.get("augmentation").is_none() {
            // Every pause of 60 ms or more (its middle part) is far quieter than the vowels.
            for s in segs.iter().filter(|s| s["phoneme"] == "SIL") {
                let (a, b) = (s["start"].as_f64().unwrap(), s["end"].as_f64().unwrap());
                if b - a >= 0.06 && b < duration - 0.05 {
                    let pause_db = db(a + 0.01, b - 0.01);
                    pauses_checked += 1;
                    assert!(
                        vowel_db - pause_db > 30.0,
                        "{id}: vowels {vowel_db:.1} dB, pause {a:.3}–{b:.3} s {pause_db:.1} dB"
                    );
                }
            }
        }

        let rec = Recording::load(&out.join(c["motion"].as_str().unwrap())).unwrap();
        let frames = rec.frames();
        let expected = ((samples - 1) as f64 * 30.0 / 16000.0).floor() as usize + 1;
        assert_eq!(frames.len(), expected, "{id}");
        assert_eq!(c["frames"].as_u64(), Some(expected as u64));
        let layout = rec.layout();
        assert_eq!(layout.len(), 58);
        let names = facecast_protocol::ARKIT_NAMES;
        let idx = |n: &str| names.iter().position(|x| *x == n).unwrap();
        for (k, f) in frames.iter().enumerate() {
            assert_eq!(f.index(), k as u64);
            assert!((f.time() - k as f64 / 30.0).abs() < 1e-12);
            let a = f.group(GroupKind::Arkit).unwrap();
            assert!(a.iter().all(|v| (0.0..=1.0).contains(v)), "{id} frame {k}");
            let jaw = f.group(GroupKind::Jaw).unwrap();
            assert!(
                (jaw[0] - 0.3 * a[idx("jawOpen")]).abs() < 1e-6 && jaw[1] == 0.0 && jaw[2] == 0.0
            );
            let neck = f.group(GroupKind::Neck).unwrap();
            assert!(
                neck.iter().all(|v| v.abs() < 0.6),
                "{id} frame {k} neck {neck:?}"
            );
        }
        for s in segs
            .iter()
            .filter(|s| ["P", "B", "M"].contains(&s["phoneme"].as_str().unwrap()))
        {
            bilabials += 1;
            let (a, b) = (s["start"].as_f64().unwrap(), s["end"].as_f64().unwrap());
            let lo = ((a * 30.0).ceil() as usize).saturating_sub(1);
            let hi = ((b * 30.0).floor() as usize + 1).min(frames.len() - 1);
            let closed =
                (lo..=hi).any(|k| lip_gap(frames[k].group(GroupKind::Arkit).unwrap(), idx) < 0.02);
            assert!(
                closed,
                "{id}: {} at {a:.3}–{b:.3} s has no closed frame",
                s["source"]
            );
        }
    }
    assert!(
        bilabials >= 5,
        "only {bilabials} bilabials in the tiny corpus"
    );
    assert!(pauses_checked >= 3, "only {pauses_checked} pauses to check");
    std::fs::remove_dir_all(&out).unwrap();
}
