//! Layers shared by the 3DiFACE face and head denoisers: activations, norms, padded convolutions,
//! the down/up blocks, the timestep embedding and a strict weight map.
//!
//! All tensors inside the U-Nets are channels-first `(B, C, T)`, as in the official code.

use std::collections::{BTreeSet, HashMap};
use std::sync::Mutex;

use candle_core::{DType, Device, Tensor, D};
use serde::{Deserialize, Serialize};

use crate::kernels::packed::{self, PackedLinear};
use crate::kernels::tensor::{self, Values};
use crate::{Error, Result};

/// `tensors[name]`, refused when absent or not of shape `dims`.
pub fn matching<'a>(
    tensors: &'a HashMap<String, Tensor>,
    name: &str,
    dims: &[usize],
) -> Result<&'a Tensor> {
    let t = tensors.get(name).ok_or_else(|| Error::MissingTensor {
        name: name.to_string(),
    })?;
    if t.dims() != dims {
        return Err(Error::TensorShape {
            name: name.to_string(),
            expected: dims.to_vec(),
            found: t.dims().to_vec(),
        });
    }
    Ok(t)
}

/// Named tensors of a checkpoint, with shape-checked access and a record of what was used, so a
/// loader can reject tensors that the configuration does not explain (a strict load).
pub struct WeightMap {
    tensors: HashMap<String, Tensor>,
    used: Mutex<BTreeSet<String>>,
}

impl WeightMap {
    /// A map over `tensors`, none of them used yet.
    pub fn new(tensors: HashMap<String, Tensor>) -> Self {
        Self {
            tensors,
            used: Mutex::new(BTreeSet::new()),
        }
    }

    /// [`Self::new`] from name–tensor pairs.
    pub fn from_vec(tensors: Vec<(String, Tensor)>) -> Self {
        Self::new(tensors.into_iter().collect())
    }

    /// Whether the checkpoint has a tensor of that name (does not mark it as used).
    pub fn contains(&self, name: &str) -> bool {
        self.tensors.contains_key(name)
    }

    pub(crate) fn names(&self) -> impl Iterator<Item = &String> {
        self.tensors.keys()
    }

    /// The shape of a tensor, if present (does not mark it as used).
    pub fn shape(&self, name: &str) -> Option<Vec<usize>> {
        self.tensors.get(name).map(|t| t.dims().to_vec())
    }

    /// Every tensor by name (does not mark any as used).
    pub fn tensors(&self) -> &HashMap<String, Tensor> {
        &self.tensors
    }

    fn mark(&self, name: &str) {
        if let Ok(mut used) = self.used.lock() {
            used.insert(name.to_string());
        }
    }

    /// Marks a tensor as consumed without reading it (duplicated buffers, counters).
    pub fn mark_used(&self, name: &str) {
        if self.contains(name) {
            self.mark(name);
        }
    }

    /// The tensor `name` as f32 on `device`, which must have exactly `shape` and be stored as a
    /// floating-point type (an integer tensor would be converted by value).
    pub fn get(&self, name: &str, shape: &[usize], device: &Device) -> Result<Tensor> {
        let t = matching(&self.tensors, name, shape)?;
        if !t.dtype().is_float() {
            return Err(Error::Config(format!(
                "tensor `{name}` is stored as {:?}; model weights must be floating point",
                t.dtype()
            )));
        }
        self.mark(name);
        Ok(t.to_dtype(DType::F32)?.to_device(device)?)
    }

    /// Names under `prefix` that no loader consumed.
    pub fn unused_with_prefix(&self, prefix: &str) -> Vec<String> {
        let used = self.used.lock().map(|u| u.clone()).unwrap_or_default();
        let mut out: Vec<String> = self
            .tensors
            .keys()
            .filter(|k| k.starts_with(prefix) && !used.contains(*k))
            .cloned()
            .collect();
        out.sort();
        out
    }

    /// Fails when tensors under one of `prefixes` were left unused: the configuration then does not
    /// describe the checkpoint (for instance a norm the config does not mention).
    pub fn ensure_all_used(&self, prefixes: &[&str]) -> Result<()> {
        let mut left = Vec::new();
        for p in prefixes {
            left.extend(self.unused_with_prefix(p));
        }
        if left.is_empty() {
            Ok(())
        } else {
            let shown: Vec<_> = left.iter().take(8).cloned().collect();
            Err(Error::Config(format!(
                "{} checkpoint tensor(s) are not used by this configuration (first: {}); \
                 the configuration does not match the weights",
                left.len(),
                shown.join(", ")
            )))
        }
    }
}

