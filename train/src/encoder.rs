//! Pre-training of the small audio encoder: frame-wise phoneme classification at the CNN
//! rate (50 Hz) on a facecast dataset with phoneme timings (see DATASET.md).
//!
//! A linear head `lm_head` on `last_hidden_state` is trained with cross-entropy against the
//! phoneme active at each CNN frame's centre; AdamW with warm-up and cosine decay. The head
//! is saved next to the encoder weights; `Wav2Vec2Model::load` ignores it. Accuracy is
//! measured with the inference model loaded from the trained tensors, so the reported
//! figures are those of the weights that ship.

use std::collections::HashMap;
use std::path::{Path, PathBuf};
use std::time::Instant;

use candle_core::{DType, Device, Tensor, Var, D};
use candle_nn::optim::{AdamW, Optimizer, ParamsAdamW};
use candle_nn::VarBuilder;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::encoder_augment::{random_eq, time_mask, EncoderAugment};
use super::wav2vec2_grad::Wav2Vec2Grad;
use crate::{Error, Result};
use facecast_engine::audio::{load_for_model, ChannelSelect};
use facecast_model::models::wav2vec2::{normalize_audio, Wav2Vec2Config, Wav2Vec2Model};
use facecast_protocol::dataset::{ClipEntry, Manifest, PhonemeFile, Split, MANIFEST_FILE};

/// Class ids: `SIL` then the 39 ARPAbet phonemes of CMUdict (DATASET.md).
pub const PHONEMES: [&str; 40] = [
    "SIL", "AA", "AE", "AH", "AO", "AW", "AY", "B", "CH", "D", "DH", "EH", "ER", "EY", "F", "G",
    "HH", "IH", "IY", "JH", "K", "L", "M", "N", "NG", "OW", "OY", "P", "R", "S", "SH", "T", "TH",
    "UH", "UW", "V", "W", "Y", "Z", "ZH",
];

/// The default model's encoder: the base CNN geometry (50 Hz, 400-sample receptive field)
/// with narrow channels, and a small post-LN transformer.
pub fn small_config() -> Wav2Vec2Config {
    Wav2Vec2Config {
        hidden_size: 128,
        num_hidden_layers: 4,
        num_attention_heads: 4,
        intermediate_size: 256,
        conv_dim: vec![64; 7],
        num_feat_extract_layers: Some(7),
        num_conv_pos_embeddings: 32,
        num_conv_pos_embedding_groups: 8,
        ..Wav2Vec2Config::base()
    }
}

/// `config.json` in Hugging Face format (read back by `Wav2Vec2Config::from_hf_json`), with
/// the phoneme labels of `lm_head`.
pub fn hf_config_json(cfg: &Wav2Vec2Config) -> serde_json::Value {
    let id2label: serde_json::Map<String, serde_json::Value> = PHONEMES
        .iter()
        .enumerate()
        .map(|(i, p)| (i.to_string(), serde_json::Value::from(*p)))
        .collect();
    serde_json::json!({
        "architectures": ["Wav2Vec2ForCTC"],
        "model_type": "wav2vec2",
        "hidden_size": cfg.hidden_size,
        "num_hidden_layers": cfg.num_hidden_layers,
        "num_attention_heads": cfg.num_attention_heads,
        "intermediate_size": cfg.intermediate_size,
        "hidden_act": cfg.hidden_act,
        "feat_extract_activation": cfg.feat_extract_activation,
        "feat_extract_norm": cfg.feat_extract_norm,
        "conv_dim": cfg.conv_dim,
        "conv_kernel": cfg.conv_kernel,
        "conv_stride": cfg.conv_stride,
        "conv_bias": cfg.conv_bias,
        "num_feat_extract_layers": cfg.conv_dim.len(),
        "num_conv_pos_embeddings": cfg.num_conv_pos_embeddings,
        "num_conv_pos_embedding_groups": cfg.num_conv_pos_embedding_groups,
        "do_stable_layer_norm": cfg.do_stable_layer_norm,
        "layer_norm_eps": cfg.layer_norm_eps,
        "add_adapter": false,
        "use_weighted_layer_sum": false,
        "vocab_size": PHONEMES.len(),
        "id2label": id2label,
        "torch_dtype": "float32",
    })
}

/// One clip: processor-ready audio and the phoneme class of every CNN frame.
pub struct Utterance {
    pub id: String,
    pub audio: Vec<f32>,
    pub labels: Vec<u32>,
    /// Phoneme spans `(class, start_s, end_s)`, for labels at other frame rates.
    pub spans: Vec<(u32, f64, f64)>,
    /// The manifest's `voice` (empty when it has none), for figures by voice.
    pub voice: String,
}

/// The clips of each split.
#[derive(Default)]
pub struct PhonemeCorpus {
    pub train: Vec<Utterance>,
    pub validation: Vec<Utterance>,
    pub test: Vec<Utterance>,
    pub test_voice: Vec<Utterance>,
}

fn class_of(p: &str) -> Option<u32> {
    PHONEMES.iter().position(|q| *q == p).map(|i| i as u32)
}

