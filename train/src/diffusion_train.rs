//! Training of the 3DiFACE face and head denoisers on a facecast dataset, and personalisation.
//!
//! - The audio encoder is frozen: its 30 fps hidden states are computed once per clip with the
//!   inference `forward_3diface` on processor-normalised audio (the authors' order) and kept.
//! - Face: x0 prediction, `L_simple + λ_vel·L_vel` on random windows, the mapped audio features
//!   zeroed per sample with probability `cond_drop` (classifier-free guidance), the clip's style
//!   one-hot; the target is the motion minus the train-split mean (written as the bundle's
//!   face template, which `Holistic` adds back).
//! - Head: SGDiff. The neck pose is standardised with the train split's mean/std; per sample, with
//!   probability `guide_prob`, known frames (a contiguous in-painting gap of random size, or random
//!   keyframes) carry the clean pose with flag 1; loss = x0 MSE + mask loss on known frames +
//!   velocity. Its audio features are the frozen face model's `audio_feature_map` output, which is
//!   what `Holistic` feeds it (docs/3diface.md §1, §3).
//! - Randomness of step `k` is drawn from a generator seeded by (seed, phase, k), so a resumed run
//!   takes exactly the steps an uninterrupted one would.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor};
use candle_nn::ParamsAdamW;
use facecast_protocol::{Group, GroupKind, Layout, LipChannels, CLOSED_LIP_GAP};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::StandardNormal;
use serde::{Deserialize, Serialize};

use super::checkpoint::{load_tensors, save_tensors, AdamW, ParamSet};
use super::dataset::{channels_of, select_channels, ClipEntry, Dataset, Split};
use super::ema::Ema;
use crate::{Error, Result};
use facecast_model::diffusion::schedule::Schedule;
use facecast_model::diffusion::{DiffusionConfig, NoiseConfig, NoiseSchedule, VarianceType};
use facecast_model::models::face_unet::{FaceUnet, FaceUnetConfig, POSTERIOR, POSTERIOR_BIAS};
use facecast_model::models::head_unet::{HeadUnet, HeadUnetConfig};
use facecast_model::models::manifest::{
    read_tensors, ModelKind, ModelManifest, MANIFEST_FORMAT, MANIFEST_VERSION,
};
use facecast_model::models::unet_blocks::{Activation, PaddingMode};
use facecast_model::models::wav2vec2::random_checkpoint;
use facecast_model::models::wav2vec2::{normalize_audio, Wav2Vec2Config, Wav2Vec2Model};
use facecast_model::synth::bundle::{Bundle, HeadSampler, BUNDLE_FORMAT, BUNDLE_VERSION};

/// Everything a training run is configured with (saved with checkpoints; `--resume` requires
/// the same values).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct TrainConfig {
    pub seed: u64,
    pub face_steps: usize,
    pub head_steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub weight_decay: f64,
    pub diffusion_steps: usize,
    pub ch: usize,
    pub ch_multi: Vec<usize>,
    pub head_ch_multi: Vec<usize>,
    /// Face window (frames); the longest one where `window_min` is set.
    pub window: usize,
    /// Shortest face window (frames; 0: every window is `window`). Each step then draws its
    /// window length from the multiples of the face's frame multiple in `window_min..=window`,
    /// as the official face's output depends on the window length (its row-major reshape) and
    /// the streaming engine runs windows of 8 to 32 frames.
    #[serde(default)]
    pub window_min: usize,
    pub head_window: usize,
    /// Shortest head window (frames; 0: every window is `head_window`). Each step then draws its
    /// window length from the head's frame multiples in `head_window_min..=head_window`: the
    /// streaming presets run the head on windows of 8 to 32 frames.
    #[serde(default)]
    pub head_window_min: usize,
    /// Share of the in-painting head samples whose known frames are a prefix (the streaming
    /// engine's pattern: the frames already sent, then the new ones); 0 (the default): only the
    /// authors' two patterns, a noisy gap and random keyframes.
    #[serde(default)]
    pub head_prefix_share: f64,
    /// Probability of zeroing a sample's audio features (classifier-free guidance).
    pub cond_drop: f64,
    pub vel_weight: f64,
    /// Probability that a head sample gets known frames (SGDiff guidance).
    pub guide_prob: f64,
    /// `mask_frame_prob`: the smallest noisy share of an in-painting window.
    pub mask_frame_prob: f64,
    pub mask_weight: f64,
    pub head_vel_weight: f64,
    pub checkpoint_every: usize,
    pub val_every: usize,
    /// Use the augmented variants of the train clips too.
    pub augmented: bool,
    /// At most this many train clips (0 = all); the first ones of the manifest.
    pub max_clips: usize,
    /// Face style one-hot also at the input ([`FaceUnetConfig::style_input`]).
    #[serde(default)]
    pub style_input: bool,
    /// Frame-aligned audio at the face's lower levels ([`FaceUnetConfig::aligned_audio`]).
    #[serde(default)]
    pub aligned_audio: bool,
    /// The audio enters the face as the encoder's phoneme posteriors
    /// ([`FaceUnetConfig::posterior_classes`]), through its frozen `lm_head`.
    #[serde(default)]
    pub audio_posteriors: bool,
    /// With `audio_posteriors`: on a share (`posterior_tempering_share`) of the face's training
    /// samples the posterior logits are divided by τ ~ U(1, this) before the softmax, so the
    /// face also learns to follow the less certain posteriors of voices it has not heard.
    /// 1 is off; validation never tempers.
    #[serde(default = "no_tempering")]
    pub posterior_tempering: f64,
    /// Probability that a face training sample is tempered.
    #[serde(default = "half")]
    pub posterior_tempering_share: f64,
    /// Weight of the face's x0 loss at the frames where the target's lips are closed (lip gap
    /// below [`CLOSED_LIP_GAP`]), against 1 elsewhere, so that the face closes under less
    /// certain audio too. 1 is the paper's plain mean; validation stays unweighted.
    #[serde(default = "unweighted")]
    pub closure_weight: f64,
    /// Decay of an exponential moving average of the weights (`ema`), which validation and the
    /// written model use in place of the last weights; 0 = off (the paper's recipe).
    #[serde(default)]
    pub ema_decay: f64,
    /// The head's own decay, when it should differ from the face's (`ema_decay`): the head
    /// trains for fewer steps, so the same decay averages a larger share of its early weights.
    /// Absent: `ema_decay`; 0 = the head's last weights.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head_ema_decay: Option<f64>,
}

fn unweighted() -> f64 {
    1.0
}

fn no_tempering() -> f64 {
    1.0
}

fn half() -> f64 {
    0.5
}

impl Default for TrainConfig {
    fn default() -> Self {
        Self {
            seed: 0,
            face_steps: 2000,
            head_steps: 1000,
            batch: 16,
            lr: 1e-4,
            weight_decay: 0.0,
            diffusion_steps: 500,
            ch: 64,
            ch_multi: vec![1, 2],
            head_ch_multi: vec![1, 2],
            window: 30,
            window_min: 0,
            head_window: 60,
            head_window_min: 0,
            head_prefix_share: 0.0,
            cond_drop: 0.1,
            vel_weight: 10.0,
            guide_prob: 0.5,
            mask_frame_prob: 0.02,
            mask_weight: 1.0,
            head_vel_weight: 1.0,
            checkpoint_every: 500,
            val_every: 250,
            augmented: true,
            max_clips: 0,
            style_input: false,
            aligned_audio: false,
            audio_posteriors: false,
            posterior_tempering: no_tempering(),
            posterior_tempering_share: half(),
            closure_weight: unweighted(),
            ema_decay: 0.0,
            head_ema_decay: None,
        }
    }
}

