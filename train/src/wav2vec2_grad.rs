//! A differentiable Wav2Vec2 (`Wav2Vec2Model`, group-norm CNN, post-LN encoder) built from
//! candle ops on [`Var`]s, for training the audio encoder.
//!
//! Same config ([`Wav2Vec2Config`]) and the same Hugging Face key names as the inference
//! model in `models::wav2vec2`, so [`Wav2Vec2Grad::save`] writes a `model.safetensors` that
//! `Wav2Vec2Model::load` reads with identical outputs. The positional-conv weight norm is kept
//! as its two parameters (`parametrizations.weight.original0/1`, i.e. g and v) because
//! training updates those, not the materialised weight.
//!
//! Convolutions run time-major (like the inference kernels): candle's CPU conv1d backward
//! goes through a naive transposed conv. The CNN layers and the positional conv use the
//! hand-written forward/backward ops of [`super::conv_ops`], the linears, LayerNorms and
//! attention those of [`super::dense_ops`]; the same layers built from elementary candle ops are kept
//! ([`Wav2Vec2Grad::with_elementary_ops`]) as the reference the tests hold the fast ops to.

use std::collections::{BTreeMap, HashMap};
use std::path::Path;

use candle_core::{DType, Device, Tensor, Var, D};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

use super::{conv_ops, dense_ops};
use crate::{Error, Result};
use facecast_model::models::wav2vec2::{FeatExtractNorm, Wav2Vec2Config};

/// The pos-conv weight-norm keys this model writes (the loader also accepts `weight_g/_v`).
const POS_G: &str = "encoder.pos_conv_embed.conv.parametrizations.weight.original0";
const POS_V: &str = "encoder.pos_conv_embed.conv.parametrizations.weight.original1";
const POS_G_LEGACY: &str = "encoder.pos_conv_embed.conv.weight_g";
const POS_V_LEGACY: &str = "encoder.pos_conv_embed.conv.weight_v";

/// Every stage of one forward pass, batch first, as graph tensors (differentiable).
pub struct GradOutput {
    /// Raw CNN output `[B, T, conv_dim[-1]]`.
    pub cnn_features: Tensor,
    /// After `feature_projection.layer_norm`.
    pub extract_features: Tensor,
    /// After the projection Linear `[B, T, hidden]`.
    pub projected: Tensor,
    /// `num_hidden_layers + 1` entries, as in HF (`[0]` after pos-conv add and encoder LN).
    pub hidden_states: Vec<Tensor>,
    pub last_hidden_state: Tensor,
}

/// Differentiable Wav2Vec2 with its parameters as named [`Var`]s.
pub struct Wav2Vec2Grad {
    cfg: Wav2Vec2Config,
    vars: BTreeMap<String, Var>,
    /// Build the convolutions from elementary candle ops (slow; the tests' reference).
    elementary: bool,
}

/// Shapes of every parameter, by HF key (no prefix).
fn param_shapes(cfg: &Wav2Vec2Config) -> Vec<(String, Vec<usize>)> {
    let mut s = Vec::new();
    let mut cin = 1;
    for (i, (&cout, &k)) in cfg.conv_dim.iter().zip(&cfg.conv_kernel).enumerate() {
        let p = format!("feature_extractor.conv_layers.{i}");
        s.push((format!("{p}.conv.weight"), vec![cout, cin, k]));
        if cfg.conv_bias {
            s.push((format!("{p}.conv.bias"), vec![cout]));
        }
        if i == 0 {
            s.push((format!("{p}.layer_norm.weight"), vec![cout]));
            s.push((format!("{p}.layer_norm.bias"), vec![cout]));
        }
        cin = cout;
    }
    let c = cfg.hidden_size;
    let ff = cfg.intermediate_size;
    let k = cfg.num_conv_pos_embeddings;
    let cg = c / cfg.num_conv_pos_embedding_groups;
    s.push(("feature_projection.layer_norm.weight".into(), vec![cin]));
    s.push(("feature_projection.layer_norm.bias".into(), vec![cin]));
    s.push(("feature_projection.projection.weight".into(), vec![c, cin]));
    s.push(("feature_projection.projection.bias".into(), vec![c]));
    s.push((POS_G.into(), vec![1, 1, k]));
    s.push((POS_V.into(), vec![c, cg, k]));
    s.push(("encoder.pos_conv_embed.conv.bias".into(), vec![c]));
    s.push(("encoder.layer_norm.weight".into(), vec![c]));
    s.push(("encoder.layer_norm.bias".into(), vec![c]));
    for l in 0..cfg.num_hidden_layers {
        let p = format!("encoder.layers.{l}");
        for n in ["q_proj", "k_proj", "v_proj", "out_proj"] {
            s.push((format!("{p}.attention.{n}.weight"), vec![c, c]));
            s.push((format!("{p}.attention.{n}.bias"), vec![c]));
        }
        s.push((format!("{p}.layer_norm.weight"), vec![c]));
        s.push((format!("{p}.layer_norm.bias"), vec![c]));
        s.push((
            format!("{p}.feed_forward.intermediate_dense.weight"),
            vec![ff, c],
        ));
        s.push((
            format!("{p}.feed_forward.intermediate_dense.bias"),
            vec![ff],
        ));
        s.push((format!("{p}.feed_forward.output_dense.weight"), vec![c, ff]));
        s.push((format!("{p}.feed_forward.output_dense.bias"), vec![c]));
        s.push((format!("{p}.final_layer_norm.weight"), vec![c]));
        s.push((format!("{p}.final_layer_norm.bias"), vec![c]));
    }
    s
}

