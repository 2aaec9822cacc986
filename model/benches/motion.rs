//! 3DiFACE denoiser and sampling speed at the official size (face: 15069 outputs, width 64;
//! head: width 64), random weights. Run with `cargo bench -p facecast-model --bench motion`.
//! Prints medians; with `FACECAST_TORCH_PYTHON` naming a Python with torch, it also runs
//! `scripts/fixtures/motion_torch_timing.py` (torch modules written from the spec, same sizes)
//! in the same run, as the baseline.

use std::collections::HashMap;
use std::time::Instant;

use candle_core::{Device, Tensor};
use facecast_model::diffusion::noise::UniformNoise;
use facecast_model::diffusion::{
    DiffusionConfig, NoiseSchedule, NoiseSource, Sampler, Sampling, StepSubset, VarianceType,
};
use facecast_model::models::face_unet::FaceUnet;
use facecast_model::models::head_unet::HeadUnet;
use facecast_model::models::random_unet::{
    official_size_face_config, official_size_head_config, random_face_checkpoint,
    random_head_checkpoint,
};
use facecast_model::models::unet_blocks::WeightMap;

const V: usize = 15069;
const CH: usize = 64;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    for _ in 0..3 {
        f();
    }
    median(
        (0..iters)
            .map(|_| {
                let t = Instant::now();
                f();
                t.elapsed().as_secs_f64() * 1e3
            })
            .collect(),
    )
}

fn rand(shape: &[usize], scale: f64) -> Tensor {
    (Tensor::randn(0f32, 1f32, shape, &Device::Cpu).unwrap() * scale).unwrap()
}

pub fn face(ch_multi: &[usize]) -> FaceUnet {
    let cfg = official_size_face_config(ch_multi);
    let w = WeightMap::new(random_face_checkpoint(&cfg, 1).unwrap());
    FaceUnet::load(&cfg, &w, &Device::Cpu).unwrap()
}

pub fn head(ch_multi: &[usize]) -> HeadUnet {
    let cfg = official_size_head_config(ch_multi);
    let w = WeightMap::new(random_head_checkpoint(&cfg, 2).unwrap());
    HeadUnet::load(&cfg, &w, &Device::Cpu).unwrap()
}

fn diffusion(steps: usize) -> DiffusionConfig {
    DiffusionConfig {
        noise_schedule: NoiseSchedule::Cosine,
        diffusion_steps: steps,
        model_var_type: VarianceType::FixedSmall,
        clip_denoised: true,
        clip_range: None,
    }
}

/// One face loop step: CFG batch of 2 + posterior + noise draw (official sampler random_Noise 0.02).
fn face_step_ms(model: &FaceUnet, frames: usize, iters: usize) -> f64 {
    let dev = Device::Cpu;
    let s = Sampler::new(&diffusion(500), &Sampling::Full).unwrap();
    let mut noise = UniformNoise::new(1, 0.02);
    let x = noise.sample(&[1, frames, V], &dev).unwrap();
    let a = rand(&[1, frames, CH], 1.0);
    let mut oh = vec![0f32; 8];
    oh[2] = 1.0;
    let oh = Tensor::from_vec(oh, (1, 8), &dev).unwrap();
    time_ms(iters, || {
        let g = model.forward_guided(&x, 250, &a, &oh, 0.5).unwrap();
        let z = noise.sample(&[1, frames, V], &dev).unwrap();
        s.face_next(250, &x, &g, None, &z).unwrap();
    })
}

fn head_step_ms(model: &HeadUnet, frames: usize, iters: usize) -> f64 {
    let dev = Device::Cpu;
    let s = Sampler::new(&diffusion(500), &Sampling::Full).unwrap();
    let mut noise = UniformNoise::new(2, 0.02);
    let x = s
        .head_initial(&noise.sample(&[1, frames, 3], &dev).unwrap(), None)
        .unwrap();
    let a = rand(&[1, frames, CH], 1.0);
    time_ms(iters, || {
        let out = model.forward(&x, &[250], &a, None).unwrap();
        let z = noise.sample(&[1, frames, 3], &dev).unwrap();
        s.head_step(250, &x, &out, None, &z).unwrap();
    })
}

/// Wall time of a whole holistic sampling run (face with CFG + head) for `frames` frames.
fn holistic_s(
    face: &FaceUnet,
    head: &HeadUnet,
    frames: usize,
    sampling: &Sampling,
) -> (f64, usize) {
    let dev = Device::Cpu;
    let s = Sampler::new(&diffusion(500), sampling).unwrap();
    let a = rand(&[1, frames, CH], 1.0);
    let oh = Tensor::from_vec(vec![0f32, 0., 1., 0., 0., 0., 0., 0.], (1, 8), &dev).unwrap();
    let mut noise = UniformNoise::new(3, 0.02);
    let t = Instant::now();
    s.sample_face(
        |x, t| face.forward_guided(x, t, &a, &oh, 0.5),
        &[1, frames, V],
        None,
        &mut noise,
        &dev,
        None,
    )
    .unwrap();
    s.sample_head(
        |x, t| head.forward(x, &[t], &a, None),
        &[1, frames, 3],
        None,
        &mut noise,
        &dev,
        None,
    )
    .unwrap();
    (t.elapsed().as_secs_f64(), s.num_steps())
}

fn torch_baseline() -> Option<serde_json::Value> {
    let py = std::env::var("FACECAST_TORCH_PYTHON").ok()?;
    let script = concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../scripts/fixtures/motion_torch_timing.py"
    );
    let out = std::process::Command::new(py).arg(script).output().ok()?;
    if !out.status.success() {
        eprintln!(
            "torch baseline failed: {}",
            String::from_utf8_lossy(&out.stderr)
        );
        return None;
    }
    let text = String::from_utf8_lossy(&out.stdout);
    serde_json::from_str(text.lines().last()?).ok()
}