/// Activation factory of the official code; `None` means the layer is absent (the Sequential
/// indices then shift, which the key layout reflects).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum Activation {
    /// `relu`.
    Relu,
    /// `leakyrelu`: negative slope 0.01.
    Leakyrelu,
    /// `swish`: SiLU, `x·σ(x)`.
    Swish,
    /// `sigmoid`.
    Sigmoid,
}

impl Activation {
    pub(crate) fn parse(name: Option<&str>) -> Result<Option<Self>> {
        match name {
            None => Ok(None),
            Some(s) => match s {
                "relu" => Ok(Some(Self::Relu)),
                "leakyrelu" => Ok(Some(Self::Leakyrelu)),
                "swish" => Ok(Some(Self::Swish)),
                "sigmoid" => Ok(Some(Self::Sigmoid)),
                "None" | "none" | "null" => Ok(None),
                other => Err(Error::Config(format!(
                    "unknown activation `{other}` (expected relu, leakyrelu, swish, sigmoid or None)"
                ))),
            },
        }
    }

    pub(crate) fn forward(self, x: &Tensor) -> Result<Tensor> {
        Ok(match self {
            Self::Relu => x.relu()?,
            Self::Leakyrelu => candle_nn::ops::leaky_relu(x, 0.01)?,
            Self::Swish => x.silu()?,
            Self::Sigmoid => candle_nn::ops::sigmoid(x)?,
        })
    }
}

pub(crate) fn apply_act(act: Option<Activation>, x: Tensor) -> Result<Tensor> {
    match act {
        Some(a) => a.forward(&x),
        None => Ok(x),
    }
}

/// Norm factory (`Normalize`) of the official code. The names are the strings used in `args.yml`.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
pub enum NormKind {
    /// BatchNorm1d(eps 1e-6, affine), running statistics.
    #[serde(rename = "batch")]
    Batch,
    /// BatchNorm1d(affine=False): running statistics only, torch's default eps 1e-5.
    #[serde(rename = "batchfalse")]
    BatchNoAffine,
    /// GroupNorm(32, eps 1e-6, affine).
    #[serde(rename = "Group")]
    Group,
    /// InstanceNorm1d: no parameters, statistics of each sample, eps 1e-5.
    #[serde(rename = "instance")]
    Instance,
    /// GroupNorm(groups = C, affine=False), torch's default eps 1e-5.
    #[serde(rename = "instancefalse")]
    InstanceGroupNoAffine,
    /// GroupNorm(1 group, affine), torch's default eps 1e-5.
    #[serde(rename = "Layer")]
    Layer,
}

impl NormKind {
    pub(crate) fn parse(name: Option<&str>) -> Result<Option<Self>> {
        match name {
            None => Ok(None),
            Some(s) => match s {
                "batch" => Ok(Some(Self::Batch)),
                "batchfalse" => Ok(Some(Self::BatchNoAffine)),
                "Group" => Ok(Some(Self::Group)),
                "instance" => Ok(Some(Self::Instance)),
                "instancefalse" => Ok(Some(Self::InstanceGroupNoAffine)),
                "Layer" => Ok(Some(Self::Layer)),
                "None" | "none" | "null" => Ok(None),
                other => Err(Error::Config(format!(
                    "unknown norm `{other}` (expected batch, batchfalse, Group, instance, instancefalse, Layer or None)"
                ))),
            },
        }
    }

    /// Whether the norm stores tensors in the state dict.
    pub fn has_tensors(self) -> bool {
        !matches!(self, Self::Instance | Self::InstanceGroupNoAffine)
    }
}

/// A loaded norm layer for `(B, C, T)` inputs (inference mode).
pub(crate) enum Norm {
    /// Eval-mode batch norm folded to `x * scale + shift` per channel.
    Batch {
        scale: Tensor,
        shift: Tensor,
    },
    Group {
        groups: usize,
        eps: f64,
        affine: Option<(Tensor, Tensor)>,
    },
    Instance {
        eps: f64,
    },
}

