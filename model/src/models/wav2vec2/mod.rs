//! Wav2Vec2 (Hugging Face `Wav2Vec2Model`) on the CPU, exact to the PyTorch reference.
//!
//! * [`Wav2Vec2Config::from_hf_json`] reads a Hugging Face `config.json` (group-norm base
//!   models such as `facebook/wav2vec2-base-960h` and layer-norm "stable" models such as
//!   `facebook/wav2vec2-large-lv60`).
//! * [`Wav2Vec2Model::load`] takes a `VarBuilder`, so the keys can sit under a prefix
//!   (`vb.pp("audio_encoder")` for a 3DiFACE checkpoint). Keys with or without the
//!   `wav2vec2.` prefix of `Wav2Vec2ForCTC` are accepted, `lm_head.*` and
//!   `masked_spec_embed` are ignored, and the positional-conv weight norm is read from
//!   `weight_g/weight_v` or `parametrizations.weight.original0/original1` (or a plain,
//!   already materialised `weight`). [`Wav2Vec2Model::from_pretrained_dir`] opens a downloaded
//!   model folder (`model.safetensors` or `pytorch_model.bin`).
//! * [`Wav2Vec2Model::forward`] is HF's 50 Hz forward; [`Wav2Vec2Model::forward_3diface`] is
//!   the 3DiFACE/FaceFormer order: CNN → linear interpolation to `frame_num` frames
//!   (`align_corners=True`, positions in f32 like torch) → feature projection → encoder.
//! * [`Wav2Vec2Stream`] runs the same model incrementally (see `stream.rs`).
//!
//! The compute runs on `f32` slices with the kernels in `crate::kernels` (candle's stock CPU
//! ops are 3× slower here); tensors are only used at the API boundary. Inputs are the
//! processor's `input_values`: see [`normalize_audio`].

mod cnn;
mod encoder;
mod random;
pub mod stream;

pub use random::random_checkpoint;

pub use stream::{
    resample_fixed_positions, FrameRate, StatsFloor, StreamConfig, StreamStep, StreamWindow,
    Wav2Vec2Stream, SAMPLE_RATE,
};

use std::path::Path;

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use serde::Deserialize;

use crate::kernels::act::Activation;
use crate::{Error, Result};

/// The `config.json` fields the model reads. Missing fields take the defaults of
/// `transformers.Wav2Vec2Config()` (= wav2vec2-base).
#[derive(Clone, Debug, Deserialize)]
#[serde(default)]
pub struct Wav2Vec2Config {
    /// `"wav2vec2"` (anything else is rejected; absent is accepted).
    pub model_type: Option<String>,
    /// Transformer width (768 for base).
    pub hidden_size: usize,
    /// Transformer layers.
    pub num_hidden_layers: usize,
    /// Attention heads per layer (must divide `hidden_size`).
    pub num_attention_heads: usize,
    /// Width of each layer's feed-forward block.
    pub intermediate_size: usize,
    /// Activation of the feed-forward blocks (an HF `ACT2FN` name).
    pub hidden_act: String,
    /// Activation after each CNN layer.
    pub feat_extract_activation: String,
    /// `"group"`: GroupNorm(C, C) after the first conv only; `"layer"`: LayerNorm over
    /// channels after every conv.
    pub feat_extract_norm: String,
    /// Output channels of each CNN layer.
    pub conv_dim: Vec<usize>,
    /// Kernel of each CNN layer, samples or frames.
    pub conv_kernel: Vec<usize>,
    /// Stride of each CNN layer.
    pub conv_stride: Vec<usize>,
    /// Whether the CNN convolutions have biases.
    pub conv_bias: bool,
    /// CNN layers; when given, must equal `conv_dim.len()`.
    pub num_feat_extract_layers: Option<usize>,
    /// Kernel of the positional convolution.
    pub num_conv_pos_embeddings: usize,
    /// Groups of the positional convolution (must divide `hidden_size`).
    pub num_conv_pos_embedding_groups: usize,
    /// Pre-norm transformer layers (the "stable" large models) instead of post-norm.
    pub do_stable_layer_norm: bool,
    /// Epsilon of every LayerNorm.
    pub layer_norm_eps: f64,
    /// Adapter layers after the encoder: not supported, must be false.
    pub add_adapter: bool,
    /// Read but unused: only HF's classification heads use it, not `Wav2Vec2Model`.
    pub use_weighted_layer_sum: bool,
}

