//! The convolutional feature encoder (`feature_extractor.conv_layers.*`), time-major.
//!
//! A strided conv on time-major `[T, C]` data is one matrix multiply without im2col:
//! output row t reads the contiguous input span `[t·s·C, (t·s + k)·C)`, so the lhs is a
//! view with row stride `s·C` (overlapping when k > s). The weight is permuted once to
//! `[out, k, in]` to match and held as a [`PackedLinear`].

use super::encoder::Timer;
use super::{Loader, Norm, Wav2Vec2Config};
use crate::kernels::act::Activation;
use crate::kernels::norm::{channel_mean_rstd, layer_norm_rows, normalize_columns};
use crate::kernels::packed::PackedLinear;
use crate::{Error, Result};

pub(crate) enum ConvNorm {
    None,
    /// `GroupNorm(C, C)`: per channel over time (first layer of group-norm models).
    Group(Norm),
    /// LayerNorm over channels per frame.
    Layer(Norm),
}

pub(crate) struct ConvLayer {
    /// Weight `[out, k·in]` (taps outer, channels inner) and bias (zeros without one).
    lin: PackedLinear,
    pub norm: ConvNorm,
    pub cin: usize,
    pub cout: usize,
    pub k: usize,
    pub s: usize,
}

pub(crate) struct FeatureEncoder {
    pub layers: Vec<ConvLayer>,
    pub act: Activation,
    pub eps: f32,
}

impl ConvLayer {
    pub fn use_bf16(&mut self) -> bool {
        self.lin.use_bf16()
    }

    /// Time-major conv, no padding: `x` is `[t_in, cin]`, returns `[t_out, cout]`.
    pub fn conv(&self, x: &[f32]) -> Vec<f32> {
        let t_in = x.len() / self.cin;
        if t_in < self.k {
            return Vec::new();
        }
        let t_out = (t_in - self.k) / self.s + 1;
        let mut out = vec![0f32; t_out * self.cout];
        self.lin
            .forward_strided(x, t_out, self.s * self.cin, &mut out);
        out
    }
}

impl FeatureEncoder {
    pub fn load(ld: &Loader, cfg: &Wav2Vec2Config) -> Result<Self> {
        let norm_kind = cfg.norm()?;
        let act = Activation::from_hf(&cfg.feat_extract_activation).ok_or_else(|| {
            Error::Config(format!(
                "feat_extract_activation `{}`",
                cfg.feat_extract_activation
            ))
        })?;
        let mut layers = Vec::new();
        let mut cin = 1;
        for (i, ((&cout, &k), &s)) in cfg
            .conv_dim
            .iter()
            .zip(&cfg.conv_kernel)
            .zip(&cfg.conv_stride)
            .enumerate()
        {
            let p = format!("feature_extractor.conv_layers.{i}");
            let w = ld.get(&format!("{p}.conv.weight"), &[cout, cin, k])?;
            // [out, in, k] -> [out, k, in]
            let mut wp = vec![0f32; w.len()];
            for o in 0..cout {
                for c in 0..cin {
                    for j in 0..k {
                        wp[o * k * cin + j * cin + c] = w[o * cin * k + c * k + j];
                    }
                }
            }
            let bias = if cfg.conv_bias {
                Some(ld.get(&format!("{p}.conv.bias"), &[cout])?)
            } else {
                None
            };
            let norm = match norm_kind {
                super::FeatExtractNorm::Group if i == 0 => {
                    ConvNorm::Group(ld.norm(&format!("{p}.layer_norm"), cout)?)
                }
                super::FeatExtractNorm::Group => ConvNorm::None,
                super::FeatExtractNorm::Layer => {
                    ConvNorm::Layer(ld.norm(&format!("{p}.layer_norm"), cout)?)
                }
            };
            let bias = bias.unwrap_or_else(|| vec![0.0; cout]);
            layers.push(ConvLayer {
                lin: PackedLinear::new(wp, bias, k * cin, cout),
                norm,
                cin,
                cout,
                k,
                s,
            });
            cin = cout;
        }
        // torch's GroupNorm/LayerNorm default eps; HF does not pass layer_norm_eps here.
        Ok(Self {
            layers,
            act,
            eps: 1e-5,
        })
    }

    /// First conv (with bias), before its norm: `[T0, conv_dim[0]]`.
    pub fn conv0_raw(&self, audio: &[f32]) -> Vec<f32> {
        self.layers[0].conv(audio)
    }

    /// The rest of the CNN from the raw first-conv output. For group-norm models the
    /// per-channel statistics are `gn_stats` (`(mean, rstd)`, e.g. running ones from a
    /// stream) or, with `None`, those of `c0` itself (the offline definition).
    pub fn finish(&self, x: Vec<f32>, gn_stats: Option<(&[f32], &[f32])>) -> Vec<f32> {
        self.finish_timed(x, gn_stats, &mut Timer::off())
    }

    pub fn finish_timed(
        &self,
        mut x: Vec<f32>,
        gn_stats: Option<(&[f32], &[f32])>,
        tm: &mut Timer,
    ) -> Vec<f32> {
        for (i, l) in self.layers.iter().enumerate() {
            if i > 0 {
                x = l.conv(&x);
                tm.lap("cnn.conv1..");
            }
            match &l.norm {
                ConvNorm::None => {}
                ConvNorm::Layer(n) => layer_norm_rows(&mut x, &n.w, &n.b, self.eps),
                ConvNorm::Group(n) => {
                    let own;
                    let (m, r) = match gn_stats {
                        Some(s) => s,
                        None => {
                            own = channel_mean_rstd(&x, l.cout, self.eps as f64);
                            (&own.0[..], &own.1[..])
                        }
                    };
                    normalize_columns(&mut x, m, r, &n.w, &n.b);
                }
            }
            tm.lap(if i == 0 { "cnn.norm0" } else { "cnn.norm" });
            self.act.apply(&mut x);
            tm.lap(if i == 0 { "cnn.act0" } else { "cnn.act1.." });
        }
        x
    }
}
