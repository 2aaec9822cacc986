//! Schedules (f64) against the arrays of the authors' GaussianDiffusion, ≤ 1e-12.

use std::collections::HashMap;
use std::path::PathBuf;

use candle_core::{Device, Tensor};
use facecast_model::diffusion::{space_timesteps, NoiseSchedule, Schedule};

fn fixture() -> HashMap<String, Tensor> {
    let p = PathBuf::from(env!("CARGO_MANIFEST_DIR"))
        .join("tests/data/diffusion/schedules.safetensors");
    candle_core::safetensors::load(p, &Device::Cpu).expect("schedules fixture")
}

fn fields(s: &Schedule) -> Vec<(&'static str, &Vec<f64>)> {
    vec![
        ("betas", &s.betas),
        ("alphas_cumprod", &s.alphas_cumprod),
        ("alphas_cumprod_prev", &s.alphas_cumprod_prev),
        ("sqrt_alphas_cumprod", &s.sqrt_alphas_cumprod),
        (
            "sqrt_one_minus_alphas_cumprod",
            &s.sqrt_one_minus_alphas_cumprod,
        ),
        ("posterior_variance", &s.posterior_variance),
        (
            "posterior_log_variance_clipped",
            &s.posterior_log_variance_clipped,
        ),
        ("posterior_mean_coef1", &s.posterior_mean_coef1),
        ("posterior_mean_coef2", &s.posterior_mean_coef2),
        ("fixed_large_variance", &s.fixed_large_variance),
        ("fixed_large_log_variance", &s.fixed_large_log_variance),
    ]
}

#[test]
fn schedules_match_pytorch_f64() {
    let fx = fixture();
    let mut worst = 0f64;
    let mut checked = 0;
    for (kind, name) in [
        (NoiseSchedule::Linear, "linear"),
        (NoiseSchedule::Cosine, "cosine"),
    ] {
        for steps in [10usize, 500, 1000] {
            if kind == NoiseSchedule::Linear && steps == 10 {
                continue; // no linear_10 fixture
            }
            let s = Schedule::new(kind, steps).unwrap();
            for (field, ours) in fields(&s) {
                let key = format!("{name}_{steps}.{field}");
                let Some(t) = fx.get(&key) else {
                    assert!(
                        steps == 10 && field.starts_with("sqrt_"),
                        "missing fixture {key}"
                    );
                    continue;
                };
                let theirs = t.to_vec1::<f64>().unwrap();
                assert_eq!(theirs.len(), ours.len(), "{key}");
                for (a, b) in ours.iter().zip(&theirs) {
                    let e = (a - b).abs();
                    worst = worst.max(e);
                    assert!(e <= 1e-12, "{key}: {a} vs {b}");
                }
                checked += 1;
            }
        }
    }
    assert!(checked >= 50, "only {checked} arrays checked");
    println!("schedules: {checked} arrays, max abs error {worst:.3e}");
}

#[test]
fn cosine_beta_is_clipped_at_0_999() {
    let s = Schedule::new(NoiseSchedule::Cosine, 10).unwrap();
    assert_eq!(s.betas[9], 0.999);
}

#[test]
fn respacing_all_steps_is_the_identity() {
    let s = Schedule::new(NoiseSchedule::Cosine, 500).unwrap();
    let (r, map) = s.respace(&(0..500).collect::<Vec<_>>()).unwrap();
    assert_eq!(map, (0..500).collect::<Vec<_>>());
    for ((f, a), (_, b)) in fields(&s).into_iter().zip(fields(&r)) {
        for (x, y) in a.iter().zip(b) {
            assert!((x - y).abs() <= 1e-12, "{f}: {x} vs {y}");
        }
    }
}

#[test]
fn respacing_keeps_alphas_cumprod_of_kept_steps() {
    let s = Schedule::new(NoiseSchedule::Linear, 1000).unwrap();
    let keep = space_timesteps(1000, "50").unwrap();
    assert_eq!(keep.len(), 50);
    let (r, map) = s.respace(&keep).unwrap();
    assert_eq!(map, keep);
    for (j, &t) in keep.iter().enumerate() {
        let rel = (r.alphas_cumprod[j] - s.alphas_cumprod[t]).abs() / s.alphas_cumprod[t];
        assert!(
            rel < 1e-12,
            "step {t}: {} vs {}",
            r.alphas_cumprod[j],
            s.alphas_cumprod[t]
        );
    }
    // Arbitrary subset, given unsorted.
    let (r, map) = s.respace(&[999, 3, 500, 0]).unwrap();
    assert_eq!(map, vec![0, 3, 500, 999]);
    assert!((r.alphas_cumprod[2] - s.alphas_cumprod[500]).abs() < 1e-15);
    assert!(s.respace(&[1, 1]).is_err());
    assert!(s.respace(&[1000]).is_err());
}

#[test]
fn space_timesteps_follows_guided_diffusion() {
    assert_eq!(
        space_timesteps(1000, "10").unwrap(),
        vec![0, 111, 222, 333, 444, 555, 666, 777, 888, 999]
    );
    assert_eq!(
        space_timesteps(500, "ddim25").unwrap(),
        (0..500).step_by(20).collect::<Vec<_>>()
    );
    let two = space_timesteps(100, "10,5").unwrap();
    assert_eq!(two.len(), 15);
    assert!(two.iter().all(|&t| t < 100));
    assert_eq!(space_timesteps(500, "ddim7").unwrap().len(), 7);
    assert!(space_timesteps(500, "ddim499").is_err());
    assert!(space_timesteps(10, "20").is_err());
    assert!(space_timesteps(10, "x").is_err());
}

#[test]
fn schedules_reject_bad_step_counts() {
    assert!(Schedule::new(NoiseSchedule::Cosine, 1).is_err());
    assert!(Schedule::from_betas(vec![0.1, 1.5]).is_err());
}
