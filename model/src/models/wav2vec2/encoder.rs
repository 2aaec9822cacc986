//! Feature projection, positional convolution and the transformer layers, on row-major
//! `[T, C]` frames.

use super::{Linear, Loader, Norm, Wav2Vec2Config};
use crate::kernels::act::Activation;
use crate::kernels::amx::Bf16Weights;
use crate::kernels::norm::{add_assign, add_bias_rows, layer_norm_rows, softmax_rows};
use crate::kernels::packed::PackedLinear;
use crate::kernels::{sgemm_serial, MatMut, MatRef};
use crate::{Error, Result};
use rayon::prelude::*;

/// Accumulates wall time per named stage (diagnostics; a no-op when off).
pub(crate) struct Timer {
    on: bool,
    last: std::time::Instant,
    pub stages: Vec<(&'static str, std::time::Duration)>,
}

impl Timer {
    pub fn off() -> Self {
        Self {
            on: false,
            last: std::time::Instant::now(),
            stages: Vec::new(),
        }
    }
    pub fn on() -> Self {
        Self {
            on: true,
            ..Self::off()
        }
    }
    pub fn lap(&mut self, name: &'static str) {
        if !self.on {
            return;
        }
        let now = std::time::Instant::now();
        let d = now - self.last;
        self.last = now;
        match self.stages.iter_mut().find(|(n, _)| *n == name) {
            Some(s) => s.1 += d,
            None => self.stages.push((name, d)),
        }
    }
}

/// `y[T, out] = x[T, in]·Wᵀ + b`.
fn linear(l: &PackedLinear, x: &[f32], t: usize) -> Vec<f32> {
    l.forward(x, t)
}

fn packed(l: Linear) -> PackedLinear {
    PackedLinear::new(l.w, l.b, l.inp, l.out)
}

/// `Conv1d(C, C, k, padding=k/2, groups=G)` with weight norm over dim 2, then SamePad
/// (drop the last frame for even k) and the activation.
struct PosConv {
    /// Per group `[Cg, k·Cg]` (taps outer, channels inner).
    w: Vec<Vec<f32>>,
    /// The same in bfloat16 for AMX tiles, once [`Encoder::use_bf16`] ran (then `w` is empty).
    w16: Vec<Bf16Weights>,
    b: Vec<f32>,
    k: usize,
    groups: usize,
}

impl PosConv {
    fn load(ld: &Loader, cfg: &Wav2Vec2Config) -> Result<Self> {
        let c = cfg.hidden_size;
        let g = cfg.num_conv_pos_embedding_groups;
        let k = cfg.num_conv_pos_embeddings;
        let cg = c / g;
        let p = "encoder.pos_conv_embed.conv";
        let spellings = [
            (format!("{p}.weight_g"), format!("{p}.weight_v")),
            (
                format!("{p}.parametrizations.weight.original0"),
                format!("{p}.parametrizations.weight.original1"),
            ),
        ];
        let w = if let Some((gn, vn)) = spellings.iter().find(|(gn, _)| ld.has(gn)) {
            let gv = ld.get(gn, &[1, 1, k])?;
            let v = ld.get(vn, &[c, cg, k])?;
            // weight_norm(dim=2): w[o,i,j] = g[j]·v[o,i,j] / ‖v[:,:,j]‖.
            let mut norm = vec![0f64; k];
            for (idx, x) in v.iter().enumerate() {
                norm[idx % k] += (*x as f64) * (*x as f64);
            }
            let scale: Vec<f32> = norm
                .iter()
                .zip(&gv)
                .map(|(n, g)| (*g as f64 / n.sqrt()) as f32)
                .collect();
            v.iter()
                .enumerate()
                .map(|(idx, x)| x * scale[idx % k])
                .collect::<Vec<f32>>()
        } else if ld.has(&format!("{p}.weight")) {
            ld.get(&format!("{p}.weight"), &[c, cg, k])?
        } else {
            return Err(Error::MissingTensor {
                name: format!(
                    "{} (or {} / {})",
                    ld.full_name(&format!("{p}.weight_g")),
                    ld.full_name(&format!("{p}.parametrizations.weight.original0")),
                    ld.full_name(&format!("{p}.weight"))
                ),
            });
        };
        let b = ld.get(&format!("{p}.bias"), &[c])?;
        let mut wg = Vec::with_capacity(g);
        for gi in 0..g {
            let mut m = vec![0f32; cg * k * cg];
            for o in 0..cg {
                for i in 0..cg {
                    for j in 0..k {
                        m[o * k * cg + j * cg + i] = w[(gi * cg + o) * cg * k + i * k + j];
                    }
                }
            }
            wg.push(m);
        }
        Ok(Self {
            w: wg,
            w16: Vec::new(),
            b,
            k,
            groups: g,
        })
    }

