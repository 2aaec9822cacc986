//! A holistic model bundle: `holistic.json` ties a face model (with its Wav2Vec2) and an optional
//! head model together and says what their outputs mean (layout, template, pose statistics), which
//! the per-network manifests (`models::manifest`) cannot know.
//!
//! ```json
//! {
//!   "format": "facecast-holistic", "version": 1,
//!   "face": "face/manifest.json",
//!   "audio_encoder": "wav2vec2/config.json",
//!   "face_layout": {"groups": [{"kind": "arkit"}, {"kind": "jaw"}]},
//!   "face_template": null,
//!   "head": "head/manifest.json",
//!   "head_mean": [-0.05855013, -0.0028288, -0.01964026],
//!   "head_std": [0.11084834, 0.10225139, 0.08779355],
//!   "identity": 2, "guidance": 0.5
//! }
//! ```

use std::path::{Path, PathBuf};

use facecast_protocol::Layout;
use serde::{Deserialize, Serialize};

use crate::diffusion::{Sampling, StepSubset};
use crate::{Error, Result};

/// The `format` field of a model bundle.
pub const BUNDLE_FORMAT: &str = "facecast-holistic";
/// The bundle version this build reads and writes.
pub const BUNDLE_VERSION: u32 = 1;
/// Longest `stream_window` a bundle may ask for (10 s at 30 fps).
pub const MAX_STREAM_WINDOW: usize = 300;
/// Classifier-free guidance scales a bundle (and `--guidance`) may give: 0 is unconditional, 1
/// conditional only, the authors use 0.5 and the plugin offers 0–2; past a few the motion is
/// extrapolated far beyond anything trained.
pub const GUIDANCE_RANGE: std::ops::RangeInclusive<f64> = 0.0..=10.0;
/// Most identity classes a bundle's default `identity` may name (the model's own count is
/// checked when it loads).
pub const MAX_IDENTITY: usize = 4095;

/// The authors' HDTF head-pose statistics: model space = (pose − mean) / std.
pub const HDTF_HEAD_MEAN: [f32; 3] = [-0.058_550_13, -0.002_828_8, -0.019_640_26];
/// Standard deviation of the same statistics (see [`HDTF_HEAD_MEAN`]).
pub const HDTF_HEAD_STD: [f32; 3] = [0.110_848_34, 0.102_251_39, 0.087_793_55];

fn default_identity() -> usize {
    0
}
fn default_guidance() -> f64 {
    0.5
}

/// `bundle.json`: the files and defaults of a holistic model (face, optional head, audio
/// encoder).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(deny_unknown_fields)]
pub struct Bundle {
    /// Always [`BUNDLE_FORMAT`].
    pub format: String,
    /// [`BUNDLE_VERSION`].
    pub version: u32,
    /// Face model manifest, relative to this file.
    pub face: PathBuf,
    /// Hugging Face `config.json` of the face model's embedded Wav2Vec2 (`audio_encoder.*`).
    pub audio_encoder: PathBuf,
    /// What the face model's output channels are, in order.
    pub face_layout: Layout,
    /// Optional `.safetensors` with a `template` tensor added to the face output (vertex models:
    /// the output is a displacement from the subject's neutral mesh).
    #[serde(default)]
    pub face_template: Option<PathBuf>,
    /// Head model manifest (FLAME neck axis-angle), relative to this file.
    #[serde(default)]
    pub head: Option<PathBuf>,
    /// Mean of the head model's standardised pose (with `head`; [`HDTF_HEAD_MEAN`] for the
    /// official head).
    #[serde(default)]
    pub head_mean: Option<[f32; 3]>,
    /// Its standard deviation (with `head`; [`HDTF_HEAD_STD`] for the official head).
    #[serde(default)]
    pub head_std: Option<[f32; 3]>,
    /// Default speaking style (identity class).
    #[serde(default = "default_identity")]
    pub identity: usize,
    /// Default classifier-free guidance scale.
    #[serde(default = "default_guidance")]
    pub guidance: f64,
    /// Free text: where the weights came from, how they were trained.
    #[serde(default)]
    pub description: String,
    /// Window the streaming engine runs the models on once a stream is under way, frames: its
    /// preset windows grow their context to it, keeping their hop and lookahead. A stream starts
    /// with the preset's own window and takes in the frames sent until the context is full, so
    /// this costs compute, not start-up latency. The face's training window is the natural
    /// value, as the official face reshapes its audio row-major at its lower levels, so its
    /// output depends on the window length; the default model's TRAINING.md measures what it
    /// changes.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub stream_window: Option<usize>,
    /// Diffusion steps of offline `render` and `edit` when `--steps` is not given (`full`, `N`
    /// respaced, `ddimN`); streaming keeps its preset's. Absent: `full`, as the authors sample.
    /// A model trained here can be measured better at fewer steps than at all T (the default
    /// model's TRAINING.md measures it), and is faster there.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub offline_steps: Option<String>,
    /// How the head model is sampled at the steps the face runs. Absent: `ancestral`, as the
    /// authors; `ddim` (η 0) keeps a streamed head stable where ancestral steps drive it onto its
    /// bound (the default model's TRAINING.md).
    #[serde(default, skip_serializing_if = "HeadSampler::is_ancestral")]
    pub head_sampler: HeadSampler,
    /// Share by which the head's in-painted context is drawn toward the mean pose before each
    /// window (0 to 0.5; absent: 0, the context as sent). Each window continues from the last
    /// one's output, so a model that continues a pose slightly further than it was walks onto
    /// its bound; the pull makes the loop settle instead (the default model's TRAINING.md).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head_context_pull: Option<f32>,
}

