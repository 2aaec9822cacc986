//! facecast's model manifest (JSON), import of the authors' `args.yml`, loading of official
//! `model*.pt` checkpoints, and `convert` (checkpoint → safetensors + manifest).
//!
//! Every value that the tensor shapes also reveal is cross-checked on load, so a manifest or
//! `args.yml` that does not describe the weights is rejected with the mismatch named.
//!
//! # Limits
//!
//! No size read from a manifest, an `args.yml` or a weights file is trusted before it is checked
//! against a range ([`limits`]); an error names the field, its value and the range:
//!
//! | field | accepted | why |
//! |---|---|---|
//! | `diffusion_steps` (T) | 2 ..= 10 000 | the authors train with 500 (guided-diffusion at most 4000); tables of T entries are allocated |
//! | `in_channel`, `out_channel` | 1 ..= 65 536 | 15 069 (5023 vertices × 3) for the official face |
//! | `ch` | 1 ..= 4096 | |
//! | `ch_multi` | 1 ..= 8 entries, each 1 ..= 64 | the frame multiple is 2^(entries − 1) |
//! | `num_identity_classes`, `posterior_classes` | 0 ..= 4096 | 8 styles in the official models |
//! | `audio_dim` | 1 ..= 8192 | 768 (base), 1024 (large) |
//! | noise `std`, `std_scale` | finite, > 0 and ≤ 100 | |
//!
//! Weights: every tensor of a model file must be stored as a floating-point type (F32, F16,
//! BF16 or F64; only BatchNorm's `num_batches_tracked` counters may be integers), since an
//! integer tensor would be converted by value and change the model without a word; and a
//! PyTorch checkpoint's tensors must fit their storage, and their storage the file, before any
//! is read (safetensors files are checked the same way by the `safetensors` crate). Before
//! candle's pickle reader sees a checkpoint, its `data.pkl` is walked by
//! `models::pickle_check`: at most 64 MiB, 1 000 000 objects (memo copies
//! included) nested at most 256 deep, every declared length within the stream; a panic in
//! candle's reader on a malformed file is an error naming the file.

use std::collections::HashMap;
use std::fmt::Display;
use std::ops::RangeInclusive;
use std::path::{Path, PathBuf};

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};
use serde_json::Value;

use super::face_unet::{FaceUnet, FaceUnetConfig};
use super::head_unet::{HeadUnet, HeadUnetConfig};
use super::unet_blocks::{Activation, NormKind, PaddingMode, WeightMap};
use crate::diffusion::{DiffusionConfig, NoiseConfig, NoiseSchedule, VarianceType};
use crate::{Error, Result};

/// The `format` field of a model manifest.
pub const MANIFEST_FORMAT: &str = "facecast-model";
/// The manifest version this build reads and writes.
pub const MANIFEST_VERSION: u32 = 1;

/// The ranges sizes read from model files must fall in (see the module documentation).
pub mod limits {
    use std::ops::RangeInclusive;

    /// T, the steps of a training schedule.
    pub const DIFFUSION_STEPS: RangeInclusive<usize> = 2..=10_000;
    /// `in_channel` and `out_channel` of either U-Net.
    pub const CHANNELS: RangeInclusive<usize> = 1..=65_536;
    /// The base width `ch`.
    pub const WIDTH: RangeInclusive<usize> = 1..=4096;
    /// Entries of `ch_multi` (levels + 1).
    pub const LEVELS: RangeInclusive<usize> = 1..=8;
    /// Each `ch_multi` entry.
    pub const MULTIPLIER: RangeInclusive<usize> = 1..=64;
    /// `num_identity_classes` and `posterior_classes`.
    pub const CLASSES: RangeInclusive<usize> = 0..=4096;
    /// `audio_dim`, the audio encoder's width.
    pub const AUDIO_DIM: RangeInclusive<usize> = 1..=8192;
    /// A noise sampler's `std` / `std_scale` (and above 0).
    pub const NOISE_SCALE: RangeInclusive<f32> = 0.0..=100.0;
    /// Bytes of a PyTorch checkpoint's `data.pkl`.
    pub const PICKLE_BYTES: u64 = 64 << 20;
    /// Objects its pickle may build, memo copies included.
    pub const PICKLE_OBJECTS: u64 = 1_000_000;
    /// How deep its objects may nest.
    pub const PICKLE_DEPTH: u32 = 256;
}

