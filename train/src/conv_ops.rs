//! Autograd ops with hand-written backward passes for the trainable Wav2Vec2's convolutions:
//! the whole CNN feature encoder as one op (strided convs, the first layer's group norm,
//! GELU), and the grouped positional conv; also the element-wise helpers `dense_ops` shares.
//!
//! Why: built from elementary candle ops, these layers made a dozen full-size temporaries per
//! layer (gathered taps, norm statistics, GELU's derivative, zero-filled gradients of every
//! narrow and cat) forward and again backward, over 5135 × 64 positions per crop in the first
//! layer; that dominated a training step. Here each layer is one pass forward and one
//! backward, and candle's graph sees only the CNN's input and output. A conv on time-major
//! `[B, T, Cin]` is one matrix multiply over overlapping strided windows (the `k·Cin` inputs
//! of an output frame are contiguous), so there is no im2col copy. The mathematics is the
//! elementary-op graph's (`Wav2Vec2Grad` keeps that graph, and the tests compare gradients
//! with it).

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp2, Layout, Shape, Tensor};
use rayon::prelude::*;

use facecast_model::kernels::act::erf_f32;
use facecast_model::kernels::gemm::{sgemm_serial, MatMut, MatRef};
use facecast_model::kernels::packed::PackedLinear;
use facecast_model::kernels::tensor::Values;

pub(super) type CResult<T> = candle_core::Result<T>;

/// Elements per parallel work unit of the element-wise passes.
pub(super) const CHUNK: usize = 16 * 1024;

pub(super) fn op_err(msg: impl std::fmt::Display) -> candle_core::Error {
    candle_core::Error::Msg(msg.to_string())
}

pub(super) fn storage_slice<'a>(s: &'a CpuStorage, l: &Layout, what: &str) -> CResult<&'a [f32]> {
    let d = s.as_slice::<f32>()?;
    l.contiguous_offsets()
        .map(|(a, b)| &d[a..b])
        .ok_or_else(|| op_err(format!("{what}: expected a contiguous tensor")))
}

pub(super) fn values(t: &Tensor) -> CResult<Values<'_, f32>> {
    Values::of(t).map_err(op_err)
}

pub(super) fn slice<'a>(v: &'a Values<'_, f32>) -> CResult<&'a [f32]> {
    v.as_slice().map_err(op_err)
}

const FRAC_1_SQRT_2PI: f32 = 0.398_942_3;

/// `eˣ` for `x ≤ 0` (inputs below −87 give ~1e-38), branch-free so loops vectorise: Cephes'
/// `expf` (range reduction by ln 2 in two parts, degree-6 polynomial), within 2 ulp.
#[inline(always)]
pub(super) fn exp_nonpositive(x: f32) -> f32 {
    let x = x.clamp(-87.0, 0.0);
    let n = (x * std::f32::consts::LOG2_E + 0.5).floor();
    let r = x - n * 0.693_359_4 - n * -2.121_944_4e-4;
    let mut p = 1.987_569_1e-4 * r + 1.398_2e-3;
    p = p * r + 8.333_452e-3;
    p = p * r + 4.166_579_6e-2;
    p = p * r + 0.166_666_65;
    p = p * r + 0.5;
    let e = p * r * r + r + 1.0;
    // 2ⁿ from the bits of n + 127 (in [1, 127]) added to 2²³, whose low mantissa bits it
    // then is: no float-to-int conversion, which would not vectorise (`as` saturates).
    let biased = (n + 127.0 + 8_388_608.0).to_bits();
    e * f32::from_bits(biased << 23)
}

/// Exact GELU `z·Φ(z)` and its derivative `Φ(z) + z·φ(z)`, sharing the erf.
#[inline(always)]
fn gelu_and_grad(z: f32) -> (f32, f32) {
    let cdf = 0.5 * (1.0 + erf_f32(z * std::f32::consts::FRAC_1_SQRT_2));
    let pdf = FRAC_1_SQRT_2PI * exp_nonpositive(-0.5 * z * z);
    (z * cdf, cdf + z * pdf)
}