/// The phoneme at the centre of every CNN frame (frame t covers samples
/// `[stride·t, stride·t + receptive_field)`). Spans are `(class, start_s, end_s)`.
pub fn frame_labels(
    spans: &[(u32, f64, f64)],
    n_samples: usize,
    cfg: &Wav2Vec2Config,
) -> Result<Vec<u32>> {
    let n = cfg.num_frames(n_samples);
    let s = cfg.total_stride() as f64;
    let half = cfg.receptive_field() as f64 / 2.0;
    let sr = facecast_protocol::clock::SAMPLE_RATE as f64;
    let mut out = Vec::with_capacity(n);
    let mut j = 0;
    for t in 0..n {
        let centre = (s * t as f64 + half) / sr;
        while j < spans.len() && spans[j].2 <= centre {
            j += 1;
        }
        match spans.get(j) {
            Some(&(c, start, _)) if start <= centre + 1e-9 => out.push(c),
            _ => {
                return Err(Error::InvalidInput(format!(
                    "no phoneme covers {centre:.4} s (frame {t}); timings must be contiguous and cover the audio"
                )))
            }
        }
    }
    Ok(out)
}

/// The class of the span covering `time` (spans sorted and contiguous).
pub fn label_at(spans: &[(u32, f64, f64)], time: f64) -> Option<u32> {
    let j = spans.partition_point(|s| s.2 <= time);
    spans.get(j).filter(|s| s.1 <= time + 1e-9).map(|s| s.0)
}

/// Video frames of `n` samples at `fps`, as the dataset's motion has (DATASET.md).
pub fn video_frames(n: usize, fps: f64) -> usize {
    ((n.max(1) - 1) as f64 * fps / facecast_protocol::clock::SAMPLE_RATE as f64).floor() as usize
        + 1
}

/// Labels of the `f` frames the 3DiFACE order makes from `n` samples starting at
/// `offset_s`: frame i carries the CNN features interpolated at position
/// `i·(L−1)/(f−1)` (f32, as the interpolation), labelled by the phoneme at that position's
/// centre.
pub fn interpolated_labels(
    spans: &[(u32, f64, f64)],
    n: usize,
    offset_s: f64,
    f: usize,
    cfg: &Wav2Vec2Config,
) -> Result<Vec<u32>> {
    let l = cfg.num_frames(n);
    if l == 0 || f == 0 {
        return Err(Error::InvalidInput(format!(
            "{n} samples give no frames to label"
        )));
    }
    let scale: f32 = if f > 1 {
        (l as f32 - 1.0) / (f as f32 - 1.0)
    } else {
        0.0
    };
    let s = cfg.total_stride() as f64;
    let half = cfg.receptive_field() as f64 / 2.0;
    let sr = facecast_protocol::clock::SAMPLE_RATE as f64;
    (0..f)
        .map(|i| {
            let pos = (scale * i as f32) as f64;
            let t = offset_s + (s * pos + half) / sr;
            label_at(spans, t).ok_or_else(|| {
                Error::InvalidInput(format!("no phoneme covers {t:.4} s (video frame {i})"))
            })
        })
        .collect()
}

fn read_json<T: serde::de::DeserializeOwned>(path: &Path) -> Result<T> {
    let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
        path: path.into(),
        source,
    })?;
    serde_json::from_str(&text).map_err(|e| Error::File {
        path: path.into(),
        message: format!("invalid JSON: {e}"),
    })
}

fn read_spans(path: &Path) -> Result<Vec<(u32, f64, f64)>> {
    let f: PhonemeFile = read_json(path)?;
    f.phonemes
        .iter()
        .map(|p| {
            class_of(&p.phoneme)
                .map(|c| (c, p.start, p.end))
                .ok_or_else(|| Error::File {
                    path: path.into(),
                    message: format!(
                        "unknown phoneme `{}` (expected SIL or one of the 39 ARPAbet phonemes)",
                        p.phoneme
                    ),
                })
        })
        .collect()
}

