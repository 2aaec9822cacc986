//! The trainable Wav2Vec2's fused conv ops (`train::conv_ops`: the CNN feature encoder as one
//! op, the grouped positional conv) against the same layers built from elementary candle ops
//! and differentiated by candle: outputs, the gradient of every parameter, and whole
//! training steps.

#[path = "../../model/tests/common/mod.rs"]
mod common;
use common::max_abs;

use candle_core::{Device, Tensor, Var};
use facecast_model::models::wav2vec2::Wav2Vec2Config;
use facecast_train::encoder::{small_config, EncoderTrainer, OptimOptions, PHONEMES};
use facecast_train::wav2vec2_grad::Wav2Vec2Grad;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn uniform(rng: &mut ChaCha8Rng, shape: &[usize], scale: f32) -> Tensor {
    let n: usize = shape.iter().product();
    let v: Vec<f32> = (0..n).map(|_| rng.random_range(-scale..scale)).collect();
    Tensor::from_vec(v, shape, &Device::Cpu).unwrap()
}

/// The same random model twice, one on each path. Norm gains, biases and conv biases are
/// randomised too (the initialisation makes them 1 and 0, which would hide mistakes).
fn pair(cfg: &Wav2Vec2Config, seed: u64) -> (Wav2Vec2Grad, Wav2Vec2Grad) {
    let fused = Wav2Vec2Grad::new_random(cfg, seed).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 100);
    for (name, v) in fused.named_vars() {
        if name.ends_with(".bias") || name.contains("norm.weight") {
            let base = if name.ends_with(".bias") { 0.0 } else { 1.0 };
            let t = (uniform(&mut rng, v.dims(), 0.3) + base).unwrap();
            v.set(&t).unwrap();
        }
    }
    let elementary = Wav2Vec2Grad::from_tensors(&fused.tensors(""), "", cfg)
        .unwrap()
        .with_elementary_ops(true);
    (fused, elementary)
}

/// Max abs difference of two tensors and the same relative to the reference's max abs.
fn diff(got: &Tensor, want: &Tensor) -> (f32, f32) {
    let d = max_abs(got, want);
    let m = want
        .abs()
        .unwrap()
        .max_all()
        .unwrap()
        .to_scalar::<f32>()
        .unwrap();
    (d, d / m.max(1e-12))
}

/// `Σ out ⊙ R` for a fixed random `R`: every output element gets its own weight in the
/// gradient.
fn probe_loss(out: &Tensor, seed: u64) -> Tensor {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let r = uniform(&mut rng, out.dims(), 1.0);
    (out * r).unwrap().sum_all().unwrap()
}

/// Compares the gradients of every parameter of `a` and `b` (same keys) after `loss_a` and
/// `loss_b`: the max abs difference over each parameter must be within `tol_rel` of its
/// scale, the reference's largest value but at least 1 % of the largest gradient of all
/// parameters (gradients that are zero in exact arithmetic, such as a bias before a norm,
/// hold rounding only). Returns the worst such ratio. `only` limits the keys checked.
fn compare_grads(
    a: &Wav2Vec2Grad,
    b: &Wav2Vec2Grad,
    loss_a: &Tensor,
    loss_b: &Tensor,
    only: impl Fn(&str) -> bool,
    tol_rel: f32,
) -> f32 {
    let ga = loss_a.backward().unwrap();
    let gb = loss_b.backward().unwrap();
    let vb: std::collections::HashMap<&str, &Var> = b.named_vars().collect();
    let mut rows = Vec::new();
    for (name, va) in a.named_vars().filter(|(n, _)| only(n)) {
        let x = ga
            .get(va.as_tensor())
            .unwrap_or_else(|| panic!("fused path: no gradient for {name}"));
        let y = gb
            .get(vb[name].as_tensor())
            .unwrap_or_else(|| panic!("elementary path: no gradient for {name}"));
        let (d, rel) = diff(x, y);
        rows.push((name, d, d / rel.max(1e-30)));
    }
    assert!(!rows.is_empty(), "no parameters compared");
    let global = rows.iter().map(|r| r.2).fold(0f32, f32::max);
    let mut worst = 0f32;
    for (name, d, own) in rows {
        let r = d / own.max(0.01 * global);
        println!("  {name}: max abs diff {d:.3e}, largest |gradient| {own:.3e}, ratio {r:.3e}");
        assert!(
            r <= tol_rel,
            "{name}: gradient difference {d} is {r} of its scale > {tol_rel}"
        );
        worst = worst.max(r);
    }
    worst
}

fn is_cnn(name: &str) -> bool {
    name.starts_with("feature_extractor.")
}

fn cnn_case(cfg: &Wav2Vec2Config, batch: usize, samples: usize, seed: u64) {
    let (fused, elementary) = pair(cfg, seed);
    let mut rng = ChaCha8Rng::seed_from_u64(seed + 1);
    let audio = uniform(&mut rng, &[batch, samples], 1.0);
    let a = fused.cnn(&audio).unwrap();
    let b = elementary.cnn(&audio).unwrap();
    assert_eq!(a.dims(), b.dims());
    let (d, rel) = diff(&a, &b);
    println!(
        "CNN output {:?}: max abs diff {d:.3e} (relative {rel:.3e})",
        a.dims()
    );
    assert!(rel <= 1e-5, "CNN outputs differ: relative {rel}");
    let worst = compare_grads(
        &fused,
        &elementary,
        &probe_loss(&a, seed + 2),
        &probe_loss(&b, seed + 2),
        is_cnn,
        1e-4,
    );
    println!("worst relative CNN gradient difference {worst:.3e}");
}