impl TrainConfig {
    /// The decay of the head's moving average (0 = off).
    pub fn head_decay(&self) -> f64 {
        self.head_ema_decay.unwrap_or(self.ema_decay)
    }

    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::InvalidInput(m));
        if self.batch == 0 || self.window < 2 || self.head_window < 2 {
            return bad("batch must be positive and windows at least 2 frames".into());
        }
        if !(self.lr.is_finite() && self.lr > 0.0) {
            return bad(format!("learning rate {} must be positive", self.lr));
        }
        if self.diffusion_steps == 0 {
            return bad("diffusion_steps must be positive".into());
        }
        for (n, p) in [
            ("cond_drop", self.cond_drop),
            ("guide_prob", self.guide_prob),
            ("mask_frame_prob", self.mask_frame_prob),
            ("posterior_tempering_share", self.posterior_tempering_share),
            ("head_prefix_share", self.head_prefix_share),
        ] {
            if !(0.0..=1.0).contains(&p) {
                return bad(format!("{n} {p} must be within [0, 1]"));
            }
        }
        if !(self.posterior_tempering.is_finite() && self.posterior_tempering >= 1.0) {
            return bad(format!(
                "posterior tempering {} must be a temperature of at least 1 (1 is off)",
                self.posterior_tempering
            ));
        }
        if self.posterior_tempering > 1.0 && !self.audio_posteriors {
            return bad(
                "posterior tempering needs the face to read phoneme posteriors (audio_posteriors)"
                    .into(),
            );
        }
        if !(self.closure_weight.is_finite() && self.closure_weight >= 1.0) {
            return bad(format!(
                "closure weight {} must be at least 1 (1 is unweighted)",
                self.closure_weight
            ));
        }
        super::ema::check_decay(self.ema_decay, "EMA decay")?;
        super::ema::check_decay(self.head_decay(), "the head's EMA decay")?;
        check_windows("face", self.window, self.window_min, self.face_multiple())?;
        check_windows(
            "head",
            self.head_window,
            self.head_window_min,
            self.head_multiple(),
        )
    }

    /// Head windows must be multiples of this (2^levels of the head U-Net).
    fn head_multiple(&self) -> usize {
        1 << (self.head_ch_multi.len().max(1) - 1)
    }

    /// Face windows must be multiples of this (2^levels of the face U-Net).
    fn face_multiple(&self) -> usize {
        1 << (self.ch_multi.len().max(1) - 1)
    }

    /// The written head's diffusion: [`Self::diffusion`] with the clamp at
    /// [`HEAD_CLIP_RANGE`] standard deviations, where the data's poses end, not at one.
    pub fn head_diffusion(&self) -> DiffusionConfig {
        DiffusionConfig {
            clip_range: Some(HEAD_CLIP_RANGE),
            ..self.diffusion()
        }
    }

    /// The written models' diffusion, for the face and the head alike. x0 clamped: streamed
    /// without the clamp, a trained head diverges (each window's output is the next one's
    /// in-painted context; models/default/TRAINING.md).
    pub fn diffusion(&self) -> DiffusionConfig {
        DiffusionConfig {
            noise_schedule: NoiseSchedule::Cosine,
            diffusion_steps: self.diffusion_steps,
            model_var_type: VarianceType::FixedSmall,
            clip_denoised: true,
            clip_range: None,
        }
    }
}

/// A part's window and shortest window (0: none) against its frame multiple `f`.
fn check_windows(part: &str, window: usize, min: usize, f: usize) -> Result<()> {
    if !window.is_multiple_of(f) {
        return Err(Error::InvalidInput(format!(
            "{part} window {window} must be a multiple of {f}"
        )));
    }
    if min != 0 && (min < 2 || min > window || !min.is_multiple_of(f)) {
        return Err(Error::InvalidInput(format!(
            "shortest {part} window {min} must be a multiple of {f} from 2 to the {part} window {window}"
        )));
    }
    Ok(())
}

/// The head's x0 clamp in standard deviations of the training poses: the corpus's neck angles
/// reach about ±4 (models/default/TRAINING.md, head sampling).
pub const HEAD_CLIP_RANGE: f32 = 4.0;

/// The written bundle's pull of the head's in-painted context toward the mean pose
/// (`Bundle::head_context_pull`), with DDIM head steps: what keeps the default model's streamed
/// head off its bound at every preset (models/default/TRAINING.md).
pub const HEAD_CONTEXT_PULL: f32 = 0.05;

/// The frozen audio encoder: architecture, `config.json` text and weights (HF key names).
pub struct Encoder {
    pub config_json: String,
    pub tensors: HashMap<String, Tensor>,
    pub model: Wav2Vec2Model,
}

/// A small Wav2Vec2 architecture for tests and for training before a pretrained encoder exists.
pub const TINY_WAV2VEC2_CONFIG: &str = r#"{"model_type":"wav2vec2","architectures":["Wav2Vec2Model"],"hidden_size":32,"num_hidden_layers":2,"num_attention_heads":2,"intermediate_size":64,"hidden_act":"gelu","feat_extract_activation":"gelu","feat_extract_norm":"group","conv_dim":[32,32,32,32,32,32,32],"conv_kernel":[10,3,3,3,3,2,2],"conv_stride":[5,2,2,2,2,2,2],"conv_bias":false,"num_feat_extract_layers":7,"num_conv_pos_embeddings":16,"num_conv_pos_embedding_groups":2,"do_stable_layer_norm":false,"layer_norm_eps":1e-05}"#;

impl Encoder {
    fn build(config_json: String, tensors: HashMap<String, Tensor>) -> Result<Self> {
        let cfg = Wav2Vec2Config::from_hf_json_str(&config_json)?;
        let vb = candle_nn::VarBuilder::from_tensors(
            tensors.clone(),
            candle_core::DType::F32,
            &Device::Cpu,
        );
        let model = Wav2Vec2Model::load(vb, &cfg)?;
        Ok(Self {
            config_json,
            tensors,
            model,
        })
    }

    /// Seeded random weights of [`TINY_WAV2VEC2_CONFIG`]: a legitimate (if uninformed) frozen encoder.
    pub fn random(seed: u64) -> Result<Self> {
        let cfg = Wav2Vec2Config::from_hf_json_str(TINY_WAV2VEC2_CONFIG)?;
        Self::build(
            TINY_WAV2VEC2_CONFIG.to_string(),
            random_checkpoint(&cfg, seed)?,
        )
    }

    /// `DIR/config.json` + `DIR/model.safetensors` (Hugging Face key names).
    pub fn from_dir(dir: &Path) -> Result<Self> {
        let cp = dir.join("config.json");
        let config_json = std::fs::read_to_string(&cp).map_err(|source| Error::Io {
            path: cp.clone(),
            source,
        })?;
        let wp = dir.join("model.safetensors");
        let tensors = read_tensors(&wp)?;
        // Accept checkpoints saved with a `wav2vec2.` prefix too.
        let tensors = if tensors.keys().all(|k| k.starts_with("wav2vec2.")) {
            tensors
                .into_iter()
                .map(|(k, v)| (k["wav2vec2.".len()..].to_string(), v))
                .collect()
        } else {
            tensors
        };
        Self::build(config_json, tensors)
    }

    pub fn hidden_size(&self) -> usize {
        self.model.config().hidden_size
    }

    /// 30 fps hidden states `(frames, hidden)` of a clip, flattened.
    pub fn hidden_states(&self, audio: &[f32], frames: usize) -> Result<Vec<f32>> {
        let x = normalize_audio(audio)?;
        let t = Tensor::from_vec(x, (1, audio.len()), &Device::Cpu)?;
        let out = self.model.forward_3diface(&t, frames)?;
        Ok(out.last_hidden_state.flatten_all()?.to_vec1::<f32>()?)
    }
}

/// One clip ready for training: cached encoder states and the targets.
pub struct ClipFeatures {
    pub id: String,
    pub style: usize,
    pub frames: usize,
    /// `frames × hidden`.
    pub hidden: Vec<f32>,
    /// `frames × face channels`, minus the face template.
    pub face: Vec<f32>,
    /// `frames × 3`, standardised neck pose (empty without a neck group).
    pub head: Vec<f32>,
    /// Per frame: the target's lips are closed (empty when the face has no ARKit lips).
    pub closed: Vec<bool>,
}

/// The dataset as the loops see it.
pub struct Prepared {
    pub train: Vec<ClipFeatures>,
    pub val: Vec<ClipFeatures>,
    pub hidden: usize,
    pub face_layout: Layout,
    pub face_template: Vec<f32>,
    pub has_head: bool,
    pub head_mean: [f32; 3],
    pub head_std: [f32; 3],
    pub num_styles: usize,
    /// The encoder's phoneme head, with [`TrainConfig::audio_posteriors`].
    pub posterior: Option<Posterior>,
}

