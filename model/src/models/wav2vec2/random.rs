//! Seeded random weights in the Hugging Face key layout, for tests and benchmarks at real
//! size without shipping a checkpoint. Scales follow HF's init (Linear std 0.02, Kaiming
//! convs, unit norms) with small perturbations so swapped tensors would show.

use std::collections::HashMap;

use candle_core::{Device, Tensor};

use super::Wav2Vec2Config;
use crate::Result;

/// splitmix64 + Box–Muller: deterministic across platforms, no extra dependency.
struct Rng(u64);

impl Rng {
    fn next_u64(&mut self) -> u64 {
        self.0 = self.0.wrapping_add(0x9E37_79B9_7F4A_7C15);
        let mut z = self.0;
        z = (z ^ (z >> 30)).wrapping_mul(0xBF58_476D_1CE4_E5B9);
        z = (z ^ (z >> 27)).wrapping_mul(0x94D0_49BB_1331_11EB);
        z ^ (z >> 31)
    }
    fn uniform(&mut self) -> f64 {
        ((self.next_u64() >> 11) as f64 + 0.5) / (1u64 << 53) as f64
    }
    fn normal(&mut self) -> f32 {
        let (u, v) = (self.uniform(), self.uniform());
        ((-2.0 * u.ln()).sqrt() * (std::f64::consts::TAU * v).cos()) as f32
    }
}

/// Random `Wav2Vec2Model` weights for `cfg` (keys without prefix, pos-conv weight norm as
/// `parametrizations.weight.original0/1`).
pub fn random_checkpoint(cfg: &Wav2Vec2Config, seed: u64) -> Result<HashMap<String, Tensor>> {
    cfg.validate()?;
    let mut rng = Rng(seed);
    let mut m = HashMap::new();
    let put = |m: &mut HashMap<String, Tensor>,
               name: String,
               shape: &[usize],
               mean: f32,
               std: f32,
               rng: &mut Rng|
     -> Result<()> {
        let n: usize = shape.iter().product();
        let v: Vec<f32> = (0..n).map(|_| mean + std * rng.normal()).collect();
        m.insert(name, Tensor::from_vec(v, shape, &Device::Cpu)?);
        Ok(())
    };
    let mut cin = 1;
    for (i, ((&c, &k), _)) in cfg
        .conv_dim
        .iter()
        .zip(&cfg.conv_kernel)
        .zip(&cfg.conv_stride)
        .enumerate()
    {
        let p = format!("feature_extractor.conv_layers.{i}");
        put(
            &mut m,
            format!("{p}.conv.weight"),
            &[c, cin, k],
            0.0,
            (2.0 / (cin * k) as f32).sqrt(),
            &mut rng,
        )?;
        if cfg.conv_bias {
            put(&mut m, format!("{p}.conv.bias"), &[c], 0.0, 0.02, &mut rng)?;
        }
        if cfg.feat_extract_norm == "layer" || i == 0 {
            put(
                &mut m,
                format!("{p}.layer_norm.weight"),
                &[c],
                1.0,
                0.05,
                &mut rng,
            )?;
            put(
                &mut m,
                format!("{p}.layer_norm.bias"),
                &[c],
                0.0,
                0.05,
                &mut rng,
            )?;
        }
        cin = c;
    }
    let h = cfg.hidden_size;
    let linear = |m: &mut HashMap<String, Tensor>,
                  name: &str,
                  i: usize,
                  o: usize,
                  rng: &mut Rng|
     -> Result<()> {
        put(m, format!("{name}.weight"), &[o, i], 0.0, 0.02, rng)?;
        put(m, format!("{name}.bias"), &[o], 0.0, 0.02, rng)
    };
    let norm =
        |m: &mut HashMap<String, Tensor>, name: &str, c: usize, rng: &mut Rng| -> Result<()> {
            let n = format!("{name}.weight");
            let v: Vec<f32> = (0..c).map(|_| 1.0 + 0.05 * rng.normal()).collect();
            m.insert(n, Tensor::from_vec(v, c, &Device::Cpu)?);
            let v: Vec<f32> = (0..c).map(|_| 0.05 * rng.normal()).collect();
            m.insert(
                format!("{name}.bias"),
                Tensor::from_vec(v, c, &Device::Cpu)?,
            );
            Ok(())
        };
    norm(&mut m, "feature_projection.layer_norm", cin, &mut rng)?;
    linear(&mut m, "feature_projection.projection", cin, h, &mut rng)?;
    let (k, g) = (
        cfg.num_conv_pos_embeddings,
        cfg.num_conv_pos_embedding_groups,
    );
    let p = "encoder.pos_conv_embed.conv";
    let std = (1.0 / (h / g * k) as f32).sqrt() * 2.0;
    let v: Vec<f32> = (0..h * (h / g) * k).map(|_| std * rng.normal()).collect();
    // g initialised to ‖v‖ per tap, as torch's weight_norm does, then perturbed.
    let mut gn = vec![0f32; k];
    for (idx, x) in v.iter().enumerate() {
        gn[idx % k] += x * x;
    }
    let gn: Vec<f32> = gn
        .iter()
        .map(|s| s.sqrt() * (1.0 + 0.05 * rng.normal()))
        .collect();
    m.insert(
        format!("{p}.parametrizations.weight.original0"),
        Tensor::from_vec(gn, (1, 1, k), &Device::Cpu)?,
    );
    m.insert(
        format!("{p}.parametrizations.weight.original1"),
        Tensor::from_vec(v, (h, h / g, k), &Device::Cpu)?,
    );
    put(&mut m, format!("{p}.bias"), &[h], 0.0, 0.02, &mut rng)?;
    norm(&mut m, "encoder.layer_norm", h, &mut rng)?;
    for l in 0..cfg.num_hidden_layers {
        let p = format!("encoder.layers.{l}");
        for n in ["q_proj", "k_proj", "v_proj", "out_proj"] {
            linear(&mut m, &format!("{p}.attention.{n}"), h, h, &mut rng)?;
        }
        norm(&mut m, &format!("{p}.layer_norm"), h, &mut rng)?;
        linear(
            &mut m,
            &format!("{p}.feed_forward.intermediate_dense"),
            h,
            cfg.intermediate_size,
            &mut rng,
        )?;
        linear(
            &mut m,
            &format!("{p}.feed_forward.output_dense"),
            cfg.intermediate_size,
            h,
            &mut rng,
        )?;
        norm(&mut m, &format!("{p}.final_layer_norm"), h, &mut rng)?;
    }
    Ok(m)
}