/// The head's sampling loop ([`Bundle::head_sampler`]).
#[derive(Debug, Clone, Copy, Default, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum HeadSampler {
    /// The same loop as the face (the authors' ancestral DDPM, or DDIM where asked for).
    #[default]
    Ancestral,
    /// DDIM with η 0 (deterministic steps) on the face's steps, whatever the face runs.
    Ddim,
}

impl HeadSampler {
    fn is_ancestral(&self) -> bool {
        *self == Self::Ancestral
    }

    /// The head's sampling for the face's `sampling`.
    pub fn sampling(self, sampling: &Sampling, diffusion_steps: usize) -> Sampling {
        match (self, sampling) {
            (Self::Ancestral, s) => s.clone(),
            (Self::Ddim, Sampling::Full) => Sampling::Ddim {
                steps: StepSubset::Count(diffusion_steps),
                eta: 0.0,
            },
            (Self::Ddim, Sampling::Respaced { steps } | Sampling::Ddim { steps, .. }) => {
                Sampling::Ddim {
                    steps: steps.clone(),
                    eta: 0.0,
                }
            }
        }
    }
}

impl Bundle {
    /// Reads and checks a bundle: format and version, `head` with its statistics, the stream
    /// window's range and the offline steps.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })?;
        let b: Bundle = serde_json::from_str(&text).map_err(|e| Error::File {
            path: path.into(),
            message: format!("not a facecast model bundle: {e}"),
        })?;
        if b.format != BUNDLE_FORMAT || b.version != BUNDLE_VERSION {
            return Err(Error::File {
                path: path.into(),
                message: format!(
                    "format `{}` version {} is not `{BUNDLE_FORMAT}` version {BUNDLE_VERSION}",
                    b.format, b.version
                ),
            });
        }
        if b.head.is_some() != b.head_mean.is_some() || b.head.is_some() != b.head_std.is_some() {
            return Err(Error::File {
                path: path.into(),
                message: "`head`, `head_mean` and `head_std` must be given together".into(),
            });
        }
        if let Some(w) = b.stream_window {
            if !(2..=MAX_STREAM_WINDOW).contains(&w) {
                return Err(Error::File {
                    path: path.into(),
                    message: format!("stream_window {w} must be 2 to {MAX_STREAM_WINDOW} frames"),
                });
            }
        }
        if let Some(s) = &b.offline_steps {
            Sampling::parse(s, 0.0).map_err(|e| Error::File {
                path: path.into(),
                message: format!("offline_steps: {e}"),
            })?;
        }
        if !GUIDANCE_RANGE.contains(&b.guidance) {
            return Err(Error::File {
                path: path.into(),
                message: format!(
                    "`guidance` is {}, outside the accepted {}..={}",
                    b.guidance,
                    GUIDANCE_RANGE.start(),
                    GUIDANCE_RANGE.end()
                ),
            });
        }
        if b.identity > MAX_IDENTITY {
            return Err(Error::File {
                path: path.into(),
                message: format!(
                    "`identity` is {}, outside the accepted 0..={MAX_IDENTITY}",
                    b.identity
                ),
            });
        }
        if let Some(m) = b.head_mean {
            if m.iter().any(|v| !v.is_finite()) {
                return Err(Error::File {
                    path: path.into(),
                    message: format!("`head_mean` {m:?} must be finite"),
                });
            }
        }
        if let Some(s) = b.head_std {
            if s.iter().any(|v| !(v.is_finite() && *v > 0.0)) {
                return Err(Error::File {
                    path: path.into(),
                    message: format!("head_std {s:?} must be positive"),
                });
            }
        }
        if let Some(p) = b.head_context_pull {
            if !(0.0..=0.5).contains(&p) {
                return Err(Error::File {
                    path: path.into(),
                    message: format!("head_context_pull {p} must be within 0..=0.5"),
                });
            }
        }
        Ok(b)
    }

    /// Writes the bundle as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Config(format!("cannot serialise the bundle: {e}")))?;
        std::fs::write(path, text).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })
    }

    /// The sampling of an offline render without `--steps`: `offline_steps`, else all T.
    pub fn offline_sampling(&self, eta: f64) -> Result<Sampling> {
        self.offline_steps
            .as_deref()
            .map_or(Ok(Sampling::Full), |s| Sampling::parse(s, eta))
    }

    /// `p` resolved against the bundle file's folder.
    pub fn resolve(path: &Path, p: &Path) -> PathBuf {
        path.parent().unwrap_or_else(|| Path::new(".")).join(p)
    }
}