impl Norm {
    pub fn load(
        kind: NormKind,
        channels: usize,
        prefix: &str,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        let c = [channels];
        let p = |n: &str| format!("{prefix}.{n}");
        match kind {
            NormKind::Batch | NormKind::BatchNoAffine => {
                let eps = if kind == NormKind::Batch { 1e-6 } else { 1e-5 };
                let mean = w.get(&p("running_mean"), &c, dev)?;
                let var = w.get(&p("running_var"), &c, dev)?;
                w.mark_used(&p("num_batches_tracked"));
                let inv = (var + eps)?.sqrt()?.recip()?;
                let (scale, shift) = if kind == NormKind::Batch {
                    let g = w.get(&p("weight"), &c, dev)?;
                    let b = w.get(&p("bias"), &c, dev)?;
                    let scale = (g * inv)?;
                    let shift = (b - (&mean * &scale)?)?;
                    (scale, shift)
                } else {
                    let shift = (mean * &inv)?.neg()?;
                    (inv, shift)
                };
                Ok(Self::Batch {
                    scale: scale.reshape((1, channels, 1))?,
                    shift: shift.reshape((1, channels, 1))?,
                })
            }
            NormKind::Group | NormKind::Layer => {
                let groups = if kind == NormKind::Group { 32 } else { 1 };
                if !channels.is_multiple_of(groups) {
                    return Err(Error::Config(format!(
                        "GroupNorm with {groups} groups needs a channel count divisible by {groups}, got {channels}"
                    )));
                }
                let eps = if kind == NormKind::Group { 1e-6 } else { 1e-5 };
                let g = w.get(&p("weight"), &c, dev)?;
                let b = w.get(&p("bias"), &c, dev)?;
                Ok(Self::Group {
                    groups,
                    eps,
                    affine: Some((g, b)),
                })
            }
            NormKind::InstanceGroupNoAffine => Ok(Self::Group {
                groups: channels,
                eps: 1e-5,
                affine: None,
            }),
            NormKind::Instance => Ok(Self::Instance { eps: 1e-5 }),
        }
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        match self {
            Self::Batch { scale, shift } => Ok(x.broadcast_mul(scale)?.broadcast_add(shift)?),
            Self::Group {
                groups,
                eps,
                affine,
            } => {
                let (b, c, t) = x.dims3()?;
                let xg = x.reshape((b, *groups, (c / groups) * t))?;
                let y = normalize_last(&xg, *eps)?.reshape((b, c, t))?;
                match affine {
                    Some((g, bias)) => Ok(y
                        .broadcast_mul(&g.reshape((1, c, 1))?)?
                        .broadcast_add(&bias.reshape((1, c, 1))?)?),
                    None => Ok(y),
                }
            }
            Self::Instance { eps } => normalize_last(x, *eps),
        }
    }
}

/// `(x − mean) / sqrt(var + eps)` over the last dimension, biased variance (as torch's norms).
fn normalize_last(x: &Tensor, eps: f64) -> Result<Tensor> {
    let mean = x.mean_keepdim(D::Minus1)?;
    let xc = x.broadcast_sub(&mean)?;
    let var = xc.sqr()?.mean_keepdim(D::Minus1)?;
    Ok(xc.broadcast_div(&(var + eps)?.sqrt()?)?)
}

/// `padding_mode` of the k=3 convolutions.
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum PaddingMode {
    /// `zeros`: zero padding.
    Zeros,
    /// `reflect`: mirrored about the edge frame (needs at least 2 frames).
    Reflect,
    /// `replicate`: the edge frame repeated.
    Replicate,
    /// `circular`: wrapped around from the other end.
    Circular,
}

impl PaddingMode {
    /// Shortest time axis this padding accepts (torch's reflect pad must be shorter than it).
    pub fn min_frames(self) -> usize {
        match self {
            PaddingMode::Reflect => 2,
            _ => 1,
        }
    }

    pub(crate) fn parse(name: &str) -> Result<Self> {
        match name {
            "zeros" => Ok(Self::Zeros),
            "reflect" => Ok(Self::Reflect),
            "replicate" => Ok(Self::Replicate),
            "circular" => Ok(Self::Circular),
            other => Err(Error::Config(format!(
                "unknown padding_type `{other}` (expected zeros, reflect, replicate or circular)"
            ))),
        }
    }
}

/// Pads the time axis of `(B, C, T)` by one frame on each side.
fn pad1(x: &Tensor, mode: PaddingMode) -> Result<Tensor> {
    let t = x.dim(2)?;
    let (left, right) = match mode {
        PaddingMode::Zeros => {
            let (b, c, _) = x.dims3()?;
            let z = Tensor::zeros((b, c, 1), x.dtype(), x.device())?;
            (z.clone(), z)
        }
        PaddingMode::Reflect => {
            // torch requires the padding to be smaller than the length.
            if t < 2 {
                return Err(Error::InvalidInput(format!(
                    "reflect padding needs at least 2 frames at every U-Net level, got {t}; use more frames or fewer levels"
                )));
            }
            (x.narrow(2, 1, 1)?, x.narrow(2, t - 2, 1)?)
        }
        PaddingMode::Replicate => (x.narrow(2, 0, 1)?, x.narrow(2, t - 1, 1)?),
        PaddingMode::Circular => (x.narrow(2, t - 1, 1)?, x.narrow(2, 0, 1)?),
    };
    Ok(Tensor::cat(&[&left, x, &right], 2)?)
}

