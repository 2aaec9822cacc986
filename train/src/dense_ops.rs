//! Autograd ops with hand-written backward passes for the trainable Wav2Vec2's transformer:
//! a linear layer (optionally fused with exact GELU), LayerNorm over the last dim, and the
//! multi-head attention core `softmax(q·kᵀ)·v`.
//!
//! Why: from elementary candle ops a LayerNorm is 8 ops forward and about 20 backward, and
//! a linear's bias gradient is a reduction over the batch and time dims (candle's slow
//! path); every op allocates, and candle zero-fills and adds each gradient it receives. Here
//! each is one op: three matrix multiplies (the two with the weight on the packed AVX-512
//! kernel) and one pass for a linear, two passes for a norm; the attention core keeps its
//! weights for the backward and never leaves the `[B, T, C]` layout (no head transposes).
//! Same mathematics as the elementary graph, which `Wav2Vec2Grad` keeps as the reference the
//! tests compare gradients with.

use std::sync::Mutex;

use candle_core::{CpuStorage, CustomOp3, Layout, Shape, Tensor};
use rayon::prelude::*;

use super::conv_ops::{
    exp_nonpositive, gelu_in_place, mul_assign, op_err, slice, storage_slice, values, CResult,
};
use facecast_model::kernels::gemm::{sgemm, sgemm_serial, MatMut, MatRef};
use facecast_model::kernels::packed::PackedLinear;

/// `(rows, last dim)` of a tensor's shape viewed as `[rows, last]`.
fn rows_cols(s: &Shape) -> CResult<(usize, usize)> {
    let d = s.dims();
    match d.last() {
        Some(&c) if c > 0 => Ok((s.elem_count() / c, c)),
        _ => Err(op_err(format!("expected a non-empty last dim, got {d:?}"))),
    }
}

/// Σ over rows of `[n, c]`, per column, in row order.
fn column_sums(x: &[f32], c: usize) -> Vec<f32> {
    let mut s = vec![0f32; c];
    for row in x.chunks_exact(c) {
        for (a, v) in s.iter_mut().zip(row) {
            *a += v;
        }
    }
    s
}

/// `y = x·Wᵀ + b` on `[.., in]` with `W` `[out, in]`, then exact GELU when `gelu`.
struct Linear {
    gelu: bool,
    /// GELU's derivative at every output, kept from the forward pass for the backward.
    dgelu: Mutex<Vec<f32>>,
}

impl CustomOp3 for Linear {
    fn name(&self) -> &'static str {
        "facecast-linear"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        let (n, inp) = rows_cols(l1.shape())?;
        let (out, winp) = l2.shape().dims2()?;
        if winp != inp || l3.shape().elem_count() != out {
            return Err(op_err(format!(
                "linear: input {:?}, weight {:?}, bias {:?}",
                l1.shape(),
                l2.shape(),
                l3.shape()
            )));
        }
        let x = storage_slice(s1, l1, "linear input")?;
        let w = storage_slice(s2, l2, "linear weight")?;
        let b = storage_slice(s3, l3, "linear bias")?;
        let mut y = PackedLinear::new(w.to_vec(), b.to_vec(), inp, out).forward(x, n);
        if self.gelu {
            let mut dg = vec![0f32; y.len()];
            gelu_in_place(&mut y, &mut dg);
            *self.dgelu.lock().map_err(op_err)? = dg;
        }
        let mut dims = l1.shape().dims().to_vec();
        if let Some(last) = dims.last_mut() {
            *last = out;
        }
        Ok((CpuStorage::F32(y), Shape::from(dims)))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, inp) = rows_cols(x.shape())?;
        let (out, _) = w.dims2()?;
        let gv = values(grad)?;
        let mut dz = slice(&gv)?.to_vec();
        drop(gv);
        if self.gelu {
            let dg = self.dgelu.lock().map_err(op_err)?;
            if dg.len() != dz.len() {
                return Err(op_err(
                    "linear backward without its forward's GELU derivative",
                ));
            }
            mul_assign(&mut dz, &dg);
        }
        let xv = values(x)?;
        let xs = slice(&xv)?;
        let wv = values(w)?;
        let ws = slice(&wv)?;
        let dev = x.device();
        let dx = if x.track_op() {
            // dX = dZ·W: a linear whose weight is Wᵀ.
            let mut wt = vec![0f32; inp * out];
            for (o, row) in ws.chunks_exact(inp).enumerate() {
                for (i, &v) in row.iter().enumerate() {
                    wt[i * out + o] = v;
                }
            }
            let dx = PackedLinear::new(wt, vec![0f32; inp], out, inp).forward(&dz, n);
            Some(Tensor::from_vec(dx, x.shape(), dev)?)
        } else {
            None
        };
        let mut dw = vec![0f32; out * inp];
        sgemm(
            MatRef::new(&dz, n, out).t(),
            MatRef::new(xs, n, inp),
            MatMut::new(&mut dw, out, inp),
            false,
        );
        let db = column_sums(&dz, out);
        Ok((
            dx,
            Some(Tensor::from_vec(dw, (out, inp), dev)?),
            Some(Tensor::from_vec(db, b.shape(), dev)?),
        ))
    }
}