/// Reads every clip of a dataset that has phoneme timings (augmented clips use their
/// source's timings). `max_per_split` limits each split (for quick runs and tests).
pub fn load_corpus(
    dir: &Path,
    cfg: &Wav2Vec2Config,
    max_per_split: Option<usize>,
) -> Result<PhonemeCorpus> {
    let m: Manifest = read_json(&dir.join(MANIFEST_FILE))?;
    crate::dataset::refuse_test_only(&m, &dir.join(MANIFEST_FILE))?;
    let by_id: HashMap<&str, &ClipEntry> = m.clips.iter().map(|c| (c.id.as_str(), c)).collect();
    let mut corpus = PhonemeCorpus::default();
    for c in &m.clips {
        let ph = match (&c.phonemes, &c.source) {
            (Some(p), _) => Some(p.clone()),
            (None, Some(src)) => by_id.get(src.as_str()).and_then(|s| s.phonemes.clone()),
            (None, None) => None,
        };
        let Some(ph) = ph else { continue };
        let split = match c.split {
            Split::Train => &mut corpus.train,
            Split::Validation => &mut corpus.validation,
            Split::Test => &mut corpus.test,
            Split::TestVoice => &mut corpus.test_voice,
        };
        if max_per_split.is_some_and(|mx| split.len() >= mx) {
            continue;
        }
        let audio = load_for_model(&dir.join(&c.audio), ChannelSelect::Downmix)?;
        if cfg.num_frames(audio.len()) == 0 {
            continue;
        }
        let spans = read_spans(&dir.join(&ph))?;
        let labels = frame_labels(&spans, audio.len(), cfg).map_err(|e| Error::File {
            path: dir.join(&ph),
            message: e.to_string(),
        })?;
        split.push(Utterance {
            id: c.id.clone(),
            audio,
            labels,
            spans,
            voice: c.voice.clone().unwrap_or_default(),
        });
    }
    if corpus.train.is_empty() {
        return Err(Error::InvalidInput(format!(
            "{}: no training clips with phoneme timings",
            dir.display()
        )));
    }
    Ok(corpus)
}

/// Optimiser settings.
#[derive(Clone, Debug)]
pub struct OptimOptions {
    pub lr: f64,
    pub weight_decay: f64,
    pub warmup_steps: usize,
    /// Steps of the cosine decay (to 10 % of `lr`); the schedule length.
    pub total_steps: usize,
    /// Global gradient-norm clip (0: off).
    pub clip_norm: f64,
}

impl Default for OptimOptions {
    fn default() -> Self {
        Self {
            lr: 1e-3,
            weight_decay: 0.01,
            warmup_steps: 200,
            total_steps: 4000,
            clip_norm: 1.0,
        }
    }
}

impl OptimOptions {
    pub fn lr_at(&self, step: usize) -> f64 {
        if step < self.warmup_steps {
            return self.lr * (step + 1) as f64 / self.warmup_steps as f64;
        }
        let span = self.total_steps.saturating_sub(self.warmup_steps).max(1);
        let p = ((step - self.warmup_steps) as f64 / span as f64).min(1.0);
        self.lr * (0.1 + 0.9 * 0.5 * (1.0 + (std::f64::consts::PI * p).cos()))
    }
}

/// The encoder, its classification head and the optimiser state.
pub struct EncoderTrainer {
    pub model: Wav2Vec2Grad,
    head_w: Var,
    head_b: Var,
    /// Matrices (decayed) and vectors/norm gains (not decayed).
    opt_decay: AdamW,
    opt_plain: AdamW,
    opts: OptimOptions,
    step: usize,
    augment: EncoderAugment,
    /// Draws the time masks (its own stream, so batches are the same with and without).
    mask_rng: ChaCha8Rng,
    /// Cross-entropy weight per class (`None`: every frame counts the same).
    class_weight: Option<Tensor>,
}

impl EncoderTrainer {
    pub fn new(cfg: &Wav2Vec2Config, opts: OptimOptions, seed: u64) -> Result<Self> {
        let model = Wav2Vec2Grad::new_random(cfg, seed)?;
        Self::with_model(model, opts, seed)
    }

    pub fn with_model(model: Wav2Vec2Grad, opts: OptimOptions, seed: u64) -> Result<Self> {
        let c = model.config().hidden_size;
        let n = PHONEMES.len();
        let mut rng = ChaCha8Rng::seed_from_u64(seed ^ 0x006c_6d5f_6865_6164);
        let d = Normal::new(0.0, 0.02).map_err(|e| Error::Config(e.to_string()))?;
        let w: Vec<f32> = (0..n * c).map(|_| d.sample(&mut rng) as f32).collect();
        let head_w = Var::from_tensor(&Tensor::from_vec(w, (n, c), &Device::Cpu)?)?;
        let head_b = Var::zeros(n, DType::F32, &Device::Cpu)?;
        let mut decay = vec![head_w.clone()];
        let mut plain = vec![head_b.clone()];
        for (_, v) in model.named_vars() {
            if v.rank() >= 2 && v.dims()[..v.rank() - 1].iter().product::<usize>() > 1 {
                decay.push(v.clone());
            } else {
                plain.push(v.clone());
            }
        }
        let p = |wd: f64| ParamsAdamW {
            lr: opts.lr_at(0),
            weight_decay: wd,
            ..ParamsAdamW::default()
        };
        Ok(Self {
            opt_decay: AdamW::new(decay, p(opts.weight_decay))?,
            opt_plain: AdamW::new(plain, p(0.0))?,
            model,
            head_w,
            head_b,
            opts,
            step: 0,
            augment: EncoderAugment::default(),
            mask_rng: ChaCha8Rng::seed_from_u64(seed ^ 0x6d61_736b),
            class_weight: None,
        })
    }