/// Conv1d with kernel 1, 2 (stride 2) or 3 (padding 1 in the configured mode).
pub(crate) struct Conv1d {
    weight: Tensor,
    bias: Tensor,
    kernel: usize,
    stride: usize,
    padding: PaddingMode,
}

impl Conv1d {
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        prefix: &str,
        c_in: usize,
        c_out: usize,
        kernel: usize,
        stride: usize,
        padding: PaddingMode,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        Ok(Self {
            weight: w.get(&format!("{prefix}.weight"), &[c_out, c_in, kernel], dev)?,
            bias: w
                .get(&format!("{prefix}.bias"), &[c_out], dev)?
                .reshape((1, c_out, 1))?,
            kernel,
            stride,
            padding,
        })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let x = if self.kernel == 3 {
            pad1(x, self.padding)?
        } else {
            x.clone()
        };
        // Under autograd (training) the convolution is an unfold + matmul: candle 0.11's conv1d
        // backward gave wrong input gradients (tests/train_pipeline.rs checks ours).
        let y = if self.weight.track_op() || x.track_op() {
            self.unfolded(&x)?
        } else if x.dtype() == DType::F32 && x.device().is_cpu() {
            self.im2col(&x)?
        } else {
            x.conv1d(&self.weight, 0, self.stride, 1, 1)?
        };
        Ok(y.broadcast_add(&self.bias)?)
    }

    /// Inference: candle's CPU `conv1d` (no padding) step for step, im2col `[b·t, in·k]` times
    /// `Wᵀ`, with the multiply on [`tensor::matmul`] (same values, no thread lookup per call).
    fn im2col(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c_in, l) = x.dims3()?;
        let (c_out, _, k) = self.weight.dims3()?;
        if l < k {
            return Err(Error::InvalidInput(format!(
                "a convolution of kernel {k} needs at least {k} frames, got {l}"
            )));
        }
        let l_out = (l - k) / self.stride + 1;
        let xv = Values::<f32>::of(x)?;
        let xs = xv.as_slice()?;
        let mut cols = vec![0f32; b * l_out * c_in * k];
        for (r, row) in cols.chunks_exact_mut(c_in * k).enumerate() {
            let (bi, t) = (r / l_out, r % l_out);
            for (c, taps) in row.chunks_exact_mut(k).enumerate() {
                let at = (bi * c_in + c) * l + t * self.stride;
                taps.copy_from_slice(&xs[at..at + k]);
            }
        }
        let cols = Tensor::from_vec(cols, (b * l_out, c_in * k), x.device())?;
        let w = self.weight.reshape((c_out, c_in * k))?.t()?;
        Ok(tensor::matmul(&cols, &w)?
            .reshape((b, l_out, c_out))?
            .transpose(1, 2)?
            .contiguous()?)
    }

    /// `conv1d` (no padding) as `W[out, in·k] × cols[in·k, t]`, built from differentiable views.
    fn unfolded(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c_in, l) = x.dims3()?;
        let (c_out, _, k) = self.weight.dims3()?;
        let cols = if self.stride == 1 {
            let l_out = l + 1 - k;
            let taps: Vec<Tensor> = (0..k)
                .map(|j| x.narrow(2, j, l_out))
                .collect::<candle_core::Result<_>>()?;
            Tensor::stack(&taps, 2)?.reshape((b, c_in * k, l_out))?
        } else if self.stride == k && l % k == 0 {
            x.reshape((b, c_in, l / k, k))?
                .transpose(2, 3)?
                .contiguous()?
                .reshape((b, c_in * k, l / k))?
        } else {
            return Err(Error::Config(format!(
                "training a conv with kernel {k} and stride {} on {l} frames is not supported",
                self.stride
            )));
        };
        let l_out = cols.dim(2)?;
        let w = self.weight.reshape((c_out, c_in * k))?;
        let y = cols
            .transpose(1, 2)?
            .contiguous()?
            .reshape((b * l_out, c_in * k))?
            .matmul(&w.t()?)?;
        Ok(y.reshape((b, l_out, c_out))?
            .transpose(1, 2)?
            .contiguous()?)
    }
}

/// ConvTranspose1d(k=2, s=2, p=0): doubles the time axis. Weight layout `[in, out, 2]`.
pub(crate) struct ConvTranspose1d {
    weight: Tensor,
    bias: Tensor,
}

impl ConvTranspose1d {
    pub fn load(
        prefix: &str,
        c_in: usize,
        c_out: usize,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        Ok(Self {
            weight: w.get(&format!("{prefix}.weight"), &[c_in, c_out, 2], dev)?,
            bias: w
                .get(&format!("{prefix}.bias"), &[c_out], dev)?
                .reshape((1, c_out, 1))?,
        })
    }

