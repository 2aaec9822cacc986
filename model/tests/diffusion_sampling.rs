//! Sampler behaviour beyond the recorded traces: DDIM and respacing as reformulations of the
//! ancestral loop, masks, seeded noise samplers and their distributions.

mod common;
use common::max_abs;

use candle_core::{DType, Device, Tensor};
use facecast_model::diffusion::noise::{
    read_npy_f32, DispNoise, GaussianNoise, SymmetricUniformNoise, UniformNoise,
};
use facecast_model::diffusion::{
    DiffusionConfig, FaceInpaint, HeadGuide, NoiseConfig, NoiseSchedule, NoiseSource,
    RecordedNoise, Sampler, Sampling, StepSubset, VarianceType,
};

fn cfg(steps: usize, clip: bool) -> DiffusionConfig {
    DiffusionConfig {
        noise_schedule: NoiseSchedule::Cosine,
        diffusion_steps: steps,
        model_var_type: VarianceType::FixedSmall,
        clip_denoised: clip,
        clip_range: None,
    }
}

fn values(t: &Tensor) -> Vec<f32> {
    t.flatten_all().unwrap().to_vec1().unwrap()
}

#[test]
fn ddim_eta_one_equals_the_ancestral_step() {
    let dev = Device::Cpu;
    let steps = StepSubset::Count(25);
    let anc = Sampler::new(
        &cfg(500, true),
        &Sampling::Respaced {
            steps: steps.clone(),
        },
    )
    .unwrap();
    let ddim = Sampler::new(&cfg(500, true), &Sampling::Ddim { steps, eta: 1.0 }).unwrap();
    assert_eq!(anc.num_steps(), 25);
    assert_eq!(anc.model_timesteps(), ddim.model_timesteps());
    let mut g = GaussianNoise::new(3, 1.0);
    let x_t = g.sample(&[1, 8, 5], &dev).unwrap();
    let x0 = g
        .sample(&[1, 8, 5], &dev)
        .unwrap()
        .clamp(-1f32, 1f32)
        .unwrap();
    let z = g.sample(&[1, 8, 5], &dev).unwrap();
    for i in [24, 12, 1, 0] {
        let a = anc.face_step(i, &x_t, &x0, None, &z).unwrap();
        let d = ddim.face_step(i, &x_t, &x0, None, &z).unwrap();
        assert!(max_abs(&a.mean, &d.mean) < 1e-5, "step {i} mean");
        assert!(max_abs(&a.sample, &d.sample) < 1e-5, "step {i} sample");
    }
}

#[test]
fn ddim_eta_zero_is_deterministic_and_respects_noise_count() {
    let dev = Device::Cpu;
    let s = Sampler::new(
        &cfg(100, true),
        &Sampling::Ddim {
            steps: StepSubset::DdimStride(10),
            eta: 0.0,
        },
    )
    .unwrap();
    assert_eq!(
        s.model_timesteps(),
        (0..100).step_by(10).rev().collect::<Vec<_>>()
    );
    let x_t = Tensor::ones((1, 4, 3), DType::F32, &dev).unwrap();
    let x0 = (Tensor::ones((1, 4, 3), DType::F32, &dev).unwrap() * 0.25).unwrap();
    let z1 = Tensor::zeros((1, 4, 3), DType::F32, &dev).unwrap();
    let z2 = Tensor::ones((1, 4, 3), DType::F32, &dev).unwrap();
    let a = s.face_step(5, &x_t, &x0, None, &z1).unwrap();
    let b = s.face_step(5, &x_t, &x0, None, &z2).unwrap();
    assert_eq!(values(&a.sample), values(&b.sample));
    // A full loop asks for exactly steps + 1 noise tensors (x_T and one per step).
    let mut noise = RecordedNoise::new(vec![z1.clone(); 11]);
    let out = s
        .sample_face(
            |_, _| Ok(x0.clone()),
            &[1, 4, 3],
            None,
            &mut noise,
            &dev,
            None,
        )
        .unwrap();
    assert_eq!(noise.remaining(), 0);
    // At the last step the prediction is returned (ᾱ_prev = 1).
    assert!(max_abs(&out, &x0) < 1e-5);
    assert!(Sampler::new(
        &cfg(100, true),
        &Sampling::Ddim {
            steps: StepSubset::Count(10),
            eta: 1.5
        }
    )
    .is_err());
}