#[test]
fn fused_cnn_matches_elementary_ops_outputs_and_gradients() {
    // The default encoder's CNN, two crops of 0.5 s.
    cnn_case(&small_config(), 2, 8000, 1);
}

#[test]
fn fused_cnn_with_conv_bias_matches_elementary_ops() {
    let cfg = Wav2Vec2Config {
        conv_dim: vec![8, 12, 6],
        conv_kernel: vec![10, 3, 2],
        conv_stride: vec![5, 2, 2],
        num_feat_extract_layers: Some(3),
        conv_bias: true,
        hidden_size: 16,
        num_hidden_layers: 1,
        num_attention_heads: 2,
        intermediate_size: 32,
        num_conv_pos_embeddings: 4,
        num_conv_pos_embedding_groups: 2,
        ..small_config()
    };
    // 3 crops; 997 samples leave unread samples at the end of every layer's input.
    cnn_case(&cfg, 3, 997, 4);
}

/// The whole encoder (fused CNN and positional conv) against the elementary graph, in both
/// orders, for a frame count below and above the positional conv's 32 taps.
#[test]
fn fused_encoder_gradients_match_elementary_ops_in_both_orders() {
    let cfg = small_config();
    for (samples, frames) in [(7000usize, None), (16000, None), (16000, Some(30usize))] {
        let (fused, elementary) = pair(&cfg, 7);
        let mut rng = ChaCha8Rng::seed_from_u64(samples as u64);
        let audio = uniform(&mut rng, &[2, samples], 1.0);
        let run = |m: &Wav2Vec2Grad| match frames {
            None => m.forward(&audio).unwrap(),
            Some(f) => m.forward_3diface(&audio, f).unwrap(),
        };
        let a = run(&fused).last_hidden_state;
        let b = run(&elementary).last_hidden_state;
        let (d, rel) = diff(&a, &b);
        println!(
            "{samples} samples, frames {frames:?}: last_hidden_state {:?} max abs diff {d:.3e} (relative {rel:.3e})",
            a.dims()
        );
        assert!(d <= 1e-4, "last hidden states differ by {d}");
        let worst = compare_grads(
            &fused,
            &elementary,
            &probe_loss(&a, 9),
            &probe_loss(&b, 9),
            |_| true,
            1e-4,
        );
        println!("worst relative gradient difference {worst:.3e}");
    }
}

/// Training steps (AdamW, clipping, both orders) give the same losses and weights.
#[test]
fn training_steps_match_elementary_ops() {
    let cfg = small_config();
    let opts = OptimOptions {
        lr: 1e-3,
        warmup_steps: 2,
        total_steps: 10,
        ..OptimOptions::default()
    };
    let (fused, elementary) = pair(&cfg, 3);
    let mut ta = EncoderTrainer::with_model(fused, opts.clone(), 3).unwrap();
    let mut tb = EncoderTrainer::with_model(elementary, opts, 3).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let n = 320 * 39 + 400;
    let audio = uniform(&mut rng, &[2, n], 1.0);
    let labels = |t: usize, rng: &mut ChaCha8Rng| {
        let l: Vec<u32> = (0..2 * t)
            .map(|_| rng.random_range(0..PHONEMES.len() as u32))
            .collect();
        Tensor::from_vec(l, (2, t), &Device::Cpu).unwrap()
    };
    let l50 = labels(40, &mut rng);
    let lvid = labels(24, &mut rng);
    for s in 0..4 {
        let (l, f) = if s % 2 == 1 {
            (&lvid, Some(24))
        } else {
            (&l50, None)
        };
        let (la, ga) = ta.step(&audio, l, f).unwrap();
        let (lb, gb) = tb.step(&audio, l, f).unwrap();
        println!("step {s}: loss {la:.6} vs {lb:.6}, |g| {ga:.6} vs {gb:.6}");
        assert!((la - lb).abs() <= 1e-5 * lb.abs().max(1.0), "losses differ");
        assert!(
            (ga - gb).abs() <= 1e-3 * gb.abs().max(1.0),
            "gradient norms differ"
        );
    }
    let wa = ta.model.tensors("");
    let wb = tb.model.tensors("");
    let mut diffs: Vec<(f32, &String)> = wa.iter().map(|(k, v)| (max_abs(v, &wb[k]), k)).collect();
    diffs.sort_by(|x, y| y.0.total_cmp(&x.0));
    for (d, k) in diffs.iter().take(3) {
        println!("weights after 4 steps: {k} max abs diff {d:.3e}");
    }
    // AdamW divides by the gradient's RMS, so weight elements whose gradient is at rounding
    // level (zero in exact arithmetic) move by up to lr (1e-3) per step, either way.
    assert!(
        diffs[0].0 <= 1e-4,
        "weights differ by {} after 4 steps",
        diffs[0].0
    );
}
