//! Official-size U-Net configurations and seeded random weights in the official checkpoint key
//! layout, for benchmarks and tests at the real size without shipping a checkpoint. The weights
//! are the training initialisation ([`ParamSet`]: torch's default init, the sinusoidal timestep
//! table), detached from autograd so the models load them as constants.

use std::collections::HashMap;

use candle_core::{Device, Tensor};

use super::face_unet::FaceUnetConfig;
use super::head_unet::HeadUnetConfig;
use super::unet_blocks::{Activation, PaddingMode};
use crate::train::checkpoint::ParamSet;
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
    ParamSet::init_face(cfg, PE_ROWS, seed, &Device::Cpu)?.snapshot()
}

/// A head U-Net checkpoint for `cfg`: the training initialisation (its output layer starts at
/// zero, as the official head's `final_layer_zero_init`), as constants.
pub fn random_head_checkpoint(cfg: &HeadUnetConfig, seed: u64) -> Result<HashMap<String, Tensor>> {
    ParamSet::init_head(cfg, PE_ROWS, seed, &Device::Cpu)?.snapshot()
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
}