/// The configurations this implementation covers (what the default model uses).
fn check_supported(cfg: &Wav2Vec2Config) -> Result<()> {
    cfg.validate()?;
    if cfg.norm()? != FeatExtractNorm::Group || cfg.do_stable_layer_norm {
        return Err(Error::Config(
            "the trainable Wav2Vec2 supports feat_extract_norm \"group\" with do_stable_layer_norm false only".into(),
        ));
    }
    for (name, act) in [
        ("hidden_act", &cfg.hidden_act),
        ("feat_extract_activation", &cfg.feat_extract_activation),
    ] {
        if act != "gelu" {
            return Err(Error::Config(format!(
                "the trainable Wav2Vec2 supports only exact \"gelu\" for {name} (got `{act}`)"
            )));
        }
    }
    if cfg.use_weighted_layer_sum {
        return Err(Error::Config(
            "use_weighted_layer_sum is not supported by the trainable Wav2Vec2".into(),
        ));
    }
    Ok(())
}

fn normal(rng: &mut ChaCha8Rng, n: usize, std: f64) -> Result<Vec<f32>> {
    let d = Normal::new(0.0, std)
        .map_err(|e| Error::Config(format!("initialisation std {std}: {e}")))?;
    Ok((0..n).map(|_| d.sample(rng) as f32).collect())
}

impl Wav2Vec2Grad {
    /// Fresh parameters, initialised as HF's `_init_weights` does (kaiming-normal convs,
    /// N(0, 0.02) linears, unit norms, pos-conv N(0, 2/√(k·C)) with g = ‖v‖), from `seed`.
    pub fn new_random(cfg: &Wav2Vec2Config, seed: u64) -> Result<Self> {
        check_supported(cfg)?;
        let mut rng = ChaCha8Rng::seed_from_u64(seed);
        let dev = Device::Cpu;
        let mut vars = BTreeMap::new();
        let mut pos_v = None;
        for (name, shape) in param_shapes(cfg) {
            let n: usize = shape.iter().product();
            let data = if name == POS_G {
                // Filled below from v: weight_norm initialises g to ‖v‖ per tap.
                vec![0f32; n]
            } else if name == POS_V {
                let k = cfg.num_conv_pos_embeddings;
                let std = 2.0 * (1.0 / (k * cfg.hidden_size) as f64).sqrt();
                normal(&mut rng, n, std)?
            } else if name.ends_with("conv.weight") {
                let fan_in = shape[1] * shape[2];
                normal(&mut rng, n, (2.0 / fan_in as f64).sqrt())?
            } else if name.contains("norm.weight") {
                vec![1f32; n]
            } else if name.ends_with(".weight") {
                normal(&mut rng, n, 0.02)?
            } else {
                vec![0f32; n]
            };
            let t = Tensor::from_vec(data, shape.as_slice(), &dev)?;
            if name == POS_V {
                pos_v = Some(t.clone());
            }
            vars.insert(name, Var::from_tensor(&t)?);
        }
        if let (Some(v), Some(g)) = (pos_v, vars.get(POS_G)) {
            g.set(&v.sqr()?.sum_keepdim(0)?.sum_keepdim(1)?.sqrt()?)?;
        }
        Ok(Self {
            cfg: cfg.clone(),
            vars,
            elementary: false,
        })
    }