#[inline(always)]
fn gelu_body(y: &mut [f32], d: &mut [f32]) {
    for (v, dv) in y.iter_mut().zip(d.iter_mut()) {
        let (g, dg) = gelu_and_grad(*v);
        *v = g;
        *dv = dg;
    }
}

/// [`gelu_body`] compiled for the widest vectors this CPU has (the baseline build is SSE2).
fn gelu_chunk(y: &mut [f32], d: &mut [f32]) {
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(y: &mut [f32], d: &mut [f32]) {
            gelu_body(y, d)
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(y: &mut [f32], d: &mut [f32]) {
            gelu_body(y, d)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: the feature was detected on this CPU.
            return unsafe { avx512(y, d) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: the features were detected on this CPU.
            return unsafe { avx2(y, d) };
        }
    }
    gelu_body(y, d)
}

/// GELU in place, its derivative into `d`.
pub(super) fn gelu_in_place(y: &mut [f32], d: &mut [f32]) {
    y.par_chunks_mut(CHUNK)
        .zip(d.par_chunks_mut(CHUNK))
        .for_each(|(y, d)| gelu_chunk(y, d));
}

/// Sums equal-length partial results in order (deterministic whatever the thread count).
pub(super) fn sum_parts(parts: Vec<Vec<f32>>) -> Vec<f32> {
    let mut it = parts.into_iter();
    let mut acc = it.next().unwrap_or_default();
    for p in it {
        for (a, b) in acc.iter_mut().zip(&p) {
            *a += b;
        }
    }
    acc
}

/// Geometry of a strided conv without padding on time-major input.
#[derive(Clone, Copy, Debug)]
struct ConvDims {
    b: usize,
    t: usize,
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    t_out: usize,
}

impl ConvDims {
    fn new(x: &Shape, w: &Shape, stride: usize) -> CResult<Self> {
        let (b, t, cin) = x.dims3()?;
        let (cout, wcin, k) = w.dims3()?;
        if wcin != cin {
            return Err(op_err(format!(
                "conv: input has {cin} channels, the weight expects {wcin}"
            )));
        }
        if stride == 0 || k == 0 || t < k {
            return Err(op_err(format!(
                "conv: {t} frames for kernel {k}, stride {stride}"
            )));
        }
        Ok(Self {
            b,
            t,
            cin,
            cout,
            k,
            stride,
            t_out: (t - k) / stride + 1,
        })
    }

    /// Window `b`: `[T_out, k·Cin]`, row `t` starting at input frame `t·stride`.
    fn windows<'a>(&self, x: &'a [f32], b: usize) -> MatRef<'a> {
        MatRef::strided(
            x,
            b * self.t * self.cin,
            self.t_out,
            self.k * self.cin,
            self.stride * self.cin,
            1,
        )
    }
}

/// `[Cout, Cin, k]` → `[k·Cin, Cout]` (tap-major rows, matching a window's layout).
fn taps_major(w: &[f32], d: &ConvDims) -> Vec<f32> {
    let (cin, cout, k) = (d.cin, d.cout, d.k);
    let mut m = vec![0f32; k * cin * cout];
    for o in 0..cout {
        for c in 0..cin {
            for j in 0..k {
                m[(j * cin + c) * cout + o] = w[(o * cin + c) * k + j];
            }
        }
    }
    m
}

/// The inverse of [`taps_major`].
fn from_taps_major(m: &[f32], d: &ConvDims) -> Vec<f32> {
    let (cin, cout, k) = (d.cin, d.cout, d.k);
    let mut w = vec![0f32; k * cin * cout];
    for o in 0..cout {
        for c in 0..cin {
            for j in 0..k {
                w[(o * cin + c) * k + j] = m[(j * cin + c) * cout + o];
            }
        }
    }
    w
}