#[test]
fn full_sampler_runs_all_steps_with_original_indices() {
    let s = Sampler::new(&cfg(500, true), &Sampling::Full).unwrap();
    assert_eq!(s.num_steps(), 500);
    assert_eq!(s.model_timesteps()[0], 499);
    let r = Sampler::new(
        &cfg(500, true),
        &Sampling::Respaced {
            steps: StepSubset::List(vec![0, 250, 499]),
        },
    )
    .unwrap();
    assert_eq!(r.model_timesteps(), vec![499, 250, 0]);
    assert_eq!(r.coefs(2).unwrap().model_t, 499);
    assert!(r.coefs(3).is_err());
}

#[test]
fn face_inpainting_keeps_known_values_exactly() {
    let dev = Device::Cpu;
    let s = Sampler::new(
        &cfg(20, true),
        &Sampling::Respaced {
            steps: StepSubset::Count(5),
        },
    )
    .unwrap();
    let mut g = GaussianNoise::new(11, 0.5);
    let motion = g.sample(&[1, 6, 4], &dev).unwrap();
    let known = [true, true, false, false, false, true];
    let ip = FaceInpaint::frames(&known, &motion).unwrap();
    let mut noise = GaussianNoise::new(5, 1.0);
    let out = s
        .sample_face(
            |x, _| Ok((x * 0.5)?),
            &[1, 6, 4],
            Some(&ip),
            &mut noise,
            &dev,
            None,
        )
        .unwrap();
    let got = values(&out);
    let want = values(&motion.clamp(-1f32, 1f32).unwrap());
    for f in 0..6 {
        for c in 0..4 {
            if known[f] {
                assert_eq!(got[f * 4 + c], want[f * 4 + c], "frame {f} channel {c}");
            }
        }
    }
    assert!(FaceInpaint::frames(&known[..5], &motion).is_err());
}

#[test]
fn head_keyframes_keep_clean_values_and_flags() {
    let dev = Device::Cpu;
    let s = Sampler::new(&cfg(20, false), &Sampling::Full).unwrap();
    let clean = Tensor::new(
        &[[
            [1.6f32, -0.2, 0.3],
            [0.0, 0.0, 0.0],
            [0.5, 0.5, -1.4],
            [0.0, 0.0, 0.0],
        ]],
        &dev,
    )
    .unwrap();
    let known = [true, false, true, false];
    let guide = HeadGuide::frames(&known, &clean).unwrap();
    let mut seen_flags = Vec::new();
    let mut noise = GaussianNoise::new(9, 1.0);
    let out = s
        .sample_head(
            |x_in, _| {
                let flag = x_in
                    .narrow(2, 3, 1)
                    .unwrap()
                    .flatten_all()
                    .unwrap()
                    .to_vec1::<f32>()
                    .unwrap();
                seen_flags.push(flag);
                Ok(x_in.narrow(2, 0, 3)?.affine(0.3, 0.0)?)
            },
            &[1, 4, 3],
            Some(&guide),
            &mut noise,
            &dev,
            None,
        )
        .unwrap();
    assert_eq!(seen_flags.len(), 20);
    assert!(seen_flags.iter().all(|f| f == &[1.0, 0.0, 1.0, 0.0]));
    let got = values(&out);
    assert_eq!(&got[0..3], &[1.6, -0.2, 0.3]);
    assert_eq!(&got[6..9], &[0.5, 0.5, -1.4]);
}

