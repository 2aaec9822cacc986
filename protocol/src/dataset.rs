//! The facecast dataset format (DATASET.md at the repository root), defined once: the manifest
//! (`manifest.json`), its clip entries and splits, the per-clip phoneme timing file
//! (`clips/ID.phonemes.json`), the file naming, and the dataset's frame-count rule.
//!
//! The motion files are [`Recording`](crate::Recording)s and need nothing here.
//!
//! The corpus generator (`cargo xtask corpus`) writes these types, the training reader and
//! `cargo xtask eval` read them. Fields only the generator fills (the sentence, text, voice,
//! duration, frame count) are optional when reading, so a dataset made from one's own recordings
//! can leave them out; the generator always writes them, in the order declared here.
//!
//! The manifest and clip entry are generic over the generator's own descriptions of styles,
//! voices and augmentations (`S`, `V`, `A`), which this crate does not define: a reader leaves
//! them as [`serde_json::Value`], the generator writes its typed structs so their fields keep
//! their declared order.

use std::collections::BTreeMap;
use std::fmt;
use std::str::FromStr;

use serde::{Deserialize, Serialize};

use crate::clock::{FPS, SAMPLE_RATE};
use crate::Layout;

/// Value of the manifest's `format` field.
pub const MANIFEST_FORMAT: &str = "facecast-dataset";
/// Value of the manifest's `version` field this crate reads and writes.
pub const MANIFEST_VERSION: u32 = 1;
/// Value of a phoneme file's `format` field.
pub const PHONEMES_FORMAT: &str = "facecast-phonemes";
/// Value of a phoneme file's `version` field this crate writes (and assumes when it is absent).
pub const PHONEMES_VERSION: u32 = 1;

/// The manifest's file name inside the dataset folder.
pub const MANIFEST_FILE: &str = "manifest.json";
/// The folder (relative to the manifest) that holds the clips' files.
pub const CLIPS_DIR: &str = "clips";

/// Path of clip `id`'s audio relative to the manifest: `clips/ID.wav`. Augmented variants are
/// clips of their own id (`ID-noise24`), so their audio is named the same way.
pub fn audio_path(id: &str) -> String {
    format!("{CLIPS_DIR}/{id}.wav")
}

/// Path of clip `id`'s motion recording relative to the manifest: `clips/ID.motion.json`.
pub fn motion_path(id: &str) -> String {
    format!("{CLIPS_DIR}/{id}.motion.json")
}

/// Path of clip `id`'s phoneme timings relative to the manifest: `clips/ID.phonemes.json`.
pub fn phonemes_path(id: &str) -> String {
    format!("{CLIPS_DIR}/{id}.phonemes.json")
}

/// Motion frames of a dataset clip of `samples` audio samples: one frame for every `k` with
/// `k / FPS` at or before the time of the last sample, i.e.
/// `floor((samples − 1) · FPS / SAMPLE_RATE) + 1` (0 for no audio) — DATASET.md's rule.
///
/// This is deliberately not [`clock::frames_for_samples`](crate::clock::frames_for_samples),
/// which counts every frame whose start lies before the end of the audio
/// (`ceil(samples · FPS / SAMPLE_RATE)`): for 534 samples the dataset has 1 frame (frame 1
/// starts at sample 533.3, after the last sample 533), the clock 2.
pub fn frames_for_samples(samples: usize) -> usize {
    if samples == 0 {
        0
    } else {
        (samples - 1) * FPS as usize / SAMPLE_RATE as usize + 1
    }
}

/// The split a clip belongs to. Clips of one sentence are all in one sentence split.
#[derive(Clone, Copy, Debug, PartialEq, Eq, PartialOrd, Ord, Hash, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum Split {
    /// Training sentences.
    Train,
    /// Held-out sentences for validation during training.
    Validation,
    /// Held-out sentences, training voices.
    Test,
    /// The test sentences spoken by voices that no other split contains.
    TestVoice,
}

impl Split {
    /// Every split, in declaration order.
    pub const ALL: [Split; 4] = [
        Split::Train,
        Split::Validation,
        Split::Test,
        Split::TestVoice,
    ];

    /// The name the manifest uses: `train`, `validation`, `test`, `test_voice`.
    pub fn name(self) -> &'static str {
        match self {
            Split::Train => "train",
            Split::Validation => "validation",
            Split::Test => "test",
            Split::TestVoice => "test_voice",
        }
    }
}

impl fmt::Display for Split {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        f.write_str(self.name())
    }
}

/// A split name that is none of [`Split::ALL`]'s.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct UnknownSplit(pub String);