/// `y = x·W` per crop over the overlapping windows: `[B, T_out, Cout]`, on the packed
/// AVX-512 kernel (`w` in PyTorch layout `[Cout, Cin, k]`).
fn conv_forward(x: &[f32], w: &[f32], d: &ConvDims) -> Vec<f32> {
    let kc = d.k * d.cin;
    // Rows of the packed weight are output channels over the window's (tap, channel) order.
    let mut wt = vec![0f32; d.cout * kc];
    for o in 0..d.cout {
        for c in 0..d.cin {
            for j in 0..d.k {
                wt[o * kc + j * d.cin + c] = w[(o * d.cin + c) * d.k + j];
            }
        }
    }
    let lin = PackedLinear::new(wt, vec![0f32; d.cout], kc, d.cout);
    let rows = d.t_out * d.cout;
    let mut out = vec![0f32; d.b * rows];
    out.par_chunks_mut(rows).enumerate().for_each(|(b, ob)| {
        let xb = &x[b * d.t * d.cin..(b + 1) * d.t * d.cin];
        lin.forward_strided(xb, d.t_out, d.stride * d.cin, ob)
    });
    out
}

/// `dW = Σ_b windowsᵀ·dZ` (tap-major `[k·Cin, Cout]`), per crop in parallel, summed in
/// crop order.
fn conv_backward_weight(x: &[f32], dz: &[f32], d: &ConvDims) -> Vec<f32> {
    let rows = d.t_out * d.cout;
    let kc = d.k * d.cin;
    let parts: Vec<Vec<f32>> = (0..d.b)
        .into_par_iter()
        .map(|b| {
            let mut p = vec![0f32; kc * d.cout];
            sgemm_serial(
                d.windows(x, b).t(),
                MatRef::strided(dz, b * rows, d.t_out, d.cout, d.cout, 1),
                MatMut::new(&mut p, kc, d.cout),
                false,
            );
            p
        })
        .collect();
    sum_parts(parts)
}

/// `dX`: the window gradients `dZ·Wmᵀ` (`[T_out, k·Cin]` per crop, on the packed kernel,
/// `wm` tap-major `[k·Cin, Cout]`) added back onto the input rows each window covers, in
/// window order; input frames no window reached get zero.
fn conv_backward_input(dz: &[f32], wm: &[f32], d: &ConvDims) -> Vec<f32> {
    let kc = d.k * d.cin;
    let lin = PackedLinear::new(wm.to_vec(), vec![0f32; kc], d.cout, kc);
    let rows = d.t_out * d.cout;
    let mut dx = vec![0f32; d.b * d.t * d.cin];
    dx.par_chunks_mut(d.t * d.cin)
        .enumerate()
        .for_each(|(b, dxb)| {
            let win = lin.forward(&dz[b * rows..(b + 1) * rows], d.t_out);
            // The first `k − stride` rows of a window were covered by the windows before it;
            // the rest are new and written, not added (a first touch that reads a fresh page
            // maps the zero page and faults again on the write).
            let overlap = d.k.saturating_sub(d.stride) * d.cin;
            for (t, wr) in win.chunks_exact(kc).enumerate() {
                let o = t * d.stride * d.cin;
                let ov = if t == 0 { 0 } else { overlap };
                let dst = &mut dxb[o..o + kc];
                for (a, v) in dst[..ov].iter_mut().zip(&wr[..ov]) {
                    *a += v;
                }
                dst[ov..].copy_from_slice(&wr[ov..]);
            }
        });
    dx
}