/// `x·Wᵀ + b` over the last dim of `x` (`W`: `[out, in]`), then exact GELU when `gelu`.
pub fn linear(x: &Tensor, w: &Tensor, b: &Tensor, gelu: bool) -> CResult<Tensor> {
    let op = Linear {
        gelu,
        dgelu: Mutex::new(Vec::new()),
    };
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, op)
}

/// Values the norm's backward needs from its forward.
#[derive(Default)]
struct NormCache {
    /// `(x − mean)·rstd` per row.
    xhat: Vec<f32>,
    /// `1/√(var + eps)` per row.
    rstd: Vec<f32>,
}

/// LayerNorm over the last dim (biased variance), `·w + b`.
struct LayerNorm {
    eps: f64,
    cache: Mutex<NormCache>,
}

impl CustomOp3 for LayerNorm {
    fn name(&self) -> &'static str {
        "facecast-layer-norm"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        let (_, c) = rows_cols(l1.shape())?;
        let x = storage_slice(s1, l1, "layer norm input")?;
        let w = storage_slice(s2, l2, "layer norm weight")?;
        let b = storage_slice(s3, l3, "layer norm bias")?;
        if w.len() != c || b.len() != c {
            return Err(op_err(format!(
                "layer norm over {c} values with weight {} and bias {}",
                w.len(),
                b.len()
            )));
        }
        let mut xhat = vec![0f32; x.len()];
        let mut y = vec![0f32; x.len()];
        let mut rstd = Vec::with_capacity(x.len() / c);
        for ((xr, hr), yr) in x
            .chunks_exact(c)
            .zip(xhat.chunks_exact_mut(c))
            .zip(y.chunks_exact_mut(c))
        {
            let mean = xr.iter().map(|&v| v as f64).sum::<f64>() / c as f64;
            let var = xr.iter().map(|&v| (v as f64 - mean).powi(2)).sum::<f64>() / c as f64;
            let r = (1.0 / (var + self.eps).sqrt()) as f32;
            let mean = mean as f32;
            for i in 0..c {
                let h = (xr[i] - mean) * r;
                hr[i] = h;
                yr[i] = h * w[i] + b[i];
            }
            rstd.push(r);
        }
        *self.cache.lock().map_err(op_err)? = NormCache { xhat, rstd };
        Ok((CpuStorage::F32(y), l1.shape().clone()))
    }

    fn bwd(
        &self,
        x: &Tensor,
        w: &Tensor,
        b: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let (n, c) = rows_cols(x.shape())?;
        let gv = values(grad)?;
        let g = slice(&gv)?;
        let wv = values(w)?;
        let ws = slice(&wv)?;
        let cache = self.cache.lock().map_err(op_err)?;
        if cache.xhat.len() != n * c || cache.rstd.len() != n || g.len() != n * c {
            return Err(op_err(
                "layer norm backward without its forward's statistics",
            ));
        }
        let want_dx = x.track_op();
        let mut dx = vec![0f32; if want_dx { n * c } else { 0 }];
        let mut dw = vec![0f32; c];
        let mut db = vec![0f32; c];
        let mut dxh = vec![0f32; c];
        for (r, (gr, hr)) in g
            .chunks_exact(c)
            .zip(cache.xhat.chunks_exact(c))
            .enumerate()
        {
            let mut s1 = 0f32;
            let mut s2 = 0f32;
            for i in 0..c {
                dw[i] += gr[i] * hr[i];
                db[i] += gr[i];
                dxh[i] = gr[i] * ws[i];
                s1 += dxh[i];
                s2 += dxh[i] * hr[i];
            }
            if want_dx {
                let rs = cache.rstd[r];
                let (m1, m2) = (s1 / c as f32, s2 / c as f32);
                for (i, o) in dx[r * c..(r + 1) * c].iter_mut().enumerate() {
                    *o = rs * (dxh[i] - m1 - hr[i] * m2);
                }
            }
        }
        drop(cache);
        let dev = x.device();
        let dx = if want_dx {
            Some(Tensor::from_vec(dx, x.shape(), dev)?)
        } else {
            None
        };
        Ok((
            dx,
            Some(Tensor::from_vec(dw, w.shape(), dev)?),
            Some(Tensor::from_vec(db, b.shape(), dev)?),
        ))
    }
}

