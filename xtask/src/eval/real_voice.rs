//! The real-voice test set: one real speaker's recorded prompts, never trained on and never used
//! to choose between runs, as two test-only datasets (16 kHz and 8 kHz) that `cargo xtask eval`
//! scores like the synthetic splits.
//!
//! The audio is Debian's (`asterisk-core-sounds-en-g722`, 16 kHz G.722, decoded with ffmpeg;
//! `asterisk-core-sounds-en-wav`, 8 kHz PCM, resampled to 16 kHz as `facecast` does); the phone
//! timings are committed (`scripts/align_real_voice.py`, a pocketsphinx forced alignment). The
//! targets are the corpus's own, made from those timings in the neutral style, so the figures
//! mean what they mean on the synthetic splits. The audio keeps its recorded level.

use std::path::{Path, PathBuf};
use std::process::Command;

use anyhow::{anyhow, bail, Context, Result};
use clap::Args;
use facecast_protocol::clock::{FPS, SAMPLE_RATE};
use facecast_protocol::dataset::{
    audio_path, frames_for_samples, motion_path, phonemes_path, ClipEntry, Manifest, PhonemeFile,
    Split, MANIFEST_FILE, MANIFEST_FORMAT, MANIFEST_VERSION, TEST_ONLY_VOICES,
};
use serde::Deserialize;

use crate::corpus::articulation::{self, Variation};
use crate::corpus::phonemes::{check_timeline, Phoneme, Segment};
use crate::corpus::rng::Rng;
use crate::corpus::{audio, head, motion, styles};

/// The speaker's id in the manifests (one of the voices training refuses).
pub const VOICE: &str = TEST_ONLY_VOICES[0];
/// Style the targets are made in and the clips rendered with: the neutral one (style 0, the
/// default bundle's identity).
const STYLE: usize = 0;

#[derive(Args, Debug, Clone)]
pub struct RealVoiceArgs {
    /// The committed prompt list, phone timings and alignment checks.
    #[arg(long, default_value = "tests/real-voice/en_US_f_Allison")]
    pub alignments: PathBuf,
    /// Where Debian's asterisk-core-sounds-en-g722 and asterisk-core-sounds-en-wav install the
    /// speaker's recordings.
    #[arg(long, default_value = "/usr/share/asterisk/sounds/en_US_f_Allison")]
    pub sounds: PathBuf,
    /// Output folder: `16k/` and `8k/`, one dataset each (DATASET.md), every clip in `test`.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Leave out prompts whose alignment scores worse than this per frame (pocketsphinx's
    /// acoustic log-likelihood; the prompts' median is about −12): their recording says
    /// something other than their text.
    #[arg(long, default_value_t = -25.0, allow_negative_numbers = true)]
    pub min_score_per_frame: f64,
    /// Replace the contents of an existing output folder.
    #[arg(long)]
    pub overwrite: bool,
}

/// `alignment.json`: what the aligner said about each prompt.
#[derive(Deserialize)]
struct Checks {
    prompts: Vec<Check>,
}

#[derive(Deserialize)]
struct Check {
    prompt: String,
    aligned: bool,
    #[serde(default)]
    score_per_frame: Option<f64>,
}

/// The two recordings of the test set.
#[derive(Clone, Copy)]
enum Rate {
    G722,
    Pcm8k,
}

impl Rate {
    fn dir(self) -> &'static str {
        match self {
            Rate::G722 => "16k",
            Rate::Pcm8k => "8k",
        }
    }

    /// The prompt's audio at 16 kHz.
    fn read(self, sounds: &Path, prompt: &str, tmp: &Path) -> Result<Vec<f32>> {
        match self {
            Rate::G722 => {
                let src = sounds.join(format!("{prompt}.g722"));
                let wav = tmp.join("decoded.wav");
                let o = Command::new("ffmpeg")
                    .args(["-loglevel", "error", "-y", "-f", "g722", "-i"])
                    .arg(&src)
                    .args(["-ar", "16000", "-ac", "1"])
                    .arg(&wav)
                    .output()
                    .context("running ffmpeg (Debian package `ffmpeg`)")?;
                if !o.status.success() {
                    bail!(
                        "ffmpeg could not decode {} (Debian package asterisk-core-sounds-en-g722): {}",
                        src.display(),
                        String::from_utf8_lossy(&o.stderr).trim()
                    );
                }
                let (x, rate) = audio::read_wav_mono(&wav)?;
                audio::resample(&x, rate, SAMPLE_RATE)
            }
            Rate::Pcm8k => {
                let src = sounds.join(format!("{prompt}.wav"));
                let (x, rate) = audio::read_wav_mono(&src).with_context(|| {
                    "the 8 kHz recordings come from Debian package asterisk-core-sounds-en-wav"
                })?;
                audio::resample(&x, rate, SAMPLE_RATE)
            }
        }
    }
}