/// `GroupNorm(C, C)` on time-major `[B, T, C]` in place (every channel of every crop
/// normalised over time, biased variance, then `·γ + β`); returns the normalised values
/// `x̂` and `1/√(var + eps)` per crop and channel, which the backward needs.
fn group_norm_forward(
    z: &mut [f32],
    d: (usize, usize, usize),
    gamma: &[f32],
    beta: &[f32],
    eps: f64,
) -> (Vec<f32>, Vec<f32>) {
    let (b, t, c) = d;
    let n = t * c;
    let mut xhat = vec![0f32; b * n];
    let mut rstd = vec![0f32; b * c];
    z.par_chunks_mut(n)
        .zip(xhat.par_chunks_mut(n))
        .zip(rstd.par_chunks_mut(c))
        .for_each(|((zb, xh), rs)| {
            // Two passes (mean, then centred squares) in f64: the sums run over thousands
            // of frames.
            let mut mean = vec![0f64; c];
            for row in zb.chunks_exact(c) {
                for (m, &v) in mean.iter_mut().zip(row) {
                    *m += v as f64;
                }
            }
            mean.iter_mut().for_each(|m| *m /= t as f64);
            let mut var = vec![0f64; c];
            for row in zb.chunks_exact(c) {
                for ((s, &v), m) in var.iter_mut().zip(row).zip(&mean) {
                    let dv = v as f64 - m;
                    *s += dv * dv;
                }
            }
            for (r, s) in rs.iter_mut().zip(&var) {
                *r = (1.0 / (s / t as f64 + eps).sqrt()) as f32;
            }
            let mean: Vec<f32> = mean.iter().map(|&m| m as f32).collect();
            for (zr, xr) in zb.chunks_exact_mut(c).zip(xh.chunks_exact_mut(c)) {
                for ch in 0..c {
                    let xn = (zr[ch] - mean[ch]) * rs[ch];
                    xr[ch] = xn;
                    zr[ch] = xn * gamma[ch] + beta[ch];
                }
            }
        });
    (xhat, rstd)
}

/// Backward of [`group_norm_forward`] from `du` (gradient at its output): `(dz, dγ, dβ)`,
/// the parameter sums added in crop order.
fn group_norm_backward(
    du: &[f32],
    xhat: &[f32],
    rstd: &[f32],
    gamma: &[f32],
    d: (usize, usize, usize),
    want_dz: bool,
) -> (Vec<f32>, Vec<f32>, Vec<f32>) {
    let (b, t, c) = d;
    let n = t * c;
    let mut dz = vec![0f32; if want_dz { b * n } else { 0 }];
    let per_crop = |bi: usize, dzb: &mut [f32]| -> (Vec<f32>, Vec<f32>) {
        let gb = &du[bi * n..(bi + 1) * n];
        let xh = &xhat[bi * n..(bi + 1) * n];
        let rs = &rstd[bi * c..(bi + 1) * c];
        let mut dgamma = vec![0f32; c];
        let mut dbeta = vec![0f32; c];
        // Σ_t dx̂ and Σ_t dx̂·x̂ per channel, with dx̂ = du·γ.
        let mut s1 = vec![0f32; c];
        let mut s2 = vec![0f32; c];
        for (gr, xr) in gb.chunks_exact(c).zip(xh.chunks_exact(c)) {
            for ch in 0..c {
                dgamma[ch] += gr[ch] * xr[ch];
                dbeta[ch] += gr[ch];
                let dxh = gr[ch] * gamma[ch];
                s1[ch] += dxh;
                s2[ch] += dxh * xr[ch];
            }
        }
        if !dzb.is_empty() {
            let inv_t = 1.0 / t as f32;
            for ((o, gr), xr) in dzb
                .chunks_exact_mut(c)
                .zip(gb.chunks_exact(c))
                .zip(xh.chunks_exact(c))
            {
                for ch in 0..c {
                    let dxh = gr[ch] * gamma[ch];
                    o[ch] = rs[ch] * (dxh - (s1[ch] + xr[ch] * s2[ch]) * inv_t);
                }
            }
        }
        (dgamma, dbeta)
    };
    let parts: Vec<(Vec<f32>, Vec<f32>)> = if want_dz {
        dz.par_chunks_mut(n)
            .enumerate()
            .map(|(bi, dzb)| per_crop(bi, dzb))
            .collect()
    } else {
        (0..b)
            .into_par_iter()
            .map(|bi| per_crop(bi, &mut []))
            .collect()
    };
    let (dgs, dbs): (Vec<_>, Vec<_>) = parts.into_iter().unzip();
    (dz, sum_parts(dgs), sum_parts(dbs))
}