    /// Returns the positional embedding `[T, C]` of `h` (`[T, C]`), activation applied.
    fn forward(&self, h: &[f32], t: usize, c: usize, act: Activation) -> Vec<f32> {
        let cg = c / self.groups;
        let pad = self.k / 2;
        let tp = t + 2 * pad;
        // One group per task: each multiply is small (M = T, N = C/G), so threading
        // inside it does not pay, threading across groups does.
        let zero_bias = vec![0f32; if self.w16.is_empty() { 0 } else { cg }];
        let per_group: Vec<Vec<f32>> = (0..self.groups)
            .into_par_iter()
            .map(|gi| {
                // Group-major padded copy: the im2col rows are then overlapping spans.
                let mut hg = vec![0f32; tp * cg];
                for r in 0..t {
                    hg[(pad + r) * cg..(pad + r + 1) * cg]
                        .copy_from_slice(&h[r * c + gi * cg..r * c + (gi + 1) * cg]);
                }
                let mut o = vec![0f32; t * cg];
                if let Some(w16) = self.w16.get(gi) {
                    w16.forward_strided_serial(&hg, t, cg, &zero_bias, &mut o);
                } else {
                    let a = MatRef::strided(&hg, 0, t, self.k * cg, cg, 1);
                    let b = MatRef::new(&self.w[gi], cg, self.k * cg).t();
                    sgemm_serial(a, b, MatMut::new(&mut o, t, cg), false);
                }
                o
            })
            .collect();
        let mut out = vec![0f32; t * c];
        for (gi, o) in per_group.iter().enumerate() {
            for r in 0..t {
                out[r * c + gi * cg..r * c + (gi + 1) * cg]
                    .copy_from_slice(&o[r * cg..(r + 1) * cg]);
            }
        }
        add_bias_rows(&mut out, &self.b);
        act.apply(&mut out);
        out
    }
}

struct Layer {
    /// q, k, v fused into `[3C, C]`; q pre-scaled by head_dim^-½ (HF scales q after the
    /// projection; folding it into the weights is exact for power-of-two head dims).
    qkv: PackedLinear,
    out: PackedLinear,
    ln1: Norm,
    ff1: PackedLinear,
    ff2: PackedLinear,
    ln2: Norm,
}

pub(crate) struct Encoder {
    fp_ln: Norm,
    proj: PackedLinear,
    pos: PosConv,
    ln: Norm,
    layers: Vec<Layer>,
    stable: bool,
    heads: usize,
    hidden: usize,
    act: Activation,
    eps: f32,
}

/// Per-utterance encoder outputs, row-major `[frames, ·]`.
pub(crate) struct EncoderOut {
    pub frames: usize,
    pub extract_features: Vec<f32>,
    pub projected: Vec<f32>,
    pub hidden_states: Vec<Vec<f32>>,
    pub last_hidden_state: Vec<f32>,
}

impl Encoder {
    pub fn load(ld: &Loader, cfg: &Wav2Vec2Config) -> Result<Self> {
        let c = cfg.hidden_size;
        let cd = *cfg.conv_dim.last().unwrap_or(&0);
        let act = Activation::from_hf(&cfg.hidden_act)
            .ok_or_else(|| Error::Config(format!("hidden_act `{}`", cfg.hidden_act)))?;
        let hd = cfg.head_dim();
        let scale = (hd as f64).powf(-0.5) as f32;
        let mut layers = Vec::with_capacity(cfg.num_hidden_layers);
        for i in 0..cfg.num_hidden_layers {
            let p = format!("encoder.layers.{i}");
            let q = ld.linear(&format!("{p}.attention.q_proj"), c, c)?;
            let k = ld.linear(&format!("{p}.attention.k_proj"), c, c)?;
            let v = ld.linear(&format!("{p}.attention.v_proj"), c, c)?;
            let mut w = Vec::with_capacity(3 * c * c);
            w.extend(q.w.iter().map(|x| x * scale));
            w.extend_from_slice(&k.w);
            w.extend_from_slice(&v.w);
            let mut b = Vec::with_capacity(3 * c);
            b.extend(q.b.iter().map(|x| x * scale));
            b.extend_from_slice(&k.b);
            b.extend_from_slice(&v.b);
            layers.push(Layer {
                qkv: PackedLinear::new(w, b, c, 3 * c),
                out: packed(ld.linear(&format!("{p}.attention.out_proj"), c, c)?),
                ln1: ld.norm(&format!("{p}.layer_norm"), c)?,
                ff1: packed(ld.linear(
                    &format!("{p}.feed_forward.intermediate_dense"),
                    c,
                    cfg.intermediate_size,
                )?),
                ff2: packed(ld.linear(
                    &format!("{p}.feed_forward.output_dense"),
                    cfg.intermediate_size,
                    c,
                )?),
                ln2: ld.norm(&format!("{p}.final_layer_norm"), c)?,
            });
        }
        Ok(Self {
            fp_ln: ld.norm("feature_projection.layer_norm", cd)?,
            proj: packed(ld.linear("feature_projection.projection", cd, c)?),
            pos: PosConv::load(ld, cfg)?,
            ln: ld.norm("encoder.layer_norm", c)?,
            layers,
            stable: cfg.do_stable_layer_norm,
            heads: cfg.num_attention_heads,
            hidden: c,
            act,
            eps: cfg.layer_norm_eps as f32,
        })
    }