    /// `out[b, o, 2t + j] = Σ_i x[b, i, t]·W[i, o, j] + bias[o]`, as one matmul (candle's
    /// conv_transpose1d gave wrong results for batch items after the first).
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, c_in, t) = x.dims3()?;
        let c_out = self.weight.dim(1)?;
        let w = self.weight.reshape((c_in, c_out * 2))?;
        let y = x.transpose(1, 2)?.contiguous()?.reshape((b * t, c_in))?;
        let y = tensor::matmul(&y, &w)?
            .reshape((b, t, c_out, 2))?
            .permute((0, 2, 1, 3))?
            .contiguous()?
            .reshape((b, c_out, 2 * t))?;
        Ok(y.broadcast_add(&self.bias)?)
    }
}

/// `Downsample_without_norm` / `Upsample_without_norm`: a stride-2 (transposed) conv, act,
/// a k=3 conv, act. Keys `mle_layer.0` and `mle_layer.2` (`.1` without activation).
pub(crate) struct ResampleBlock {
    first: Resample,
    second: Conv1d,
    act: Option<Activation>,
}

enum Resample {
    Down(Conv1d),
    Up(ConvTranspose1d),
}

impl ResampleBlock {
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        prefix: &str,
        c_in: usize,
        c_out: usize,
        up: bool,
        act: Option<Activation>,
        padding: PaddingMode,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        let first_p = format!("{prefix}.mle_layer.0");
        let first = if up {
            Resample::Up(ConvTranspose1d::load(&first_p, c_in, c_out, w, dev)?)
        } else {
            Resample::Down(Conv1d::load(
                &first_p,
                c_in,
                c_out,
                2,
                2,
                PaddingMode::Zeros,
                w,
                dev,
            )?)
        };
        let second_idx = if act.is_some() { 2 } else { 1 };
        let second = Conv1d::load(
            &format!("{prefix}.mle_layer.{second_idx}"),
            c_out,
            c_out,
            3,
            1,
            padding,
            w,
            dev,
        )?;
        Ok(Self { first, second, act })
    }

    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let y = match &self.first {
            Resample::Down(c) => c.forward(x)?,
            Resample::Up(c) => c.forward(x)?,
        };
        let y = apply_act(self.act, y)?;
        apply_act(self.act, self.second.forward(&y)?)
    }
}

/// Infusion block: `Conv1d(k=3)` on the channel concatenation of motion and condition, then
/// activation, then norm (in this order). `prefix` names the Sequential (`….0` is the conv).
pub(crate) struct Infusion {
    conv: Conv1d,
    act: Option<Activation>,
    norm: Option<Norm>,
}

impl Infusion {
    #[allow(clippy::too_many_arguments)]
    pub fn load(
        prefix: &str,
        c_in: usize,
        c_out: usize,
        act: Option<Activation>,
        norm: Option<NormKind>,
        padding: PaddingMode,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        let conv = Conv1d::load(&format!("{prefix}.0"), c_in, c_out, 3, 1, padding, w, dev)?;
        let norm_idx = if act.is_some() { 2 } else { 1 };
        let norm = match norm {
            Some(k) => Some(Norm::load(
                k,
                c_out,
                &format!("{prefix}.{norm_idx}"),
                w,
                dev,
            )?),
            None => None,
        };
        Ok(Self { conv, act, norm })
    }

    /// `x`: motion `(B, Cm, T)`, `cond`: `(B, Cc, T)`.
    pub fn forward(&self, x: &Tensor, cond: &Tensor) -> Result<Tensor> {
        let y = self.conv.forward(&Tensor::cat(&[x, cond], 1)?)?;
        let y = apply_act(self.act, y)?;
        match &self.norm {
            Some(n) => n.forward(&y),
            None => Ok(y),
        }
    }
}

/// `TimestepEmbedder`: `pe[t]` → Linear → SiLU → Linear, returned as `(B, C, 1)`. The linears
/// keep `(Wᵀ, b)`: `x·Wᵀ + b` as candle_nn's `Linear` computes it.
pub(crate) struct TimeEmbedding {
    pe: Tensor,
    l1: (Tensor, Tensor),
    l2: (Tensor, Tensor),
}