/// Σ over crops and frames of `[B, T, C]`, per channel (a bias gradient).
fn channel_sums(x: &[f32], b: usize, c: usize) -> Vec<f32> {
    let n = x.len() / b.max(1);
    let parts: Vec<Vec<f32>> = x
        .par_chunks(n.max(1))
        .map(|xb| {
            let mut s = vec![0f32; c];
            for row in xb.chunks_exact(c) {
                for (a, v) in s.iter_mut().zip(row) {
                    *a += v;
                }
            }
            s
        })
        .collect();
    sum_parts(parts)
}

/// One conv layer of the feature encoder: conv (no padding), optional bias, optional
/// `GroupNorm(C, C)`, exact GELU.
pub struct ConvLayer<'a> {
    /// `[Cout, Cin, k]`.
    pub weight: &'a Tensor,
    pub stride: usize,
    /// `[Cout]`.
    pub bias: Option<&'a Tensor>,
    /// Group-norm `(γ, β)`, `[Cout]` each.
    pub norm: Option<(&'a Tensor, &'a Tensor)>,
}

/// A layer's shape and where its parameters sit in the packed parameter vector.
#[derive(Clone, Copy, Debug)]
struct LayerSpec {
    cin: usize,
    cout: usize,
    k: usize,
    stride: usize,
    weight: usize,
    bias: Option<usize>,
    /// Offsets of γ; β follows it.
    norm: Option<usize>,
}

/// What one layer's backward needs from the forward.
struct LayerCache {
    dims: ConvDims,
    /// The layer's input `[B, T, Cin]`.
    input: Vec<f32>,
    /// GELU's derivative at its input, `[B, T_out, Cout]`.
    dgelu: Vec<f32>,
    /// Group norm's `x̂` and `1/√(var + eps)` (empty without norm).
    xhat: Vec<f32>,
    rstd: Vec<f32>,
}

/// The whole feature encoder as one autograd op on `(audio [B, N], packed parameters)`, so
/// candle's backward never sees the large per-layer activations (it would allocate, zero
/// and add a gradient for every one of them).
struct FeatureEncoderOp {
    layers: Vec<LayerSpec>,
    eps: f64,
    cache: Mutex<Vec<LayerCache>>,
}