/// A frozen phoneme head `classes × hidden` (the encoder's `lm_head`).
pub struct Posterior {
    pub weight: Tensor,
    pub bias: Tensor,
    pub classes: usize,
}

impl Posterior {
    /// The `lm_head` that `facecast train-encoder` saves with the encoder.
    pub fn from_encoder(enc: &Encoder) -> Result<Self> {
        let get = |n: &str| {
            enc.tensors.get(n).ok_or_else(|| {
                Error::InvalidInput(format!(
                    "audio posteriors need the encoder's phoneme head `{n}`, which this encoder does not have (train one with facecast train-encoder)"
                ))
            })
        };
        let (w, b) = (get("lm_head.weight")?, get("lm_head.bias")?);
        let hidden = enc.hidden_size();
        match (w.dims(), b.dims()) {
            (&[k, h], &[kb]) if h == hidden && kb == k && k > 0 => Ok(Self {
                weight: w.to_dtype(DType::F32)?,
                bias: b.to_dtype(DType::F32)?,
                classes: k,
            }),
            (wd, bd) => Err(Error::InvalidInput(format!(
                "the encoder's lm_head is {wd:?} + {bd:?}; expected [classes, {hidden}] + [classes]"
            ))),
        }
    }
}

/// Face groups: every group of the dataset except the head's (`neck`) and FLAME's global
/// rotation, in dataset order (`jaw` + `arkit` = 55 channels for the synthetic corpus).
pub fn face_groups(layout: &Layout) -> Vec<Group> {
    layout
        .groups()
        .iter()
        .filter(|g| !matches!(g.kind(), GroupKind::Neck | GroupKind::Global))
        .cloned()
        .collect()
}

struct Raw {
    style: usize,
    id: String,
    frames: usize,
    hidden: Vec<f32>,
    face: Vec<f32>,
    neck: Vec<f32>,
}

fn load_raw(
    ds: &Dataset,
    clips: &[&ClipEntry],
    enc: &Encoder,
    face_ch: &[usize],
    neck_ch: &[usize],
    log: &mut dyn FnMut(&str),
    what: &str,
) -> Result<Vec<Raw>> {
    let t0 = Instant::now();
    let mut out = Vec::with_capacity(clips.len());
    for (i, c) in clips.iter().enumerate() {
        let d = ds.load(c)?;
        let w = ds.layout.len();
        let hidden = enc.hidden_states(&d.audio, d.frames)?;
        out.push(Raw {
            style: d.style,
            id: d.id,
            frames: d.frames,
            hidden,
            face: select_channels(&d.motion, w, face_ch),
            neck: select_channels(&d.motion, w, neck_ch),
        });
        if (i + 1) % 100 == 0 || i + 1 == clips.len() {
            log(&format!(
                "features: {what} {}/{} clips ({:.1} s)",
                i + 1,
                clips.len(),
                t0.elapsed().as_secs_f64()
            ));
        }
    }
    Ok(out)
}

impl Prepared {
    /// Loads the train (and validation) clips and computes the encoder states once.
    pub fn load(
        ds: &Dataset,
        enc: &Encoder,
        cfg: &TrainConfig,
        log: &mut dyn FnMut(&str),
    ) -> Result<Self> {
        let face_layout = Layout::new(face_groups(&ds.layout))
            .map_err(|e| Error::InvalidInput(format!("face layout: {e}")))?;
        if face_layout.is_empty() {
            return Err(Error::InvalidInput(
                "the dataset has no face channels (only neck/global groups)".into(),
            ));
        }
        let kinds: Vec<GroupKind> = face_layout.groups().iter().map(|g| g.kind()).collect();
        let face_ch = channels_of(&ds.layout, &kinds)?;
        let has_head = ds.layout.contains(GroupKind::Neck);
        let neck_ch = if has_head {
            channels_of(&ds.layout, &[GroupKind::Neck])?
        } else {
            Vec::new()
        };
        let mut train_clips = ds.split(Split::Train, cfg.augmented);
        if cfg.max_clips > 0 {
            // Keep whole clips with their variants: limit by clean clip.
            let keep: std::collections::HashSet<String> = ds
                .split(Split::Train, false)
                .iter()
                .take(cfg.max_clips)
                .map(|c| c.id.clone())
                .collect();
            train_clips.retain(|c| keep.contains(c.source.as_ref().unwrap_or(&c.id)));
        }
        if train_clips.is_empty() {
            return Err(Error::InvalidInput("the dataset has no train clips".into()));
        }
        let val_clips = ds.split(Split::Validation, false);
        let train = load_raw(ds, &train_clips, enc, &face_ch, &neck_ch, log, "train")?;
        let val = load_raw(ds, &val_clips, enc, &face_ch, &neck_ch, log, "validation")?;

        // Statistics over the clean train clips' frames.
        let fc = face_ch.len();
        let clean: Vec<&Raw> = train
            .iter()
            .zip(&train_clips)
            .filter(|(_, c)| !c.is_augmented())
            .map(|(r, _)| r)
            .collect();
        let n: usize = clean.iter().map(|r| r.frames).sum();
        let mut face_mean = vec![0f64; fc];
        let mut nm = [0f64; 3];
        let mut nv = [0f64; 3];
        for r in &clean {
            for row in r.face.chunks(fc) {
                for (m, v) in face_mean.iter_mut().zip(row) {
                    *m += *v as f64;
                }
            }
            for row in r.neck.chunks(3) {
                for k in 0..row.len() {
                    nm[k] += row[k] as f64;
                    nv[k] += (row[k] as f64).powi(2);
                }
            }
        }
        let n = n.max(1) as f64;
        let face_template: Vec<f32> = face_mean.iter().map(|m| (m / n) as f32).collect();
        let mut head_mean = [0f32; 3];
        let mut head_std = [1f32; 3];
        if has_head {
            for k in 0..3 {
                let m = nm[k] / n;
                head_mean[k] = m as f32;
                // A constant axis would divide by zero: floor the std.
                head_std[k] = ((nv[k] / n - m * m).max(0.0).sqrt()).max(1e-4) as f32;
            }
        }
        let lips = LipChannels::of(&face_layout);
        if cfg.closure_weight > 1.0 && lips.is_none() {
            return Err(Error::InvalidInput(
                "a closure weight needs the face's ARKit lip channels (jawOpen, mouthClose, mouthLowerDown, mouthUpperUp), which this dataset's layout has not".into(),
            ));
        }
        let finish = |raw: Vec<Raw>| -> Vec<ClipFeatures> {
            raw.into_iter()
                .map(|r| ClipFeatures {
                    id: r.id,
                    style: r.style,
                    frames: r.frames,
                    hidden: r.hidden,
                    closed: lips.map_or_else(Vec::new, |l| {
                        r.face
                            .chunks(fc)
                            .map(|row| l.gap(row) < CLOSED_LIP_GAP)
                            .collect()
                    }),
                    face: r
                        .face
                        .chunks(fc)
                        .flat_map(|row| row.iter().zip(&face_template).map(|(v, t)| v - t))
                        .collect(),
                    head: r
                        .neck
                        .chunks(3)
                        .flat_map(|row| (0..3).map(move |k| (row[k] - head_mean[k]) / head_std[k]))
                        .collect(),
                })
                .collect()
        };
        Ok(Self {
            train: finish(train),
            val: finish(val),
            hidden: enc.hidden_size(),
            face_layout,
            face_template,
            has_head,
            head_mean,
            head_std,
            num_styles: ds.num_styles,
            posterior: cfg
                .audio_posteriors
                .then(|| Posterior::from_encoder(enc))
                .transpose()?,
        })
    }

    pub fn face_channels(&self) -> usize {
        self.face_layout.len()
    }
}

/// A training or validation batch (inputs already noised where it applies).
pub struct Batch {
    pub x0: Tensor,
    pub noise: Tensor,
    pub hidden: Tensor,
    pub one_hot: Tensor,
    pub t: Vec<usize>,
    /// `(B, 1, 1)`: 0 drops the sample's audio features.
    pub keep_audio: Tensor,
    /// `(B, T, 1)`: 1 at known frames (head only; zeros for the face).
    pub known: Tensor,
    /// `(B, 1, 1)`: 1/τ for the face's posterior logits ([`TrainConfig::posterior_tempering`]);
    /// `None` when nothing is tempered.
    pub inv_tau: Option<Tensor>,
    /// `(B, T, 1)`: the face's x0 loss weight per frame ([`TrainConfig::closure_weight`]);
    /// `None` is the plain mean.
    pub frame_weight: Option<Tensor>,
}