/// `field` must lie in `range`; the error names the field, its value and the range.
pub(crate) fn check_range<T: PartialOrd + Display>(
    field: &str,
    value: T,
    range: &RangeInclusive<T>,
) -> Result<()> {
    if range.contains(&value) {
        return Ok(());
    }
    Err(Error::Config(format!(
        "`{field}` is {value}, outside the accepted {}..={}",
        range.start(),
        range.end()
    )))
}

/// The diffusion section's sizes ([`limits::DIFFUSION_STEPS`]).
pub fn check_diffusion(d: &DiffusionConfig) -> Result<()> {
    check_range(
        "diffusion_steps",
        d.diffusion_steps,
        &limits::DIFFUSION_STEPS,
    )
}

/// A noise sampler's scale: finite, above 0, at most [`limits::NOISE_SCALE`]'s end.
pub fn check_noise(n: &NoiseConfig) -> Result<()> {
    let (field, v) = match n {
        NoiseConfig::Gaussian { std } => ("noise std", *std),
        NoiseConfig::Uniform { std_scale }
        | NoiseConfig::SymmetricUniform { std_scale }
        | NoiseConfig::Disp { std_scale, .. } => ("noise std_scale", *std_scale),
    };
    check_range(field, v, &limits::NOISE_SCALE)?;
    if v > 0.0 {
        Ok(())
    } else {
        Err(Error::Config(format!(
            "`{field}` is {v}, outside the accepted (0, {}]",
            limits::NOISE_SCALE.end()
        )))
    }
}

/// Sizes shared by both U-Nets: channels, width, levels, multipliers, classes.
fn check_unet_sizes(
    what: &str,
    in_channel: usize,
    out_channel: usize,
    ch: usize,
    ch_multi: &[usize],
    classes: usize,
) -> Result<()> {
    let f = |name: &str| format!("{what} {name}");
    check_range(&f("in_channel"), in_channel, &limits::CHANNELS)?;
    check_range(&f("out_channel"), out_channel, &limits::CHANNELS)?;
    check_range(&f("ch"), ch, &limits::WIDTH)?;
    check_range(&f("ch_multi length"), ch_multi.len(), &limits::LEVELS)?;
    for (i, m) in ch_multi.iter().enumerate() {
        check_range(&f(&format!("ch_multi[{i}]")), *m, &limits::MULTIPLIER)?;
    }
    check_range(&f("num_identity_classes"), classes, &limits::CLASSES)
}

/// The face U-Net's sizes ([`limits`]), before anything is built from them.
pub fn check_face_sizes(c: &FaceUnetConfig) -> Result<()> {
    check_unet_sizes(
        "face",
        c.in_channel,
        c.out_channel,
        c.ch,
        &c.ch_multi,
        c.num_identity_classes,
    )?;
    check_range("face audio_dim", c.audio_dim, &limits::AUDIO_DIM)?;
    check_range(
        "face posterior_classes",
        c.posterior_classes,
        &limits::CLASSES,
    )
}

/// The head U-Net's sizes ([`limits`]).
pub fn check_head_sizes(c: &HeadUnetConfig) -> Result<()> {
    check_unet_sizes(
        "head",
        c.in_channel,
        c.out_channel,
        c.ch,
        &c.ch_multi,
        c.num_identity_classes,
    )
}

/// Every tensor of a model's weights must be floating point (BatchNorm's
/// `num_batches_tracked` counters excepted): an integer tensor would be converted by value.
pub fn check_weight_dtypes(tensors: &HashMap<String, Tensor>, path: &Path) -> Result<()> {
    let mut names: Vec<&String> = tensors.keys().collect();
    names.sort();
    for name in names {
        let dtype = tensors[name].dtype();
        let float = matches!(dtype, DType::F32 | DType::F16 | DType::BF16 | DType::F64);
        if !float && !name.ends_with("num_batches_tracked") {
            return Err(Error::File {
                path: path.to_path_buf(),
                message: format!(
                    "tensor `{name}` is stored as {dtype:?}; model weights must be floating \
                     point (F32, F16, BF16 or F64)"
                ),
            });
        }
    }
    Ok(())
}