impl CustomOp2 for FeatureEncoderOp {
    fn name(&self) -> &'static str {
        "facecast-wav2vec2-feature-encoder"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        let (b, n) = l1.shape().dims2()?;
        let p = storage_slice(s2, l2, "feature encoder parameters")?;
        let mut x = storage_slice(s1, l1, "feature encoder audio")?.to_vec();
        let mut t = n;
        let mut cache = Vec::with_capacity(self.layers.len());
        for l in &self.layers {
            let w = &p[l.weight..l.weight + l.cout * l.cin * l.k];
            let d = ConvDims::new(
                &Shape::from((b, t, l.cin)),
                &Shape::from((l.cout, l.cin, l.k)),
                l.stride,
            )?;
            let mut z = conv_forward(&x, w, &d);
            if let Some(o) = l.bias {
                let bias = &p[o..o + l.cout];
                z.par_chunks_mut(l.cout * 256).for_each(|zc| {
                    for row in zc.chunks_exact_mut(l.cout) {
                        row.iter_mut().zip(bias).for_each(|(v, bv)| *v += bv);
                    }
                });
            }
            let (xhat, rstd) = match l.norm {
                Some(o) => group_norm_forward(
                    &mut z,
                    (b, d.t_out, l.cout),
                    &p[o..o + l.cout],
                    &p[o + l.cout..o + 2 * l.cout],
                    self.eps,
                ),
                None => (Vec::new(), Vec::new()),
            };
            let mut dgelu = vec![0f32; z.len()];
            gelu_in_place(&mut z, &mut dgelu);
            cache.push(LayerCache {
                dims: d,
                input: std::mem::replace(&mut x, z),
                dgelu,
                xhat,
                rstd,
            });
            t = d.t_out;
        }
        let c = self.layers.last().map_or(1, |l| l.cout);
        *self.cache.lock().map_err(op_err)? = cache;
        Ok((CpuStorage::F32(x), Shape::from((b, t, c))))
    }

    fn bwd(
        &self,
        _audio: &Tensor,
        params: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>)> {
        let pv = values(params)?;
        let p = slice(&pv)?;
        let gv = values(grad)?;
        let mut dy = slice(&gv)?.to_vec();
        drop(gv);
        let cache = self.cache.lock().map_err(op_err)?;
        if cache.len() != self.layers.len() {
            return Err(op_err(
                "feature encoder backward without its forward's activations",
            ));
        }
        let mut dp = vec![0f32; p.len()];
        for (i, (l, lc)) in self.layers.iter().zip(cache.iter()).enumerate().rev() {
            let d = &lc.dims;
            if dy.len() != lc.dgelu.len() {
                return Err(op_err("feature encoder: gradient of the wrong size"));
            }
            mul_assign(&mut dy, &lc.dgelu);
            let dz = match l.norm {
                Some(o) => {
                    let (dz, dg, db) = group_norm_backward(
                        &dy,
                        &lc.xhat,
                        &lc.rstd,
                        &p[o..o + l.cout],
                        (d.b, d.t_out, l.cout),
                        true,
                    );
                    dp[o..o + l.cout].copy_from_slice(&dg);
                    dp[o + l.cout..o + 2 * l.cout].copy_from_slice(&db);
                    dz
                }
                None => std::mem::take(&mut dy),
            };
            if let Some(o) = l.bias {
                dp[o..o + l.cout].copy_from_slice(&channel_sums(&dz, d.b, l.cout));
            }
            let dwm = conv_backward_weight(&lc.input, &dz, d);
            let wn = l.cout * l.cin * l.k;
            dp[l.weight..l.weight + wn].copy_from_slice(&from_taps_major(&dwm, d));
            if i > 0 {
                let wm = taps_major(&p[l.weight..l.weight + wn], d);
                dy = conv_backward_input(&dz, &wm, d);
            }
        }
        let dp = Tensor::from_vec(dp, params.dims(), params.device())?;
        Ok((None, Some(dp)))
    }
}

/// `a ⊙= b`.
pub(super) fn mul_assign(a: &mut [f32], b: &[f32]) {
    a.par_chunks_mut(CHUNK)
        .zip(b.par_chunks(CHUNK))
        .for_each(|(a, b)| {
            for (a, b) in a.iter_mut().zip(b) {
                *a *= b;
            }
        });
}