impl Default for Wav2Vec2Config {
    fn default() -> Self {
        Self {
            model_type: Some("wav2vec2".into()),
            hidden_size: 768,
            num_hidden_layers: 12,
            num_attention_heads: 12,
            intermediate_size: 3072,
            hidden_act: "gelu".into(),
            feat_extract_activation: "gelu".into(),
            feat_extract_norm: "group".into(),
            conv_dim: vec![512; 7],
            conv_kernel: vec![10, 3, 3, 3, 3, 2, 2],
            conv_stride: vec![5, 2, 2, 2, 2, 2, 2],
            conv_bias: false,
            num_feat_extract_layers: None,
            num_conv_pos_embeddings: 128,
            num_conv_pos_embedding_groups: 16,
            do_stable_layer_norm: false,
            layer_norm_eps: 1e-5,
            add_adapter: false,
            use_weighted_layer_sum: false,
        }
    }
}

/// Which normalisation the CNN feature encoder uses.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FeatExtractNorm {
    /// GroupNorm(C, C) after the first conv only (`"group"`, the base models).
    Group,
    /// LayerNorm over channels after every conv (`"layer"`).
    Layer,
}

impl Wav2Vec2Config {
    /// `facebook/wav2vec2-base(-960h)`.
    pub fn base() -> Self {
        Self::default()
    }

    /// Reads and validates a Hugging Face `config.json` file.
    pub fn from_hf_json(path: impl AsRef<Path>) -> Result<Self> {
        let path = path.as_ref();
        let text = std::fs::read_to_string(path).map_err(|source| Error::Io {
            path: path.into(),
            source,
        })?;
        Self::from_hf_json_str(&text).map_err(|e| match e {
            Error::Config(m) => Error::Config(format!("{}: {m}", path.display())),
            other => other,
        })
    }

    /// Parses and validates the text of a Hugging Face `config.json`.
    pub fn from_hf_json_str(json: &str) -> Result<Self> {
        let cfg: Self = serde_json::from_str(json)
            .map_err(|e| Error::Config(format!("wav2vec2 config.json: {e}")))?;
        cfg.validate()?;
        Ok(cfg)
    }

    /// `feat_extract_norm` parsed; errors on any other value.
    pub fn norm(&self) -> Result<FeatExtractNorm> {
        match self.feat_extract_norm.as_str() {
            "group" => Ok(FeatExtractNorm::Group),
            "layer" => Ok(FeatExtractNorm::Layer),
            other => Err(Error::Config(format!(
                "feat_extract_norm `{other}` (expected \"group\" or \"layer\")"
            ))),
        }
    }

    pub(crate) fn head_dim(&self) -> usize {
        self.hidden_size / self.num_attention_heads.max(1)
    }

    /// Total CNN stride in samples (320 for base: 50 Hz at 16 kHz).
    pub fn total_stride(&self) -> usize {
        self.conv_stride.iter().product()
    }

    /// Receptive field of one CNN output frame in samples (400 for base).
    pub fn receptive_field(&self) -> usize {
        let mut rf = 1;
        let mut jump = 1;
        for (k, s) in self.conv_kernel.iter().zip(&self.conv_stride) {
            rf += (k - 1) * jump;
            jump *= s;
        }
        rf
    }

    /// Number of CNN frames for `n` input samples (0 if `n` is below the receptive field).
    pub fn num_frames(&self, n: usize) -> usize {
        let mut t = n;
        for (k, s) in self.conv_kernel.iter().zip(&self.conv_stride) {
            if t < *k {
                return 0;
            }
            t = (t - k) / s + 1;
        }
        t
    }