/// Before a PyTorch checkpoint is read: every tensor must fit its storage and every storage
/// the file, so no declared shape makes the reader allocate more than the file holds.
pub(crate) fn check_pth_sizes(path: &Path) -> Result<()> {
    let file_err = |message: String| Error::File {
        path: path.to_path_buf(),
        message,
    };
    let file_len = std::fs::metadata(path)
        .map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })?
        .len() as u128;
    let infos = without_panics(path, || {
        candle_core::pickle::read_pth_tensor_info(path, false, None)
    })?
    .map_err(|e| {
        file_err(format!(
            "cannot read the PyTorch checkpoint (expected a flat state dict saved by torch.save): {e}"
        ))
    })?;
    for t in infos {
        let elem = t.dtype.size_in_bytes() as u128;
        let dims = t.layout.dims();
        let count = dims
            .iter()
            .try_fold(1u128, |a, d| a.checked_mul(*d as u128));
        // The reader skips the start offset (in bytes) and reads the elements after it.
        let need = count
            .and_then(|c| c.checked_mul(elem))
            .and_then(|b| b.checked_add(t.layout.start_offset() as u128));
        let storage = t.storage_size as u128 * elem;
        match need {
            Some(n) if n <= storage && storage <= file_len => {}
            _ => {
                return Err(file_err(format!(
                    "tensor `{}`: shape {dims:?} of {:?} needs more bytes than its storage ({} \
                     elements) or the storage more than the file ({file_len} bytes) holds",
                    t.name, t.dtype, t.storage_size
                )))
            }
        }
    }
    Ok(())
}

/// Runs candle's pickle reader on `path`, turning a panic in it (malformed data it does not
/// check, e.g. a tensor rebuilt from too few arguments) into an error naming the file.
fn without_panics<T>(path: &Path, read: impl FnOnce() -> T) -> Result<T> {
    std::panic::catch_unwind(std::panic::AssertUnwindSafe(read)).map_err(|panic| {
        let what = panic
            .downcast_ref::<&str>()
            .map(|s| s.to_string())
            .or_else(|| panic.downcast_ref::<String>().cloned())
            .unwrap_or_else(|| "no message".into());
        Error::File {
            path: path.to_path_buf(),
            message: format!(
                "cannot read the PyTorch checkpoint: candle's pickle reader failed on malformed \
                 data ({what})"
            ),
        }
    })
}

/// Which of the two 3DiFACE denoisers a model is.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum ModelKind {
    /// The face motion denoiser ([`FaceUnet`]).
    Face,
    /// The head pose denoiser ([`HeadUnet`]).
    Head,
}

/// `manifest.json` beside a converted model.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct ModelManifest {
    /// Always [`MANIFEST_FORMAT`].
    pub format: String,
    /// [`MANIFEST_VERSION`].
    pub version: u32,
    /// Which denoiser; exactly the matching one of `face` and `head` is present.
    pub kind: ModelKind,
    /// Weights file, relative to the manifest.
    pub weights: String,
    /// The face model's configuration (with [`ModelKind::Face`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub face: Option<FaceUnetConfig>,
    /// The head model's configuration (with [`ModelKind::Head`]).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub head: Option<HeadUnetConfig>,
    /// The diffusion it was trained with, when known.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub diffusion: Option<DiffusionConfig>,
    /// The noise sampler it was trained with, when known (`noise_cfg`).
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub noise: Option<NoiseConfig>,
    /// Whether the face checkpoint embeds its own wav2vec2 (`audio_encoder.*`).
    #[serde(default)]
    pub has_audio_encoder: bool,
    /// Where the configuration came from (`args.yml` path, or "inferred from tensor shapes").
    #[serde(default)]
    pub config_source: String,
}

impl ModelManifest {
    /// Reads and checks a manifest: format, version, and the section matching `kind`.
    pub fn read(path: &Path) -> Result<Self> {
        let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let m: Self = serde_json::from_str(&text).map_err(|e| Error::File {
            path: path.to_path_buf(),
            message: format!("not a facecast model manifest: {e}"),
        })?;
        if m.format != MANIFEST_FORMAT {
            return Err(Error::File {
                path: path.to_path_buf(),
                message: format!("format is `{}`, expected `{MANIFEST_FORMAT}`", m.format),
            });
        }
        if m.version != MANIFEST_VERSION {
            return Err(Error::File {
                path: path.to_path_buf(),
                message: format!(
                    "manifest version {} is not supported (this build reads {MANIFEST_VERSION})",
                    m.version
                ),
            });
        }
        match (m.kind, &m.face, &m.head) {
            (ModelKind::Face, Some(_), None) | (ModelKind::Head, None, Some(_)) => {}
            _ => {
                return Err(Error::File {
                    path: path.to_path_buf(),
                    message:
                        "manifest must have exactly the `face` or `head` section matching `kind`"
                            .into(),
                })
            }
        }
        m.check_limits().map_err(|e| Error::File {
            path: path.to_path_buf(),
            message: e.to_string(),
        })?;
        Ok(m)
    }