/// Wav2Vec2's CNN feature encoder on `[B, N]` audio as one differentiable op: `[B, T, C]`
/// (time-major), gradients for every layer's parameters (none for the audio, which must not
/// require one). `eps` is the group norm's.
pub fn feature_encoder(audio: &Tensor, layers: &[ConvLayer<'_>], eps: f64) -> CResult<Tensor> {
    if audio.track_op() {
        return Err(op_err(
            "feature encoder: the audio is input data and must not require a gradient \
             (this op differentiates the layers' parameters only)",
        ));
    }
    let mut specs = Vec::with_capacity(layers.len());
    let mut flat = Vec::new();
    let mut offset = 0;
    let mut cin = 1;
    let mut push = |t: &Tensor, flat: &mut Vec<Tensor>| -> CResult<usize> {
        let o = offset;
        offset += t.elem_count();
        flat.push(t.flatten_all()?);
        Ok(o)
    };
    for (i, l) in layers.iter().enumerate() {
        let (cout, wcin, k) = l.weight.dims3()?;
        if wcin != cin {
            return Err(op_err(format!(
                "feature encoder layer {i}: weight takes {wcin} channels, the input has {cin}"
            )));
        }
        let weight = push(l.weight, &mut flat)?;
        let check = |t: &Tensor, what: &str| -> CResult<()> {
            if t.dims() != [cout] {
                return Err(op_err(format!(
                    "feature encoder layer {i}: {what} has shape {:?}, expected [{cout}]",
                    t.dims()
                )));
            }
            Ok(())
        };
        let bias = match l.bias {
            Some(bt) => {
                check(bt, "bias")?;
                Some(push(bt, &mut flat)?)
            }
            None => None,
        };
        let norm = match l.norm {
            Some((g, b)) => {
                check(g, "norm weight")?;
                check(b, "norm bias")?;
                let o = push(g, &mut flat)?;
                push(b, &mut flat)?;
                Some(o)
            }
            None => None,
        };
        specs.push(LayerSpec {
            cin,
            cout,
            k,
            stride: l.stride,
            weight,
            bias,
            norm,
        });
        cin = cout;
    }
    let params = Tensor::cat(&flat, 0)?;
    let op = FeatureEncoderOp {
        layers: specs,
        eps,
        cache: Mutex::new(Vec::new()),
    };
    audio.contiguous()?.apply_op2(&params, op)
}

/// Geometry of the grouped, same-padded positional conv.
#[derive(Clone, Copy, Debug)]
struct PosDims {
    b: usize,
    t: usize,
    c: usize,
    groups: usize,
    cg: usize,
    k: usize,
    pad: usize,
}

impl PosDims {
    fn new(x: &Shape, w: &Shape, groups: usize) -> CResult<Self> {
        let (b, t, c) = x.dims3()?;
        let (wc, cg, k) = w.dims3()?;
        if groups == 0 || wc != c || cg * groups != c {
            return Err(op_err(format!(
                "grouped conv: {c} channels in {groups} groups, weight [{wc}, {cg}, {k}]"
            )));
        }
        Ok(Self {
            b,
            t,
            c,
            groups,
            cg,
            k,
            pad: k / 2,
        })
    }

    /// Output frames `[t0, t1)` that tap `j` reaches inside the input (reading frame
    /// `t + j − pad`; the rest reads the zero padding).
    fn rows(&self, j: usize) -> (usize, usize) {
        let t0 = self.pad.saturating_sub(j);
        let t1 = (self.t + self.pad).saturating_sub(j).min(self.t);
        (t0, t1.max(t0))
    }

    /// Tap `j` of group `g` as `[Cg_in, Cg_out]`, read in place from `[C, Cg, k]`.
    fn tap<'a>(&self, w: &'a [f32], g: usize, j: usize) -> MatRef<'a> {
        MatRef::strided(
            w,
            g * self.cg * self.cg * self.k + j,
            self.cg,
            self.cg,
            self.k,
            self.cg * self.k,
        )
    }

    /// Frames `[t0, t1)` of group `g`'s channels in crop `b` of a `[B, T, C]` buffer.
    fn block<'a>(&self, x: &'a [f32], b: usize, g: usize, t0: usize, t1: usize) -> MatRef<'a> {
        MatRef::strided(
            x,
            (b * self.t + t0) * self.c + g * self.cg,
            t1 - t0,
            self.cg,
            self.c,
            1,
        )
    }
}

/// Wav2Vec2's positional conv without its bias: grouped conv1d with `padding = k/2` on
/// time-major `[B, T, C]` (weight `[C, C/groups, k]`), keeping the first `T` frames (SamePad).
struct GroupedSameConv {
    groups: usize,
}