    /// Continues from a trained encoder folder (`config.json`, `model.safetensors` with its
    /// `lm_head`, as [`run`] writes them): its weights and phoneme head, a fresh optimiser.
    pub fn from_dir(dir: &Path, opts: OptimOptions, seed: u64) -> Result<Self> {
        let cfg = Wav2Vec2Config::from_hf_json(dir.join("config.json"))?;
        let tensors = crate::checkpoint::load_tensors(&dir.join("model.safetensors"))?;
        let model = Wav2Vec2Grad::from_tensors(&tensors, "", &cfg)?;
        let t = Self::with_model(model, opts, seed)?;
        for (name, var) in [("lm_head.weight", &t.head_w), ("lm_head.bias", &t.head_b)] {
            let w = tensors.get(name).ok_or_else(|| {
                Error::InvalidInput(format!(
                    "{} has no phoneme head `{name}` to continue from (train-encoder writes one)",
                    dir.display()
                ))
            })?;
            if w.dims() != var.dims() {
                return Err(Error::TensorShape {
                    name: name.into(),
                    expected: var.dims().to_vec(),
                    found: w.dims().to_vec(),
                });
            }
            var.set(&w.to_dtype(DType::F32)?)?;
        }
        Ok(t)
    }

    /// Weighs the cross-entropy of frames labelled P, B or M by `w` against 1 for the others
    /// (normalised by the batch's total weight), as the face needs those to close the lips.
    pub fn set_bilabial_weight(&mut self, w: f64) -> Result<()> {
        if !(w.is_finite() && w >= 1.0) {
            return Err(Error::InvalidInput(format!(
                "bilabial weight {w} must be at least 1 (1 is unweighted)"
            )));
        }
        self.class_weight = (w > 1.0)
            .then(|| {
                let v: Vec<f32> = (0..PHONEMES.len() as u32)
                    .map(|c| if is_bilabial(c) { w as f32 } else { 1.0 })
                    .collect();
                Tensor::from_vec(v, PHONEMES.len(), &Device::Cpu)
            })
            .transpose()?;
        Ok(())
    }

    /// Time masks for the steps from now on (the equaliser acts on the batches, in
    /// [`sample_batch`]).
    pub fn set_augment(&mut self, augment: EncoderAugment) -> Result<()> {
        augment.validate()?;
        self.augment = augment;
        Ok(())
    }

    /// `lm_head.weight` / `lm_head.bias`, detached.
    pub fn head_tensors(&self) -> HashMap<String, Tensor> {
        HashMap::from([
            (
                "lm_head.weight".to_string(),
                self.head_w.as_tensor().detach(),
            ),
            ("lm_head.bias".to_string(), self.head_b.as_tensor().detach()),
        ])
    }

    /// Mean cross-entropy of `[B, N]` audio against `[B, T]` frame labels (u32), at the CNN
    /// rate or, with `frame_num`, in the 3DiFACE order at `frame_num` frames.
    pub fn loss(
        &self,
        audio: &Tensor,
        labels: &Tensor,
        frame_num: Option<usize>,
    ) -> Result<Tensor> {
        self.loss_masked(audio, labels, frame_num, None)
    }

    fn loss_masked(
        &self,
        audio: &Tensor,
        labels: &Tensor,
        frame_num: Option<usize>,
        keep: Option<&Tensor>,
    ) -> Result<Tensor> {
        let h = self
            .model
            .forward_masked(audio, frame_num, keep)?
            .last_hidden_state;
        let (b, t, _) = h.dims3()?;
        let (lb, lt) = labels.dims2()?;
        if (lb, lt) != (b, t) {
            return Err(Error::InvalidInput(format!(
                "labels are [{lb}, {lt}] but the encoder produced [{b}, {t}] frames"
            )));
        }
        let logits = h
            .broadcast_matmul(&self.head_w.as_tensor().t()?)?
            .broadcast_add(self.head_b.as_tensor())?;
        let logits = logits.reshape((b * t, PHONEMES.len()))?;
        let labels = labels.flatten_all()?;
        match &self.class_weight {
            None => Ok(candle_nn::loss::cross_entropy(&logits, &labels)?),
            Some(cw) => {
                let logp = candle_nn::ops::log_softmax(&logits, candle_core::D::Minus1)?;
                let nll = logp.gather(&labels.unsqueeze(1)?, 1)?.squeeze(1)?.neg()?;
                let w = cw.index_select(&labels, 0)?;
                let total = w.sum_all()?.to_scalar::<f32>()? as f64;
                Ok(((nll * &w)?.sum_all()? / total)?)
            }
        }
    }

