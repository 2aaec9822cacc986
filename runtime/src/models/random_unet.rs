//! Seeded random weights for the 3DiFACE face and head U-Nets in the official checkpoint key
//! layout, for benchmarks and tests at the real size without shipping a checkpoint. Scales are
//! those of a freshly initialised network (1/sqrt(fan-in)), so activations stay in range.
//!
//! Covers the released configuration family: no normalisation layers, plain `out_embed`, and a
//! head without an identity embedding; other configurations are refused with a clear error.

use std::collections::HashMap;

use candle_core::{Device, Tensor};

use super::face_unet::FaceUnetConfig;
use super::head_unet::HeadUnetConfig;
use super::unet_blocks::{level_widths, Activation, PaddingMode};
use super::wav2vec2::random::Rng;
use crate::{Error, Result};

/// Length of the positional-encoding table the official encoder stores.
const PE_ROWS: usize = 5000;

struct Builder {
    rng: Rng,
    m: HashMap<String, Tensor>,
}

impl Builder {
    fn new(seed: u64) -> Self {
        Self {
            rng: Rng(seed),
            m: HashMap::new(),
        }
    }

    fn put(&mut self, name: String, shape: &[usize], std: f64) -> Result<()> {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n)
            .map(|_| (std * self.rng.normal() as f64) as f32)
            .collect();
        self.m
            .insert(name, Tensor::from_vec(v, shape, &Device::Cpu)?);
        Ok(())
    }

    /// Conv1d `[o, i, k]` + bias.
    fn conv(&mut self, p: &str, o: usize, i: usize, k: usize) -> Result<()> {
        self.put(
            format!("{p}.weight"),
            &[o, i, k],
            1.0 / ((i * k) as f64).sqrt(),
        )?;
        self.put(format!("{p}.bias"), &[o], 0.01)
    }

    /// ConvTranspose1d `[i, o, k]` + bias (the decoder's up-sampling).
    fn conv_t(&mut self, p: &str, i: usize, o: usize, k: usize) -> Result<()> {
        self.put(
            format!("{p}.weight"),
            &[i, o, k],
            1.0 / ((i * k) as f64).sqrt(),
        )?;
        self.put(format!("{p}.bias"), &[o], 0.01)
    }

    fn linear(&mut self, p: &str, o: usize, i: usize, bias: bool) -> Result<()> {
        self.put(format!("{p}.weight"), &[o, i], 1.0 / (i as f64).sqrt())?;
        if bias {
            self.put(format!("{p}.bias"), &[o], 0.01)?;
        }
        Ok(())
    }

    /// Encoder down levels and decoder up levels for widths `w`; the infusion convs are
    /// `{encoder,decoder}.infusion_layers.{i}.{infusion}` with `infusion_in(width)` inputs.
    fn levels(
        &mut self,
        w: &[usize],
        infusion: &str,
        infusion_in: impl Fn(usize) -> usize,
    ) -> Result<()> {
        for i in 0..w.len() - 1 {
            let (a, b) = (w[i], w[i + 1]);
            self.conv(&format!("encoder.mle_layers.{i}.mle_layer.0"), b, a, 2)?;
            self.conv(&format!("encoder.mle_layers.{i}.mle_layer.2"), b, b, 3)?;
            let p = format!("encoder.infusion_layers.{i}.{infusion}");
            self.conv(&p, b, infusion_in(b), 3)?;
        }
        let r: Vec<usize> = w.iter().rev().copied().collect();
        for i in 0..r.len() - 1 {
            let (a, b) = (r[i], r[i + 1]);
            self.conv_t(&format!("decoder.mle_layers.{i}.mle_layer.0"), a, b, 2)?;
            self.conv(&format!("decoder.mle_layers.{i}.mle_layer.2"), b, b, 3)?;
            let p = format!("decoder.infusion_layers.{i}.{infusion}");
            self.conv(&p, b, infusion_in(b), 3)?;
        }
        Ok(())
    }

    /// Input projection, positional table and timestep MLP (identical in both models).
    fn encoder_common(&mut self, ch: usize, c_in: usize) -> Result<()> {
        self.conv("encoder.in_embed.0", ch, c_in, 1)?;
        self.put("encoder.PPE.pe".into(), &[PE_ROWS, 1, ch], 1.0)?;
        self.linear("encoder.embed_timestep.time_embed.0", ch, ch, true)?;
        self.linear("encoder.embed_timestep.time_embed.2", ch, ch, true)
    }
}

/// The face model at the released size (5023 FLAME vertices, width 64, wav2vec2-base audio),
/// without normalisation, with the given multipliers (the released ones are not in our notes).
pub fn official_size_face_config(ch_multi: &[usize]) -> FaceUnetConfig {
    FaceUnetConfig {
        in_channel: 15069,
        out_channel: 15069,
        ch: 64,
        ch_multi: ch_multi.to_vec(),
        activation: Some(Activation::Swish),
        norm: None,
        padding_type: PaddingMode::Reflect,
        num_identity_classes: 8,
        audio_dim: 768,
    }
}

/// The head model at the released size (3 pose values + flag, width 64).
pub fn official_size_head_config(ch_multi: &[usize]) -> HeadUnetConfig {
    HeadUnetConfig {
        in_channel: 4,
        out_channel: 3,
        ch: 64,
        ch_multi: ch_multi.to_vec(),
        activation: Some(Activation::Swish),
        norm: None,
        padding_type: PaddingMode::Reflect,
        use_identity: false,
        num_identity_classes: 8,
        final_activation: None,
    }
}