    /// Parameters from named tensors with HF keys, optionally under `prefix` (e.g.
    /// `"audio_encoder"`) and/or `wav2vec2.`; accepts both weight-norm spellings.
    pub fn from_tensors(
        tensors: &HashMap<String, Tensor>,
        prefix: &str,
        cfg: &Wav2Vec2Config,
    ) -> Result<Self> {
        check_supported(cfg)?;
        let probe = "feature_projection.projection.weight";
        let mut root = if prefix.is_empty() {
            String::new()
        } else {
            format!("{prefix}.")
        };
        if !tensors.contains_key(&format!("{root}{probe}"))
            && tensors.contains_key(&format!("{root}wav2vec2.{probe}"))
        {
            root.push_str("wav2vec2.");
        }
        let mut vars = BTreeMap::new();
        for (name, shape) in param_shapes(cfg) {
            let mut key = format!("{root}{name}");
            if !tensors.contains_key(&key) {
                let legacy = match name.as_str() {
                    POS_G => Some(POS_G_LEGACY),
                    POS_V => Some(POS_V_LEGACY),
                    _ => None,
                };
                if let Some(l) = legacy {
                    key = format!("{root}{l}");
                }
            }
            let t = tensors
                .get(&key)
                .ok_or_else(|| Error::MissingTensor { name: key.clone() })?;
            if t.dims() != shape.as_slice() {
                return Err(Error::TensorShape {
                    name: key,
                    expected: shape,
                    found: t.dims().to_vec(),
                });
            }
            let t = t.to_device(&Device::Cpu)?.to_dtype(DType::F32)?;
            vars.insert(name, Var::from_tensor(&t)?);
        }
        Ok(Self {
            cfg: cfg.clone(),
            vars,
            elementary: false,
        })
    }

    /// With `on`, the CNN, the positional conv, the linears, the LayerNorms and the attention
    /// are built from elementary candle ops and differentiated by candle's own backward instead of the
    /// fused ops of [`super::conv_ops`] and [`super::dense_ops`]: the same mathematics,
    /// several times slower; kept as the reference the fused ops are tested against.
    pub fn with_elementary_ops(mut self, on: bool) -> Self {
        self.elementary = on;
        self
    }

    pub fn config(&self) -> &Wav2Vec2Config {
        &self.cfg
    }

    /// Every parameter with its HF key, in key order.
    pub fn named_vars(&self) -> impl Iterator<Item = (&str, &Var)> {
        self.vars.iter().map(|(k, v)| (k.as_str(), v))
    }

    pub fn num_params(&self) -> usize {
        self.vars.values().map(|v| v.elem_count()).sum()
    }

    /// The current parameter values (detached), with HF keys under `prefix`.
    pub fn tensors(&self, prefix: &str) -> HashMap<String, Tensor> {
        self.vars
            .iter()
            .map(|(k, v)| {
                let name = if prefix.is_empty() {
                    k.clone()
                } else {
                    format!("{prefix}.{k}")
                };
                (name, v.as_tensor().detach())
            })
            .collect()
    }

    /// Writes the parameters (plus `extra` tensors such as a head) to a safetensors file.
    pub fn save(&self, path: &Path, extra: &HashMap<String, Tensor>) -> Result<()> {
        let mut all = self.tensors("");
        for (k, v) in extra {
            all.insert(k.clone(), v.clone());
        }
        candle_core::safetensors::save(&all, path).map_err(|e| Error::File {
            path: path.into(),
            message: format!("writing safetensors: {e}"),
        })
    }

    fn var(&self, name: &str) -> Result<&Tensor> {
        self.vars
            .get(name)
            .map(|v| v.as_tensor())
            .ok_or_else(|| Error::MissingTensor { name: name.into() })
    }

    fn linear(&self, name: &str, x: &Tensor) -> Result<Tensor> {
        self.linear_act(name, x, false)
    }

    /// Linear, then exact GELU when `gelu`.
    fn linear_act(&self, name: &str, x: &Tensor, gelu: bool) -> Result<Tensor> {
        let w = self.var(&format!("{name}.weight"))?;
        let b = self.var(&format!("{name}.bias"))?;
        if !self.elementary {
            return Ok(dense_ops::linear(x, w, b, gelu)?);
        }
        let y = x.broadcast_matmul(&w.t()?)?.broadcast_add(b)?;
        Ok(if gelu { y.gelu_erf()? } else { y })
    }

