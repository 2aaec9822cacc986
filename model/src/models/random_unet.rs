//! Official-size U-Net configurations and seeded random weights in the official checkpoint key
//! layout, for benchmarks and tests at the real size without shipping a checkpoint. The weights
//! are the training initialisation ([`UnetInit`]: torch's default init, the sinusoidal timestep
//! table), detached from autograd so the models load them as constants.

use std::collections::HashMap;

use candle_core::{Device, Tensor};

use super::face_unet::FaceUnetConfig;
use super::head_unet::HeadUnetConfig;
use super::unet_blocks::{Activation, PaddingMode};
use super::unet_init::UnetInit;
use crate::Result;

/// Length of the positional-encoding table the official encoder stores.
const PE_ROWS: usize = 5000;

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
        style_input: false,
        aligned_audio: false,
        posterior_classes: 0,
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

/// A face U-Net checkpoint for `cfg` (without the embedded Wav2Vec2 `audio_encoder.*`): the
/// training initialisation, as constants.
pub fn random_face_checkpoint(cfg: &FaceUnetConfig, seed: u64) -> Result<HashMap<String, Tensor>> {
    Ok(UnetInit::face(cfg, PE_ROWS, seed, &Device::Cpu)?.into_tensors())
}

/// A head U-Net checkpoint for `cfg`: the training initialisation (its output layer starts at
/// zero, as the official head's `final_layer_zero_init`), as constants.
pub fn random_head_checkpoint(cfg: &HeadUnetConfig, seed: u64) -> Result<HashMap<String, Tensor>> {
    Ok(UnetInit::head(cfg, PE_ROWS, seed, &Device::Cpu)?.into_tensors())
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::kernels::test_values::lcg;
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
            style_input: false,
            aligned_audio: false,
            posterior_classes: 0,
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
        let k = "encoder.in_embed.0.weight";
        let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        assert_eq!(v(&a[k]), v(&w.get(k, &[8, 4, 1], &Device::Cpu).unwrap()));
        assert_ne!(v(&a[k]), v(&b[k]));
    }

    #[test]
    fn normalised_and_identity_variants_load_too() {
        use crate::models::unet_blocks::NormKind;
        let mut face = official_size_face_config(&[1, 2, 4]);
        (face.in_channel, face.out_channel, face.ch, face.audio_dim) = (12, 12, 32, 16);
        face.norm = Some(NormKind::Group);
        let w = WeightMap::new(random_face_checkpoint(&face, 1).unwrap());
        FaceUnet::load(&face, &w, &Device::Cpu).unwrap();
        let mut head = official_size_head_config(&[1, 2]);
        head.ch = 8;
        head.norm = Some(NormKind::Layer);
        head.use_identity = true;
        let w = WeightMap::new(random_head_checkpoint(&head, 2).unwrap());
        HeadUnet::load(&head, &w, &Device::Cpu).unwrap();
    }

    /// The model's output `(T, C)` for batch-1 inputs, at step `t`, in style `style` of 8.
    fn frames_out(m: &FaceUnet, x: &Tensor, a: &Tensor, t: usize, style: usize) -> Vec<Vec<f32>> {
        let mut oh = vec![0f32; 8];
        oh[style] = 1.0;
        let oh = Tensor::from_vec(oh, (1, 8), x.device()).unwrap();
        let y = m.forward(x, &[t], a, &oh).unwrap();
        y.squeeze(0).unwrap().to_vec2::<f32>().unwrap()
    }

    /// Output difference between style 0 and style 5 over the frames of one random input.
    fn style_difference(style_input: bool) -> Vec<Vec<f32>> {
        let mut cfg = official_size_face_config(&[1, 2]);
        (cfg.in_channel, cfg.out_channel, cfg.ch, cfg.audio_dim) = (6, 6, 8, 16);
        cfg.style_input = style_input;
        let mut t = random_face_checkpoint(&cfg, 7).unwrap();
        if style_input {
            // Only the input embedding acts, at a scale where the activations bend (at the
            // initial scale the layers are nearly linear), as training can make it.
            let e = t.get_mut("encoder.style_embed.weight").unwrap();
            *e = (&*e * 8.0).unwrap();
            let m = t.get_mut("decoder.style_map.weight").unwrap();
            *m = m.zeros_like().unwrap();
        }
        let w = WeightMap::new(t);
        let inf = FaceUnetConfig::infer_from_weights(&w).unwrap();
        assert_eq!(inf.style_input, style_input);
        cfg.cross_check(&w).unwrap();
        let m = FaceUnet::load(&cfg, &w, &Device::Cpu).unwrap();
        let dev = Device::Cpu;
        let x = Tensor::from_vec(lcg(48, 1), (1, 8, 6), &dev).unwrap();
        let a = Tensor::from_vec(lcg(64, 2), (1, 8, 8), &dev).unwrap();
        let (p, q) = (frames_out(&m, &x, &a, 40, 0), frames_out(&m, &x, &a, 40, 5));
        p.iter()
            .zip(&q)
            .map(|(p, q)| p.iter().zip(q).map(|(p, q)| p - q).collect())
            .collect()
    }

    #[test]
    fn a_style_at_the_output_only_offsets_and_at_the_input_reshapes_the_motion() {
        // Official placement: the style is added before the affine output layer, so two styles
        // differ by the same vector on every frame.
        let d = style_difference(false);
        let spread = |d: &[Vec<f32>]| {
            (0..d[0].len())
                .map(|c| {
                    let col: Vec<f32> = d.iter().map(|r| r[c]).collect();
                    let hi = col.iter().cloned().fold(f32::MIN, f32::max);
                    let lo = col.iter().cloned().fold(f32::MAX, f32::min);
                    hi - lo
                })
                .fold(0f32, f32::max)
        };
        let scale = d.iter().flatten().map(|v| v.abs()).fold(0f32, f32::max);
        assert!(scale > 1e-4, "the style must change the output");
        assert!(spread(&d) < 1e-5 * scale.max(1.0), "spread {}", spread(&d));
        // With `style_input` the difference varies with the frame's content.
        let d = style_difference(true);
        let scale = d.iter().flatten().map(|v| v.abs()).fold(0f32, f32::max);
        assert!(
            spread(&d) > 0.05 * scale,
            "spread {} of {scale}",
            spread(&d)
        );
    }

    #[test]
    fn a_config_that_disagrees_about_the_input_style_is_refused() {
        let mut cfg = official_size_face_config(&[1, 2]);
        (cfg.in_channel, cfg.out_channel, cfg.ch, cfg.audio_dim) = (6, 6, 8, 16);
        cfg.style_input = true;
        let w = WeightMap::new(random_face_checkpoint(&cfg, 1).unwrap());
        cfg.style_input = false;
        let e = cfg.cross_check(&w).unwrap_err().to_string();
        assert!(e.contains("style_input"), "{e}");
        // A strict load refuses the tensor the configuration does not explain.
        assert!(FaceUnet::load(&cfg, &w, &Device::Cpu).is_err());
    }

    #[test]
    fn posterior_audio_reads_only_the_class_probabilities() {
        let dev = Device::Cpu;
        let mut cfg = official_size_face_config(&[1, 2]);
        (cfg.in_channel, cfg.out_channel, cfg.ch, cfg.audio_dim) = (6, 6, 8, 16);
        cfg.posterior_classes = 5;
        let mut t = random_face_checkpoint(&cfg, 2).unwrap();
        assert_eq!(t["audio_feature_map.weight"].dims(), &[8, 5]);
        let head_w = Tensor::from_vec(lcg(5 * 16, 3), (5, 16), &dev).unwrap();
        t.insert("audio_posterior.weight".into(), (&head_w * 4.0).unwrap());
        t.insert(
            "audio_posterior.bias".into(),
            Tensor::from_vec(lcg(5, 4), 5, &dev).unwrap(),
        );
        let w = WeightMap::new(t.clone());
        let inf = FaceUnetConfig::infer_from_weights(&w).unwrap();
        assert_eq!((inf.posterior_classes, inf.audio_dim), (5, 16));
        cfg.cross_check(&w).unwrap();
        let m = FaceUnet::load(&cfg, &w, &dev).unwrap();
        let h = Tensor::from_vec(lcg(7 * 16, 5), (1, 7, 16), &dev).unwrap();
        let got = m.map_audio(&h).unwrap();
        // By hand: p = softmax(h·Wᵀ + b) per frame, then the map.
        let logits = h
            .broadcast_matmul(&t["audio_posterior.weight"].t().unwrap())
            .unwrap()
            .broadcast_add(&t["audio_posterior.bias"])
            .unwrap();
        let p = candle_nn::ops::softmax(&logits, candle_core::D::Minus1).unwrap();
        let want = p
            .broadcast_matmul(&t["audio_feature_map.weight"].t().unwrap())
            .unwrap()
            .broadcast_add(&t["audio_feature_map.bias"])
            .unwrap();
        let v = |t: &Tensor| t.flatten_all().unwrap().to_vec1::<f32>().unwrap();
        let err = v(&got)
            .iter()
            .zip(v(&want))
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            err < 1e-5,
            "map_audio differs from softmax then map by {err}"
        );
        // Only the probabilities reach the model: a constant added to every logit changes
        // nothing, a change of one class's logit does.
        let shifted = |delta: Vec<f32>| {
            let mut t2 = t.clone();
            let b = Tensor::from_vec(delta, 5, &dev).unwrap();
            let nb = (&t2["audio_posterior.bias"] + b).unwrap();
            t2.insert("audio_posterior.bias".into(), nb);
            let m2 = FaceUnet::load(&cfg, &WeightMap::new(t2), &dev).unwrap();
            v(&m2.map_audio(&h).unwrap())
        };
        let base = v(&got);
        let d_const = shifted(vec![3.0; 5])
            .iter()
            .zip(&base)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        let d_one = shifted(vec![3.0, 0.0, 0.0, 0.0, 0.0])
            .iter()
            .zip(&base)
            .map(|(a, b)| (a - b).abs())
            .fold(0f32, f32::max);
        assert!(
            d_const < 1e-5,
            "a common logit shift changed the features by {d_const}"
        );
        assert!(
            d_one > 1e-3,
            "one class's logit did not change the features ({d_one})"
        );
        // Tempering, per batch item: 1/τ = 1 is map_audio; 1/τ = 0.25 is the same as a
        // posterior head with its weights and bias scaled by 0.25; 1/τ = 0 is the uniform
        // posterior.
        let h3 = Tensor::cat(&[&h, &h, &h], 0).unwrap();
        let inv_tau = Tensor::from_vec(vec![1f32, 0.25, 0.0], (3, 1, 1), &dev).unwrap();
        let tempered = m.map_audio_tempered(&h3, Some(&inv_tau)).unwrap();
        let item = |i: usize| v(&tempered.narrow(0, i, 1).unwrap());
        let max_diff = |a: &[f32], b: &[f32]| {
            a.iter()
                .zip(b)
                .map(|(x, y)| (x - y).abs())
                .fold(0f32, f32::max)
        };
        let d = max_diff(&item(0), &base);
        assert!(d < 1e-6, "1/τ = 1 differs from map_audio by {d}");
        let mut t4 = t.clone();
        for n in ["audio_posterior.weight", "audio_posterior.bias"] {
            let scaled = (&t4[n] * 0.25).unwrap();
            t4.insert(n.into(), scaled);
        }
        let m4 = FaceUnet::load(&cfg, &WeightMap::new(t4), &dev).unwrap();
        let d = max_diff(&item(1), &v(&m4.map_audio(&h).unwrap()));
        assert!(d < 1e-5, "1/τ = 0.25 differs from a scaled head by {d}");
        assert!(
            max_diff(&item(1), &base) > 1e-3,
            "tempering changed nothing"
        );
        let uniform = Tensor::full(0.2f32, (1, 7, 5), &dev).unwrap();
        let want = uniform
            .broadcast_matmul(&t["audio_feature_map.weight"].t().unwrap())
            .unwrap()
            .broadcast_add(&t["audio_feature_map.bias"])
            .unwrap();
        let d = max_diff(&item(2), &v(&want));
        assert!(
            d < 1e-5,
            "1/τ = 0 differs from the uniform posterior by {d}"
        );
        // A configuration without posteriors refuses the checkpoint, naming the option.
        cfg.posterior_classes = 0;
        let e = cfg.cross_check(&w).unwrap_err().to_string();
        assert!(e.contains("posterior_classes"), "{e}");
        assert!(FaceUnet::load(&cfg, &w, &dev).is_err());
        // ... and a face without posteriors has nothing to temper.
        let plain = WeightMap::new(random_face_checkpoint(&cfg, 2).unwrap());
        let e = FaceUnet::load(&cfg, &plain, &dev)
            .unwrap()
            .map_audio_tempered(&h, Some(&inv_tau.narrow(0, 0, 1).unwrap()))
            .unwrap_err()
            .to_string();
        assert!(e.contains("posterior_classes"), "{e}");
    }

    /// Largest difference over the first 16 frames between a 64-frame input and its first 32
    /// frames, through a two-level face model.
    fn window_length_effect(aligned_audio: bool) -> f32 {
        let mut cfg = official_size_face_config(&[1, 2, 4]);
        (cfg.in_channel, cfg.out_channel, cfg.ch, cfg.audio_dim) = (6, 6, 8, 16);
        cfg.aligned_audio = aligned_audio;
        let w = WeightMap::new(random_face_checkpoint(&cfg, 3).unwrap());
        let m = FaceUnet::load(&cfg, &w, &Device::Cpu).unwrap();
        let dev = Device::Cpu;
        let x = Tensor::from_vec(lcg(64 * 6, 5), (1, 64, 6), &dev).unwrap();
        let a = Tensor::from_vec(lcg(64 * 8, 6), (1, 64, 8), &dev).unwrap();
        let run = |n: usize| {
            let (x, a) = (x.narrow(1, 0, n).unwrap(), a.narrow(1, 0, n).unwrap());
            frames_out(&m, &x, &a, 30, 0)[..16].concat()
        };
        let (long, short) = (run(64), run(32));
        long.iter()
            .zip(&short)
            .map(|(p, q)| (p - q).abs())
            .fold(0f32, f32::max)
    }

    #[test]
    fn aligned_audio_makes_the_face_independent_of_the_window_length() {
        // Row-major (official): the lower levels read audio from T/2 and T/4 frames away, so
        // the same frames come out differently in a longer window.
        assert!(window_length_effect(false) > 1e-3);
        // Aligned: frames far from the window's end do not depend on its length.
        assert!(
            window_length_effect(true) < 1e-5,
            "{}",
            window_length_effect(true)
        );
    }
}
