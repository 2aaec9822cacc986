//! Wav2Vec2-base speed on the CPU (random weights; run with `cargo bench -p facecast-model
//! --bench wav2vec2`, add `--features openblas` for the BLAS build). Prints medians, GFLOP/s,
//! the per-stage split, the streaming cost per second of audio, and the PyTorch figure when
//! `FACECAST_TORCH_PYTHON` names a Python with torch + transformers (it runs
//! `scripts/fixtures/wav2vec2_torch_timing.py` in the same run). The load average before and
//! after tells a quiet run from a busy one.

use std::time::{Duration, Instant};

use candle_core::{DType, Device, Tensor};
use candle_nn::VarBuilder;
use facecast_engine::run::load_average;
use facecast_model::models::wav2vec2::{
    random_checkpoint, StreamConfig, Wav2Vec2Config, Wav2Vec2Model, Wav2Vec2Stream,
};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

/// Median wall time in ms of `f` over `iters` calls after 2 warm-ups.
fn time_ms(iters: usize, mut f: impl FnMut()) -> f64 {
    f();
    f();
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

/// Multiply-accumulates of the CNN on `n` samples and of the encoder on `t` frames.
fn macs(cfg: &Wav2Vec2Config, n: usize, t_enc: usize) -> (f64, f64) {
    let mut len = n;
    let mut cin = 1;
    let mut cnn = 0f64;
    for ((&c, &k), &s) in cfg
        .conv_dim
        .iter()
        .zip(&cfg.conv_kernel)
        .zip(&cfg.conv_stride)
    {
        len = (len - k) / s + 1;
        cnn += (len * c * cin * k) as f64;
        cin = c;
    }
    let (h, f, t) = (
        cfg.hidden_size as f64,
        cfg.intermediate_size as f64,
        t_enc as f64,
    );
    let g = cfg.num_conv_pos_embedding_groups as f64;
    let enc = t * cin as f64 * h
        + t * h * (h / g) * cfg.num_conv_pos_embeddings as f64
        + cfg.num_hidden_layers as f64 * (t * (4.0 * h * h + 2.0 * h * f) + 2.0 * t * t * h);
    (cnn, enc)
}

fn signal(n: usize) -> Vec<f32> {
    // Deterministic speech-like test signal (harmonics + AM + noise), unit variance-ish.
    let mut s = 1u64;
    (0..n)
        .map(|i| {
            s = s
                .wrapping_mul(6364136223846793005)
                .wrapping_add(1442695040888963407);
            let noise = ((s >> 40) as f32 / (1u64 << 24) as f32) - 0.5;
            let t = i as f32 / 16000.0;
            let am = 0.6 + 0.4 * (2.0 * std::f32::consts::PI * 3.0 * t).sin();
            am * ((2.0 * std::f32::consts::PI * 140.0 * t).sin()
                + 0.5 * (2.0 * std::f32::consts::PI * 280.0 * t).sin())
                + 0.1 * noise
        })
        .collect()
}

/// Prints the offline table; returns the 1 s full-forward median in ms.
fn offline_table(model: &Wav2Vec2Model, cfg: &Wav2Vec2Config, label: &str) -> f64 {
    println!("\n## offline forward, {label} (median ms)");
    println!(
        "| audio | 50 Hz full | GFLOP/s | CNN only | encoder only (T50) | 3DiFACE order (30 fps) |"
    );
    println!("|---|---|---|---|---|---|");
    let mut one_s = 0.0;
    for secs in [1usize, 2, 4] {
        let n = 16000 * secs;
        let audio = signal(n);
        let x = Tensor::from_vec(audio.clone(), (1, n), &Device::Cpu).expect("tensor");
        let iters = if secs == 1 { 11 } else { 5 };
        let full = time_ms(iters, || {
            model.forward(&x).expect("forward");
        });
        let cnn = time_ms(iters, || {
            model.cnn_features_slice(&audio).expect("cnn");
        });
        let feats = model.cnn_features(&x).expect("cnn");
        let enc = time_ms(iters, || {
            model.encode_cnn_features(&feats).expect("enc");
        });
        let t3 = time_ms(iters, || {
            model.forward_3diface(&x, 30 * secs).expect("3diface");
        });
        let t50 = cfg.num_frames(n);
        let (mc, me) = macs(cfg, n, t50);
        println!(
            "| {secs} s | {full:.1} | {:.0} | {cnn:.1} | {enc:.1} | {t3:.1} |",
            2.0 * (mc + me) / (full * 1e-3) / 1e9
        );
        if secs == 1 {
            one_s = full;
        }
    }

    one_s
}

fn main() {
    facecast_model::kernels::pin_thread_count();
    println!(
        "load average before: {}",
        load_average().unwrap_or_default()
    );
    let cfg = Wav2Vec2Config::base();
    let vb = VarBuilder::from_tensors(
        random_checkpoint(&cfg, 7).expect("weights"),
        DType::F32,
        &Device::Cpu,
    );
    // The same weights with the transformer linears on the general GEMM: the in-run baseline
    // of the packed AVX-512 kernel (kernels::packed).
    facecast_model::kernels::packed::set_packing_enabled(false);
    let unpacked = Wav2Vec2Model::load(vb.clone(), &cfg).expect("model");
    facecast_model::kernels::packed::set_packing_enabled(true);
    let model = Wav2Vec2Model::load(vb.clone(), &cfg).expect("model");
    println!(
        "wav2vec2-base, random weights, f32, {} rayon threads, backend: {}",
        candle_core::utils::get_num_threads(),
        if cfg!(feature = "openblas") {
            "OpenBLAS sgemm + gemm crate (overlapping views)"
        } else {
            "gemm crate"
        }
    );

    // With the openblas feature both backends are timed in this run (gemm crate first, as
    // the in-process baseline).
    #[cfg(feature = "openblas")]
    {
        facecast_model::kernels::set_blas_enabled(false);
        offline_table(&model, &cfg, "gemm crate only (baseline)");
        facecast_model::kernels::set_blas_enabled(true);
    }
    offline_table(
        &unpacked,
        &cfg,
        "transformer linears on the general GEMM (baseline)",
    );
    drop(unpacked);
    let one_s = offline_table(
        &model,
        &cfg,
        if cfg!(feature = "openblas") {
            "packed linears + OpenBLAS"
        } else {
            "packed linears (AVX-512 when the CPU has it) + gemm crate"
        },
    );

    // The opt-in bfloat16 path (AMX tiles), same weights, and how far its output moves.
    let mut bf16 = Wav2Vec2Model::load(vb, &cfg).expect("model");
    if bf16.use_bf16() {
        offline_table(&bf16, &cfg, "bf16 on AMX tiles (--precision bf16)");
        let x = Tensor::from_vec(signal(16000), (1, 16000), &Device::Cpu).expect("audio");
        let a = model.forward(&x).expect("f32").last_hidden_state;
        let b = bf16.forward(&x).expect("bf16").last_hidden_state;
        let diff = (&a - &b).expect("diff").abs().expect("abs");
        let max = diff
            .flatten_all()
            .and_then(|d| d.max(0))
            .and_then(|m| m.to_scalar::<f32>());
        let rms = |t: &Tensor| {
            t.sqr()
                .and_then(|s| s.mean_all())
                .and_then(|m| m.to_scalar::<f32>())
                .map(f32::sqrt)
        };
        println!(
            "bf16 vs f32, last_hidden_state on 1 s: max abs {:.3e}, rms difference {:.3e}, rms value {:.3e}",
            max.expect("max"),
            rms(&(&a - &b).expect("diff")).expect("rms"),
            rms(&a).expect("rms")
        );
    } else {
        println!("\n(bf16 on AMX tiles: not available on this CPU)");
    }
    drop(bf16);

    println!("\n## stages of one 1 s forward (median over 5 runs, ms)");
    let audio = signal(16000);
    let mut runs: Vec<Vec<(&'static str, Duration)>> = Vec::new();
    for _ in 0..7 {
        runs.push(model.stage_timings(&audio).expect("stages"));
    }
    for (i, (name, _)) in runs[0].iter().enumerate() {
        let m = median(
            runs[2..]
                .iter()
                .map(|r| r[i].1.as_secs_f64() * 1e3)
                .collect(),
        );
        println!("  {name:<24} {m:7.2}");
    }

    println!("\n## streaming, 30 fps output, W = 2 s (60 frames), 10 s of audio pushed in hop-sized blocks");
    println!("| hop | ms per window (median) | cost per 1 s of audio | share of 2 cores |");
    println!("|---|---|---|---|");
    let long = signal(16000 * 10);
    for hop_s in [0.25f64, 0.5] {
        let mut best = f64::INFINITY;
        let mut per_window = Vec::new();
        for _ in 0..2 {
            let mut st =
                Wav2Vec2Stream::new(&model, StreamConfig::video30(2.0, hop_s)).expect("stream");
            let block = (hop_s * 16000.0) as usize;
            let t = Instant::now();
            for chunk in long.chunks(block) {
                let t0 = Instant::now();
                let step = st.push(&model, chunk).expect("push");
                if step.windows.len() == 1 && step.windows[0].frame_indices.len() == 60 {
                    per_window.push(t0.elapsed().as_secs_f64() * 1e3);
                }
            }
            best = best.min(t.elapsed().as_secs_f64() * 1e3 / 10.0);
        }
        println!(
            "| {hop_s} s | {:.1} (incl. the block's CNN) | {best:.0} ms | {:.0} % |",
            median(per_window),
            best / 10.0
        );
    }

    println!("\n## PyTorch (same run)");
    match std::env::var("FACECAST_TORCH_PYTHON") {
        Ok(py) => {
            let script = concat!(env!("CARGO_MANIFEST_DIR"), "/../scripts/fixtures/wav2vec2_torch_timing.py");
            match std::process::Command::new(&py).arg(script).output() {
                Ok(o) if o.status.success() => {
                    let text = String::from_utf8_lossy(&o.stdout);
                    print!("{text}");
                    if let Some(ms) = text
                        .lines()
                        .find_map(|l| l.strip_prefix("torch_forward_1s_ms "))
                        .and_then(|v| v.trim().parse::<f64>().ok())
                    {
                        println!("ratio candle / PyTorch (1 s, 50 Hz): {:.2}  ({one_s:.1} ms vs {ms:.1} ms)", one_s / ms);
                    }
                }
                Ok(o) => println!("torch script failed: {}", String::from_utf8_lossy(&o.stderr)),
                Err(e) => println!("could not run {py}: {e}"),
            }
        }
        Err(_) => println!(
            "not measured (set FACECAST_TORCH_PYTHON); reference figure (docs/wav2vec2.md §9): 93 ms for 1 s -> ratio {:.2}",
            one_s / 93.0
        ),
    }
    println!(
        "\nload average after: {}",
        load_average().unwrap_or_default()
    );
}
