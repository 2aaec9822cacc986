//! Encoder pre-training speed (`facecast train-encoder`'s step): the default small Wav2Vec2,
//! batch 8 of 80-frame crops (1.6 s), alternating the 50 Hz and 30 fps (3DiFACE) orders as
//! the training loop does, random audio and labels. Baseline in the same run: the same
//! trainer with the CNN, positional conv, linears, LayerNorms and attention built from
//! elementary candle ops (`with_elementary_ops(true)`, the implementation before the fused
//! ops; the head, loss and AdamW are shared). Rounds
//! alternate the two so machine load hits both alike. Run with
//! `cargo bench -p facecast-train --bench train_encoder` (`-- ROUNDS` to change the count,
//! `-- fused` to time the fused path alone, e.g. under a profiler).

use std::time::Instant;

use candle_core::{Device, Tensor};
use facecast_train::encoder::{
    retain_freed_memory, small_config, video_frames, EncoderTrainer, OptimOptions, PHONEMES,
};
use facecast_train::wav2vec2_grad::Wav2Vec2Grad;
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

const BATCH: usize = 8;
const CROP_FRAMES: usize = 80;
const STEPS_PER_ROUND: usize = 4;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn main() {
    facecast_model::kernels::pin_thread_count();
    let rounds: usize = std::env::args()
        .skip(1)
        .find_map(|a| a.parse().ok())
        .unwrap_or(5);
    let fused_only = std::env::args().any(|a| a == "fused");
    // As `train::encoder::run` does, for both paths.
    retain_freed_memory();
    let cfg = small_config();
    let n = cfg.total_stride() * (CROP_FRAMES - 1) + cfg.receptive_field();
    let f = video_frames(n, 30.0);
    let mut rng = ChaCha8Rng::seed_from_u64(7);
    let audio: Vec<f32> = (0..BATCH * n)
        .map(|_| rng.random_range(-1.0f32..1.0))
        .collect();
    let audio = Tensor::from_vec(audio, (BATCH, n), &Device::Cpu).unwrap();
    let labels = |t: usize, rng: &mut ChaCha8Rng| {
        let l: Vec<u32> = (0..BATCH * t)
            .map(|_| rng.random_range(0..PHONEMES.len() as u32))
            .collect();
        Tensor::from_vec(l, (BATCH, t), &Device::Cpu).unwrap()
    };
    let l50 = labels(CROP_FRAMES, &mut rng);
    let lvid = labels(f, &mut rng);
    let trainer = |elementary: bool| {
        let m = Wav2Vec2Grad::new_random(&cfg, 1)
            .unwrap()
            .with_elementary_ops(elementary);
        EncoderTrainer::with_model(m, OptimOptions::default(), 1).unwrap()
    };
    let mut fused = trainer(false);
    let mut elementary = trainer(true);
    // Seconds per step of each order, per path.
    let mut times = [[Vec::new(), Vec::new()], [Vec::new(), Vec::new()]];
    let run = |tr: &mut EncoderTrainer, out: &mut [Vec<f64>; 2], record: bool| {
        for s in 0..STEPS_PER_ROUND {
            let video = s % 2 == 1;
            let t = Instant::now();
            let (l, fr) = if video {
                (&lvid, Some(f))
            } else {
                (&l50, None)
            };
            tr.step(&audio, l, fr).unwrap();
            if record {
                out[video as usize].push(t.elapsed().as_secs_f64());
            }
        }
    };
    // Round 0 warms up (allocator, thread pools) and is not recorded.
    let paths = if fused_only { 1 } else { 2 };
    for round in 0..=rounds {
        run(&mut fused, &mut times[0], round > 0);
        if !fused_only {
            run(&mut elementary, &mut times[1], round > 0);
        }
    }
    println!(
        "train-encoder step, batch {BATCH} x {CROP_FRAMES} frames ({n} samples), {} threads, \
         {rounds} rounds x {STEPS_PER_ROUND} steps per path, medians:",
        candle_core::utils::get_num_threads()
    );
    let mut per_min = [0.0; 2];
    for (i, name) in ["fused ops", "elementary ops (baseline)"]
        .iter()
        .enumerate()
        .take(paths)
    {
        let s50 = median(times[i][0].clone());
        let svid = median(times[i][1].clone());
        // The loop alternates the orders, so a step costs their mean.
        per_min[i] = 60.0 / (0.5 * (s50 + svid));
        println!(
            "  {name:<26} 50 Hz {:7.1} ms   30 fps {:7.1} ms   {:6.1} steps/min",
            s50 * 1e3,
            svid * 1e3,
            per_min[i]
        );
    }
    if !fused_only {
        println!("  speed-up {:.2}x", per_min[0] / per_min[1]);
    }
}