#[derive(Clone, Copy, PartialEq, Eq, Debug)]
pub enum Part {
    Face,
    Head,
}

fn step_rng(seed: u64, part: Part, step: usize) -> ChaCha8Rng {
    let tag = match part {
        Part::Face => 0x0000_6661_6365_u64,
        Part::Head => 0x0000_6865_6164_u64,
    };
    let mut r = ChaCha8Rng::seed_from_u64(seed ^ tag.rotate_left(17));
    r.set_stream(step as u64);
    r
}

/// Window picks: `(clip index, start)`.
fn pick_windows(
    clips: &[ClipFeatures],
    window: usize,
    n: usize,
    rng: &mut ChaCha8Rng,
) -> Result<Vec<(usize, usize)>> {
    let ok: Vec<usize> = (0..clips.len())
        .filter(|&i| clips[i].frames >= window)
        .collect();
    if ok.is_empty() {
        return Err(Error::InvalidInput(format!(
            "no clip has {window} frames (a training window); use shorter windows or longer clips"
        )));
    }
    Ok((0..n)
        .map(|_| {
            let c = ok[rng.random_range(0..ok.len())];
            let s = rng.random_range(0..=clips[c].frames - window);
            (c, s)
        })
        .collect())
}

/// Known-frame mask of one head window (1 = known), as `random_mask_type`: a contiguous noisy
/// gap of random size (`random_size_inpaint`) or random keyframes (`random_keyframe`); with
/// `head_prefix_share`, that share of masks is a known prefix before a noisy rest (what the
/// streaming engine asks: at least one frame each).
fn head_mask(window: usize, cfg: &TrainConfig, rng: &mut ChaCha8Rng) -> Vec<f32> {
    let mut m = vec![0f32; window];
    // Drawn only when asked, so runs without it keep the authors' masks draw for draw.
    if cfg.head_prefix_share > 0.0 && rng.random_bool(cfg.head_prefix_share) && window >= 2 {
        let known = rng.random_range(1..window);
        m[..known].fill(1.0);
        return m;
    }
    let share: f64 = rng.random_range(cfg.mask_frame_prob..=1.0);
    if rng.random_bool(0.5) {
        let noisy = ((share * window as f64) as usize).clamp(1, window);
        let start = rng.random_range(0..=window - noisy);
        for (j, v) in m.iter_mut().enumerate() {
            if j < start || j >= start + noisy {
                *v = 1.0;
            }
        }
    } else {
        let known = ((1.0 - share) * window as f64) as usize;
        for _ in 0..known {
            m[rng.random_range(0..window)] = 1.0;
        }
    }
    m
}

#[allow(clippy::too_many_arguments)]
fn make_batch(
    prep: &Prepared,
    clips: &[ClipFeatures],
    picks: &[(usize, usize)],
    part: Part,
    window: usize,
    t: Vec<usize>,
    keep: Vec<f32>,
    known: Vec<f32>,
    fixed_style: Option<usize>,
    rng: &mut ChaCha8Rng,
    dev: &Device,
) -> Result<Batch> {
    let b = picks.len();
    let (width, target): (usize, fn(&ClipFeatures) -> &Vec<f32>) = match part {
        Part::Face => (prep.face_channels(), |c| &c.face),
        Part::Head => (3, |c| &c.head),
    };
    let h = prep.hidden;
    let mut x0 = Vec::with_capacity(b * window * width);
    let mut hid = Vec::with_capacity(b * window * h);
    let mut oh = vec![0f32; b * prep.num_styles];
    for (i, &(c, s)) in picks.iter().enumerate() {
        let clip = &clips[c];
        x0.extend_from_slice(&target(clip)[s * width..(s + window) * width]);
        hid.extend_from_slice(&clip.hidden[s * h..(s + window) * h]);
        let style = fixed_style.unwrap_or(clip.style);
        if style >= prep.num_styles {
            return Err(Error::InvalidInput(format!(
                "style {style} of clip {} is outside the model's {} styles",
                clip.id, prep.num_styles
            )));
        }
        oh[i * prep.num_styles + style] = 1.0;
    }
    let noise: Vec<f32> = (0..b * window * width)
        .map(|_| rng.sample::<f32, _>(StandardNormal))
        .collect();
    Ok(Batch {
        x0: Tensor::from_vec(x0, (b, window, width), dev)?,
        noise: Tensor::from_vec(noise, (b, window, width), dev)?,
        hidden: Tensor::from_vec(hid, (b, window, h), dev)?,
        one_hot: Tensor::from_vec(oh, (b, prep.num_styles), dev)?,
        t,
        keep_audio: Tensor::from_vec(keep, (b, 1, 1), dev)?,
        known: Tensor::from_vec(known, (b, window, 1), dev)?,
        inv_tau: None,
        frame_weight: None,
    })
}

/// 1/τ per face sample of step `step` ([`TrainConfig::posterior_tempering`]), from its own
/// random stream so that the rest of the batch is the same with and without tempering.
pub fn tempering(cfg: &TrainConfig, step: usize) -> Option<Vec<f32>> {
    if cfg.posterior_tempering <= 1.0 {
        return None;
    }
    let mut rng = step_rng(cfg.seed ^ 0x0074_6175, Part::Face, step);
    Some(
        (0..cfg.batch)
            .map(|_| {
                if rng.random_bool(cfg.posterior_tempering_share) {
                    1.0 / rng.random_range(1.0..=cfg.posterior_tempering) as f32
                } else {
                    1.0
                }
            })
            .collect(),
    )
}

/// The training batch of step `step` (a pure function of the seed and the step).
pub fn train_batch(
    prep: &Prepared,
    cfg: &TrainConfig,
    part: Part,
    step: usize,
    fixed_style: Option<usize>,
    dev: &Device,
) -> Result<Batch> {
    let mut rng = step_rng(cfg.seed, part, step);
    let window = match part {
        Part::Face if cfg.window_min > 0 => {
            let f = cfg.face_multiple();
            f * rng.random_range(cfg.window_min / f..=cfg.window / f)
        }
        Part::Face => cfg.window,
        Part::Head if cfg.head_window_min > 0 => {
            let f = cfg.head_multiple();
            f * rng.random_range(cfg.head_window_min / f..=cfg.head_window / f)
        }
        Part::Head => cfg.head_window,
    };
    let picks = pick_windows(&prep.train, window, cfg.batch, &mut rng)?;
    let t: Vec<usize> = (0..cfg.batch)
        .map(|_| rng.random_range(0..cfg.diffusion_steps))
        .collect();
    let keep: Vec<f32> = (0..cfg.batch)
        .map(|_| {
            if rng.random_bool(cfg.cond_drop) {
                0.0
            } else {
                1.0
            }
        })
        .collect();
    let mut known = vec![0f32; cfg.batch * window];
    if part == Part::Head {
        for i in 0..cfg.batch {
            if rng.random_bool(cfg.guide_prob) {
                let m = head_mask(window, cfg, &mut rng);
                known[i * window..(i + 1) * window].copy_from_slice(&m);
            }
        }
    }
    let mut b = make_batch(
        prep,
        &prep.train,
        &picks,
        part,
        window,
        t,
        keep,
        known,
        fixed_style,
        &mut rng,
        dev,
    )?;
    if part == Part::Face {
        if let Some(s) = tempering(cfg, step) {
            b.inv_tau = Some(Tensor::from_vec(s, (cfg.batch, 1, 1), dev)?);
        }
        if cfg.closure_weight > 1.0 {
            let w: Vec<f32> = picks
                .iter()
                .flat_map(|&(c, s)| &prep.train[c].closed[s..s + window])
                .map(|&closed| {
                    if closed {
                        cfg.closure_weight as f32
                    } else {
                        1.0
                    }
                })
                .collect();
            b.frame_weight = Some(Tensor::from_vec(w, (cfg.batch, window, 1), dev)?);
        }
    }
    Ok(b)
}