    /// One AdamW step on a batch (time-masked when set, [`Self::set_augment`]); returns the
    /// loss before the step and the gradient norm.
    pub fn step(
        &mut self,
        audio: &Tensor,
        labels: &Tensor,
        frame_num: Option<usize>,
    ) -> Result<(f32, f32)> {
        let keep = if self.augment.time_mask_prob > 0.0 {
            let (b, t) = labels.dims2()?;
            let k = time_mask(
                b,
                t,
                self.augment.time_mask_prob,
                self.augment.time_mask_len,
                &mut self.mask_rng,
            );
            Some(Tensor::from_vec(k, (b, t, 1), &Device::Cpu)?)
        } else {
            None
        };
        let loss = self.loss_masked(audio, labels, frame_num, keep.as_ref())?;
        let mut grads = loss.backward()?;
        let mut all: Vec<Var> = vec![self.head_w.clone(), self.head_b.clone()];
        all.extend(self.model.named_vars().map(|(_, v)| v.clone()));
        let mut sq = 0f64;
        for v in &all {
            if let Some(g) = grads.get(v.as_tensor()) {
                sq += g.sqr()?.sum_all()?.to_scalar::<f32>()? as f64;
            }
        }
        let norm = sq.sqrt();
        if !norm.is_finite() {
            return Err(Error::InvalidInput(format!(
                "gradient norm is {norm} at step {}",
                self.step
            )));
        }
        if self.opts.clip_norm > 0.0 && norm > self.opts.clip_norm {
            let s = self.opts.clip_norm / norm;
            for v in &all {
                if let Some(g) = grads.remove(v.as_tensor()) {
                    grads.insert(v.as_tensor(), (g * s)?);
                }
            }
        }
        let lr = self.opts.lr_at(self.step);
        self.opt_decay.set_learning_rate(lr);
        self.opt_plain.set_learning_rate(lr);
        self.opt_decay.step(&grads)?;
        self.opt_plain.step(&grads)?;
        self.step += 1;
        Ok((loss.to_scalar::<f32>()?, norm as f32))
    }

    pub fn steps_done(&self) -> usize {
        self.step
    }

    /// The inference model loaded from the current weights (what ships), and the head.
    pub fn inference_model(&self) -> Result<(Wav2Vec2Model, Tensor, Tensor)> {
        let vb = VarBuilder::from_tensors(self.model.tensors(""), DType::F32, &Device::Cpu);
        let m = Wav2Vec2Model::load(vb, self.model.config())?;
        Ok((
            m,
            self.head_w.as_tensor().detach(),
            self.head_b.as_tensor().detach(),
        ))
    }
}

/// The predicted and the labelled class of every frame of a clip (50 Hz, or the 3DiFACE
/// order at `video_fps`).
pub fn predict(
    model: &Wav2Vec2Model,
    head_w: &Tensor,
    head_b: &Tensor,
    u: &Utterance,
    video_fps: Option<f64>,
) -> Result<(Vec<u32>, Vec<u32>)> {
    let x = normalize_audio(&u.audio)?;
    let n = x.len();
    let a = Tensor::from_vec(x, (1, n), &Device::Cpu)?;
    let (out, labels) = match video_fps {
        None => (model.forward(&a)?, u.labels.clone()),
        Some(fps) => {
            let f = video_frames(n, fps);
            let vl = interpolated_labels(&u.spans, n, 0.0, f, model.config())?;
            (model.forward_3diface(&a, f)?, vl)
        }
    };
    let logits = out
        .last_hidden_state
        .squeeze(0)?
        .matmul(&head_w.t()?)?
        .broadcast_add(head_b)?;
    let pred = logits.argmax(D::Minus1)?.to_vec1::<u32>()?;
    if pred.len() != labels.len() {
        return Err(Error::InvalidInput(format!(
            "clip {}: {} frames predicted, {} labelled",
            u.id,
            pred.len(),
            labels.len()
        )));
    }
    Ok((pred, labels))
}

/// Frame accuracy of an inference model with a linear head: `(correct, total)`.
pub fn frame_accuracy(
    model: &Wav2Vec2Model,
    head_w: &Tensor,
    head_b: &Tensor,
    utts: &[Utterance],
    video_fps: Option<f64>,
) -> Result<(usize, usize)> {
    let mut correct = 0;
    let mut total = 0;
    for u in utts {
        let (pred, labels) = predict(model, head_w, head_b, u, video_fps)?;
        correct += pred.iter().zip(&labels).filter(|(p, l)| p == l).count();
        total += pred.len();
    }
    Ok((correct, total))
}

fn is_bilabial(c: u32) -> bool {
    matches!(PHONEMES[c as usize], "P" | "B" | "M")
}

/// `(runs, found)`: runs of frames labelled P, B or M, and how many of them have a frame
/// predicted as P, B or M within one frame of the run (the tolerance of the face model's
/// closure recall), the encoder's share of what the face needs to close the lips.
pub fn bilabial_runs(pred: &[u32], labels: &[u32]) -> (usize, usize) {
    let (mut runs, mut found) = (0, 0);
    let mut t = 0;
    while t < labels.len() {
        if !is_bilabial(labels[t]) {
            t += 1;
            continue;
        }
        let start = t;
        while t < labels.len() && is_bilabial(labels[t]) {
            t += 1;
        }
        runs += 1;
        let lo = start.saturating_sub(1);
        let hi = (t + 1).min(pred.len());
        if pred[lo..hi].iter().any(|&p| is_bilabial(p)) {
            found += 1;
        }
    }
    (runs, found)
}