fn main() {
    facecast_model::kernels::pin_thread_count();
    // Leave the harness flags (`--bench`) alone; this binary has no options.
    println!(
        "facecast motion benchmark (candle CPU, {} threads)",
        candle_core::utils::get_num_threads()
    );
    let torch = torch_baseline();
    let tv = |k: &str| torch.as_ref().and_then(|t| t[k].as_f64());
    let show = |label: &str, ours: f64, key: &str| match tv(key) {
        Some(b) => println!(
            "  {label:<44} facecast {ours:8.2} ms   torch {b:8.2} ms   ratio {:.2}x",
            b / ours
        ),
        None => println!("  {label:<44} facecast {ours:8.2} ms"),
    };
    let f1 = face(&[1]);
    let f12 = face(&[1, 2]);
    let dev = Device::Cpu;
    println!("face denoiser, one call (batch 1), width 64, 15069 outputs:");
    for (name, m, frames) in [("[1]", &f1, 30usize), ("[1,2]", &f12, 30)] {
        let x = rand(&[1, frames, V], 1.0);
        let a = rand(&[1, frames, CH], 1.0);
        let oh = Tensor::zeros((1, 8), candle_core::DType::F32, &dev).unwrap();
        let ms = time_ms(15, || {
            m.forward(&x, &[250], &a, &oh).unwrap();
        });
        show(
            &format!("ch_multi {name}, T={frames}"),
            ms,
            &format!("face{name}_T{frames}"),
        );
    }
    println!("face loop step (CFG as one batch of 2 + posterior + noise), ch_multi [1,2]:");
    let mut face_ms = HashMap::new();
    for frames in [32usize, 64, 96] {
        let ms = face_step_ms(&f12, frames, 15);
        face_ms.insert(frames, ms);
        show(&format!("T={frames}"), ms, &format!("face_step_T{frames}"));
    }
    println!("head loop step (denoiser + posterior + flags), width 64:");
    let h4 = head(&[1, 1, 1, 1]);
    let h5 = head(&[1, 1, 1, 1, 1]);
    let mut head_ms = HashMap::new();
    for frames in [32usize, 64, 96] {
        let ms = head_step_ms(&h4, frames, 25);
        head_ms.insert(frames, ms);
        show(
            &format!("ch_multi [1,1,1,1], T={frames}"),
            ms,
            &format!("head4_step_T{frames}"),
        );
    }
    let ms = head_step_ms(&h5, 96, 25);
    show("ch_multi [1,1,1,1,1], T=96", ms, "head5_step_T96");
    println!("  (5 levels cannot run at T=32: the 1-frame bottleneck cannot be reflect-padded, in torch either)");

    println!(
        "compute per second of motion (face CFG + head [1,1,1,1], features cached, no wav2vec2):"
    );
    for frames in [32usize, 96] {
        let per_step = face_ms[&frames] + head_ms[&frames];
        let secs = frames as f64 / 30.0;
        println!(
            "  T={frames:<3} 500 steps from the step medians: {:.2} s for {secs:.2} s of motion = {:.2} s per s",
            500.0 * per_step / 1e3,
            500.0 * per_step / 1e3 / secs
        );
    }
    let frames = 32;
    let secs = frames as f64 / 30.0;
    for (label, sampling) in [
        ("500 steps (full, as the authors)", Sampling::Full),
        (
            "respaced 50",
            Sampling::Respaced {
                steps: StepSubset::Count(50),
            },
        ),
        (
            "respaced 25",
            Sampling::Respaced {
                steps: StepSubset::Count(25),
            },
        ),
        (
            "respaced 10",
            Sampling::Respaced {
                steps: StepSubset::Count(10),
            },
        ),
        (
            "DDIM 50 (eta 0)",
            Sampling::Ddim {
                steps: StepSubset::DdimStride(50),
                eta: 0.0,
            },
        ),
        (
            "DDIM 25 (eta 0)",
            Sampling::Ddim {
                steps: StepSubset::DdimStride(25),
                eta: 0.0,
            },
        ),
        (
            "DDIM 10 (eta 0)",
            Sampling::Ddim {
                steps: StepSubset::DdimStride(10),
                eta: 0.0,
            },
        ),
    ] {
        // Median of 3 whole runs: one run is at the mercy of whatever else the machine does.
        let runs: Vec<(f64, usize)> = (0..3)
            .map(|_| holistic_s(&f12, &h4, frames, &sampling))
            .collect();
        let n = runs[0].1;
        let s = median(runs.into_iter().map(|r| r.0).collect());
        println!(
            "  T=32 {label:<34} {n:>3} steps: {s:7.3} s wall (median of 3) for {secs:.3} s of motion = {:.3} s per s",
            s / secs
        );
    }
    if let Some(t) = &torch {
        if let Some(v) = t["holistic_500_T32_s"].as_f64() {
            println!("  torch (same modules, cached features), 500 steps T=32 extrapolated from step medians: {v:.2} s");
        }
    } else {
        println!(
            "  (set FACECAST_TORCH_PYTHON to a Python with torch for the side-by-side baseline)"
        );
    }
    println!("PyTorch reference (official code, random weights, 2-vCPU dev machine; docs/3diface.md §8): face denoiser 1.91 ms ([1], T=30), 2.31 ms ([1,2], T=30); head 1.5 ms ([1,1,1,1,1], T=96); official face step with cached features 8.07 ms, head step 1.41 ms; 4.9 s per 1.07 s of motion at 500 steps (cached features, incl. 2 wav2vec2 passes of 82 ms).");
}