    /// Every size within [`limits`], before anything is computed or allocated from it; the
    /// error names the field, its value and the range.
    fn check_sizes(&self) -> Result<()> {
        use crate::models::manifest::check_range;
        check_range("hidden_size", self.hidden_size, &limits::HIDDEN)?;
        check_range("num_hidden_layers", self.num_hidden_layers, &limits::LAYERS)?;
        check_range(
            "num_attention_heads",
            self.num_attention_heads,
            &limits::HEADS,
        )?;
        check_range(
            "intermediate_size",
            self.intermediate_size,
            &limits::INTERMEDIATE,
        )?;
        check_range("conv_dim length", self.conv_dim.len(), &limits::CONV_LAYERS)?;
        for (field, v, range) in [
            ("conv_dim", &self.conv_dim, &limits::HIDDEN),
            ("conv_kernel", &self.conv_kernel, &limits::CONV_KERNEL),
            ("conv_stride", &self.conv_stride, &limits::CONV_STRIDE),
        ] {
            for (i, x) in v.iter().enumerate() {
                check_range(&format!("{field}[{i}]"), *x, range)?;
            }
        }
        // Bounded entries of at most 16 layers: the product cannot overflow u128.
        let stride: u128 = self.conv_stride.iter().map(|s| *s as u128).product();
        check_range(
            "total conv_stride",
            stride,
            &(1..=*limits::TOTAL_STRIDE.end() as u128),
        )?;
        check_range(
            "num_conv_pos_embeddings",
            self.num_conv_pos_embeddings,
            &limits::CONV_KERNEL,
        )?;
        check_range(
            "num_conv_pos_embedding_groups",
            self.num_conv_pos_embedding_groups,
            &limits::HIDDEN,
        )?;
        if !(self.layer_norm_eps > 0.0 && self.layer_norm_eps <= 1.0) {
            return Err(Error::Config(format!(
                "`layer_norm_eps` is {}, outside the accepted (0, 1]",
                self.layer_norm_eps
            )));
        }
        Ok(())
    }

    /// Checks every value the model depends on; unsupported ones are named.
    pub fn validate(&self) -> Result<()> {
        let bad = |m: String| Err(Error::Config(m));
        if let Some(mt) = &self.model_type {
            if mt != "wav2vec2" {
                return bad(format!(
                    "model_type `{mt}` is not supported (only \"wav2vec2\")"
                ));
            }
        }
        self.norm()?;
        self.check_sizes()?;
        let n = self.conv_dim.len();
        if n == 0 || self.conv_kernel.len() != n || self.conv_stride.len() != n {
            return bad(format!(
                "conv_dim, conv_kernel and conv_stride must have the same non-zero length (got {}, {}, {})",
                n,
                self.conv_kernel.len(),
                self.conv_stride.len()
            ));
        }
        if let Some(l) = self.num_feat_extract_layers {
            if l != n {
                return bad(format!(
                    "num_feat_extract_layers = {l} but conv_dim has {n} entries"
                ));
            }
        }
        if self.conv_kernel.contains(&0)
            || self.conv_stride.contains(&0)
            || self.conv_dim.contains(&0)
        {
            return bad("conv_dim, conv_kernel and conv_stride must be positive".into());
        }
        for (name, act) in [
            ("hidden_act", &self.hidden_act),
            ("feat_extract_activation", &self.feat_extract_activation),
        ] {
            if Activation::from_hf(act).is_none() {
                return bad(format!("{name} `{act}` (supported: gelu, gelu_new, gelu_pytorch_tanh, relu, silu, swish)"));
            }
        }
        if self.hidden_size == 0
            || self.num_attention_heads == 0
            || !self.hidden_size.is_multiple_of(self.num_attention_heads)
        {
            return bad(format!(
                "hidden_size {} is not divisible by num_attention_heads {}",
                self.hidden_size, self.num_attention_heads
            ));
        }
        let g = self.num_conv_pos_embedding_groups;
        if g == 0 || !self.hidden_size.is_multiple_of(g) || self.num_conv_pos_embeddings == 0 {
            return bad(format!(
                "num_conv_pos_embedding_groups {g} must divide hidden_size {} and num_conv_pos_embeddings ({}) be positive",
                self.hidden_size, self.num_conv_pos_embeddings
            ));
        }
        if self.add_adapter {
            return bad("add_adapter = true (adapter layers are not supported)".into());
        }
        if self.layer_norm_eps.is_nan() || self.layer_norm_eps <= 0.0 {
            return bad(format!(
                "layer_norm_eps {} must be positive",
                self.layer_norm_eps
            ));
        }
        Ok(())
    }
}

/// The ranges of a Hugging Face `config.json`'s sizes (base: 768 wide, 12 layers of 12 heads,
/// 3072 feed-forward, 7 CNN layers of 512 channels, kernels up to 10, strides up to 5, total
/// stride 320, a 128-tap positional convolution; large: 1024, 24 layers, 16 heads, 4096).
pub mod limits {
    use std::ops::RangeInclusive;