/// Frame accuracy and bilabial detection of one voice.
#[derive(Debug, Clone, serde::Serialize)]
pub struct VoiceFigures {
    pub voice: String,
    pub clips: usize,
    pub frames: usize,
    pub correct: usize,
    pub accuracy: f64,
    pub bilabial_runs: usize,
    pub bilabials_found: usize,
}

/// [`VoiceFigures`] for every voice of `utts`, sorted by voice.
pub fn figures_by_voice(
    model: &Wav2Vec2Model,
    head_w: &Tensor,
    head_b: &Tensor,
    utts: &[Utterance],
    video_fps: Option<f64>,
) -> Result<Vec<VoiceFigures>> {
    // voice -> (clips, frames, correct, runs, found)
    let mut acc: std::collections::BTreeMap<&str, [usize; 5]> = Default::default();
    for u in utts {
        let (pred, labels) = predict(model, head_w, head_b, u, video_fps)?;
        let (runs, found) = bilabial_runs(&pred, &labels);
        let e = acc.entry(u.voice.as_str()).or_default();
        e[0] += 1;
        e[1] += labels.len();
        e[2] += pred.iter().zip(&labels).filter(|(p, l)| p == l).count();
        e[3] += runs;
        e[4] += found;
    }
    Ok(acc
        .into_iter()
        .map(|(v, [clips, frames, correct, runs, found])| VoiceFigures {
            voice: v.to_string(),
            clips,
            frames,
            correct,
            accuracy: correct as f64 / frames.max(1) as f64,
            bilabial_runs: runs,
            bilabials_found: found,
        })
        .collect())
}

/// Accuracy of always predicting the most frequent training class (a floor to beat).
pub fn majority_accuracy(train: &[Utterance], eval: &[Utterance]) -> f64 {
    let mut counts = [0usize; PHONEMES.len()];
    for u in train {
        for &l in &u.labels {
            counts[l as usize] += 1;
        }
    }
    let best = (0..counts.len()).max_by_key(|&i| counts[i]).unwrap_or(0) as u32;
    let total: usize = eval.iter().map(|u| u.labels.len()).sum();
    let hit: usize = eval
        .iter()
        .map(|u| u.labels.iter().filter(|&&l| l == best).count())
        .sum();
    hit as f64 / total.max(1) as f64
}

/// Random equal-length crops on the CNN frame grid: `[B, N]` normalised audio and `[B, T]`
/// labels; with `video_fps`, labels of the 3DiFACE order's frames and their count. With
/// `eq` `(probability, its random stream)`, crops go through [`random_eq`] before the
/// normalisation.
pub fn sample_batch(
    utts: &[&Utterance],
    cfg: &Wav2Vec2Config,
    batch: usize,
    crop_frames: usize,
    video_fps: Option<f64>,
    rng: &mut ChaCha8Rng,
    mut eq: Option<(f64, &mut ChaCha8Rng)>,
) -> Result<(Tensor, Tensor, Option<usize>)> {
    if utts.is_empty() {
        return Err(Error::InvalidInput(format!(
            "no training clip has {crop_frames} frames or more"
        )));
    }
    let s = cfg.total_stride();
    let n = s * (crop_frames - 1) + cfg.receptive_field();
    let mut audio = Vec::with_capacity(batch * n);
    let frames = video_fps.map(|fps| video_frames(n, fps));
    let mut labels = Vec::with_capacity(batch * crop_frames);
    for _ in 0..batch {
        let u = utts[rng.random_range(0..utts.len())];
        let f0 = rng.random_range(0..=u.labels.len() - crop_frames);
        let crop = &u.audio[s * f0..s * f0 + n];
        let filtered = match eq.as_mut() {
            Some((p, r)) => r.random_bool(p.clamp(0.0, 1.0)).then_some(r),
            None => None,
        };
        match filtered {
            Some(r) => {
                let mut c = crop.to_vec();
                random_eq(&mut c, r);
                audio.extend(normalize_audio(&c)?);
            }
            None => audio.extend(normalize_audio(crop)?),
        }
        match frames {
            None => labels.extend_from_slice(&u.labels[f0..f0 + crop_frames]),
            Some(f) => {
                let off = (s * f0) as f64 / facecast_protocol::clock::SAMPLE_RATE as f64;
                labels.extend(interpolated_labels(&u.spans, n, off, f, cfg)?);
            }
        }
    }
    let t = frames.unwrap_or(crop_frames);
    Ok((
        Tensor::from_vec(audio, (batch, n), &Device::Cpu)?,
        Tensor::from_vec(labels, (batch, t), &Device::Cpu)?,
        frames,
    ))
}

/// Settings of a training run.
#[derive(Clone, Debug)]
pub struct RunOptions {
    pub optim: OptimOptions,
    pub batch: usize,
    pub crop_frames: usize,
    pub eval_every: usize,
    pub seed: u64,
    /// Also train (every other step) and measure in the 3DiFACE order at this video rate,
    /// the way the face model consumes the encoder.
    pub video_fps: Option<f64>,
    /// Stop early after this much wall time (the schedule is still `optim.total_steps`).
    pub max_seconds: Option<f64>,
    pub augment: EncoderAugment,
    /// Continue from this trained encoder folder instead of random weights (its config is
    /// the one trained).
    pub init: Option<PathBuf>,
    /// [`EncoderTrainer::set_bilabial_weight`] (1: unweighted).
    pub bilabial_weight: f64,
}