impl TimeEmbedding {
    /// Reads the sinusoidal table from the checkpoint (it is stored twice, both copies are
    /// accepted) and the two linear layers under `encoder.embed_timestep.time_embed`.
    pub fn load(ch: usize, w: &WeightMap, dev: &Device) -> Result<Self> {
        let a = "encoder.PPE.pe";
        let b = "encoder.embed_timestep.sequence_pos_encoder.pe";
        let name = if w.contains(a) { a } else { b };
        let len = w
            .shape(name)
            .and_then(|s| s.first().copied())
            .ok_or_else(|| Error::MissingTensor {
                name: format!("{a} (or {b})"),
            })?;
        let pe = w.get(name, &[len, 1, ch], dev)?.reshape((len, ch))?;
        let other = if name == a { b } else { a };
        if w.contains(other) {
            w.get(other, &[len, 1, ch], dev)?;
        }
        let lin = |i: usize| -> Result<(Tensor, Tensor)> {
            let p = format!("encoder.embed_timestep.time_embed.{i}");
            Ok((
                w.get(&format!("{p}.weight"), &[ch, ch], dev)?.t()?,
                w.get(&format!("{p}.bias"), &[ch], dev)?,
            ))
        };
        Ok(Self {
            pe,
            l1: lin(0)?,
            l2: lin(2)?,
        })
    }

    pub fn max_timesteps(&self) -> usize {
        self.pe.dim(0).unwrap_or(0)
    }

    pub fn forward(&self, t: &[usize]) -> Result<Tensor> {
        let max = self.max_timesteps();
        if let Some(bad) = t.iter().find(|&&v| v >= max) {
            return Err(Error::InvalidInput(format!(
                "timestep {bad} is outside the positional table (0..{max})"
            )));
        }
        let idx: Vec<u32> = t.iter().map(|&v| v as u32).collect();
        let idx = Tensor::new(idx.as_slice(), self.pe.device())?;
        let e = self.pe.index_select(&idx, 0)?;
        let linear = |x: &Tensor, (wt, b): &(Tensor, Tensor)| -> Result<Tensor> {
            Ok(tensor::matmul(x, wt)?.broadcast_add(b)?)
        };
        let e = linear(&linear(&e, &self.l1)?.silu()?, &self.l2)?;
        Ok(e.unsqueeze(2)?)
    }
}

/// A per-frame `Linear` (torch layout `[out, in]`) applied to `(B, T, in)`.
pub struct FrameLinear {
    weight_t: Tensor,
    bias: Option<Tensor>,
    /// The same map on the packed kernel, for inference (built when the weights are constants
    /// and the CPU has the kernel; training's variables keep the autograd path).
    packed: Option<PackedLinear>,
}

impl FrameLinear {
    pub(crate) fn load(
        prefix: &str,
        c_in: usize,
        c_out: usize,
        bias: bool,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        let weight = w.get(&format!("{prefix}.weight"), &[c_out, c_in], dev)?;
        let bias = if bias {
            Some(w.get(&format!("{prefix}.bias"), &[c_out], dev)?)
        } else {
            None
        };
        Self::build(weight, bias, c_in, c_out)
    }

    /// A style map (`Linear(classes → ch)`, no bias) when the configuration has one.
    pub fn load_style(
        present: bool,
        prefix: &str,
        classes: usize,
        ch: usize,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Option<Self>> {
        present
            .then(|| Self::load(prefix, classes, ch, false, w, dev))
            .transpose()
    }

    /// From a 1×1 Conv1d weight `[out, in, 1]`: same map, applied per frame.
    pub fn load_conv1x1(
        prefix: &str,
        c_in: usize,
        c_out: usize,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        let weight = w.get(&format!("{prefix}.weight"), &[c_out, c_in, 1], dev)?;
        let bias = w.get(&format!("{prefix}.bias"), &[c_out], dev)?;
        Self::build(weight.reshape((c_out, c_in))?, Some(bias), c_in, c_out)
    }

    /// `weight`: `[out, in]`.
    fn build(weight: Tensor, bias: Option<Tensor>, c_in: usize, c_out: usize) -> Result<Self> {
        let constant = !weight.is_variable() && bias.as_ref().is_none_or(|b| !b.is_variable());
        let packed = if constant && weight.device().is_cpu() && packed::available() {
            let b = match &bias {
                Some(b) => b.to_dtype(DType::F32)?.to_vec1::<f32>()?,
                None => vec![0.0; c_out],
            };
            let wv = weight
                .to_dtype(DType::F32)?
                .flatten_all()?
                .to_vec1::<f32>()?;
            Some(PackedLinear::new(wv, b, c_in, c_out))
        } else {
            None
        };
        Ok(Self {
            weight_t: weight.t()?.contiguous()?,
            bias,
            packed,
        })
    }

    pub(crate) fn device(&self) -> &Device {
        self.weight_t.device()
    }

    /// Inference on AMX tiles in bfloat16 from now on ([`PackedLinear::use_bf16`]); false when
    /// there is no packed (inference) copy or no AMX.
    pub fn use_bf16(&mut self) -> bool {
        self.packed.as_mut().is_some_and(PackedLinear::use_bf16)
    }

    /// Output width (0 for a malformed weight).
    pub fn out_dim(&self) -> usize {
        self.weight_t.dim(1).unwrap_or(0)
    }

    /// `x`: `(B, T, in)` → `(B, T, out)`.
    pub fn forward(&self, x: &Tensor) -> Result<Tensor> {
        let (b, t, c) = x.dims3()?;
        if let Some(p) = &self.packed {
            if !x.track_op() && x.dtype() == DType::F32 && x.device().is_cpu() {
                if c != p.inp() {
                    return Err(Error::InvalidInput(format!(
                        "frame linear expects {} input channels, got {c}",
                        p.inp()
                    )));
                }
                let v = Values::<f32>::of(x)?;
                let y = p.forward(v.as_slice()?, b * t);
                return Ok(Tensor::from_vec(y, (b, t, p.out()), x.device())?);
            }
        }
        let y = tensor::matmul(&x.reshape((b * t, c))?, &self.weight_t)?;
        let y = match &self.bias {
            Some(bias) => y.broadcast_add(bias)?,
            None => y,
        };
        Ok(y.reshape((b, t, ()))?)
    }
}

/// A configuration compared field by field with what a checkpoint's weights show.
#[derive(Default)]
pub(crate) struct Mismatches(Vec<String>);

impl Mismatches {
    /// Notes `what` when the configuration's value differs from the weights'.
    pub(crate) fn check(&mut self, what: &str, config: impl ToString, found: impl ToString) {
        let (config, found) = (config.to_string(), found.to_string());
        if config != found {
            self.0
                .push(format!("{what}: config says {config}, weights say {found}"));
        }
    }