    /// `hidden_size`, each `conv_dim` and `num_conv_pos_embedding_groups`.
    pub const HIDDEN: RangeInclusive<usize> = 1..=8192;
    /// `num_hidden_layers`.
    pub const LAYERS: RangeInclusive<usize> = 1..=128;
    /// `num_attention_heads`.
    pub const HEADS: RangeInclusive<usize> = 1..=256;
    /// `intermediate_size`.
    pub const INTERMEDIATE: RangeInclusive<usize> = 1..=65_536;
    /// CNN layers (`conv_dim` entries).
    pub const CONV_LAYERS: RangeInclusive<usize> = 1..=16;
    /// Each `conv_kernel`, and `num_conv_pos_embeddings`.
    pub const CONV_KERNEL: RangeInclusive<usize> = 1..=1024;
    /// Each `conv_stride`.
    pub const CONV_STRIDE: RangeInclusive<usize> = 1..=64;
    /// The product of the strides, samples per CNN frame (one frame per second at most).
    pub const TOTAL_STRIDE: RangeInclusive<usize> = 1..=16_000;
}

/// The processor's normalisation (`Wav2Vec2FeatureExtractor(do_normalize=True)`):
/// `(x − mean)/sqrt(var + 1e-7)` over the whole utterance, population variance.
/// It matters for layer-norm models; for group-norm models the first GroupNorm removes
/// it up to its eps.
pub fn normalize_audio(x: &[f32]) -> Result<Vec<f32>> {
    check_finite(x, "audio")?;
    let n = x.len().max(1) as f64;
    let mean = x.iter().map(|v| *v as f64).sum::<f64>() / n;
    let var = x.iter().map(|v| (*v as f64 - mean).powi(2)).sum::<f64>() / n;
    let r = 1.0 / (var + 1e-7).sqrt();
    Ok(x.iter().map(|v| ((*v as f64 - mean) * r) as f32).collect())
}

pub(crate) fn check_finite(x: &[f32], what: &str) -> Result<()> {
    if let Some(i) = x.iter().position(|v| !v.is_finite()) {
        return Err(Error::InvalidInput(format!(
            "{what}: sample {i} is {} (NaN/inf audio cannot be encoded)",
            x[i]
        )));
    }
    Ok(())
}

/// Everything one forward pass produces. Tensors are `f32` on the CPU, batch first.
#[derive(Debug, Clone)]
pub struct Wav2Vec2Output {
    /// Raw CNN output `[B, L, conv_dim[-1]]` at the CNN rate (no LayerNorm).
    pub cnn_features: Tensor,
    /// 3DiFACE order only: `cnn_features` interpolated to `frame_num` frames.
    pub interpolated: Option<Tensor>,
    /// HF's `extract_features`: the frames entering the projection after
    /// `feature_projection.layer_norm`, `[B, T, conv_dim[-1]]`.
    pub extract_features: Tensor,
    /// After the projection Linear, `[B, T, hidden]`.
    pub projected: Tensor,
    /// `num_hidden_layers + 1` entries `[B, T, hidden]`: `[0]` is the input of the first
    /// layer (post-LN models: after the pos-conv add and the encoder LayerNorm; stable
    /// models: after the pos-conv add), `[i]` the output of layer `i`. For stable models
    /// the last entry is the un-normalised output of the last layer (transformers 5.x;
    /// 4.x returned it normalised).
    pub hidden_states: Vec<Tensor>,
    /// `[B, T, hidden]`; equals the last hidden state for post-LN models, and the final
    /// encoder LayerNorm of it for stable models.
    pub last_hidden_state: Tensor,
}

pub(crate) struct Linear {
    /// `[out, in]`, row-major (PyTorch layout).
    pub w: Vec<f32>,
    pub b: Vec<f32>,
    pub inp: usize,
    pub out: usize,
}

pub(crate) struct Norm {
    pub w: Vec<f32>,
    pub b: Vec<f32>,
}

/// Names tensors relative to the checkpoint root and checks their shapes.
struct Loader<'a> {
    vb: VarBuilder<'a>,
}

impl<'a> Loader<'a> {
    fn full_name(&self, name: &str) -> String {
        let p = self.vb.prefix();
        if p.is_empty() {
            name.to_string()
        } else {
            format!("{p}.{name}")
        }
    }

    fn has(&self, name: &str) -> bool {
        self.vb.contains_tensor(name)
    }