    /// Every size in the manifest within [`limits`], and the configuration runnable.
    pub fn check_limits(&self) -> Result<()> {
        if let Some(c) = &self.face {
            check_face_sizes(c)?;
            c.validate()?;
        }
        if let Some(c) = &self.head {
            check_head_sizes(c)?;
            c.validate()?;
        }
        if let Some(d) = &self.diffusion {
            check_diffusion(d)?;
        }
        if let Some(n) = &self.noise {
            check_noise(n)?;
        }
        Ok(())
    }

    /// Writes the manifest as pretty JSON.
    pub fn write(&self, path: &Path) -> Result<()> {
        let text = serde_json::to_string_pretty(self)
            .map_err(|e| Error::Config(format!("cannot serialise manifest: {e}")))?;
        std::fs::write(path, text).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })
    }

    /// Weights path resolved against the manifest's directory.
    pub fn weights_path(&self, manifest_path: &Path) -> PathBuf {
        manifest_path
            .parent()
            .unwrap_or_else(|| Path::new("."))
            .join(&self.weights)
    }

    /// Checks the configuration against the weights (shapes) and loads the denoiser.
    pub fn load_model(&self, w: &WeightMap, dev: &Device) -> Result<LoadedModel> {
        match (self.kind, &self.face, &self.head) {
            (ModelKind::Face, Some(cfg), _) => {
                cfg.cross_check(w)?;
                Ok(LoadedModel::Face(Box::new(FaceUnet::load(cfg, w, dev)?)))
            }
            (ModelKind::Head, _, Some(cfg)) => {
                cfg.cross_check(w)?;
                Ok(LoadedModel::Head(Box::new(HeadUnet::load(cfg, w, dev)?)))
            }
            _ => Err(Error::Config(
                "manifest has no configuration for its kind".into(),
            )),
        }
    }
}

/// A loaded, checked denoiser of either kind.
pub enum LoadedModel {
    // Boxed: both are several hundred bytes of layer handles.
    /// A face model.
    Face(Box<FaceUnet>),
    /// A head model.
    Head(Box<HeadUnet>),
}

/// Reads a manifest and its weights; returns the manifest, the weights (the face model's
/// `audio_encoder.*` stay in there for the wav2vec2 loader) and the checked denoiser.
pub fn load_manifest(path: &Path, dev: &Device) -> Result<(ModelManifest, WeightMap, LoadedModel)> {
    let m = ModelManifest::read(path)?;
    let weights = m.weights_path(path);
    let tensors = read_tensors(&weights)?;
    check_weight_dtypes(&tensors, &weights)?;
    let w = WeightMap::new(tensors);
    let model = m.load_model(&w, dev)?;
    Ok((m, w, model))
}

/// Reads `.safetensors` or a torch `.pt`/`.pth`/`.bin` flat state dict (zip pickle).
pub fn read_tensors(path: &Path) -> Result<HashMap<String, Tensor>> {
    let file_err = |message: String| Error::File {
        path: path.to_path_buf(),
        message,
    };
    if !path.exists() {
        return Err(Error::Io {
            path: path.to_path_buf(),
            source: std::io::Error::new(std::io::ErrorKind::NotFound, "file not found"),
        });
    }
    let ext = path
        .extension()
        .and_then(|e| e.to_str())
        .unwrap_or("")
        .to_ascii_lowercase();
    if ext == "safetensors" {
        return candle_core::safetensors::load(path, &Device::Cpu)
            .map_err(|e| file_err(format!("cannot read safetensors: {e}")));
    }
    super::pickle_check::check_pth_pickles(path)?;
    check_pth_sizes(path)?;
    let tensors = without_panics(path, || candle_core::pickle::read_all(path))?.map_err(|e| {
        let msg = e.to_string();
        if msg.contains("non-contiguous") {
            file_err(format!(
                "{msg}; the checkpoint stores strided tensors: re-save it with \
                 `torch.save({{k: v.contiguous() for k, v in sd.items()}}, path)`"
            ))
        } else {
            file_err(format!(
                "cannot read the PyTorch checkpoint (expected a flat state dict saved by torch.save): {msg}"
            ))
        }
    })?;
    if tensors.is_empty() {
        return Err(file_err(
            "no tensors found; expected a flat state dict (not wrapped in `state_dict`/`model`)"
                .into(),
        ));
    }
    Ok(tensors.into_iter().collect())
}