fn unsupported(what: &str) -> Error {
    Error::Config(format!(
        "random weights are only made for the released configuration family: {what}"
    ))
}

/// A face U-Net checkpoint for `cfg` (without the embedded Wav2Vec2 `audio_encoder.*`).
pub fn random_face_checkpoint(cfg: &FaceUnetConfig, seed: u64) -> Result<HashMap<String, Tensor>> {
    if cfg.norm.is_some() {
        return Err(unsupported("no normalisation layers"));
    }
    let ch = cfg.ch;
    let w = level_widths(ch, &cfg.ch_multi)?;
    let mut b = Builder::new(seed);
    b.encoder_common(ch, cfg.in_channel)?;
    b.conv("encoder.in_infuse.0", ch, 2 * ch, 3)?;
    // The face model's infusion concatenates audio of the level's own width.
    b.levels(&w, "0", |c| 2 * c)?;
    b.linear("decoder.style_map", ch, cfg.num_identity_classes, false)?;
    b.linear("decoder.out_embed", cfg.out_channel, ch, true)?;
    b.linear("audio_feature_map", ch, cfg.audio_dim, true)?;
    Ok(b.m)
}

/// A head U-Net checkpoint for `cfg`.
pub fn random_head_checkpoint(cfg: &HeadUnetConfig, seed: u64) -> Result<HashMap<String, Tensor>> {
    if cfg.norm.is_some() {
        return Err(unsupported("no normalisation layers"));
    }
    if cfg.use_identity {
        return Err(unsupported("a head without identity embedding"));
    }
    if cfg.final_activation.is_some() {
        return Err(unsupported("a plain head out_embed (no final activation)"));
    }
    let ch = cfg.ch;
    let w = level_widths(ch, &cfg.ch_multi)?;
    let mut b = Builder::new(seed);
    b.encoder_common(ch, cfg.in_channel)?;
    b.conv("encoder.in_infuse.mle_layer.0", ch, 2 * ch, 3)?;
    // The head's audio stays `ch` wide at every level.
    b.levels(&w, "mle_layer.0", |c| c + ch)?;
    b.linear("decoder.out_embed", cfg.out_channel, ch, true)?;
    Ok(b.m)
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::models::face_unet::FaceUnet;
    use crate::models::head_unet::HeadUnet;
    use crate::models::unet_blocks::WeightMap;

    #[test]
    fn random_checkpoints_load_and_infer_their_own_config() {
        let face = FaceUnetConfig {
            in_channel: 12,
            out_channel: 12,
            ch: 8,
            ch_multi: vec![1, 2],
            activation: Some(Activation::Swish),
            norm: None,
            padding_type: PaddingMode::Reflect,
            num_identity_classes: 8,
            audio_dim: 16,
        };
        let w = WeightMap::new(random_face_checkpoint(&face, 3).unwrap());
        let inf = FaceUnetConfig::infer_from_weights(&w).unwrap();
        assert_eq!(
            (
                inf.in_channel,
                inf.out_channel,
                inf.ch,
                inf.ch_multi.clone()
            ),
            (12, 12, 8, vec![1, 2])
        );
        let m = FaceUnet::load(&face, &w, &Device::Cpu).unwrap();
        let x = Tensor::zeros((1, 4, 12), candle_core::DType::F32, &Device::Cpu).unwrap();
        let a = Tensor::ones((1, 4, 8), candle_core::DType::F32, &Device::Cpu).unwrap();
        let oh = Tensor::zeros((1, 8), candle_core::DType::F32, &Device::Cpu).unwrap();
        let y = m.forward(&x, &[3], &a, &oh).unwrap();
        let v = y.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert!(v.iter().all(|x| x.is_finite()) && v.iter().any(|&x| x != 0.0));

        let head = HeadUnetConfig {
            in_channel: 4,
            out_channel: 3,
            ch: 8,
            ch_multi: vec![1, 2, 4],
            activation: Some(Activation::Swish),
            norm: None,
            padding_type: PaddingMode::Reflect,
            use_identity: false,
            num_identity_classes: 8,
            final_activation: None,
        };
        let w = WeightMap::new(random_head_checkpoint(&head, 4).unwrap());
        HeadUnet::load(&head, &w, &Device::Cpu).unwrap();
        // Same seed, same weights; another seed, others.
        let a = random_head_checkpoint(&head, 4).unwrap();
        let b = random_head_checkpoint(&head, 5).unwrap();
        let k = "decoder.out_embed.weight";
        let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(v(&a[k]), v(&w.get(k, &[3, 8], &Device::Cpu).unwrap()));
        assert_ne!(v(&a[k]), v(&b[k]));
    }

    #[test]
    fn unsupported_configurations_are_refused() {
        let mut head = HeadUnetConfig {
            in_channel: 4,
            out_channel: 3,
            ch: 8,
            ch_multi: vec![1, 2],
            activation: None,
            norm: None,
            padding_type: PaddingMode::Reflect,
            use_identity: true,
            num_identity_classes: 8,
            final_activation: None,
        };
        let e = random_head_checkpoint(&head, 1).unwrap_err().to_string();
        assert!(e.contains("identity"), "{e}");
        head.use_identity = false;
        head.ch_multi = vec![2];
        assert!(random_head_checkpoint(&head, 1).is_err());
    }
}
