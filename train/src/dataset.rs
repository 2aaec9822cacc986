//! Reader of the facecast dataset format (DATASET.md): the manifest, clips by split, 16 kHz audio,
//! motion recordings and optional phoneme timings, and the mapping of layout groups to channels.
//!
//! The format's types are `facecast_protocol::dataset`'s; this module re-exports the ones its API
//! hands out.

use std::path::{Path, PathBuf};

use facecast_engine::audio::read_audio;
use facecast_protocol::clock::{FPS, SAMPLE_RATE};
use facecast_protocol::dataset::{
    Manifest, PhonemeFile, MANIFEST_FILE, MANIFEST_FORMAT, MANIFEST_VERSION, PHONEMES_FORMAT,
};
use facecast_protocol::{GroupKind, Layout, Recording};

use crate::{Error, Result};

pub use facecast_protocol::dataset::{
    frames_for_samples, ClipEntry, PhonemeEntry as Phoneme, Split,
};

/// An opened dataset folder.
#[derive(Debug, Clone)]
pub struct Dataset {
    pub root: PathBuf,
    pub layout: Layout,
    /// Number of identity classes (styles listed, or 1 + the largest style used).
    pub num_styles: usize,
    pub clips: Vec<ClipEntry>,
}

/// A clip's data: mono 16 kHz audio and `frames × layout.len()` motion values.
#[derive(Debug, Clone)]
pub struct ClipData {
    pub id: String,
    pub style: usize,
    pub audio: Vec<f32>,
    pub frames: usize,
    pub motion: Vec<f32>,
}

fn file_err(path: &Path, message: impl Into<String>) -> Error {
    Error::File {
        path: path.to_path_buf(),
        message: message.into(),
    }
}

/// Training never sees a test-only speaker
/// ([`TEST_ONLY_VOICES`](facecast_protocol::dataset::TEST_ONLY_VOICES)): a manifest with one of their
/// clips is refused, whatever its split.
pub fn refuse_test_only(m: &Manifest, path: &Path) -> Result<()> {
    match m.clips.iter().find_map(|c| c.test_only_voice().map(|v| (c, v))) {
        Some((c, v)) => Err(file_err(
            path,
            format!(
                "clip `{}` is of {v}, a speaker kept for testing only: facecast does not train on it",
                c.id
            ),
        )),
        None => Ok(()),
    }
}

impl Dataset {
    pub fn open(dir: &Path) -> Result<Self> {
        let path = dir.join(MANIFEST_FILE);
        let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let m: Manifest = serde_json::from_str(&text)
            .map_err(|e| file_err(&path, format!("not a facecast dataset manifest: {e}")))?;
        if m.format != MANIFEST_FORMAT || m.version != MANIFEST_VERSION {
            return Err(file_err(
                &path,
                format!(
                    "format `{}` version {} is not `{MANIFEST_FORMAT}` version {MANIFEST_VERSION}",
                    m.format, m.version
                ),
            ));
        }
        if m.sample_rate != SAMPLE_RATE || (m.fps - f64::from(FPS)).abs() > 1e-9 {
            return Err(file_err(
                &path,
                format!(
                    "the dataset is {} Hz / {} fps; training needs {SAMPLE_RATE} Hz / {FPS} fps",
                    m.sample_rate, m.fps
                ),
            ));
        }
        if m.clips.is_empty() {
            return Err(file_err(&path, "the manifest lists no clips"));
        }
        refuse_test_only(&m, &path)?;
        let max_style = m.clips.iter().map(|c| c.style).max().unwrap_or(0);
        let num_styles = m.styles.len().max(max_style + 1);
        Ok(Self {
            root: dir.to_path_buf(),
            layout: m.layout,
            num_styles,
            clips: m.clips,
        })
    }

    /// Clips of a split; `augmented` also returns the augmented variants.
    pub fn split(&self, split: Split, augmented: bool) -> Vec<&ClipEntry> {
        self.clips
            .iter()
            .filter(|c| c.split == split && (augmented || !c.is_augmented()))
            .collect()
    }