impl fmt::Display for UnknownSplit {
    fn fmt(&self, f: &mut fmt::Formatter<'_>) -> fmt::Result {
        write!(
            f,
            "unknown split `{}` (expected train, validation, test or test_voice)",
            self.0
        )
    }
}

impl std::error::Error for UnknownSplit {}

impl FromStr for Split {
    type Err = UnknownSplit;

    fn from_str(s: &str) -> Result<Self, Self::Err> {
        Split::ALL
            .into_iter()
            .find(|k| k.name() == s)
            .ok_or_else(|| UnknownSplit(s.to_string()))
    }
}

/// `manifest.json`: the dataset's clock, layout, styles and clips.
///
/// `S` is a style's description, `V` a clip's voice parameters, `A` an augmentation's (all
/// [`serde_json::Value`] unless the writer has typed ones). Unknown fields are ignored.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct Manifest<S = serde_json::Value, V = serde_json::Value, A = serde_json::Value> {
    /// [`MANIFEST_FORMAT`].
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// Audio sample rate in Hz ([`SAMPLE_RATE`] for facecast's models).
    pub sample_rate: u32,
    /// Motion frame rate ([`FPS`] for facecast's models).
    pub fps: f64,
    /// The channel groups of every motion file, in the order of their values.
    pub layout: Layout,
    /// The styles (identity classes) by id; may be empty for one's own data.
    #[serde(default = "Vec::new")]
    pub styles: Vec<S>,
    /// Speaker identities only the `test_voice` split contains.
    #[serde(default)]
    pub held_out_voices: Vec<String>,
    /// Number of clips per split name (augmented variants included).
    #[serde(default)]
    pub splits: BTreeMap<String, usize>,
    /// How the dataset was made (the generator's settings); free-form.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub generator: Option<serde_json::Value>,
    /// Every clip, augmented variants included.
    pub clips: Vec<ClipEntry<V, A>>,
}

/// One manifest entry. Augmented variants (`augmentation` and `source` present) have audio of
/// their own and share their source clip's motion and phoneme files.
///
/// `V` is the voice parameters' description, `A` the augmentation's (see [`Manifest`]).
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct ClipEntry<V = serde_json::Value, A = serde_json::Value> {
    /// Unique clip id, also the stem of its files (`s0002-train`, `s0002-train-noise24`).
    pub id: String,
    /// The split the clip belongs to.
    pub split: Split,
    /// Sentence index (a sentence's clips are all in one split).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub sentence: Option<usize>,
    /// What is said.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// Speaker identity, e.g. `espeak:en-gb-scotland+f3`.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub voice: Option<String>,
    /// Speaker identity plus this clip's rate and pitch.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub voice_params: Option<V>,
    /// Style id: the identity class the model is conditioned on.
    pub style: usize,
    /// Audio length in seconds.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Motion frames ([`frames_for_samples`] of the audio's samples).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub frames: Option<usize>,
    /// Audio file, relative to the manifest ([`audio_path`]).
    pub audio: String,
    /// Motion recording, relative to the manifest ([`motion_path`]).
    pub motion: String,
    /// Phoneme timings, relative to the manifest ([`phonemes_path`]); optional for one's own data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub phonemes: Option<String>,
    /// For augmented variants: what was done to the source clip's audio.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub augmentation: Option<A>,
    /// For augmented variants: the id of the clean clip they were made from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
}

/// Speakers kept for testing only: facecast's real-voice test speaker (Asterisk's English
/// prompts, and the Spanish ones in the same voice). Training refuses any clip of theirs.
pub const TEST_ONLY_VOICES: [&str; 2] = ["asterisk:en_US_f_Allison", "asterisk:es_MX_f_Allison"];

impl<V, A> ClipEntry<V, A> {
    /// Whether this is an augmented variant of another clip.
    pub fn is_augmented(&self) -> bool {
        self.augmentation.is_some()
    }

    /// The test-only speaker ([`TEST_ONLY_VOICES`]) this clip is of, by its voice or by its audio
    /// path (the recordings' folders carry the speaker's name), if any.
    pub fn test_only_voice(&self) -> Option<&'static str> {
        TEST_ONLY_VOICES.into_iter().find(|v| {
            let folder = v.trim_start_matches("asterisk:");
            self.voice.as_deref() == Some(*v) || self.audio.contains(folder)
        })
    }
}