    /// Ok when nothing differed, else one error naming every field that did.
    pub(crate) fn into_result(self, model: &str) -> Result<()> {
        if self.0.is_empty() {
            return Ok(());
        }
        Err(Error::Config(format!(
            "{model} model configuration does not match the checkpoint: {}",
            self.0.join("; ")
        )))
    }
}

/// The encoder's down levels and the decoder's up levels, laid out alike in the face and the
/// head: per level a resampling block (`{side}.mle_layers.{i}`) and an infusion conv
/// (`{side}.infusion_layers.{i}{infusion}`) whose input is `infusion_in(width)` channels wide
/// (the level's own features and the audio).
pub(crate) struct Levels {
    pub(crate) enc_down: Vec<ResampleBlock>,
    pub(crate) enc_infuse: Vec<Infusion>,
    pub(crate) dec_up: Vec<ResampleBlock>,
    pub(crate) dec_infuse: Vec<Infusion>,
}

impl Levels {
    /// Loads the levels of widths `widths` (`ch · ch_multi`, see [`level_widths`]).
    #[allow(clippy::too_many_arguments)]
    pub(crate) fn load(
        widths: &[usize],
        infusion: &str,
        infusion_in: impl Fn(usize) -> usize,
        act: Option<Activation>,
        norm: Option<NormKind>,
        pad: PaddingMode,
        w: &WeightMap,
        dev: &Device,
    ) -> Result<Self> {
        let rev: Vec<usize> = widths.iter().rev().copied().collect();
        let mut sides = Vec::new();
        for (side, widths, up) in [
            ("encoder", widths, false),
            ("decoder", rev.as_slice(), true),
        ] {
            let mut resample = Vec::new();
            let mut infuse = Vec::new();
            for i in 0..widths.len().saturating_sub(1) {
                let (bi, bo) = (widths[i], widths[i + 1]);
                resample.push(ResampleBlock::load(
                    &format!("{side}.mle_layers.{i}"),
                    bi,
                    bo,
                    up,
                    act,
                    pad,
                    w,
                    dev,
                )?);
                infuse.push(Infusion::load(
                    &format!("{side}.infusion_layers.{i}{infusion}"),
                    infusion_in(bo),
                    bo,
                    act,
                    norm,
                    pad,
                    w,
                    dev,
                )?);
            }
            sides.push((resample, infuse));
        }
        let (dec_up, dec_infuse) = sides.pop().unwrap_or_default();
        let (enc_down, enc_infuse) = sides.pop().unwrap_or_default();
        Ok(Self {
            enc_down,
            enc_infuse,
            dec_up,
            dec_infuse,
        })
    }
}

/// The channel multipliers and whether the levels have an activation, as a checkpoint's encoder
/// levels show them (`encoder.mle_layers.{i}.mle_layer.0` is `ch · multiplier` wide; an
/// activation moves the level's second conv to index 2). `None`: no levels to tell by.
pub(crate) fn infer_levels(
    w: &WeightMap,
    ch: usize,
    shape: impl Fn(&str) -> Result<Vec<usize>>,
) -> Result<(Vec<usize>, Option<bool>)> {
    let levels = count_indexed(w, "encoder.mle_layers", "mle_layer.0.weight");
    let mut ch_multi = vec![1];
    for i in 0..levels {
        let s = shape(&format!("encoder.mle_layers.{i}.mle_layer.0.weight"))?;
        ch_multi.push(s[0] / ch.max(1));
    }
    let act_present = (levels > 0).then(|| w.contains("encoder.mle_layers.0.mle_layer.2.weight"));
    Ok((ch_multi, act_present))
}

/// Number of `{prefix}.{i}.{suffix}` tensors with consecutive `i` from 0.
pub fn count_indexed(w: &WeightMap, prefix: &str, suffix: &str) -> usize {
    let mut n = 0;
    while w.contains(&format!("{prefix}.{n}.{suffix}")) {
        n += 1;
    }
    n
}

/// Checks `ch_multi` and returns the channel widths `[ch·m0, ch·m1, …]`.
pub fn level_widths(ch: usize, ch_multi: &[usize]) -> Result<Vec<usize>> {
    if ch == 0 {
        return Err(Error::Config("ch must be positive".into()));
    }
    if ch_multi.is_empty() || ch_multi.contains(&0) {
        return Err(Error::Config(format!(
            "ch_multi must be a non-empty list of positive integers, got {ch_multi:?}"
        )));
    }
    if ch_multi[0] != 1 {
        // The input projection and the first infusion are built at width ch.
        return Err(Error::Config(format!(
            "ch_multi must start with 1 (the input projection has width ch), got {ch_multi:?}"
        )));
    }
    Ok(ch_multi.iter().map(|m| m * ch).collect())
}

/// Validates `(B, T, C)` input shapes shared by both denoisers.
pub fn check_btc(
    name: &str,
    x: &Tensor,
    b: Option<usize>,
    t: Option<usize>,
    c: usize,
) -> Result<(usize, usize)> {
    let dims = x.dims();
    if dims.len() != 3 {
        return Err(Error::InvalidInput(format!(
            "{name} must have shape (batch, frames, {c}), got {dims:?}"
        )));
    }
    if dims[2] != c || b.is_some_and(|b| b != dims[0]) || t.is_some_and(|t| t != dims[1]) {
        return Err(Error::InvalidInput(format!(
            "{name} has shape {dims:?}, expected ({}, {}, {c})",
            b.map_or("batch".to_string(), |v| v.to_string()),
            t.map_or("frames".to_string(), |v| v.to_string()),
        )));
    }
    Ok((dims[0], dims[1]))
}

/// Frame count must be divisible by `2^levels` (each level halves the time axis).
pub fn check_frames(frames: usize, levels: usize) -> Result<()> {
    let f = 1usize << levels;
    if frames == 0 || !frames.is_multiple_of(f) {
        return Err(Error::InvalidInput(format!(
            "the number of frames ({frames}) must be a positive multiple of {f} for a U-Net with {levels} level(s)"
        )));
    }
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_values::lcg;

    fn values(t: &Tensor) -> Vec<f32> {
        t.flatten_all().unwrap().to_vec1().unwrap()
    }

    /// Inference's convolutions give candle's `conv1d` values exactly (so the models' outputs
    /// did not change when they moved off candle's matmul), including a reduction longer than
    /// one 512-deep block of the `gemm` crate.
    #[test]
    fn inference_convolutions_give_candles_values() {
        let dev = Device::Cpu;
        for (b, c_in, c_out, t, kernel, stride) in [
            (1, 6, 4, 8, 3, 1),
            (2, 96, 64, 40, 3, 1),
            (1, 256, 128, 20, 3, 1),
            (2, 64, 128, 40, 2, 2),
        ] {
            let w = Tensor::from_vec(lcg(c_out * c_in * kernel, 1), (c_out, c_in, kernel), &dev);
            let bias = Tensor::from_vec(lcg(c_out, 2), (1, c_out, 1), &dev).unwrap();
            let conv = Conv1d {
                weight: w.unwrap(),
                bias,
                kernel,
                stride,
                padding: PaddingMode::Replicate,
            };
            let x = Tensor::from_vec(lcg(b * c_in * t, 3), (b, c_in, t), &dev).unwrap();
            let padded = match kernel {
                3 => pad1(&x, PaddingMode::Replicate).unwrap(),
                _ => x.clone(),
            };
            let want = padded
                .conv1d(&conv.weight, 0, stride, 1, 1)
                .and_then(|y| y.broadcast_add(&conv.bias))
                .unwrap();
            let got = conv.forward(&x).unwrap();
            assert_eq!(got.dims(), want.dims());
            assert_eq!(values(&got), values(&want), "{c_in}→{c_out}, k {kernel}");
        }
    }
}