/// Accuracies of an encoder folder's weights on every split.
#[derive(Debug, Clone, serde::Serialize)]
pub struct Figures {
    pub validation_accuracy: f64,
    pub test_accuracy: f64,
    pub test_voice_accuracy: f64,
    /// The same in the 3DiFACE order (interpolated to `video_fps` before the projection).
    pub video_fps: Option<f64>,
    pub validation_accuracy_video: Option<f64>,
    pub test_accuracy_video: Option<f64>,
    pub test_voice_accuracy_video: Option<f64>,
    /// test_voice by voice, in the 3DiFACE order where there is one (as the face reads it).
    pub test_voice_by_voice: Vec<VoiceFigures>,
}

/// Figures of a finished run (accuracies of the saved, best-validation weights).
#[derive(Debug, Clone, serde::Serialize)]
pub struct RunReport {
    pub steps: usize,
    pub best_step: usize,
    pub seconds: f64,
    pub params: usize,
    #[serde(flatten)]
    pub figures: Figures,
    pub majority_validation: f64,
    pub majority_test: f64,
    pub majority_test_voice: f64,
    pub frames: HashMap<String, usize>,
}

fn acc(
    m: &Wav2Vec2Model,
    w: &Tensor,
    b: &Tensor,
    u: &[Utterance],
    fps: Option<f64>,
) -> Result<f64> {
    let (c, t) = frame_accuracy(m, w, b, u, fps)?;
    Ok(c as f64 / t.max(1) as f64)
}

/// Tells glibc's allocator to serve large blocks from its heap and keep freed memory for
/// reuse (process-wide). A training step allocates and frees ~100 MB of activations and
/// gradients in blocks of up to 10 MB; by default each comes from a fresh `mmap` and
/// costs a page fault per 4 KiB on first touch (about 7 % of a step's CPU time).
pub fn retain_freed_memory() {
    #[cfg(all(target_os = "linux", target_env = "gnu"))]
    // SAFETY: mallopt only changes allocator thresholds; any value is valid to pass.
    unsafe {
        libc::mallopt(libc::M_MMAP_THRESHOLD, 256 << 20);
        libc::mallopt(libc::M_TRIM_THRESHOLD, 1 << 30);
    }
}