// ---------------------------------------------------------------------------------------------
// args.yml import

fn get<'a>(v: &'a Value, key: &str) -> Option<&'a Value> {
    v.get(key).filter(|x| !x.is_null())
}

fn req_usize(v: &Value, key: &str) -> Result<usize> {
    let x =
        get(v, key).ok_or_else(|| Error::Config(format!("model parameter `{key}` is missing")))?;
    x.as_u64()
        .or_else(|| x.as_str().and_then(|s| s.trim().parse().ok()))
        .and_then(|x| usize::try_from(x).ok())
        .ok_or_else(|| {
            let shown = match x {
                Value::String(s) => s.clone(),
                other => serde_json::to_string(other).unwrap_or_default(),
            };
            Error::Config(format!(
                "model parameter `{key}` is {shown}, not a non-negative integer"
            ))
        })
}

fn opt_str<'a>(v: &'a Value, key: &str) -> Option<&'a str> {
    get(v, key).and_then(|x| x.as_str())
}

fn ch_multi(v: &Value, default: &[usize]) -> Result<Vec<usize>> {
    match get(v, "ch_multi") {
        None => Ok(default.to_vec()),
        Some(Value::Array(a)) if !limits::LEVELS.contains(&a.len()) => Err(Error::Config(format!(
            "`ch_multi` has {} entries, outside the accepted {}..={}",
            a.len(),
            limits::LEVELS.start(),
            limits::LEVELS.end()
        ))),
        Some(Value::Array(a)) => a
            .iter()
            .map(|x| {
                x.as_u64()
                    .map(|n| n as usize)
                    .ok_or_else(|| Error::Config(format!("ch_multi entry {x} is not an integer")))
            })
            .collect(),
        Some(Value::String(s)) => s
            .trim_matches(|c| c == '[' || c == ']' || c == '(' || c == ')')
            .split(',')
            .filter(|p| !p.trim().is_empty())
            .map(|p| {
                p.trim()
                    .parse()
                    .map_err(|_| Error::Config(format!("ch_multi `{s}` is not a list of integers")))
            })
            .collect(),
        Some(other) => Err(Error::Config(format!("ch_multi {other} is not a list"))),
    }
}

/// Face constructor arguments (the `motion_model.params` of `args.yml`, or the fixtures'
/// config.json entries) with the official defaults. `audio_dim` is the wav2vec2 width, which the
/// official code hard-codes (768) and the checkpoint reveals.
pub fn face_config_from_args(params: &Value, audio_dim: usize) -> Result<FaceUnetConfig> {
    let cfg = FaceUnetConfig {
        in_channel: req_usize(params, "in_channel")?,
        out_channel: req_usize(params, "out_channel")?,
        ch: req_usize(params, "ch")?,
        ch_multi: ch_multi(params, &[1, 1])?,
        activation: Activation::parse(Some(opt_str(params, "activation").unwrap_or("swish")))?,
        norm: NormKind::parse(opt_str(params, "norm"))?,
        padding_type: PaddingMode::parse(opt_str(params, "padding_type").unwrap_or("reflect"))?,
        num_identity_classes: get(params, "num_identity_classes")
            .map(|_| req_usize(params, "num_identity_classes"))
            .transpose()?
            .unwrap_or(8),
        audio_dim,
        style_input: false,
        aligned_audio: false,
        posterior_classes: 0,
    };
    if let Some(d) = opt_str(params, "dec_model") {
        if d != "decoder_2layer_block_w_audio_new_layers" {
            return Err(Error::Config(format!(
                "face dec_model `{d}` is not supported (only decoder_2layer_block_w_audio_new_layers)"
            )));
        }
    }
    // A `null` activation in YAML means no activation layer.
    let cfg = if params.get("activation").is_some_and(|v| v.is_null()) {
        FaceUnetConfig {
            activation: None,
            ..cfg
        }
    } else {
        cfg
    };
    check_face_sizes(&cfg)?;
    cfg.validate()?;
    Ok(cfg)
}