#[test]
fn noise_samplers_are_seeded_and_have_their_distributions() {
    let dev = Device::Cpu;
    let n = 200_000;
    let stats = |t: &Tensor| {
        let v = values(t);
        let m = v.iter().map(|&x| x as f64).sum::<f64>() / v.len() as f64;
        let var = v.iter().map(|&x| (x as f64 - m).powi(2)).sum::<f64>() / v.len() as f64;
        let (lo, hi) = v
            .iter()
            .fold((f32::MAX, f32::MIN), |(a, b), &x| (a.min(x), b.max(x)));
        (m, var.sqrt(), lo, hi)
    };
    let a = GaussianNoise::new(1, 1.0).sample(&[n], &dev).unwrap();
    let b = GaussianNoise::new(1, 1.0).sample(&[n], &dev).unwrap();
    let c = GaussianNoise::new(2, 1.0).sample(&[n], &dev).unwrap();
    assert_eq!(values(&a), values(&b));
    assert_ne!(values(&a), values(&c));
    let (m, s, _, _) = stats(&a);
    assert!(m.abs() < 0.01 && (s - 1.0).abs() < 0.01, "gaussian {m} {s}");
    let (m, s, lo, hi) = stats(&UniformNoise::new(1, 0.02).sample(&[n], &dev).unwrap());
    assert!(lo >= 0.0 && hi < 0.02, "uniform range {lo} {hi}");
    assert!((m - 0.01).abs() < 1e-4 && (s - 0.02 / 12f64.sqrt()).abs() < 1e-4);
    let (m, _, lo, hi) = stats(
        &SymmetricUniformNoise::new(1, 0.5)
            .sample(&[n], &dev)
            .unwrap(),
    );
    assert!(
        lo >= -0.5 && hi < 0.5 && m.abs() < 0.005,
        "symmetric {lo} {hi} {m}"
    );
    // Disp_Noise: mean per channel, variance std_scale·(std + 1e-8).
    let mut d = DispNoise::new(4, vec![1.0, -2.0], vec![0.25, 4.0], 0.5).unwrap();
    let t = d.sample(&[n / 2, 2], &dev).unwrap();
    for (c, (mu, var)) in [(1.0, 0.125), (-2.0, 2.0)].into_iter().enumerate() {
        let (m, s, _, _) = stats(&t.narrow(1, c, 1).unwrap());
        assert!(
            (m - mu).abs() < 0.02 && (s - f64::sqrt(var)).abs() < 0.02,
            "disp ch {c}: {m} {s}"
        );
    }
    assert!(d.sample(&[4, 3], &dev).is_err());
    assert!(DispNoise::new(0, vec![0.0], vec![1.0, 2.0], 1.0).is_err());
}