/// Trains, keeps the weights with the best validation accuracy in `out/model.safetensors`
/// (with `config.json`), and measures them on every split. `log` receives progress lines.
pub fn run(
    corpus: &PhonemeCorpus,
    cfg: &Wav2Vec2Config,
    opts: &RunOptions,
    out: &Path,
    mut log: impl FnMut(&str),
) -> Result<RunReport> {
    if opts.batch == 0 || opts.crop_frames == 0 || opts.eval_every == 0 {
        return Err(Error::InvalidInput(
            "batch, crop frames and eval interval must be at least 1".into(),
        ));
    }
    std::fs::create_dir_all(out).map_err(|source| Error::Io {
        path: out.into(),
        source,
    })?;
    retain_freed_memory();
    let pool: Vec<&Utterance> = corpus
        .train
        .iter()
        .filter(|u| u.labels.len() >= opts.crop_frames)
        .collect();
    let mut trainer = match &opts.init {
        None => EncoderTrainer::new(cfg, opts.optim.clone(), opts.seed)?,
        Some(dir) => EncoderTrainer::from_dir(dir, opts.optim.clone(), opts.seed)?,
    };
    // With `init`, its configuration is the one trained and written.
    let cfg = &trainer.model.config().clone();
    trainer.set_augment(opts.augment.clone())?;
    trainer.set_bilabial_weight(opts.bilabial_weight)?;
    let cfg_path = out.join("config.json");
    let cfg_text = serde_json::to_string_pretty(&hf_config_json(cfg))
        .map_err(|e| Error::Config(e.to_string()))?;
    std::fs::write(&cfg_path, cfg_text + "\n").map_err(|source| Error::Io {
        path: cfg_path.clone(),
        source,
    })?;
    let mut rng = ChaCha8Rng::seed_from_u64(opts.seed.wrapping_add(1));
    let mut eq_rng = ChaCha8Rng::seed_from_u64(opts.seed ^ 0x0065_715f_7267);
    let weights: PathBuf = out.join("model.safetensors");
    log(&format!(
        "encoder: {} parameters; {} training clips ({} usable for {}-frame crops), {} validation",
        trainer.model.num_params(),
        corpus.train.len(),
        pool.len(),
        opts.crop_frames,
        corpus.validation.len()
    ));
    let t0 = Instant::now();
    let mut best = (-1.0f64, 0usize);
    let mut loss_acc = 0f64;
    let mut loss_n = 0usize;
    let mut step = 0;
    while step < opts.optim.total_steps {
        // Alternate the two orders so the frozen encoder serves both.
        let fps = opts.video_fps.filter(|_| step % 2 == 1);
        let eq = (opts.augment.eq_prob > 0.0).then_some((opts.augment.eq_prob, &mut eq_rng));
        let (a, l, f) = sample_batch(&pool, cfg, opts.batch, opts.crop_frames, fps, &mut rng, eq)?;
        let (loss, gnorm) = trainer.step(&a, &l, f)?;
        step += 1;
        loss_acc += loss as f64;
        loss_n += 1;
        let out_of_time = opts
            .max_seconds
            .is_some_and(|m| t0.elapsed().as_secs_f64() >= m);
        let last = step == opts.optim.total_steps || out_of_time;
        if step % opts.eval_every == 0 || last {
            let (m, w, b) = trainer.inference_model()?;
            let va50 = acc(&m, &w, &b, &corpus.validation, None)?;
            let vav = match opts.video_fps {
                Some(fps) => Some(acc(&m, &w, &b, &corpus.validation, Some(fps))?),
                None => None,
            };
            // Selection: the mean over the orders trained.
            let va = vav.map_or(va50, |v| 0.5 * (va50 + v));
            let el = t0.elapsed().as_secs_f64();
            log(&format!(
                "step {step:>6}  loss {:.4}  |g| {gnorm:.3}  lr {:.2e}  val frame acc 50 Hz {:.4}{}  {:.1} steps/min  {el:.0} s",
                loss_acc / loss_n as f64,
                opts.optim.lr_at(step - 1),
                va50,
                vav.map_or(String::new(), |v| format!(", video {v:.4}")),
                step as f64 * 60.0 / el
            ));
            loss_acc = 0.0;
            loss_n = 0;
            if va > best.0 {
                best = (va, step);
                trainer.model.save(&weights, &trainer.head_tensors())?;
            }
        }
        if out_of_time {
            log(&format!("stopping at step {step}: time limit reached"));
            break;
        }
    }
    // Measure exactly what was written, through the inference loader.
    let figures = measure(out, corpus, opts.video_fps)?;
    let frames = |u: &[Utterance]| u.iter().map(|x| x.labels.len()).sum::<usize>();
    let report = RunReport {
        steps: step,
        best_step: best.1,
        seconds: t0.elapsed().as_secs_f64(),
        params: trainer.model.num_params(),
        figures,
        majority_validation: majority_accuracy(&corpus.train, &corpus.validation),
        majority_test: majority_accuracy(&corpus.train, &corpus.test),
        majority_test_voice: majority_accuracy(&corpus.train, &corpus.test_voice),
        frames: HashMap::from([
            ("train".to_string(), frames(&corpus.train)),
            ("validation".to_string(), frames(&corpus.validation)),
            ("test".to_string(), frames(&corpus.test)),
            ("test_voice".to_string(), frames(&corpus.test_voice)),
        ]),
    };
    let rp = out.join("metrics.json");
    let text = serde_json::to_string_pretty(&report).map_err(|e| Error::Config(e.to_string()))?;
    std::fs::write(&rp, text + "\n").map_err(|source| Error::Io { path: rp, source })?;
    Ok(report)
}

/// Measures the encoder saved in `dir` (`config.json`, `model.safetensors` with its
/// `lm_head`) on every split of `corpus`, loaded through the inference model.
pub fn measure(dir: &Path, corpus: &PhonemeCorpus, video_fps: Option<f64>) -> Result<Figures> {
    let m = Wav2Vec2Model::from_pretrained_dir(dir)?;
    let weights = dir.join("model.safetensors");
    let all = candle_core::safetensors::load(&weights, &Device::Cpu)?;
    let head = |name: &str| {
        all.get(name).ok_or_else(|| Error::MissingTensor {
            name: name.to_string(),
        })
    };
    let (w, b) = (head("lm_head.weight")?, head("lm_head.bias")?);
    let vid = |u: &[Utterance]| -> Result<Option<f64>> {
        video_fps.map(|fps| acc(&m, w, b, u, Some(fps))).transpose()
    };
    // The by-voice figures hold test_voice's accuracy in their order: not predicted twice.
    let by_voice = figures_by_voice(&m, w, b, &corpus.test_voice, video_fps)?;
    let (correct, frames) = by_voice
        .iter()
        .fold((0, 0), |(c, t), v| (c + v.correct, t + v.frames));
    let by_voice_accuracy = correct as f64 / frames.max(1) as f64;
    Ok(Figures {
        validation_accuracy: acc(&m, w, b, &corpus.validation, None)?,
        test_accuracy: acc(&m, w, b, &corpus.test, None)?,
        test_voice_accuracy: match video_fps {
            None => by_voice_accuracy,
            Some(_) => acc(&m, w, b, &corpus.test_voice, None)?,
        },
        video_fps,
        validation_accuracy_video: vid(&corpus.validation)?,
        test_accuracy_video: vid(&corpus.test)?,
        test_voice_accuracy_video: video_fps.map(|_| by_voice_accuracy),
        test_voice_by_voice: by_voice,
    })
}