    /// Channel indices of `kinds` (in that order) in the dataset's layout.
    pub fn channels(&self, kinds: &[GroupKind]) -> Result<Vec<usize>> {
        channels_of(&self.layout, kinds)
    }

    /// Reads a clip's audio and motion and checks they agree with the manifest and each other.
    pub fn load(&self, clip: &ClipEntry) -> Result<ClipData> {
        let wav_path = self.root.join(&clip.audio);
        let wav = read_audio(&wav_path)?;
        if wav.sample_rate != SAMPLE_RATE {
            return Err(file_err(
                &wav_path,
                format!(
                    "{} Hz audio; the dataset format is {SAMPLE_RATE} Hz",
                    wav.sample_rate
                ),
            ));
        }
        let ch = wav.channels.max(1);
        let audio: Vec<f32> = wav
            .samples
            .chunks(ch)
            .map(|f| f.iter().sum::<f32>() / ch as f32)
            .collect();
        let mpath = self.root.join(&clip.motion);
        let rec = Recording::load(&mpath).map_err(|e| file_err(&mpath, e.to_string()))?;
        if rec.layout().as_ref() != &self.layout {
            return Err(file_err(
                &mpath,
                "the recording's layout differs from the manifest's layout",
            ));
        }
        if (rec.header().fps - f64::from(FPS)).abs() > 1e-9 {
            return Err(file_err(
                &mpath,
                format!("{} fps, expected {FPS}", rec.header().fps),
            ));
        }
        let frames = rec.frames().len();
        let expected = frames_for_samples(audio.len());
        if frames != expected {
            return Err(file_err(
                &mpath,
                format!(
                    "{frames} motion frames for {} audio samples (expected {expected})",
                    audio.len()
                ),
            ));
        }
        let mut motion = Vec::with_capacity(frames * self.layout.len());
        for (i, f) in rec.frames().iter().enumerate() {
            if let Some(j) = f.values().iter().position(|v| !v.is_finite()) {
                return Err(file_err(
                    &mpath,
                    format!("frame {i} channel {j} is not finite"),
                ));
            }
            motion.extend_from_slice(f.values());
        }
        if clip.style >= self.num_styles {
            return Err(file_err(
                &mpath,
                format!("style {} is outside 0..{}", clip.style, self.num_styles),
            ));
        }
        Ok(ClipData {
            id: clip.id.clone(),
            style: clip.style,
            audio,
            frames,
            motion,
        })
    }

    /// Phoneme timings of a clip, `None` when the manifest has none for it.
    pub fn phonemes(&self, clip: &ClipEntry) -> Result<Option<Vec<Phoneme>>> {
        let Some(p) = &clip.phonemes else {
            return Ok(None);
        };
        let path = self.root.join(p);
        let text = std::fs::read_to_string(&path).map_err(|source| Error::Io {
            path: path.clone(),
            source,
        })?;
        let f: PhonemeFile = serde_json::from_str(&text)
            .map_err(|e| file_err(&path, format!("not a phoneme file: {e}")))?;
        if f.format != PHONEMES_FORMAT {
            return Err(file_err(
                &path,
                format!("format `{}` is not {PHONEMES_FORMAT}", f.format),
            ));
        }
        Ok(Some(f.phonemes))
    }
}

/// Channel indices of the groups `kinds` (in that order) inside `layout`.
pub fn channels_of(layout: &Layout, kinds: &[GroupKind]) -> Result<Vec<usize>> {
    let mut out = Vec::new();
    for k in kinds {
        let r = layout.range(*k).ok_or_else(|| {
            Error::InvalidInput(format!(
                "the dataset layout has no `{}` group (it has {:?})",
                k.name(),
                layout
                    .groups()
                    .iter()
                    .map(|g| g.kind().name())
                    .collect::<Vec<_>>()
            ))
        })?;
        out.extend(r);
    }
    Ok(out)
}

/// `frames × channels.len()` values picked from `frames × width` rows.
pub fn select_channels(values: &[f32], width: usize, channels: &[usize]) -> Vec<f32> {
    values
        .chunks(width)
        .flat_map(|row| channels.iter().map(move |&c| row[c]))
        .collect()
}