/// Head constructor arguments with the official defaults.
pub fn head_config_from_args(params: &Value) -> Result<HeadUnetConfig> {
    let activation = if params.get("activation").is_some_and(|v| v.is_null()) {
        None
    } else {
        Activation::parse(Some(opt_str(params, "activation").unwrap_or("swish")))?
    };
    let cfg = HeadUnetConfig {
        in_channel: req_usize(params, "in_channel")?,
        out_channel: req_usize(params, "out_channel")?,
        ch: req_usize(params, "ch")?,
        ch_multi: ch_multi(params, &[1, 1])?,
        activation,
        norm: NormKind::parse(opt_str(params, "norm"))?,
        padding_type: PaddingMode::parse(opt_str(params, "padding_type").unwrap_or("reflect"))?,
        use_identity: get(params, "use_identity")
            .and_then(|v| v.as_bool())
            .unwrap_or(false),
        num_identity_classes: get(params, "num_identity_classes")
            .map(|_| req_usize(params, "num_identity_classes"))
            .transpose()?
            .unwrap_or(8),
        final_activation: Activation::parse(opt_str(params, "final_activation"))?,
    };
    check_head_sizes(&cfg)?;
    cfg.validate()?;
    Ok(cfg)
}

fn enum_name(v: &Value) -> Option<String> {
    // OmegaConf may write enums as `START_X`, `ModelMeanType.START_X` or a plain string.
    v.as_str().map(|s| {
        s.rsplit('.')
            .next()
            .unwrap_or(s)
            .trim()
            .to_ascii_uppercase()
    })
}

/// Diffusion section (`diffusion.target` + `diffusion.params`) → configuration and noise sampler.
pub fn diffusion_from_args(
    target: &str,
    params: &Value,
) -> Result<(DiffusionConfig, Option<NoiseConfig>)> {
    let schedule = NoiseSchedule::parse(opt_str(params, "noise_schedule").unwrap_or("cosine"))?;
    let steps = req_usize(params, "diffusion_steps")?;
    check_range("diffusion_steps", steps, &limits::DIFFUSION_STEPS)?;
    if let Some(m) = get(params, "model_mean_type") {
        let name = enum_name(m).unwrap_or_default();
        if name != "START_X" {
            return Err(Error::Config(format!(
                "model_mean_type `{m}` is not supported: the 3DiFACE models predict x0 (START_X)"
            )));
        }
    }
    let var = match get(params, "model_var_type").and_then(enum_name).as_deref() {
        None | Some("FIXED_SMALL") => VarianceType::FixedSmall,
        Some("FIXED_LARGE") => VarianceType::FixedLarge,
        Some(other) => {
            return Err(Error::Config(format!(
                "model_var_type `{other}` is not supported (FIXED_SMALL or FIXED_LARGE)"
            )))
        }
    };
    if get(params, "rescale_timesteps").and_then(|v| v.as_bool()) == Some(true) {
        return Err(Error::Config(
            "rescale_timesteps=True cannot work with the positional timestep table".into(),
        ));
    }
    let noise = match get(params, "noise_cfg") {
        None => None,
        Some(n) => {
            let n = noise_from_args(n)?;
            check_noise(&n)?;
            Some(n)
        }
    };
    Ok((
        DiffusionConfig {
            noise_schedule: schedule,
            diffusion_steps: steps,
            model_var_type: var,
            // The `_noclamp` head diffusion never clamps x0; the others clamp (clip_denoised=True).
            clip_denoised: !target.contains("noclamp"),
            clip_range: None,
        },
        noise,
    ))
}

fn noise_from_args(n: &Value) -> Result<NoiseConfig> {
    let target = opt_str(n, "target").unwrap_or("");
    let class = target.rsplit('.').next().unwrap_or(target);
    let p = get(n, "params").cloned().unwrap_or(Value::Null);
    let scale = |default: f64| -> f32 {
        get(&p, "std_scale")
            .and_then(|v| v.as_f64())
            .unwrap_or(default) as f32
    };
    match class {
        "random_Noise" => Ok(NoiseConfig::Uniform {
            std_scale: scale(1.0),
        }),
        "random_Noise_neg_one_2_pos_one" => Ok(NoiseConfig::SymmetricUniform {
            std_scale: scale(1.0),
        }),
        "Disp_Noise" => {
            let dir = PathBuf::from(opt_str(&p, "dataset_path").unwrap_or("."));
            Ok(NoiseConfig::Disp {
                mean_path: dir.join("disp_mean.npy"),
                std_path: dir.join("disp_std.npy"),
                std_scale: scale(1.0),
            })
        }
        "Gaussian" | "gaussian" => Ok(NoiseConfig::Gaussian { std: scale(1.0) }),
        other => Err(Error::Config(format!(
            "noise sampler `{other}` is not supported (random_Noise, random_Noise_neg_one_2_pos_one, Disp_Noise)"
        ))),
    }
}