    /// LayerNorm over the last dim (the elementary path from candle ops).
    fn layer_norm(&self, name: &str, x: &Tensor, eps: f64) -> Result<Tensor> {
        let w = self.var(&format!("{name}.weight"))?;
        let b = self.var(&format!("{name}.bias"))?;
        if !self.elementary {
            return Ok(dense_ops::layer_norm(x, w, b, eps)?);
        }
        let mean = x.mean_keepdim(D::Minus1)?;
        let xc = x.broadcast_sub(&mean)?;
        let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
        let xn = xc.broadcast_div(&(var + eps)?.sqrt()?)?;
        Ok(xn.broadcast_mul(w)?.broadcast_add(b)?)
    }

    /// Conv1d without padding on time-major `[B, T, Cin]`: the `k` taps of every output frame
    /// are gathered into `[B, T_out, k·Cin]` and multiplied with the weight as `[k·Cin, Cout]`.
    fn conv_time_major(x: &Tensor, w: &Tensor, stride: usize) -> Result<Tensor> {
        let (b, t, cin) = x.dims3()?;
        let (cout, _, k) = w.dims3()?;
        if t < k {
            return Err(Error::InvalidInput(format!(
                "a conv layer got {t} frames but needs at least its kernel size {k}"
            )));
        }
        let t_out = (t - k) / stride + 1;
        // Zero tail so every tap can take `t_out·stride` rows and keep every stride-th one.
        let xp = x.pad_with_zeros(1, 0, stride)?;
        let mut taps = Vec::with_capacity(k);
        for j in 0..k {
            let tap = xp
                .narrow(1, j, t_out * stride)?
                .reshape((b, t_out, stride, cin))?
                .narrow(2, 0, 1)?;
            taps.push(tap);
        }
        let u = Tensor::cat(&taps, 2)?.reshape((b, t_out, k * cin))?;
        // [out, in, k] -> [out, k, in] -> [k·in, out]
        let wm = w.permute((0, 2, 1))?.reshape((cout, k * cin))?;
        Ok(u.broadcast_matmul(&wm.t()?)?)
    }

    /// The CNN feature encoder on `[B, N]` audio, returning `[B, T, conv_dim[-1]]`.
    pub fn cnn(&self, audio: &Tensor) -> Result<Tensor> {
        let (b, n) = audio.dims2()?;
        let rf = self.cfg.receptive_field();
        if n < rf {
            return Err(Error::InvalidInput(format!(
                "audio has {n} samples; the CNN needs at least {rf} (one frame)"
            )));
        }
        if self.elementary {
            return self.cnn_elementary(audio.reshape((b, n, 1))?);
        }
        let names: Vec<String> = (0..self.cfg.conv_stride.len())
            .map(|i| format!("feature_extractor.conv_layers.{i}"))
            .collect();
        let mut layers = Vec::with_capacity(names.len());
        for (i, (p, &stride)) in names.iter().zip(&self.cfg.conv_stride).enumerate() {
            layers.push(conv_ops::ConvLayer {
                weight: self.var(&format!("{p}.conv.weight"))?,
                stride,
                bias: match self.cfg.conv_bias {
                    true => Some(self.var(&format!("{p}.conv.bias"))?),
                    false => None,
                },
                // GroupNorm(C, C) on the first layer, torch's eps 1e-5.
                norm: match i {
                    0 => Some((
                        self.var(&format!("{p}.layer_norm.weight"))?,
                        self.var(&format!("{p}.layer_norm.bias"))?,
                    )),
                    _ => None,
                },
            });
        }
        Ok(conv_ops::feature_encoder(audio, &layers, 1e-5)?)
    }