/// LayerNorm over the last dim of `x` (biased variance, `eps` inside the root), `·w + b`.
pub fn layer_norm(x: &Tensor, w: &Tensor, b: &Tensor, eps: f64) -> CResult<Tensor> {
    let op = LayerNorm {
        eps,
        cache: Mutex::new(NormCache::default()),
    };
    x.contiguous()?
        .apply_op3(&w.contiguous()?, &b.contiguous()?, op)
}

/// `softmax(q·kᵀ)·v` per head on time-major `[B, T, C]` inputs (head `h` is channels
/// `h·C/H .. (h+1)·C/H`; q already scaled), giving `[B, T, C]` with the heads side by side.
struct AttentionCore {
    heads: usize,
    /// The attention weights `[B, H, T, T]` from the forward pass, for the backward.
    probs: Mutex<Vec<f32>>,
}

/// Geometry of [`AttentionCore`]'s inputs.
#[derive(Clone, Copy)]
struct AttnDims {
    b: usize,
    t: usize,
    c: usize,
    heads: usize,
    hd: usize,
}

impl AttnDims {
    fn new(q: &Shape, k: &Shape, v: &Shape, heads: usize) -> CResult<Self> {
        let (b, t, c) = q.dims3()?;
        if k.dims() != q.dims() || v.dims() != q.dims() || heads == 0 || c % heads != 0 {
            return Err(op_err(format!(
                "attention: q {q:?}, k {k:?}, v {v:?}, {heads} heads"
            )));
        }
        Ok(Self {
            b,
            t,
            c,
            heads,
            hd: c / heads,
        })
    }

    /// Head `h` of crop `b`'s `[T, C]` block (`x` holds one crop) as `[T, C/H]`.
    fn head<'a>(&self, x: &'a [f32], h: usize) -> MatRef<'a> {
        MatRef::strided(x, h * self.hd, self.t, self.hd, self.c, 1)
    }

    fn head_mut<'a>(&self, x: &'a mut [f32], h: usize) -> MatMut<'a> {
        MatMut::strided(x, h * self.hd, self.t, self.hd, self.c)
    }
}

/// Row-wise softmax of `[rows, w]` in place.
fn softmax_rows(s: &mut [f32], w: usize) {
    for row in s.chunks_exact_mut(w) {
        let m = row.iter().copied().fold(f32::NEG_INFINITY, f32::max);
        let mut sum = 0f32;
        for v in row.iter_mut() {
            *v = exp_nonpositive(*v - m);
            sum += *v;
        }
        let inv = 1.0 / sum;
        row.iter_mut().for_each(|v| *v *= inv);
    }
}