/// What `args.yml` says about a model.
#[derive(Debug, Clone, PartialEq)]
pub struct ImportedArgs {
    /// Face or head, from `motion_model.target`.
    pub kind: ModelKind,
    /// `motion_model.params` as written.
    pub model_params: Value,
    /// `motion_model.target` as written.
    pub model_target: String,
    /// The `diffusion` section, when there is one.
    pub diffusion: Option<DiffusionConfig>,
    /// Its noise sampler (`diffusion.params.noise_cfg`), when given.
    pub noise: Option<NoiseConfig>,
}

/// Parses an `args.yml` (OmegaConf dump of the training args).
pub fn import_args_yml(path: &Path) -> Result<ImportedArgs> {
    let text = std::fs::read_to_string(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    parse_args_yml(&text).map_err(|e| Error::File {
        path: path.to_path_buf(),
        message: e.to_string(),
    })
}

/// Parses the text of an `args.yml` ([`import_args_yml`] reads it from a file).
pub fn parse_args_yml(text: &str) -> Result<ImportedArgs> {
    let v: Value = serde_yaml::from_str(text)
        .map_err(|e| Error::Config(format!("args.yml is not valid YAML: {e}")))?;
    let mm = get(&v, "motion_model")
        .ok_or_else(|| Error::Config("args.yml has no `motion_model` section".into()))?;
    let target = opt_str(mm, "target").unwrap_or("").to_string();
    let params = get(mm, "params")
        .cloned()
        .ok_or_else(|| Error::Config("args.yml has no `motion_model.params`".into()))?;
    let kind = if target.contains("conv_head_model") || target.contains("head") {
        ModelKind::Head
    } else {
        ModelKind::Face
    };
    let (diffusion, noise) = match get(&v, "diffusion") {
        None => (None, None),
        Some(d) => {
            let dt = opt_str(d, "target").unwrap_or("");
            let dp = get(d, "params").cloned().unwrap_or(Value::Null);
            let (c, n) = diffusion_from_args(dt, &dp)?;
            (Some(c), n)
        }
    };
    Ok(ImportedArgs {
        kind,
        model_params: params,
        model_target: target,
        diffusion,
        noise,
    })
}

// ---------------------------------------------------------------------------------------------
// convert

/// Audio width of a face checkpoint: the input of its phoneme posterior head if it has one,
/// else the map's input.
fn face_audio_dim(w: &WeightMap) -> Result<usize> {
    if let Some(s) = w.shape(crate::models::face_unet::POSTERIOR) {
        return s.get(1).copied().ok_or_else(|| Error::MissingTensor {
            name: "audio_posterior.weight (rank 2)".into(),
        });
    }
    w.shape("audio_feature_map.weight")
        .and_then(|s| s.get(1).copied())
        .ok_or_else(|| Error::MissingTensor {
            name: "audio_feature_map.weight".into(),
        })
}

/// Norm kind from the tensors of the first infusion's norm, when the key set decides it.
/// Group and Layer norms store the same tensors, so those need `args.yml`.
fn infer_norm(w: &WeightMap, infuse_prefix: &str) -> Result<Option<NormKind>> {
    let norm_keys: Vec<&String> = w
        .names()
        .filter(|n| n.starts_with(infuse_prefix) && !n.starts_with(&format!("{infuse_prefix}0.")))
        .collect();
    if norm_keys.is_empty() {
        return Ok(None);
    }
    let has = |suffix: &str| norm_keys.iter().any(|k| k.ends_with(suffix));
    match (has(".running_mean"), has(".weight")) {
        (true, true) => Ok(Some(NormKind::Batch)),
        (true, false) => Ok(Some(NormKind::BatchNoAffine)),
        _ => Err(Error::Config(
            "the checkpoint has affine norm tensors (GroupNorm with 32 groups or with 1 group); \
             their kind cannot be read from the shapes: pass the run's args.yml"
                .into(),
        )),
    }
}

fn guess_kind(w: &WeightMap) -> ModelKind {
    if w.contains("audio_feature_map.weight") || w.contains("encoder.in_infuse.0.weight") {
        ModelKind::Face
    } else {
        ModelKind::Head
    }
}

/// `facecast convert`: reads an official checkpoint (`model*.pt`, or safetensors) and optionally
/// its `args.yml`, checks the configuration against the tensor shapes and by loading the model,
/// then writes `<out_dir>/model.safetensors` and `<out_dir>/manifest.json`. Without `args.yml`,
/// what shapes cannot show takes the official defaults (swish, no norm, reflect padding).
pub fn convert_checkpoint(
    checkpoint: &Path,
    args_yml: Option<&Path>,
    out_dir: &Path,
) -> Result<ModelManifest> {
    let tensors = read_tensors(checkpoint)?;
    check_weight_dtypes(&tensors, checkpoint)?;
    let w = WeightMap::new(tensors);
    let (kind, params, diffusion, noise, source) = match args_yml {
        Some(p) => {
            let a = import_args_yml(p)?;
            (
                a.kind,
                Some(a.model_params),
                a.diffusion,
                a.noise,
                p.display().to_string(),
            )
        }
        None => (
            guess_kind(&w),
            None,
            None,
            None,
            "inferred from tensor shapes (official defaults for activation, norm, padding)"
                .to_string(),
        ),
    };
    let mut manifest = ModelManifest {
        format: MANIFEST_FORMAT.into(),
        version: MANIFEST_VERSION,
        kind,
        weights: "model.safetensors".into(),
        face: None,
        head: None,
        diffusion,
        noise,
        has_audio_encoder: w.names().any(|n| n.starts_with("audio_encoder.")),
        config_source: source,
    };
    match kind {
        ModelKind::Face => {
            let audio_dim = face_audio_dim(&w)?;
            let cfg = match &params {
                Some(p) => face_config_from_args(p, audio_dim)?,
                None => {
                    let inf = FaceUnetConfig::infer_from_weights(&w)?;
                    FaceUnetConfig {
                        in_channel: inf.in_channel,
                        out_channel: inf.out_channel,
                        ch: inf.ch,
                        ch_multi: inf.ch_multi,
                        activation: Some(Activation::Swish),
                        norm: infer_norm(&w, "encoder.in_infuse.")?,
                        padding_type: PaddingMode::Reflect,
                        num_identity_classes: inf.num_identity_classes,
                        audio_dim,
                        style_input: inf.style_input,
                        // Not visible in the tensors; official checkpoints are row-major.
                        aligned_audio: false,
                        posterior_classes: inf.posterior_classes,
                    }
                }
            };
            manifest.face = Some(cfg);
        }
        ModelKind::Head => {
            let cfg = match &params {
                Some(p) => head_config_from_args(p)?,
                None => {
                    let inf = HeadUnetConfig::infer_from_weights(&w)?;
                    HeadUnetConfig {
                        in_channel: inf.in_channel,
                        out_channel: inf.out_channel,
                        ch: inf.ch,
                        ch_multi: inf.ch_multi,
                        activation: Some(Activation::Swish),
                        norm: infer_norm(&w, "encoder.in_infuse.mle_layer.")?,
                        padding_type: PaddingMode::Reflect,
                        use_identity: inf.identity_classes.is_some(),
                        num_identity_classes: inf.identity_classes.unwrap_or(8),
                        final_activation: if inf.final_activation_present {
                            Some(Activation::Swish)
                        } else {
                            None
                        },
                    }
                }
            };
            manifest.head = Some(cfg);
        }
    }
    // Proves the configuration loads strictly before anything is written.
    manifest.check_limits()?;
    manifest.load_model(&w, &Device::Cpu)?;
    std::fs::create_dir_all(out_dir).map_err(|e| Error::Io {
        path: out_dir.to_path_buf(),
        source: e,
    })?;
    let mut out: HashMap<String, Tensor> = HashMap::new();
    for (k, t) in w.tensors() {
        // safetensors needs contiguous tensors; values are kept in their stored dtype.
        out.insert(k.clone(), t.contiguous()?);
    }
    let weights = out_dir.join(&manifest.weights);
    candle_core::safetensors::save(&out, &weights).map_err(|e| Error::File {
        path: weights.clone(),
        message: format!("cannot write safetensors: {e}"),
    })?;
    manifest.write(&out_dir.join("manifest.json"))?;
    Ok(manifest)
}