/// Fixed validation batches: the first window of every validation clip long enough, timesteps
/// spread over the schedule, no audio drop, seeded noise and masks.
pub fn validation_batches(
    prep: &Prepared,
    cfg: &TrainConfig,
    part: Part,
    fixed_style: Option<usize>,
    dev: &Device,
) -> Result<Vec<Batch>> {
    let window = match part {
        Part::Face => cfg.window,
        Part::Head => cfg.head_window,
    };
    let clips: Vec<usize> = (0..prep.val.len())
        .filter(|&i| prep.val[i].frames >= window)
        .take(256)
        .collect();
    let mut rng = step_rng(cfg.seed ^ 0x0076_616c, part, 0);
    let n = clips.len();
    let mut out = Vec::new();
    for (bi, chunk) in clips.chunks(cfg.batch.max(1)).enumerate() {
        let picks: Vec<(usize, usize)> = chunk.iter().map(|&c| (c, 0)).collect();
        let t: Vec<usize> = (0..chunk.len())
            .map(|j| ((bi * cfg.batch + j) * cfg.diffusion_steps) / n.max(1))
            .collect();
        let keep = vec![1f32; chunk.len()];
        let mut known = vec![0f32; chunk.len() * window];
        if part == Part::Head {
            for j in 0..chunk.len() {
                if j % 2 == 1 {
                    let m = head_mask(window, cfg, &mut rng);
                    known[j * window..(j + 1) * window].copy_from_slice(&m);
                }
            }
        }
        out.push(make_batch(
            prep,
            &prep.val,
            &picks,
            part,
            window,
            t,
            keep,
            known,
            fixed_style,
            &mut rng,
            dev,
        )?);
    }
    Ok(out)
}

/// `sqrt(ᾱ_t)·x0 + sqrt(1 − ᾱ_t)·ε`, per batch item.
fn q_sample(sched: &Schedule, b: &Batch) -> Result<Tensor> {
    let n = b.t.len();
    let a: Vec<f32> =
        b.t.iter()
            .map(|&t| sched.sqrt_alphas_cumprod[t] as f32)
            .collect();
    let s: Vec<f32> =
        b.t.iter()
            .map(|&t| sched.sqrt_one_minus_alphas_cumprod[t] as f32)
            .collect();
    let dev = b.x0.device();
    let a = Tensor::from_vec(a, (n, 1, 1), dev)?;
    let s = Tensor::from_vec(s, (n, 1, 1), dev)?;
    Ok((b.x0.broadcast_mul(&a)? + b.noise.broadcast_mul(&s)?)?)
}

fn velocity(x: &Tensor) -> Result<Tensor> {
    let t = x.dim(1)?;
    Ok((x.narrow(1, 1, t - 1)? - x.narrow(1, 0, t - 1)?)?)
}

fn mse(a: &Tensor, b: &Tensor) -> Result<Tensor> {
    Ok((a - b)?.sqr()?.mean_all()?)
}

/// The loss terms of one batch.
pub struct Loss {
    pub total: Tensor,
    pub simple: f32,
    pub vel: f32,
    pub mask: f32,
}

impl Loss {
    pub fn value(&self) -> Result<f32> {
        Ok(self.total.to_scalar::<f32>()?)
    }
}

/// Face: `mean((x̂0 − x0)²) + λ_vel·mean((Δx̂0 − Δx0)²)`; with frame weights w the first term
/// is `Σ w·(x̂0 − x0)² / (C·Σ w)`.
pub fn face_loss(model: &FaceUnet, sched: &Schedule, b: &Batch, vel_weight: f64) -> Result<Loss> {
    let x_t = q_sample(sched, b)?;
    let feat = model
        .map_audio_tempered(&b.hidden, b.inv_tau.as_ref())?
        .broadcast_mul(&b.keep_audio)?;
    let pred = model.forward(&x_t, &b.t, &feat, &b.one_hot)?;
    let simple = match &b.frame_weight {
        None => mse(&pred, &b.x0)?,
        Some(w) => {
            let c = b.x0.dim(2)? as f64;
            let se = (&pred - &b.x0)?.sqr()?.broadcast_mul(w)?.sum_all()?;
            (se / (w.sum_all()?.to_scalar::<f32>()? as f64 * c))?
        }
    };
    let vel = mse(&velocity(&pred)?, &velocity(&b.x0)?)?;
    let total = (&simple + (&vel * vel_weight)?)?;
    Ok(Loss {
        simple: simple.to_scalar::<f32>()?,
        vel: vel.to_scalar::<f32>()?,
        mask: 0.0,
        total,
    })
}

/// Head (SGDiff): x_t with the clean pose and flag 1 at known frames; loss = x0 MSE over all
/// frames + `mask_weight`·MSE at known frames + `vel_weight`·velocity MSE.
pub fn head_loss(
    model: &HeadUnet,
    face: &FaceUnet,
    sched: &Schedule,
    b: &Batch,
    cfg: &TrainConfig,
) -> Result<Loss> {
    let x_t = q_sample(sched, b)?;
    let known = &b.known;
    let pose = (b.x0.broadcast_mul(known)? + x_t.broadcast_mul(&(1.0 - known)?)?)?;
    let x_in = Tensor::cat(&[&pose, known], 2)?;
    let feat = face
        .map_audio(&b.hidden)?
        .detach()
        .broadcast_mul(&b.keep_audio)?;
    let pred = model.forward(&x_in, &b.t, &feat, None)?;
    let simple = mse(&pred, &b.x0)?;
    let n_known = (known.sum_all()?.to_scalar::<f32>()? * 3.0).max(1.0);
    let mask = ((&pred - &b.x0)?.sqr()?.broadcast_mul(known)?.sum_all()? / n_known as f64)?;
    let vel = mse(&velocity(&pred)?, &velocity(&b.x0)?)?;
    let total = ((&simple + (&mask * cfg.mask_weight)?)? + (&vel * cfg.head_vel_weight)?)?;
    Ok(Loss {
        simple: simple.to_scalar::<f32>()?,
        vel: vel.to_scalar::<f32>()?,
        mask: mask.to_scalar::<f32>()?,
        total,
    })
}

/// Configurations of the two denoisers for a dataset.
pub fn face_config(prep: &Prepared, cfg: &TrainConfig) -> FaceUnetConfig {
    FaceUnetConfig {
        in_channel: prep.face_channels(),
        out_channel: prep.face_channels(),
        ch: cfg.ch,
        ch_multi: cfg.ch_multi.clone(),
        activation: Some(Activation::Swish),
        norm: None,
        padding_type: PaddingMode::Reflect,
        num_identity_classes: prep.num_styles,
        audio_dim: prep.hidden,
        style_input: cfg.style_input,
        aligned_audio: cfg.aligned_audio,
        posterior_classes: prep.posterior.as_ref().map_or(0, |p| p.classes),
    }
}

pub fn head_config(cfg: &TrainConfig) -> HeadUnetConfig {
    HeadUnetConfig {
        in_channel: 4,
        out_channel: 3,
        ch: cfg.ch,
        ch_multi: cfg.head_ch_multi.clone(),
        activation: Some(Activation::Swish),
        norm: None,
        padding_type: PaddingMode::Reflect,
        use_identity: false,
        num_identity_classes: 0,
        final_activation: None,
    }
}

/// One line of the training history.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct LogEntry {
    pub part: String,
    pub step: usize,
    pub loss: f32,
    pub val: Option<f32>,
}

#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
struct State {
    config: TrainConfig,
    /// `face`, `head` or `done`.
    phase: String,
    step: usize,
    history: Vec<LogEntry>,
}

/// Where a run writes, and whether it continues from its checkpoint.
pub struct RunPaths {
    pub out: PathBuf,
    pub resume: bool,
    /// Stop (after writing a checkpoint) once this many steps of face + head are done, as an
    /// interrupted run would; `None` runs to the end.
    pub stop_after: Option<usize>,
}

impl RunPaths {
    fn ckpt(&self) -> PathBuf {
        self.out.join("checkpoint")
    }
}

fn write_json<T: Serialize>(path: &Path, v: &T) -> Result<()> {
    let text = serde_json::to_string_pretty(v)
        .map_err(|e| Error::Config(format!("cannot serialise {}: {e}", path.display())))?;
    std::fs::write(path, text).map_err(|source| Error::Io {
        path: path.into(),
        source,
    })
}

fn read_state(path: &Path) -> Result<State> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.into(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| Error::File {
        path: path.into(),
        message: format!("not a training state: {e}"),
    })
}