impl CustomOp3 for AttentionCore {
    fn name(&self) -> &'static str {
        "facecast-attention-core"
    }

    fn cpu_fwd(
        &self,
        s1: &CpuStorage,
        l1: &Layout,
        s2: &CpuStorage,
        l2: &Layout,
        s3: &CpuStorage,
        l3: &Layout,
    ) -> CResult<(CpuStorage, Shape)> {
        let d = AttnDims::new(l1.shape(), l2.shape(), l3.shape(), self.heads)?;
        let q = storage_slice(s1, l1, "attention q")?;
        let k = storage_slice(s2, l2, "attention k")?;
        let v = storage_slice(s3, l3, "attention v")?;
        let (n, tt) = (d.t * d.c, d.t * d.t);
        let mut out = vec![0f32; d.b * n];
        let mut probs = vec![0f32; d.b * d.heads * tt];
        out.par_chunks_mut(n)
            .zip(probs.par_chunks_mut(d.heads * tt))
            .enumerate()
            .for_each(|(b, (ob, pb))| {
                let (qb, kb, vb) = (&q[b * n..][..n], &k[b * n..][..n], &v[b * n..][..n]);
                for (h, a) in pb.chunks_exact_mut(tt).enumerate() {
                    sgemm_serial(
                        d.head(qb, h),
                        d.head(kb, h).t(),
                        MatMut::new(a, d.t, d.t),
                        false,
                    );
                    softmax_rows(a, d.t);
                    sgemm_serial(
                        MatRef::new(a, d.t, d.t),
                        d.head(vb, h),
                        d.head_mut(ob, h),
                        false,
                    );
                }
            });
        *self.probs.lock().map_err(op_err)? = probs;
        Ok((CpuStorage::F32(out), l1.shape().clone()))
    }

    fn bwd(
        &self,
        q: &Tensor,
        k: &Tensor,
        v: &Tensor,
        _res: &Tensor,
        grad: &Tensor,
    ) -> CResult<(Option<Tensor>, Option<Tensor>, Option<Tensor>)> {
        let d = AttnDims::new(q.shape(), k.shape(), v.shape(), self.heads)?;
        let (n, tt) = (d.t * d.c, d.t * d.t);
        let gv = values(grad)?;
        let g = slice(&gv)?;
        let (qv, kv, vv) = (values(q)?, values(k)?, values(v)?);
        let (qs, ks, vs) = (slice(&qv)?, slice(&kv)?, slice(&vv)?);
        let probs = self.probs.lock().map_err(op_err)?;
        if probs.len() != d.b * d.heads * tt || g.len() != d.b * n {
            return Err(op_err("attention backward without its forward's weights"));
        }
        let mut dq = vec![0f32; d.b * n];
        let mut dk = vec![0f32; d.b * n];
        let mut dv = vec![0f32; d.b * n];
        dq.par_chunks_mut(n)
            .zip(dk.par_chunks_mut(n))
            .zip(dv.par_chunks_mut(n))
            .enumerate()
            .for_each(|(b, ((dqb, dkb), dvb))| {
                let (qb, kb, vb) = (&qs[b * n..][..n], &ks[b * n..][..n], &vs[b * n..][..n]);
                let gb = &g[b * n..][..n];
                let mut ds = vec![0f32; tt];
                for h in 0..d.heads {
                    let a = &probs[(b * d.heads + h) * tt..][..tt];
                    // dV = Aᵀ·dC, dA = dC·Vᵀ.
                    sgemm_serial(
                        MatRef::new(a, d.t, d.t).t(),
                        d.head(gb, h),
                        d.head_mut(dvb, h),
                        false,
                    );
                    sgemm_serial(
                        d.head(gb, h),
                        d.head(vb, h).t(),
                        MatMut::new(&mut ds, d.t, d.t),
                        false,
                    );
                    // Softmax backward: dS = A ⊙ (dA − Σ_j dA·A).
                    for (dr, ar) in ds.chunks_exact_mut(d.t).zip(a.chunks_exact(d.t)) {
                        let dot: f32 = dr.iter().zip(ar).map(|(x, y)| x * y).sum();
                        for (x, y) in dr.iter_mut().zip(ar) {
                            *x = y * (*x - dot);
                        }
                    }
                    // dQ = dS·K, dK = dSᵀ·Q.
                    sgemm_serial(
                        MatRef::new(&ds, d.t, d.t),
                        d.head(kb, h),
                        d.head_mut(dqb, h),
                        false,
                    );
                    sgemm_serial(
                        MatRef::new(&ds, d.t, d.t).t(),
                        d.head(qb, h),
                        d.head_mut(dkb, h),
                        false,
                    );
                }
            });
        drop(probs);
        let dev = q.device();
        let shape = q.shape();
        Ok((
            Some(Tensor::from_vec(dq, shape, dev)?),
            Some(Tensor::from_vec(dk, shape, dev)?),
            Some(Tensor::from_vec(dv, shape, dev)?),
        ))
    }
}

/// `softmax(q·kᵀ)·v` with `heads` heads on time-major `[B, T, C]` (q already scaled by
/// `1/√(C/H)`); heads side by side in the output `[B, T, C]`, as before the output
/// projection.
pub fn attention_core(q: &Tensor, k: &Tensor, v: &Tensor, heads: usize) -> CResult<Tensor> {
    let op = AttentionCore {
        heads,
        probs: Mutex::new(Vec::new()),
    };
    q.contiguous()?
        .apply_op3(&k.contiguous()?, &v.contiguous()?, op)
}