    /// [`Self::cnn`] from elementary candle ops on `[B, N, 1]`.
    fn cnn_elementary(&self, mut x: Tensor) -> Result<Tensor> {
        for (i, &s) in self.cfg.conv_stride.iter().enumerate() {
            let p = format!("feature_extractor.conv_layers.{i}");
            x = Self::conv_time_major(&x, self.var(&format!("{p}.conv.weight"))?, s)?;
            if self.cfg.conv_bias {
                x = x.broadcast_add(self.var(&format!("{p}.conv.bias"))?)?;
            }
            if i == 0 {
                // GroupNorm(C, C): every channel normalised over time; torch's eps 1e-5.
                let w = self.var(&format!("{p}.layer_norm.weight"))?;
                let bias = self.var(&format!("{p}.layer_norm.bias"))?;
                let mean = x.mean_keepdim(1)?;
                let xc = x.broadcast_sub(&mean)?;
                let var = xc.sqr()?.mean_keepdim(1)?;
                x = xc
                    .broadcast_div(&(var + 1e-5)?.sqrt()?)?
                    .broadcast_mul(w)?
                    .broadcast_add(bias)?;
            }
            x = x.gelu_erf()?;
        }
        Ok(x)
    }

    /// Grouped positional conv (`padding = k/2`, SamePad drops the extra frame for even k)
    /// with weight norm over dim 2, then GELU. `h` is `[B, T, C]`.
    fn pos_conv(&self, h: &Tensor) -> Result<Tensor> {
        let (b, t, c) = h.dims3()?;
        let k = self.cfg.num_conv_pos_embeddings;
        let g = self.cfg.num_conv_pos_embedding_groups;
        let cg = c / g;
        let gv = self.var(POS_G)?;
        let v = self.var(POS_V)?;
        let norm = v.sqr()?.sum_keepdim(0)?.sum_keepdim(1)?.sqrt()?;
        let w = v.broadcast_mul(&gv.broadcast_div(&norm)?)?; // [C, Cg, k]
        let bias = self.var("encoder.pos_conv_embed.conv.bias")?;
        if !self.elementary {
            let o = conv_ops::grouped_same_conv(h, &w, g)?;
            return Ok(o.broadcast_add(bias)?.gelu_erf()?);
        }
        let pad = k / 2;
        let hp = h.pad_with_zeros(1, pad, pad)?;
        let taps: Vec<Tensor> = (0..k)
            .map(|j| hp.narrow(1, j, t)?.unsqueeze(2))
            .collect::<candle_core::Result<_>>()?;
        // [B, T, k, G, Cg] -> [B, G, T, k·Cg]
        let u = Tensor::cat(&taps, 2)?
            .reshape((b, t, k, g, cg))?
            .permute((0, 3, 1, 2, 4))?
            .contiguous()?
            .reshape((b, g, t, k * cg))?;
        // [G·Cg_out, Cg_in, k] -> [G, k, Cg_in, Cg_out] -> [G, k·Cg_in, Cg_out]
        let wm = w
            .reshape((g, cg, cg, k))?
            .permute((0, 3, 2, 1))?
            .contiguous()?
            .reshape((g, k * cg, cg))?;
        let o = u.broadcast_matmul(&wm.unsqueeze(0)?)?; // [B, G, T, Cg]
        let o = o.permute((0, 2, 1, 3))?.reshape((b, t, c))?;
        Ok(o.broadcast_add(bias)?.gelu_erf()?)
    }

    fn attention(&self, p: &str, x: &Tensor) -> Result<Tensor> {
        let (b, t, c) = x.dims3()?;
        let heads = self.cfg.num_attention_heads;
        let hd = c / heads;
        if !self.elementary {
            // HF scales q after the projection.
            let q = (self.linear(&format!("{p}.q_proj"), x)? * (hd as f64).powf(-0.5))?;
            let k = self.linear(&format!("{p}.k_proj"), x)?;
            let v = self.linear(&format!("{p}.v_proj"), x)?;
            let ctx = dense_ops::attention_core(&q, &k, &v, heads)?;
            return self.linear(&format!("{p}.out_proj"), &ctx);
        }
        let split = |y: Tensor| -> Result<Tensor> {
            Ok(y.reshape((b, t, heads, hd))?
                .transpose(1, 2)?
                .contiguous()?)
        };
        // HF scales q after the projection.
        let q = split((self.linear(&format!("{p}.q_proj"), x)? * (hd as f64).powf(-0.5))?)?;
        let k = split(self.linear(&format!("{p}.k_proj"), x)?)?;
        let v = split(self.linear(&format!("{p}.v_proj"), x)?)?;
        let s = q.matmul(&k.t()?)?;
        let a = candle_nn::ops::softmax(&s, D::Minus1)?;
        let ctx = a.matmul(&v)?.transpose(1, 2)?.reshape((b, t, c))?;
        self.linear(&format!("{p}.out_proj"), &ctx)
    }