fn mean_val<F: Fn(&Batch) -> Result<Loss>>(batches: &[Batch], f: F) -> Result<Option<f32>> {
    if batches.is_empty() {
        return Ok(None);
    }
    let mut s = 0f64;
    let mut n = 0usize;
    for b in batches {
        s += f(b)?.value()? as f64 * b.t.len() as f64;
        n += b.t.len();
    }
    Ok(Some((s / n as f64) as f32))
}

/// What a phase loop needs to know about its model.
struct PhaseLoop<'a> {
    part: Part,
    params: &'a ParamSet,
    opt: &'a mut AdamW,
    /// The weights' moving average, updated after every step (validation reads it).
    ema: Option<&'a mut Ema>,
    first_step: usize,
    steps: usize,
    /// Stop after this step of the phase (checkpointed).
    stop: Option<usize>,
}

/// The result of [`train`].
pub struct Trained {
    pub face: ParamSet,
    pub head: Option<ParamSet>,
    pub face_cfg: FaceUnetConfig,
    pub head_cfg: HeadUnetConfig,
    pub history: Vec<LogEntry>,
    /// False when `stop_after` ended the run early.
    pub complete: bool,
}

fn adam_params(cfg: &TrainConfig) -> ParamsAdamW {
    ParamsAdamW {
        lr: cfg.lr,
        weight_decay: cfg.weight_decay,
        ..ParamsAdamW::default()
    }
}

/// Face then head training, checkpoints in `OUT/checkpoint/` every `checkpoint_every` steps.
pub fn train(
    prep: &Prepared,
    cfg: &TrainConfig,
    paths: &RunPaths,
    log: &mut dyn FnMut(&str),
) -> Result<Trained> {
    cfg.validate()?;
    let dev = Device::Cpu;
    let sched = Schedule::new(NoiseSchedule::Cosine, cfg.diffusion_steps)?;
    let face_cfg = face_config(prep, cfg);
    let head_cfg = head_config(cfg);
    let mut face = ParamSet::init_face(&face_cfg, cfg.diffusion_steps, cfg.seed, &dev)?;
    if let Some(p) = &prep.posterior {
        face.set_buffer(POSTERIOR, p.weight.clone());
        face.set_buffer(POSTERIOR_BIAS, p.bias.clone());
    }
    let head = ParamSet::init_head(&head_cfg, cfg.diffusion_steps, cfg.seed ^ 0x4845_4144, &dev)?;
    let mut face_opt = AdamW::new(face.select(&[]), adam_params(cfg))?;
    let mut head_opt = AdamW::new(head.select(&[]), adam_params(cfg))?;
    let ck = paths.ckpt();
    std::fs::create_dir_all(&ck).map_err(|source| Error::Io {
        path: ck.clone(),
        source,
    })?;
    let mut state = State {
        config: cfg.clone(),
        phase: "face".into(),
        step: 0,
        history: Vec::new(),
    };
    if paths.resume {
        let sp = ck.join("state.json");
        let s = read_state(&sp)?;
        if s.config != cfg.clone() {
            return Err(Error::InvalidInput(format!(
                "--resume: the checkpoint in {} was made with different settings ({:?}); use the same options",
                ck.display(),
                s.config
            )));
        }
        face.assign(&load_tensors(&ck.join("face.safetensors"))?)?;
        if s.phase == "face" {
            face_opt.restore(&load_tensors(&ck.join("face.adam.safetensors"))?)?;
        } else {
            head.assign(&load_tensors(&ck.join("head.safetensors"))?)?;
            head_opt.restore(&load_tensors(&ck.join("head.adam.safetensors"))?)?;
        }
        log(&format!("resuming at {} step {}", s.phase, s.step));
        state = s;
    }
    // `ema` is the running phase's average.
    let save = |state: &State,
                face: &ParamSet,
                fo: &AdamW,
                head: &ParamSet,
                ho: &AdamW,
                ema: Option<&Ema>|
     -> Result<()> {
        face.save(&ck.join("face.safetensors"), &HashMap::new())?;
        save_tensors(&fo.state()?, &ck.join("face.adam.safetensors"))?;
        if state.phase != "face" {
            head.save(&ck.join("head.safetensors"), &HashMap::new())?;
            save_tensors(&ho.state()?, &ck.join("head.adam.safetensors"))?;
        }
        if let Some(e) = ema {
            save_tensors(
                e.tensors(),
                &ck.join(format!("{}.ema.safetensors", state.phase)),
            )?;
        }
        write_json(&ck.join("state.json"), state)
    };
    // The phase's moving average, continued from the checkpoint when resuming mid-phase.
    let start_ema =
        |params: &ParamSet, phase: &str, decay: f64, state: &State| -> Result<Option<Ema>> {
            if decay == 0.0 {
                return Ok(None);
            }
            let mut e = Ema::new(params, decay)?;
            if paths.resume && state.phase == phase && state.step > 0 {
                e.restore(&load_tensors(&ck.join(format!("{phase}.ema.safetensors")))?)?;
            }
            Ok(Some(e))
        };

    if state.phase == "face" {
        let val = validation_batches(prep, cfg, Part::Face, None, &dev)?;
        let first = state.step;
        let mut ema = start_ema(&face, "face", cfg.ema_decay, &state)?;
        let complete = run_phase(
            PhaseLoop {
                part: Part::Face,
                params: &face,
                opt: &mut face_opt,
                ema: ema.as_mut(),
                first_step: first,
                steps: cfg.face_steps,
                stop: paths.stop_after,
            },
            cfg,
            &mut state,
            log,
            |w, step| {
                let m = FaceUnet::load(&face_cfg, w, &dev)?;
                let b = train_batch(prep, cfg, Part::Face, step, None, &dev)?;
                face_loss(&m, &sched, &b, cfg.vel_weight)
            },
            |w| {
                let m = FaceUnet::load(&face_cfg, w, &dev)?;
                mean_val(&val, |b| face_loss(&m, &sched, b, cfg.vel_weight))
            },
            |st, fo, e| save(st, &face, fo, &head, &head_opt, e),
        )?;
        if !complete {
            return Ok(Trained {
                face,
                head: None,
                face_cfg,
                head_cfg,
                history: state.history,
                complete: false,
            });
        }
        // From here on (the head's conditioning, the written model) the face is the average.
        if let Some(e) = &ema {
            face.assign(e.tensors())?;
        }
        state.phase = if prep.has_head && cfg.head_steps > 0 {
            "head".into()
        } else {
            "done".into()
        };
        state.step = 0;
        save(&state, &face, &face_opt, &head, &head_opt, None)?;
    }
    if state.phase == "head" {
        let face_model = FaceUnet::load(&face_cfg, &face.weights(), &dev)?;
        let val = validation_batches(prep, cfg, Part::Head, None, &dev)?;
        let first = state.step;
        let mut ho = head_opt;
        let mut ema = start_ema(&head, "head", cfg.head_decay(), &state)?;
        let complete = run_phase(
            PhaseLoop {
                part: Part::Head,
                params: &head,
                opt: &mut ho,
                ema: ema.as_mut(),
                first_step: first,
                steps: cfg.head_steps,
                stop: paths.stop_after.map(|n| n.saturating_sub(cfg.face_steps)),
            },
            cfg,
            &mut state,
            log,
            |w, step| {
                let m = HeadUnet::load(&head_cfg, w, &dev)?;
                let b = train_batch(prep, cfg, Part::Head, step, None, &dev)?;
                head_loss(&m, &face_model, &sched, &b, cfg)
            },
            |w| {
                let m = HeadUnet::load(&head_cfg, w, &dev)?;
                mean_val(&val, |b| head_loss(&m, &face_model, &sched, b, cfg))
            },
            |st, o, e| save(st, &face, &face_opt, &head, o, e),
        )?;
        if !complete {
            return Ok(Trained {
                face,
                head: Some(head),
                face_cfg,
                head_cfg,
                history: state.history,
                complete: false,
            });
        }
        if let Some(e) = &ema {
            head.assign(e.tensors())?;
        }
        state.phase = "done".into();
        state.step = 0;
        save(&state, &face, &face_opt, &head, &ho, None)?;
    }
    Ok(Trained {
        face,
        head: prep.has_head.then_some(head).filter(|_| cfg.head_steps > 0),
        face_cfg,
        head_cfg,
        history: state.history,
        complete: true,
    })
}