/// Reads a committed phone file as a timeline ending at the audio's end.
fn timeline(path: &Path, duration: f64) -> Result<(PhonemeFile, Vec<Segment>)> {
    let text =
        std::fs::read_to_string(path).with_context(|| format!("reading {}", path.display()))?;
    let pf: PhonemeFile =
        serde_json::from_str(&text).with_context(|| format!("parsing {}", path.display()))?;
    let mut segments = Vec::with_capacity(pf.phonemes.len());
    for p in &pf.phonemes {
        let phoneme = Phoneme::ALL
            .iter()
            .copied()
            .find(|q| q.name() == p.phoneme)
            .ok_or_else(|| anyhow!("{}: unknown phoneme `{}`", path.display(), p.phoneme))?;
        segments.push(Segment {
            phoneme,
            source: p.source.clone().unwrap_or_default(),
            start: p.start,
            end: p.end,
        });
    }
    check_timeline(&segments).with_context(|| path.display().to_string())?;
    // The two decodings differ from the aligned audio by under a millisecond at the end.
    let last = segments
        .last_mut()
        .expect("check_timeline refuses an empty timeline");
    if (last.end - duration).abs() > 0.02 {
        bail!(
            "{}: the timings end at {:.3} s, the audio at {duration:.3} s",
            path.display(),
            last.end
        );
    }
    last.end = duration;
    Ok((pf, segments))
}