    fn get(&self, name: &str, shape: &[usize]) -> Result<Vec<f32>> {
        let full = self.full_name(name);
        if !self.vb.contains_tensor(name) {
            return Err(Error::MissingTensor { name: full });
        }
        let t = self.vb.get_unchecked_dtype(name, DType::F32)?;
        if t.dims() != shape {
            return Err(Error::TensorShape {
                name: full,
                expected: shape.to_vec(),
                found: t.dims().to_vec(),
            });
        }
        Ok(t.to_device(&Device::Cpu)?.flatten_all()?.to_vec1::<f32>()?)
    }

    fn linear(&self, name: &str, inp: usize, out: usize) -> Result<Linear> {
        Ok(Linear {
            w: self.get(&format!("{name}.weight"), &[out, inp])?,
            b: self.get(&format!("{name}.bias"), &[out])?,
            inp,
            out,
        })
    }

    fn norm(&self, name: &str, c: usize) -> Result<Norm> {
        Ok(Norm {
            w: self.get(&format!("{name}.weight"), &[c])?,
            b: self.get(&format!("{name}.bias"), &[c])?,
        })
    }
}

/// Wav2Vec2 encoder (`Wav2Vec2Model`, without any head).
pub struct Wav2Vec2Model {
    cfg: Wav2Vec2Config,
    cnn: cnn::FeatureEncoder,
    enc: encoder::Encoder,
}

impl Wav2Vec2Model {
    /// Loads the weights under `vb` (the model root, or its parent when the keys carry the
    /// `wav2vec2.` prefix of `Wav2Vec2ForCTC`).
    pub fn load(vb: VarBuilder, cfg: &Wav2Vec2Config) -> Result<Self> {
        cfg.validate()?;
        let probe = "feature_projection.projection.weight";
        let vb = if !vb.contains_tensor(probe) && vb.contains_tensor(&format!("wav2vec2.{probe}")) {
            vb.pp("wav2vec2")
        } else {
            vb
        };
        let ld = Loader { vb };
        let cnn = cnn::FeatureEncoder::load(&ld, cfg)?;
        let enc = encoder::Encoder::load(&ld, cfg)?;
        Ok(Self {
            cfg: cfg.clone(),
            cnn,
            enc,
        })
    }

    /// Opens a Hugging Face model folder: `config.json` plus `model.safetensors` or, failing
    /// that, `pytorch_model.bin`.
    pub fn from_pretrained_dir(dir: impl AsRef<Path>) -> Result<Self> {
        let dir = dir.as_ref();
        let cfg = Wav2Vec2Config::from_hf_json(dir.join("config.json"))?;
        let st = dir.join("model.safetensors");
        let bin = dir.join("pytorch_model.bin");
        if st.exists() {
            Self::from_weights_file(&st, &cfg)
        } else if bin.exists() {
            Self::from_weights_file(&bin, &cfg)
        } else {
            Err(Error::File {
                path: dir.into(),
                message: "neither model.safetensors nor pytorch_model.bin found".into(),
            })
        }
    }

    /// Loads a `.safetensors` file or a PyTorch `.bin`/`.pt`/`.pth` state dict (sizes checked
    /// against the file and every tensor floating point, as for the U-Nets' weights).
    pub fn from_weights_file(path: impl AsRef<Path>, cfg: &Wav2Vec2Config) -> Result<Self> {
        let path = path.as_ref();
        let tensors = crate::models::manifest::read_tensors(path)?;
        crate::models::manifest::check_weight_dtypes(&tensors, path)?;
        Self::load(
            VarBuilder::from_tensors(tensors, DType::F32, &Device::Cpu),
            cfg,
        )
    }

    /// Runs every linear and CNN convolution on AMX tiles in bfloat16 (sums in f32) from now on,
    /// where the CPU and OS allow it; returns whether it did (false: nothing changed). About
    /// 2⁻⁹ relative error per operand instead of f32's exactness; opt-in (`--precision bf16`).
    pub fn use_bf16(&mut self) -> bool {
        if !crate::kernels::amx::available() {
            return false;
        }
        // The first conv stays f32: it reads the raw waveform (bfloat16 would be an 8-bit
        // quantiser on the audio) and is a small share of the cost (in = 10 taps).
        for l in self.cnn.layers.iter_mut().skip(1) {
            l.use_bf16();
        }
        self.enc.use_bf16();
        true
    }

    /// The configuration it was loaded with.
    pub fn config(&self) -> &Wav2Vec2Config {
        &self.cfg
    }