fn run_phase<S, V, C>(
    mut lp: PhaseLoop,
    cfg: &TrainConfig,
    state: &mut State,
    log: &mut dyn FnMut(&str),
    step_loss: S,
    val_loss: V,
    mut checkpoint: C,
) -> Result<bool>
where
    S: Fn(&facecast_model::models::unet_blocks::WeightMap, usize) -> Result<Loss>,
    V: Fn(&facecast_model::models::unet_blocks::WeightMap) -> Result<Option<f32>>,
    C: FnMut(&State, &AdamW, Option<&Ema>) -> Result<()>,
{
    let name = match lp.part {
        Part::Face => "face",
        Part::Head => "head",
    };
    let t0 = Instant::now();
    let mut recent = 0f64;
    let mut recent_n = 0usize;
    for step in lp.first_step..lp.steps {
        // The model is rebuilt from the variables every step: the loaders keep transposed
        // copies, which would not see the optimiser's in-place updates.
        let loss = step_loss(&lp.params.weights(), step)?;
        let v = loss.value()?;
        if !v.is_finite() {
            return Err(Error::Config(format!(
                "{name} loss became {v} at step {step}; lower the learning rate"
            )));
        }
        lp.opt.backward_step(&loss.total)?;
        if let Some(e) = lp.ema.as_deref_mut() {
            e.update(lp.params, step)?;
        }
        recent += v as f64;
        recent_n += 1;
        let done = step + 1;
        let last = done == lp.steps;
        let do_val = cfg.val_every > 0 && (done % cfg.val_every == 0 || last);
        let val = if do_val {
            val_loss(&match lp.ema.as_deref() {
                Some(e) => e.weights(lp.params),
                None => lp.params.weights(),
            })?
        } else {
            None
        };
        if do_val || done % 50 == 0 || last || step == lp.first_step {
            let rate = (done - lp.first_step) as f64 / t0.elapsed().as_secs_f64().max(1e-9);
            let mut line = format!(
                "{name} step {done}/{} loss {:.5} (x0 {:.5} vel {:.5}",
                lp.steps,
                recent / recent_n.max(1) as f64,
                loss.simple,
                loss.vel
            );
            if lp.part == Part::Head {
                line.push_str(&format!(" mask {:.5}", loss.mask));
            }
            line.push_str(&format!(") {rate:.2} steps/s"));
            if let Some(vl) = val {
                line.push_str(&format!(" val {vl:.5}"));
            }
            log(&line);
            state.history.push(LogEntry {
                part: name.into(),
                step: done,
                loss: (recent / recent_n.max(1) as f64) as f32,
                val,
            });
            recent = 0.0;
            recent_n = 0;
        }
        let stop = lp.stop == Some(done) && !last;
        if (cfg.checkpoint_every > 0 && done % cfg.checkpoint_every == 0 && !last) || stop {
            state.step = done;
            checkpoint(state, lp.opt, lp.ema.as_deref())?;
        }
        if stop {
            log(&format!(
                "{name}: stopped after step {done} (checkpoint written)"
            ));
            return Ok(false);
        }
    }
    Ok(true)
}

/// The head part of a model folder: configuration, tensors, pose mean and std, diffusion.
pub type HeadPart<'a> = (
    &'a HeadUnetConfig,
    HashMap<String, Tensor>,
    [f32; 3],
    [f32; 3],
    DiffusionConfig,
);

/// Writes a complete model folder: `face/` and `head/` (manifest + safetensors, the encoder
/// embedded as `audio_encoder.*`), the encoder's `config.json`, the face template and
/// `holistic.json`.
#[allow(clippy::too_many_arguments)]
pub fn write_model(
    out: &Path,
    face_cfg: &FaceUnetConfig,
    face_tensors: HashMap<String, Tensor>,
    encoder: &Encoder,
    face_diffusion: DiffusionConfig,
    face_layout: &Layout,
    face_template: &[f32],
    head: Option<HeadPart>,
    identity: usize,
    stream_window: Option<usize>,
    description: String,
) -> Result<PathBuf> {
    let mk = |p: PathBuf| -> Result<PathBuf> {
        std::fs::create_dir_all(&p).map_err(|source| Error::Io {
            path: p.clone(),
            source,
        })?;
        Ok(p)
    };
    let face_dir = mk(out.join("face"))?;
    let mut ft = face_tensors;
    for (k, t) in &encoder.tensors {
        ft.insert(format!("audio_encoder.{k}"), t.clone());
    }
    save_tensors(&ft, &face_dir.join("model.safetensors"))?;
    let w2v = face_dir.join("wav2vec2_config.json");
    std::fs::write(&w2v, &encoder.config_json).map_err(|source| Error::Io {
        path: w2v.clone(),
        source,
    })?;
    let template = Tensor::from_vec(face_template.to_vec(), face_template.len(), &Device::Cpu)?;
    let mut tm = HashMap::new();
    tm.insert("template".to_string(), template);
    save_tensors(&tm, &face_dir.join("template.safetensors"))?;
    ModelManifest {
        format: MANIFEST_FORMAT.into(),
        version: MANIFEST_VERSION,
        kind: ModelKind::Face,
        weights: "model.safetensors".into(),
        face: Some(face_cfg.clone()),
        head: None,
        diffusion: Some(face_diffusion),
        noise: Some(NoiseConfig::Gaussian { std: 1.0 }),
        has_audio_encoder: true,
        config_source: "facecast train".into(),
    }
    .write(&face_dir.join("manifest.json"))?;
    let mut b = Bundle {
        format: BUNDLE_FORMAT.into(),
        version: BUNDLE_VERSION,
        face: "face/manifest.json".into(),
        audio_encoder: "face/wav2vec2_config.json".into(),
        face_layout: face_layout.clone(),
        face_template: Some("face/template.safetensors".into()),
        head: None,
        head_mean: None,
        head_std: None,
        identity,
        guidance: 1.0,
        description,
        stream_window,
        offline_steps: None,
        head_sampler: Default::default(),
        head_context_pull: None,
    };
    if let Some((hc, ht, mean, std, hd)) = head {
        let head_dir = mk(out.join("head"))?;
        save_tensors(&ht, &head_dir.join("model.safetensors"))?;
        ModelManifest {
            format: MANIFEST_FORMAT.into(),
            version: MANIFEST_VERSION,
            kind: ModelKind::Head,
            weights: "model.safetensors".into(),
            face: None,
            head: Some(hc.clone()),
            diffusion: Some(hd),
            noise: Some(NoiseConfig::Gaussian { std: 1.0 }),
            has_audio_encoder: false,
            config_source: "facecast train".into(),
        }
        .write(&head_dir.join("manifest.json"))?;
        b.head = Some("head/manifest.json".into());
        b.head_mean = Some(mean);
        b.head_std = Some(std);
        b.head_sampler = HeadSampler::Ddim;
        b.head_context_pull = Some(HEAD_CONTEXT_PULL);
    }
    let p = out.join("holistic.json");
    b.write(&p)?;
    Ok(p)
}

/// `facecast train`: features, face and head training, the model folder, `training.json`.
pub fn train_model(
    data: &Path,
    out: &Path,
    encoder: &Encoder,
    cfg: &TrainConfig,
    resume: bool,
    log: &mut dyn FnMut(&str),
) -> Result<PathBuf> {
    cfg.validate()?;
    let ds = Dataset::open(data)?;
    let prep = Prepared::load(&ds, encoder, cfg, log)?;
    log(&format!(
        "{} train clips, {} validation clips, face {} channels, head {}, {} styles, encoder width {}",
        prep.train.len(),
        prep.val.len(),
        prep.face_channels(),
        if prep.has_head { "neck" } else { "none" },
        prep.num_styles,
        prep.hidden
    ));
    let paths = RunPaths {
        out: out.to_path_buf(),
        resume,
        stop_after: None,
    };
    let t = train(&prep, cfg, &paths, log)?;
    let head = match &t.head {
        Some(h) => Some((
            &t.head_cfg,
            h.snapshot()?,
            prep.head_mean,
            prep.head_std,
            cfg.head_diffusion(),
        )),
        None => None,
    };
    let p = write_model(
        out,
        &t.face_cfg,
        t.face.snapshot()?,
        encoder,
        cfg.diffusion(),
        &prep.face_layout,
        &prep.face_template,
        head,
        0,
        // The presets' windows: a `stream_window` of 30 changed closures by a few bilabials
        // for twice the motion work per window (models/default/TRAINING.md).
        None,
        format!(
            "trained by facecast train on {} ({} face steps, {} head steps, seed {})",
            data.display(),
            cfg.face_steps,
            cfg.head_steps,
            cfg.seed
        ),
    )?;
    write_json(
        &out.join("training.json"),
        &serde_json::json!({"config": cfg, "history": t.history}),
    )?;
    Ok(p)
}