    /// Every linear to bfloat16 on AMX tiles (see [`PackedLinear::use_bf16`]).
    pub fn use_bf16(&mut self) {
        if !crate::kernels::amx::available() {
            return;
        }
        let (cg, k) = (self.hidden / self.pos.groups, self.pos.k);
        self.pos.w16 = self
            .pos
            .w
            .iter()
            .map(|w| Bf16Weights::pack(w, k * cg, cg))
            .collect();
        self.pos.w.clear();
        self.proj.use_bf16();
        for l in &mut self.layers {
            for lin in [&mut l.qkv, &mut l.out, &mut l.ff1, &mut l.ff2] {
                lin.use_bf16();
            }
        }
    }

    /// Projection + encoder on `t` CNN frames `[t, conv_dim[-1]]`.
    pub fn forward(&self, feats: &[f32], t: usize) -> EncoderOut {
        self.forward_timed(feats, t, &mut Timer::off())
    }

    pub fn forward_timed(&self, feats: &[f32], t: usize, tm: &mut Timer) -> EncoderOut {
        let c = self.hidden;
        let mut ef = feats.to_vec();
        layer_norm_rows(&mut ef, &self.fp_ln.w, &self.fp_ln.b, self.eps);
        let projected = linear(&self.proj, &ef, t);
        tm.lap("feature_projection");
        let mut h = projected.clone();
        let pos = self.pos.forward(&h, t, c, self.act);
        add_assign(&mut h, &pos);
        tm.lap("pos_conv");
        if !self.stable {
            layer_norm_rows(&mut h, &self.ln.w, &self.ln.b, self.eps);
        }
        let mut hidden_states = Vec::with_capacity(self.layers.len() + 1);
        hidden_states.push(h.clone());
        for l in &self.layers {
            if self.stable {
                let mut x = h.clone();
                layer_norm_rows(&mut x, &l.ln1.w, &l.ln1.b, self.eps);
                let a = self.attention(l, &x, t, tm);
                add_assign(&mut h, &a);
                let mut x = h.clone();
                layer_norm_rows(&mut x, &l.ln2.w, &l.ln2.b, self.eps);
                let f = self.ffn(l, &x, t);
                add_assign(&mut h, &f);
            } else {
                let a = self.attention(l, &h, t, tm);
                add_assign(&mut h, &a);
                layer_norm_rows(&mut h, &l.ln1.w, &l.ln1.b, self.eps);
                let f = self.ffn(l, &h, t);
                add_assign(&mut h, &f);
                layer_norm_rows(&mut h, &l.ln2.w, &l.ln2.b, self.eps);
            }
            tm.lap("layers.ffn+norms");
            hidden_states.push(h.clone());
        }
        if self.stable {
            layer_norm_rows(&mut h, &self.ln.w, &self.ln.b, self.eps);
        }
        EncoderOut {
            frames: t,
            extract_features: ef,
            projected,
            hidden_states,
            last_hidden_state: h,
        }
    }

    fn ffn(&self, l: &Layer, x: &[f32], t: usize) -> Vec<f32> {
        let mut y = linear(&l.ff1, x, t);
        self.act.apply(&mut y);
        linear(&l.ff2, &y, t)
    }

    /// Unmasked multi-head self-attention with output projection.
    fn attention(&self, l: &Layer, x: &[f32], t: usize, tm: &mut Timer) -> Vec<f32> {
        let c = self.hidden;
        let hd = c / self.heads;
        let qkv = linear(&l.qkv, x, t);
        tm.lap("layers.qkv");
        // Heads in parallel; each writes its own [T, head_dim] block.
        let heads: Vec<Vec<f32>> = (0..self.heads)
            .into_par_iter()
            .map(|h| {
                let q = MatRef::strided(&qkv, h * hd, t, hd, 3 * c, 1);
                let k = MatRef::strided(&qkv, c + h * hd, t, hd, 3 * c, 1);
                let v = MatRef::strided(&qkv, 2 * c + h * hd, t, hd, 3 * c, 1);
                let mut s = vec![0f32; t * t];
                sgemm_serial(q, k.t(), MatMut::new(&mut s, t, t), false);
                softmax_rows(&mut s, t);
                let mut o = vec![0f32; t * hd];
                sgemm_serial(MatRef::new(&s, t, t), v, MatMut::new(&mut o, t, hd), false);
                o
            })
            .collect();
        let mut ctx = vec![0f32; t * c];
        for (h, o) in heads.iter().enumerate() {
            for r in 0..t {
                ctx[r * c + h * hd..r * c + (h + 1) * hd].copy_from_slice(&o[r * hd..(r + 1) * hd]);
            }
        }
        tm.lap("layers.attention_core");
        let o = linear(&l.out, &ctx, t);
        tm.lap("layers.out_proj");
        o
    }
}