    /// Channels of the CNN output (`conv_dim[-1]`).
    pub fn cnn_dim(&self) -> usize {
        *self.cfg.conv_dim.last().unwrap_or(&0)
    }

    /// HF forward at the CNN rate. `audio` is `[B, N]` or `[N]` processor output.
    pub fn forward(&self, audio: &Tensor) -> Result<Wav2Vec2Output> {
        self.run(audio, None)
    }

    /// 3DiFACE order: CNN → interpolate to `frame_num` frames (align_corners) → feature
    /// projection → encoder.
    pub fn forward_3diface(&self, audio: &Tensor, frame_num: usize) -> Result<Wav2Vec2Output> {
        if frame_num == 0 {
            return Err(Error::InvalidInput("frame_num must be at least 1".into()));
        }
        self.run(audio, Some(frame_num))
    }

    /// Raw CNN features `[B, L, conv_dim[-1]]` of `[B, N]` (or `[N]`) audio.
    pub fn cnn_features(&self, audio: &Tensor) -> Result<Tensor> {
        let rows = audio_rows(audio)?;
        let c = self.cnn_dim();
        let mut outs = Vec::with_capacity(rows.len());
        for (i, a) in rows.iter().enumerate() {
            let (f, t) = self.cnn_features_slice(a).map_err(|e| batch_ctx(e, i))?;
            outs.push(Tensor::from_vec(f, (1, t, c), &Device::Cpu)?);
        }
        Ok(Tensor::cat(&outs, 0)?)
    }

    /// Raw CNN features of one utterance as row-major `[L, conv_dim[-1]]`, and `L`.
    pub fn cnn_features_slice(&self, audio: &[f32]) -> Result<(Vec<f32>, usize)> {
        check_finite(audio, "audio")?;
        let rf = self.cfg.receptive_field();
        if audio.len() < rf {
            return Err(Error::InvalidInput(format!(
                "audio has {} samples; the CNN needs at least {rf} (one frame)",
                audio.len()
            )));
        }
        let c0 = self.cnn.conv0_raw(audio);
        let t = self.cnn.finish(c0, None);
        let n = t.len() / self.cnn_dim();
        Ok((t, n))
    }

    /// Feature projection + encoder on given CNN frames `[B, T, conv_dim[-1]]` (e.g. already
    /// interpolated ones).
    pub fn encode_cnn_features(&self, feats: &Tensor) -> Result<Wav2Vec2Output> {
        let c = self.cnn_dim();
        let feats = feats.to_device(&Device::Cpu)?.to_dtype(DType::F32)?;
        let (b, t, cc) = feats.dims3()?;
        if cc != c || t == 0 {
            return Err(Error::InvalidInput(format!(
                "CNN features have shape {:?}, expected [B, T>0, {c}]",
                feats.dims()
            )));
        }
        let mut per = Vec::with_capacity(b);
        for i in 0..b {
            let f = feats.get(i)?.flatten_all()?.to_vec1::<f32>()?;
            check_finite(&f, "CNN features")?;
            per.push((f.clone(), None, self.enc.forward(&f, t)));
        }
        self.assemble(per, t)
    }

    /// Wall time of every stage of one 50 Hz forward over `audio` (one utterance), for
    /// benchmarks and profiling.
    pub fn stage_timings(&self, audio: &[f32]) -> Result<Vec<(&'static str, std::time::Duration)>> {
        check_finite(audio, "audio")?;
        if self.cfg.num_frames(audio.len()) == 0 {
            return Err(Error::InvalidInput(
                "audio shorter than one CNN frame".into(),
            ));
        }
        let mut tm = encoder::Timer::on();
        let x = self.cnn.conv0_raw(audio);
        tm.lap("cnn.conv0");
        let x = self.cnn.finish_timed(x, None, &mut tm);
        let t = x.len() / self.cnn_dim();
        self.enc.forward_timed(&x, t, &mut tm);
        Ok(tm.stages)
    }

    fn run(&self, audio: &Tensor, frame_num: Option<usize>) -> Result<Wav2Vec2Output> {
        let rows = audio_rows(audio)?;
        let c = self.cnn_dim();
        let mut per = Vec::with_capacity(rows.len());
        let mut l = 0;
        for (i, a) in rows.iter().enumerate() {
            let (f, t) = self.cnn_features_slice(a).map_err(|e| batch_ctx(e, i))?;
            l = t;
            match frame_num {
                None => {
                    let e = self.enc.forward(&f, t);
                    per.push((f, None, e));
                }
                Some(fr) => {
                    let it = interpolate_align_corners(&f, t, c, fr);
                    let e = self.enc.forward(&it, fr);
                    per.push((f, Some(it), e));
                }
            }
        }
        self.assemble(per, l)
    }