/// Options of `facecast finetune`.
#[derive(Debug, Clone)]
pub struct FinetuneConfig {
    pub steps: usize,
    pub batch: usize,
    pub lr: f64,
    pub seed: u64,
    /// The identity slot the target speaker is trained into (the authors use 2).
    pub identity: usize,
    pub window: usize,
    pub vel_weight: f64,
    pub cond_drop: f64,
}

/// The command's defaults: 300 steps of 8 windows of 30 frames at 1e-3 into slot 2, with
/// training's velocity weight and guidance drop.
impl Default for FinetuneConfig {
    fn default() -> Self {
        let train = TrainConfig::default();
        Self {
            steps: 300,
            batch: 8,
            lr: 1e-3,
            seed: 0,
            identity: 2,
            window: train.window,
            vel_weight: train.vel_weight,
            cond_drop: train.cond_drop,
        }
    }
}

/// Tensors personalisation trains (the authors': the style map and the output layer; with
/// `style_input`, the input style embedding too); everything else stays as it was.
pub const FINETUNE_PREFIXES: [&str; 3] = [
    "decoder.style_map.",
    "encoder.style_embed.",
    "decoder.out_embed.",
];

/// `facecast finetune`: a trained bundle → a personalised bundle in `out`.
pub fn finetune(
    bundle_path: &Path,
    data: &Path,
    out: &Path,
    fc: &FinetuneConfig,
    log: &mut dyn FnMut(&str),
) -> Result<PathBuf> {
    let b = Bundle::read(bundle_path)?;
    let face_path = Bundle::resolve(bundle_path, &b.face);
    let fm = ModelManifest::read(&face_path)?;
    let face_cfg = fm
        .face
        .clone()
        .ok_or_else(|| Error::Config(format!("{} is not a face model", face_path.display())))?;
    let tensors = read_tensors(&fm.weights_path(&face_path))?;
    let enc_tensors: HashMap<String, Tensor> = tensors
        .iter()
        .filter_map(|(k, t)| {
            k.strip_prefix("audio_encoder.")
                .map(|s| (s.to_string(), t.clone()))
        })
        .collect();
    let w2v_path = Bundle::resolve(bundle_path, &b.audio_encoder);
    let w2v_json = std::fs::read_to_string(&w2v_path).map_err(|source| Error::Io {
        path: w2v_path.clone(),
        source,
    })?;
    let encoder = Encoder::build(w2v_json, enc_tensors)?;
    let diffusion = fm
        .diffusion
        .clone()
        .ok_or_else(|| Error::Config("the face manifest has no diffusion section".into()))?;
    if fc.identity >= face_cfg.num_identity_classes {
        return Err(Error::InvalidInput(format!(
            "identity {} is outside the model's {} styles",
            fc.identity, face_cfg.num_identity_classes
        )));
    }
    let template: Vec<f32> = match &b.face_template {
        Some(p) => read_tensors(&Bundle::resolve(bundle_path, p))?
            .get("template")
            .ok_or_else(|| Error::MissingTensor {
                name: "template".into(),
            })?
            .flatten_all()?
            .to_vec1::<f32>()?,
        None => vec![0.0; face_cfg.out_channel],
    };
    let cfg = TrainConfig {
        seed: fc.seed,
        face_steps: fc.steps,
        head_steps: 0,
        batch: fc.batch,
        lr: fc.lr,
        diffusion_steps: diffusion.diffusion_steps,
        ch: face_cfg.ch,
        ch_multi: face_cfg.ch_multi.clone(),
        window: fc.window,
        cond_drop: fc.cond_drop,
        vel_weight: fc.vel_weight,
        augmented: false,
        ..TrainConfig::default()
    };
    cfg.validate()?;
    let ds = Dataset::open(data)?;
    let want: Vec<GroupKind> = b.face_layout.groups().iter().map(|g| g.kind()).collect();
    channels_of(&ds.layout, &want)?;
    let mut prep = Prepared::load(&ds, &encoder, &cfg, log)?;
    if prep.face_layout != b.face_layout {
        return Err(Error::InvalidInput(format!(
            "the target data's face groups {:?} differ from the model's {:?}",
            prep.face_layout.groups(),
            b.face_layout.groups()
        )));
    }
    // The model predicts displacements from its own template: re-centre the targets on it.
    for c in prep.train.iter_mut().chain(prep.val.iter_mut()) {
        let fcn = template.len();
        for row in c.face.chunks_mut(fcn) {
            for (k, v) in row.iter_mut().enumerate() {
                *v += prep.face_template[k] - template[k];
            }
        }
    }
    prep.num_styles = face_cfg.num_identity_classes;
    let params = ParamSet::from_tensors(&tensors)?;
    let mut opt = AdamW::new(params.select(&FINETUNE_PREFIXES), adam_params(&cfg))?;
    let sched = Schedule::new(diffusion.noise_schedule, diffusion.diffusion_steps)?;
    let dev = Device::Cpu;
    let val = validation_batches(&prep, &cfg, Part::Face, Some(fc.identity), &dev)?;
    let t0 = Instant::now();
    for step in 0..fc.steps {
        let m = FaceUnet::load(&face_cfg, &params.weights(), &dev)?;
        let batch = train_batch(&prep, &cfg, Part::Face, step, Some(fc.identity), &dev)?;
        let loss = face_loss(&m, &sched, &batch, cfg.vel_weight)?;
        let v = loss.value()?;
        if !v.is_finite() {
            return Err(Error::Config(format!(
                "finetune loss became {v} at step {step}"
            )));
        }
        opt.backward_step(&loss.total)?;
        let done = step + 1;
        if done % 25 == 0 || done == fc.steps {
            let m = FaceUnet::load(&face_cfg, &params.weights(), &dev)?;
            let vl = mean_val(&val, |b| face_loss(&m, &sched, b, cfg.vel_weight))?;
            log(&format!(
                "finetune step {done}/{} loss {v:.5} {:.2} steps/s{}",
                fc.steps,
                done as f64 / t0.elapsed().as_secs_f64().max(1e-9),
                vl.map(|x| format!(" val {x:.5}")).unwrap_or_default()
            ));
        }
    }
    let head = match &b.head {
        Some(hp) => {
            let hp = Bundle::resolve(bundle_path, hp);
            let hm = ModelManifest::read(&hp)?;
            let hc = hm
                .head
                .clone()
                .ok_or_else(|| Error::Config(format!("{} is not a head model", hp.display())))?;
            let ht = read_tensors(&hm.weights_path(&hp))?;
            let hd = hm.diffusion.clone().ok_or_else(|| {
                Error::Config("the head manifest has no diffusion section".into())
            })?;
            Some((
                hc,
                ht,
                b.head_mean.unwrap_or_default(),
                b.head_std.unwrap_or([1.0; 3]),
                hd,
            ))
        }
        None => None,
    };
    let mut face_tensors = params.snapshot()?;
    // Tensors the ParamSet does not hold (none today besides the encoder) are kept as they were.
    for (k, t) in &tensors {
        if !k.starts_with("audio_encoder.") && !face_tensors.contains_key(k) {
            face_tensors.insert(k.clone(), t.clone());
        }
    }
    write_model(
        out,
        &face_cfg,
        face_tensors,
        &encoder,
        diffusion,
        &b.face_layout,
        &template,
        head.as_ref()
            .map(|(hc, ht, m, s, hd)| (hc, ht.clone(), *m, *s, hd.clone())),
        fc.identity,
        b.stream_window,
        format!(
            "{} personalised on {} (identity {}, {} steps of the style maps and out_embed)",
            b.description,
            data.display(),
            fc.identity,
            fc.steps
        ),
    )
}