impl CustomOp2 for GroupedSameConv {
    fn name(&self) -> &'static str {
        "facecast-grouped-same-conv"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        let d = PosDims::new(l1.shape(), l2.shape(), self.groups)?;
        let x = storage_slice(s1, l1, "positional conv input")?;
        let w = storage_slice(s2, l2, "positional conv weight")?;
        let n = d.t * d.c;
        let mut out = vec![0f32; d.b * n];
        out.par_chunks_mut(n).enumerate().for_each(|(b, ob)| {
            for g in 0..d.groups {
                for j in 0..d.k {
                    let (t0, t1) = d.rows(j);
                    if t0 == t1 {
                        continue;
                    }
                    // Output frames t0..t1 read input frames t0+j−pad..t1+j−pad.
                    let src = d.block(x, b, g, t0 + j - d.pad, t1 + j - d.pad);
                    sgemm_serial(
                        src,
                        d.tap(w, g, j),
                        MatMut::strided(ob, t0 * d.c + g * d.cg, t1 - t0, d.cg, d.c),
                        true,
                    );
                }
            }
        });
        Ok((CpuStorage::F32(out), Shape::from((d.b, d.t, d.c))))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>)> {
        let d = PosDims::new(x.shape(), w.shape(), self.groups)?;
        let gv = values(grad)?;
        let g = slice(&gv)?;
        let xv = values(x)?;
        let xs = slice(&xv)?;
        let wv = values(w)?;
        let ws = slice(&wv)?;
        let n = d.t * d.c;
        let wn = d.c * d.cg * d.k;
        // dW per crop, in the weight's own layout, summed in crop order.
        let parts: Vec<Vec<f32>> = (0..d.b)
            .into_par_iter()
            .map(|b| {
                let mut p = vec![0f32; wn];
                // [Cg_in, Cg_out] tap gradients, scattered into [C, Cg, k] below.
                let mut tapg = vec![0f32; d.cg * d.cg];
                for gi in 0..d.groups {
                    for j in 0..d.k {
                        let (t0, t1) = d.rows(j);
                        if t0 == t1 {
                            continue;
                        }
                        let src = d.block(xs, b, gi, t0 + j - d.pad, t1 + j - d.pad);
                        sgemm_serial(
                            src.t(),
                            d.block(g, b, gi, t0, t1),
                            MatMut::new(&mut tapg, d.cg, d.cg),
                            false,
                        );
                        for ci in 0..d.cg {
                            for co in 0..d.cg {
                                p[((gi * d.cg + co) * d.cg + ci) * d.k + j] = tapg[ci * d.cg + co];
                            }
                        }
                    }
                }
                p
            })
            .collect();
        let dw = Tensor::from_vec(sum_parts(parts), (d.c, d.cg, d.k), w.device())?;
        let dx = if x.track_op() {
            let mut dx = vec![0f32; d.b * n];
            dx.par_chunks_mut(n).enumerate().for_each(|(b, dxb)| {
                for gi in 0..d.groups {
                    for j in 0..d.k {
                        let (t0, t1) = d.rows(j);
                        if t0 == t1 {
                            continue;
                        }
                        let s0 = t0 + j - d.pad;
                        sgemm_serial(
                            d.block(g, b, gi, t0, t1),
                            d.tap(ws, gi, j).t(),
                            MatMut::strided(dxb, s0 * d.c + gi * d.cg, t1 - t0, d.cg, d.c),
                            true,
                        );
                    }
                }
            });
            Some(Tensor::from_vec(dx, (d.b, d.t, d.c), x.device())?)
        } else {
            None
        };
        Ok((dx, Some(dw)))
    }
}

/// Grouped conv1d with `padding = k/2` on time-major `[B, T, C]` (weight `[C, C/groups, k]`),
/// first `T` output frames: Wav2Vec2's positional conv before its bias.
pub fn grouped_same_conv(x: &Tensor, w: &Tensor, groups: usize) -> CResult<Tensor> {
    x.contiguous()?
        .apply_op2(&w.contiguous()?, GroupedSameConv { groups })
}