    /// Projection and encoder on CNN frames `[B, T, conv_dim[-1]]`.
    pub fn encode(&self, cnn_features: Tensor) -> Result<GradOutput> {
        self.encode_masked(cnn_features, None)
    }

    /// [`Self::encode`] with the projected frames multiplied by `keep` (`[B, T, 1]`, 0 where
    /// masked), where wav2vec2 applies its training time masks.
    pub fn encode_masked(&self, cnn_features: Tensor, keep: Option<&Tensor>) -> Result<GradOutput> {
        let eps = self.cfg.layer_norm_eps;
        let ef = self.layer_norm("feature_projection.layer_norm", &cnn_features, eps)?;
        let projected = self.linear("feature_projection.projection", &ef)?;
        let projected = match keep {
            Some(k) => projected.broadcast_mul(k)?,
            None => projected,
        };
        let pos = self.pos_conv(&projected)?;
        let mut h = self.layer_norm("encoder.layer_norm", &(&projected + pos)?, eps)?;
        let mut hidden_states = vec![h.clone()];
        for l in 0..self.cfg.num_hidden_layers {
            let p = format!("encoder.layers.{l}");
            let a = self.attention(&format!("{p}.attention"), &h)?;
            h = self.layer_norm(&format!("{p}.layer_norm"), &(h + a)?, eps)?;
            let f = self.linear_act(&format!("{p}.feed_forward.intermediate_dense"), &h, true)?;
            let f = self.linear(&format!("{p}.feed_forward.output_dense"), &f)?;
            h = self.layer_norm(&format!("{p}.final_layer_norm"), &(h + f)?, eps)?;
            hidden_states.push(h.clone());
        }
        Ok(GradOutput {
            cnn_features,
            extract_features: ef,
            projected,
            hidden_states,
            last_hidden_state: h,
        })
    }

    /// HF's 50 Hz forward on `[B, N]` processor output (equal-length rows; no padding mask,
    /// as group-norm models are used without one).
    pub fn forward(&self, audio: &Tensor) -> Result<GradOutput> {
        self.forward_masked(audio, None, None)
    }

    /// The 3DiFACE order (as `Wav2Vec2Model::forward_3diface`): CNN → linear interpolation
    /// to `frame_num` frames (align_corners) → projection → encoder. `cnn_features` of the
    /// output holds the interpolated frames.
    pub fn forward_3diface(&self, audio: &Tensor, frame_num: usize) -> Result<GradOutput> {
        self.forward_masked(audio, Some(frame_num), None)
    }

    /// [`Self::forward`] (`frame_num` None) or [`Self::forward_3diface`], with optional time
    /// masks `keep` (`[B, T, 1]` over the output frames, see [`Self::encode_masked`]).
    pub fn forward_masked(
        &self,
        audio: &Tensor,
        frame_num: Option<usize>,
        keep: Option<&Tensor>,
    ) -> Result<GradOutput> {
        if frame_num == Some(0) {
            return Err(Error::InvalidInput("frame_num must be at least 1".into()));
        }
        let audio = if audio.rank() == 1 {
            audio.unsqueeze(0)?
        } else {
            audio.clone()
        };
        let cnn = self.cnn(&audio.to_dtype(DType::F32)?)?;
        let feats = match frame_num {
            None => cnn,
            Some(f) => {
                let m = interpolation_matrix(cnn.dim(1)?, f)?;
                m.unsqueeze(0)?.broadcast_matmul(&cnn)?
            }
        };
        self.encode_masked(feats, keep)
    }
}

/// `[f, l]` matrix of `F.interpolate(mode="linear", align_corners=True)` from `l` to `f`
/// frames, with the positions computed in f32 as torch (and the inference model) does.
pub fn interpolation_matrix(l: usize, f: usize) -> Result<Tensor> {
    let scale: f32 = if f > 1 {
        (l as f32 - 1.0) / (f as f32 - 1.0)
    } else {
        0.0
    };
    let mut m = vec![0f32; f * l];
    for i in 0..f {
        let pos = scale * i as f32;
        let i0 = (pos as usize).min(l - 1);
        let lam = (pos - i0 as f32).clamp(0.0, 1.0);
        let i1 = if i0 + 1 < l { i0 + 1 } else { i0 };
        m[i * l + i0] += 1.0 - lam;
        m[i * l + i1] += lam;
    }
    Ok(Tensor::from_vec(m, (f, l), &Device::Cpu)?)
}