/// `clips/ID.phonemes.json`: a clip's phoneme timeline. Unknown fields are ignored; a file from a
/// forced aligner needs only `format` and `phonemes`.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhonemeFile {
    /// [`PHONEMES_FORMAT`].
    pub format: String,
    /// [`PHONEMES_VERSION`] (assumed when absent).
    #[serde(default = "phonemes_version")]
    pub version: u32,
    /// The clip's id.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip: Option<String>,
    /// What is said.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub text: Option<String>,
    /// Speaker identity, as in the manifest.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub voice: Option<String>,
    /// Where the timings come from.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Audio length in seconds; the intervals end there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub duration_s: Option<f64>,
    /// Where the synthesizer itself says speech ends (DATASET.md states the tolerances).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub last_event_end_s: Option<f64>,
    /// Contiguous intervals from 0 to the audio's end.
    pub phonemes: Vec<PhonemeEntry>,
}

fn phonemes_version() -> u32 {
    PHONEMES_VERSION
}

/// One interval of a phoneme timeline.
#[derive(Clone, Debug, PartialEq, Serialize, Deserialize)]
pub struct PhonemeEntry {
    /// One of CMUdict's 39 ARPAbet phonemes (`AA` … `ZH`) or `SIL`.
    pub phoneme: String,
    /// The synthesizer's (or aligner's) own symbol for it.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub source: Option<String>,
    /// Start in seconds from the start of the audio.
    pub start: f64,
    /// End in seconds from the start of the audio.
    pub end: f64,
}

#[cfg(test)]
mod tests {
    #[test]
    fn the_test_speaker_is_found_by_voice_or_by_audio_path() {
        let clip = |voice: Option<&str>, audio: &str| super::ClipEntry::<
            serde_json::Value,
            serde_json::Value,
        > {
            id: "a".into(),
            split: super::Split::Train,
            sentence: None,
            text: None,
            voice: voice.map(String::from),
            voice_params: None,
            style: 0,
            duration_s: None,
            frames: None,
            audio: audio.into(),
            motion: "clips/a.motion.json".into(),
            phonemes: None,
            augmentation: None,
            source: None,
        };
        let allison = Some("asterisk:en_US_f_Allison");
        assert_eq!(
            clip(Some("asterisk:en_US_f_Allison"), "clips/a.wav").test_only_voice(),
            allison
        );
        assert_eq!(
            clip(None, "/usr/share/asterisk/sounds/es_MX_f_Allison/x.wav").test_only_voice(),
            Some("asterisk:es_MX_f_Allison")
        );
        assert_eq!(
            clip(Some("espeak:en-us"), "clips/a.wav").test_only_voice(),
            None
        );
    }

    use super::*;
    use crate::Group;