    fn assemble(
        &self,
        per: Vec<(Vec<f32>, Option<Vec<f32>>, encoder::EncoderOut)>,
        l: usize,
    ) -> Result<Wav2Vec2Output> {
        let c = self.cnn_dim();
        let h = self.cfg.hidden_size;
        let dev = Device::Cpu;
        let stack = |v: Vec<Tensor>| -> Result<Tensor> { Ok(Tensor::cat(&v, 0)?) };
        let mut cnn_v = Vec::new();
        let mut it_v = Vec::new();
        let mut ef_v = Vec::new();
        let mut pr_v = Vec::new();
        let mut last_v = Vec::new();
        let nh = self.cfg.num_hidden_layers + 1;
        let mut hs_v: Vec<Vec<Tensor>> = vec![Vec::new(); nh];
        for (f, it, e) in per {
            let t = e.frames;
            cnn_v.push(Tensor::from_vec(f, (1, l, c), &dev)?);
            if let Some(it) = it {
                it_v.push(Tensor::from_vec(it, (1, t, c), &dev)?);
            }
            ef_v.push(Tensor::from_vec(e.extract_features, (1, t, c), &dev)?);
            pr_v.push(Tensor::from_vec(e.projected, (1, t, h), &dev)?);
            last_v.push(Tensor::from_vec(e.last_hidden_state, (1, t, h), &dev)?);
            for (i, s) in e.hidden_states.into_iter().enumerate() {
                hs_v[i].push(Tensor::from_vec(s, (1, t, h), &dev)?);
            }
        }
        Ok(Wav2Vec2Output {
            cnn_features: stack(cnn_v)?,
            interpolated: if it_v.is_empty() {
                None
            } else {
                Some(stack(it_v)?)
            },
            extract_features: stack(ef_v)?,
            projected: stack(pr_v)?,
            hidden_states: hs_v.into_iter().map(stack).collect::<Result<_>>()?,
            last_hidden_state: stack(last_v)?,
        })
    }
}

fn batch_ctx(e: Error, i: usize) -> Error {
    match e {
        Error::InvalidInput(m) => Error::InvalidInput(format!("batch item {i}: {m}")),
        other => other,
    }
}

/// `[B, N]` or `[N]` audio as one `Vec<f32>` per batch item.
fn audio_rows(audio: &Tensor) -> Result<Vec<Vec<f32>>> {
    let a = audio.to_device(&Device::Cpu)?.to_dtype(DType::F32)?;
    match a.rank() {
        1 => Ok(vec![a.to_vec1::<f32>()?]),
        2 => Ok(a.to_vec2::<f32>()?),
        _ => Err(Error::InvalidInput(format!(
            "audio must be [B, N] or [N], got shape {:?}",
            a.dims()
        ))),
    }
}

/// `F.interpolate(x[C, L], size=f, mode="linear", align_corners=True)` on row-major `[L, C]`
/// data, with the positions computed in f32 exactly as torch does on the CPU.
pub fn interpolate_align_corners(x: &[f32], l: usize, c: usize, f: usize) -> Vec<f32> {
    let scale: f32 = if f > 1 {
        (l as f32 - 1.0) / (f as f32 - 1.0)
    } else {
        0.0
    };
    let mut out = vec![0f32; f * c];
    for (i, row) in out.chunks_exact_mut(c).enumerate() {
        let pos = scale * i as f32;
        let i0 = (pos as usize).min(l - 1);
        let lam = (pos - i0 as f32).clamp(0.0, 1.0);
        let i1 = if i0 + 1 < l { i0 + 1 } else { i0 };
        lerp_row(row, &x[i0 * c..(i0 + 1) * c], &x[i1 * c..(i1 + 1) * c], lam);
    }
    out
}

#[inline]
pub(crate) fn lerp_row(out: &mut [f32], a: &[f32], b: &[f32], lam: f32) {
    let l0 = 1.0 - lam;
    for ((o, a), b) in out.iter_mut().zip(a).zip(b) {
        *o = l0 * a + lam * b;
    }
}