#[test]
fn disp_noise_reads_npy_statistics() {
    let dir = std::env::temp_dir().join(format!("facecast-npy-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let write = |name: &str, vals: &[f64]| {
        let mut header = format!(
            "{{'descr': '<f8', 'fortran_order': False, 'shape': ({},), }}",
            vals.len()
        );
        while (10 + header.len() + 1) % 64 != 0 {
            header.push(' ');
        }
        header.push('\n');
        let mut b = b"\x93NUMPY\x01\x00".to_vec();
        b.extend_from_slice(&(header.len() as u16).to_le_bytes());
        b.extend_from_slice(header.as_bytes());
        for v in vals {
            b.extend_from_slice(&v.to_le_bytes());
        }
        let p = dir.join(name);
        std::fs::write(&p, b).unwrap();
        p
    };
    let mean = write("disp_mean.npy", &[0.5, -0.5, 0.0]);
    let std = write("disp_std.npy", &[1.0, 2.0, 3.0]);
    assert_eq!(read_npy_f32(&mean).unwrap(), vec![0.5, -0.5, 0.0]);
    let cfg = NoiseConfig::Disp {
        mean_path: mean,
        std_path: std,
        std_scale: 0.02,
    };
    let mut src = cfg.build(7).unwrap();
    let t = src.sample(&[2, 5, 3], &Device::Cpu).unwrap();
    assert_eq!(t.dims(), &[2, 5, 3]);
    std::fs::write(dir.join("bad.npy"), b"nope").unwrap();
    assert!(read_npy_f32(&dir.join("bad.npy")).is_err());
    let _ = std::fs::remove_dir_all(&dir);
}

#[test]
fn the_fused_step_equals_face_step_for_every_method() {
    let dev = Device::Cpu;
    let steps = StepSubset::Count(10);
    let mut g = GaussianNoise::new(9, 1.0);
    let x_t = g.sample(&[1, 6, 5], &dev).unwrap();
    // Outside [-1, 1] in places, so the clamp matters.
    let x0 = (g.sample(&[1, 6, 5], &dev).unwrap() * 1.5).unwrap();
    let z = g.sample(&[1, 6, 5], &dev).unwrap();
    let motion = g.sample(&[1, 6, 5], &dev).unwrap();
    let ip = FaceInpaint::frames(&[true, true, false, false, false, true], &motion).unwrap();
    for clip in [true, false] {
        for sampling in [
            Sampling::Respaced {
                steps: steps.clone(),
            },
            Sampling::Ddim {
                steps: steps.clone(),
                eta: 0.0,
            },
            Sampling::Ddim {
                steps: steps.clone(),
                eta: 0.5,
            },
        ] {
            let s = Sampler::new(&cfg(100, clip), &sampling).unwrap();
            for i in [9, 4, 0] {
                for inpaint in [None, Some(&ip)] {
                    let want = s.face_step(i, &x_t, &x0, inpaint, &z).unwrap().sample;
                    let got = s.face_next(i, &x_t, &x0, inpaint, &z).unwrap();
                    assert_eq!(
                        values(&got),
                        values(&want),
                        "{sampling:?} clip {clip} step {i} inpaint {}",
                        inpaint.is_some()
                    );
                }
            }
        }
    }
}

/// `clip_range` moves the x0 clamp's bound (the default model's head: its poses reach about
/// three standard deviations); absent it is the authors' 1, and a bad bound is refused.
#[test]
fn the_clamp_bound_is_the_configured_range() {
    let dev = Device::Cpu;
    let x0 = Tensor::new(&[[[-3.5f32, -1.5, 0.5], [1.2, 2.5, 4.0]]], &dev).unwrap();
    let x_t = Tensor::zeros((1, 2, 3), DType::F32, &dev).unwrap();
    let z = x_t.clone();
    let step = |c: &DiffusionConfig| {
        let s = Sampler::new(c, &Sampling::Full).unwrap();
        let a = values(&s.face_step(0, &x_t, &x0, None, &z).unwrap().pred_xstart);
        // The fused step clamps alike.
        let want = values(&s.face_step(3, &x_t, &x0, None, &z).unwrap().sample);
        assert_eq!(values(&s.face_next(3, &x_t, &x0, None, &z).unwrap()), want);
        a
    };
    assert_eq!(step(&cfg(20, true)), [-1.0, -1.0, 0.5, 1.0, 1.0, 1.0]);
    let three = DiffusionConfig {
        clip_range: Some(3.0),
        ..cfg(20, true)
    };
    assert_eq!(step(&three), [-3.0, -1.5, 0.5, 1.2, 2.5, 3.0]);
    let off = DiffusionConfig {
        clip_range: Some(3.0),
        ..cfg(20, false)
    };
    assert_eq!(step(&off), [-3.5, -1.5, 0.5, 1.2, 2.5, 4.0]);
    for bad in [0.0, -2.0, f32::NAN, f32::INFINITY] {
        let c = DiffusionConfig {
            clip_range: Some(bad),
            ..cfg(20, true)
        };
        let e = Sampler::new(&c, &Sampling::Full).err().unwrap().to_string();
        assert!(e.contains("clip_range"), "{bad}: {e}");
    }
    // The manifest field round-trips and is absent when unset.
    let json = serde_json::to_value(&three).unwrap();
    assert_eq!(json["clip_range"], 3.0);
    assert!(serde_json::to_value(cfg(20, true))
        .unwrap()
        .get("clip_range")
        .is_none());
}

/// Gaussian noise: the same for the same seed whatever the thread count, new on every call,
/// and without correlation between neighbouring values.
#[test]
fn gaussian_noise_is_independent_of_threads_and_calls_differ() {
    let dev = Device::Cpu;
    let n = 100_000;
    let values = |t: &Tensor| t.to_vec1::<f32>().unwrap();
    let mut g = GaussianNoise::new(4, 1.0);
    let (a1, a2) = (g.sample(&[n], &dev).unwrap(), g.sample(&[n], &dev).unwrap());
    let pool = rayon::ThreadPoolBuilder::new()
        .num_threads(1)
        .build()
        .unwrap();
    let (b1, b2) = pool.install(|| {
        let mut g = GaussianNoise::new(4, 1.0);
        (g.sample(&[n], &dev).unwrap(), g.sample(&[n], &dev).unwrap())
    });
    assert_eq!(values(&a1), values(&b1));
    assert_eq!(values(&a2), values(&b2));
    assert_ne!(values(&a1), values(&a2), "each call draws new noise");
    let v = values(&a1);
    let lag1 = v.windows(2).map(|w| (w[0] * w[1]) as f64).sum::<f64>() / (n - 1) as f64;
    assert!(lag1.abs() < 0.02, "neighbouring values correlate: {lag1}");
}