    fn manifest() -> Manifest {
        let clean = ClipEntry {
            id: "s0002-train".into(),
            split: Split::Train,
            sentence: Some(2),
            text: Some("Bob may pay.".into()),
            voice: Some("espeak:en+f3".into()),
            voice_params: Some(serde_json::json!({"engine": "espeak", "name": "en+f3"})),
            style: 3,
            duration_s: Some(2.54),
            frames: Some(77),
            audio: audio_path("s0002-train"),
            motion: motion_path("s0002-train"),
            phonemes: Some(phonemes_path("s0002-train")),
            augmentation: None,
            source: None,
        };
        let noisy = ClipEntry {
            id: "s0002-train-noise24".into(),
            audio: audio_path("s0002-train-noise24"),
            augmentation: Some(serde_json::json!({"kind": "noise", "snr_db": 24.0})),
            source: Some("s0002-train".into()),
            ..clean.clone()
        };
        Manifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            sample_rate: SAMPLE_RATE,
            fps: f64::from(FPS),
            layout: Layout::new(vec![Group::Neck, Group::Jaw, Group::Arkit]).unwrap(),
            styles: vec![serde_json::json!({"id": 0, "name": "neutral"})],
            held_out_voices: vec!["festival:ked_diphone".into()],
            splits: BTreeMap::from([("train".into(), 2)]),
            generator: Some(serde_json::json!({"seed": 7})),
            clips: vec![clean, noisy],
        }
    }

    #[test]
    fn manifest_round_trips() {
        let m = manifest();
        let text = serde_json::to_string_pretty(&m).unwrap();
        let back: Manifest = serde_json::from_str(&text).unwrap();
        assert_eq!(back, m);
        assert!(!back.clips[0].is_augmented() && back.clips[1].is_augmented());
        assert_eq!(back.clips[1].audio, "clips/s0002-train-noise24.wav");
        assert_eq!(back.clips[1].motion, "clips/s0002-train.motion.json");
        assert_eq!(
            back.clips[1].phonemes.as_deref(),
            Some("clips/s0002-train.phonemes.json")
        );
        // The clean clip has no augmentation or source field; the split is snake_case.
        let v: serde_json::Value = serde_json::from_str(&text).unwrap();
        assert!(
            v["clips"][0].get("augmentation").is_none() && v["clips"][0].get("source").is_none()
        );
        assert_eq!(v["fps"], 30.0);
        assert_eq!(
            serde_json::to_string(&Split::TestVoice).unwrap(),
            "\"test_voice\""
        );
    }

    #[test]
    fn minimal_manifest_reads_with_defaults() {
        // One's own data: no generator fields, no styles, no phonemes.
        let text = r#"{"format":"facecast-dataset","version":1,"sample_rate":16000,"fps":30.0,
            "layout":{"groups":[{"kind":"arkit"}]},
            "clips":[{"id":"a","split":"validation","style":0,"audio":"clips/a.wav",
                      "motion":"clips/a.motion.json","extra":true}]}"#;
        let m: Manifest = serde_json::from_str(text).unwrap();
        assert!(m.styles.is_empty() && m.held_out_voices.is_empty() && m.splits.is_empty());
        assert_eq!(m.generator, None);
        let c = &m.clips[0];
        assert_eq!(c.split, Split::Validation);
        assert_eq!((c.sentence, c.frames, c.duration_s), (None, None, None));
        assert!(c.phonemes.is_none() && c.voice_params.is_none() && !c.is_augmented());
        // Written back, the absent fields stay absent.
        let again = serde_json::to_value(&m).unwrap();
        assert!(again.get("generator").is_none());
        assert!(again["clips"][0].get("phonemes").is_none());
    }

    #[test]
    fn phoneme_file_round_trips() {
        let f = PhonemeFile {
            format: PHONEMES_FORMAT.into(),
            version: PHONEMES_VERSION,
            clip: Some("s0002-train".into()),
            text: Some("Bob may pay.".into()),
            voice: Some("espeak:en+f3".into()),
            source: Some("espeak-ng phoneme events".into()),
            duration_s: Some(2.54),
            last_event_end_s: Some(2.54),
            phonemes: vec![
                PhonemeEntry {
                    phoneme: "SIL".into(),
                    source: Some("(lead)".into()),
                    start: 0.0,
                    end: 0.048,
                },
                PhonemeEntry {
                    phoneme: "P".into(),
                    source: Some("p".into()),
                    start: 0.048,
                    end: 2.54,
                },
            ],
        };
        let text = serde_json::to_string(&f).unwrap();
        assert!(
            text.starts_with(r#"{"format":"facecast-phonemes","version":1,"clip":"#),
            "{text}"
        );
        assert_eq!(serde_json::from_str::<PhonemeFile>(&text).unwrap(), f);
        // An aligner's file: format and phonemes only.
        let minimal: PhonemeFile = serde_json::from_str(
            r#"{"format":"facecast-phonemes","phonemes":[{"phoneme":"M","start":0.0,"end":0.1}]}"#,
        )
        .unwrap();
        assert_eq!(minimal.version, PHONEMES_VERSION);
        assert_eq!(minimal.phonemes[0].source, None);
        assert_eq!(minimal.phonemes[0].phoneme, "M");
    }

    #[test]
    fn frame_rule_counts_frames_up_to_the_last_sample() {
        assert_eq!(frames_for_samples(0), 0);
        assert_eq!(frames_for_samples(1), 1);
        // Frame 1 starts at 533.3 samples: the last sample of a 534-sample clip (533) is before it.
        assert_eq!(frames_for_samples(533), 1);
        assert_eq!(frames_for_samples(534), 1);
        assert_eq!(frames_for_samples(535), 2);
        assert_eq!(frames_for_samples(16_000), 30);
        assert_eq!(frames_for_samples(16_001), 31);
        // The clock's rule differs: it counts frame 1 for 534 samples.
        assert_eq!(crate::clock::frames_for_samples(534), 2);
        // The float form DATASET.md writes agrees.
        for n in 1..50_000usize {
            let doc = ((n - 1) as f64 * 30.0 / 16000.0).floor() as usize + 1;
            assert_eq!(frames_for_samples(n), doc, "{n}");
        }
    }

    #[test]
    fn unknown_split_is_refused() {
        assert_eq!("test_voice".parse::<Split>(), Ok(Split::TestVoice));
        for s in Split::ALL {
            assert_eq!(s.name().parse::<Split>(), Ok(s));
            assert_eq!(s.to_string(), s.name());
        }
        let e = "dev".parse::<Split>().unwrap_err();
        assert!(e.to_string().contains("`dev`"), "{e}");
        assert!(serde_json::from_str::<Split>("\"dev\"").is_err());
        let entry = r#"{"id":"a","split":"testvoice","style":0,"audio":"a.wav","motion":"a.json"}"#;
        assert!(serde_json::from_str::<ClipEntry>(entry).is_err());
    }
}