/// Builds both datasets; returns the printed summary.
pub fn run(a: &RealVoiceArgs) -> Result<()> {
    let checks: Checks = serde_json::from_str(
        &std::fs::read_to_string(a.alignments.join("alignment.json"))
            .with_context(|| format!("reading {}/alignment.json", a.alignments.display()))?,
    )
    .context("parsing alignment.json")?;
    let mut kept = Vec::new();
    let mut left_out = Vec::new();
    for c in &checks.prompts {
        match c.score_per_frame {
            Some(s) if c.aligned && s >= a.min_score_per_frame => kept.push(c.prompt.clone()),
            Some(s) if c.aligned => left_out.push(serde_json::json!({"prompt": c.prompt, "why": format!("alignment score {s:.1} per frame")})),
            _ => left_out.push(serde_json::json!({"prompt": c.prompt, "why": "no alignment through the whole text"})),
        }
    }
    if kept.is_empty() {
        bail!(
            "no prompt in {} passes the alignment check",
            a.alignments.display()
        );
    }
    if a.out.exists() && a.out.read_dir()?.next().is_some() {
        if !a.overwrite {
            bail!("{} is not empty (--overwrite replaces it)", a.out.display());
        }
        std::fs::remove_dir_all(&a.out)?;
    }
    let style = &styles::all()[STYLE];
    for rate in [Rate::G722, Rate::Pcm8k] {
        let out = a.out.join(rate.dir());
        std::fs::create_dir_all(out.join(facecast_protocol::dataset::CLIPS_DIR))?;
        let mut clips = Vec::new();
        let mut audio_s = 0.0;
        for prompt in &kept {
            let samples = rate.read(&a.sounds, prompt, &out)?;
            let duration = samples.len() as f64 / f64::from(SAMPLE_RATE);
            let (pf, segments) = timeline(
                &a.alignments.join(format!("{prompt}.phonemes.json")),
                duration,
            )?;
            let frames = frames_for_samples(samples.len());
            let neutral = Variation {
                openness: 1.0,
                rounding: 1.0,
                tempo: 1.0,
            };
            let mouth = articulation::animate(&segments, style, &neutral, frames);
            let head = head::animate(&audio::prosody(&samples), style, &mut Rng::new(1));
            let id = prompt.replace('/', "--");
            let mut meta = serde_json::Map::new();
            meta.insert("clip".into(), id.clone().into());
            meta.insert("voice".into(), VOICE.into());
            meta.insert("style".into(), STYLE.into());
            meta.insert(
                "source".into(),
                "facecast xtask real-voice: the corpus's procedural targets from forced-aligned phones".into(),
            );
            let rec = motion::recording(&mouth, &head.neck, &head.brow, meta)?;
            audio::write_wav(&out.join(audio_path(&id)), &samples, SAMPLE_RATE)?;
            rec.save(&out.join(motion_path(&id)))
                .map_err(|e| anyhow!("writing {}: {e}", motion_path(&id)))?;
            let pf = PhonemeFile {
                duration_s: Some(duration),
                last_event_end_s: Some(duration),
                ..pf
            };
            std::fs::write(
                out.join(phonemes_path(&id)),
                serde_json::to_string_pretty(&pf)?,
            )?;
            audio_s += duration;
            clips.push(ClipEntry {
                id: id.clone(),
                split: Split::Test,
                sentence: None,
                text: pf.text.clone(),
                voice: Some(VOICE.into()),
                voice_params: None,
                style: STYLE,
                duration_s: Some(duration),
                frames: Some(frames),
                audio: audio_path(&id),
                motion: motion_path(&id),
                phonemes: Some(phonemes_path(&id)),
                augmentation: None,
                source: None,
            });
        }
        std::fs::remove_file(out.join("decoded.wav")).ok();
        let manifest: Manifest<styles::Style> = Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            sample_rate: SAMPLE_RATE,
            fps: f64::from(FPS),
            layout: motion::layout()?,
            styles: styles::all().to_vec(),
            held_out_voices: vec![VOICE.into()],
            splits: [("test".to_string(), clips.len())].into_iter().collect(),
            generator: Some(serde_json::json!({
                "tool": "cargo xtask real-voice",
                "recording": match rate { Rate::G722 => "16 kHz G.722 (asterisk-core-sounds-en-g722)", Rate::Pcm8k => "8 kHz PCM (asterisk-core-sounds-en-wav), resampled to 16 kHz" },
                "timings": "tests/real-voice/en_US_f_Allison (pocketsphinx forced alignment)",
                "test_only": "never train on this speaker, never choose between runs by it",
                "left_out": left_out,
            })),
            clips,
        };
        std::fs::write(
            out.join(MANIFEST_FILE),
            serde_json::to_string_pretty(&manifest)?,
        )?;
        println!(
            "{}: {} prompts, {audio_s:.1} s of speech ({} left out by the alignment check)",
            out.display(),
            kept.len(),
            left_out.len()
        );
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn committed() -> PathBuf {
        Path::new(env!("CARGO_MANIFEST_DIR")).join("../tests/real-voice/en_US_f_Allison")
    }

    /// Every prompt of the list has its alignment check, and every aligned one a timeline that
    /// covers its audio contiguously in CMUdict phonemes; the bilabials the closure figure counts
    /// are there (e.g. "Please enter your password followed by the pound key": P, P, B, P).
    #[test]
    fn the_committed_timings_cover_every_prompt() {
        let dir = committed();
        let checks: Checks =
            serde_json::from_str(&std::fs::read_to_string(dir.join("alignment.json")).unwrap())
                .unwrap();
        let prompts: Vec<String> = std::fs::read_to_string(dir.join("prompts.tsv"))
            .unwrap()
            .lines()
            .filter(|l| !l.trim().is_empty())
            .map(|l| l.split('\t').next().unwrap().to_string())
            .collect();
        let checked: Vec<&str> = checks.prompts.iter().map(|c| c.prompt.as_str()).collect();
        assert_eq!(
            checked,
            prompts.iter().map(String::as_str).collect::<Vec<_>>()
        );
        let mut bilabials = 0;
        for c in checks.prompts.iter().filter(|c| c.aligned) {
            let path = dir.join(format!("{}.phonemes.json", c.prompt));
            let pf: PhonemeFile =
                serde_json::from_str(&std::fs::read_to_string(&path).unwrap()).unwrap();
            let duration = pf.duration_s.unwrap();
            let (_, segments) = timeline(&path, duration).unwrap();
            bilabials += segments.iter().filter(|s| s.phoneme.is_bilabial()).count();
        }
        assert!(bilabials > 150, "{bilabials} bilabials");
        let path = dir.join("agent-pass.phonemes.json");
        let (pf, segments) = timeline(&path, 3.285125).unwrap();
        assert!(pf.text.unwrap().starts_with("Please enter your password"));
        let b: Vec<&str> = segments
            .iter()
            .filter(|s| s.phoneme.is_bilabial())
            .map(|s| s.phoneme.name())
            .collect();
        assert_eq!(b, ["P", "P", "B", "P"]);
        // Audio that does not match the timings is refused by name.
        let e = format!("{:#}", timeline(&path, 5.0).unwrap_err());
        assert!(e.contains("agent-pass") && e.contains("5.000"), "{e}");
    }
}
