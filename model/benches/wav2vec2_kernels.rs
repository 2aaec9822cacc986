//! Matrix-multiply throughput of the kernel backends on the wav2vec2-base shapes
//! (`cargo bench -p facecast-model --bench wav2vec2_kernels [--features openblas]`).
//! Candle's stock matmul on the same shapes is measured in the same run as the baseline.

use std::time::Instant;

use candle_core::{Device, Tensor};
use facecast_model::kernels::packed::PackedLinear;
use facecast_model::kernels::{sgemm, MatMut, MatRef};

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(|a, b| a.total_cmp(b));
    v[v.len() / 2]
}

fn time_ms(iters: usize, mut f: impl FnMut()) -> f64 {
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

fn main() {
    facecast_model::kernels::pin_thread_count();
    println!(
        "backend: {}",
        if cfg!(feature = "openblas") {
            "OpenBLAS"
        } else {
            "gemm crate"
        }
    );
    println!(
        "| shape (m×k · (n×k)ᵀ) | sgemm ms | GFLOP/s | packed linear ms | GFLOP/s | bf16 AMX ms | GFLOP/s | candle matmul ms | GFLOP/s |"
    );
    println!("|---|---|---|---|---|---|---|---|---|");
    for (m, k, n) in [
        (49, 768, 3072),
        (49, 3072, 768),
        (49, 768, 2304),
        (199, 768, 3072),
        (1599, 1536, 512),
        (60, 768, 3072),
    ] {
        let a: Vec<f32> = (0..m * k)
            .map(|i| ((i % 97) as f32 - 48.0) * 0.01)
            .collect();
        let w: Vec<f32> = (0..n * k)
            .map(|i| ((i % 89) as f32 - 44.0) * 0.01)
            .collect();
        let mut c = vec![0f32; m * n];
        let ours = time_ms(21, || {
            sgemm(
                MatRef::new(&a, m, k),
                MatRef::new(&w, n, k).t(),
                MatMut::new(&mut c, m, n),
                false,
            )
        });
        let lin = PackedLinear::new(w.clone(), vec![0.0; n], k, n);
        let packed = time_ms(21, || lin.forward_into(&a, m, &mut c));
        // The opt-in bfloat16 path on AMX tiles (NaN where the CPU has no AMX).
        let mut lin16 = PackedLinear::new(w.clone(), vec![0.0; n], k, n);
        let bf16 = if lin16.use_bf16() {
            time_ms(21, || lin16.forward_into(&a, m, &mut c))
        } else {
            f64::NAN
        };
        let ta = Tensor::from_vec(a.clone(), (m, k), &Device::Cpu).unwrap();
        let tw = Tensor::from_vec(w.clone(), (n, k), &Device::Cpu).unwrap();
        let cand = time_ms(21, || {
            ta.matmul(&tw.t().unwrap()).unwrap();
        });
        let fl = 2.0 * (m * n * k) as f64 / 1e9;
        println!(
            "| {m}×{k} · ({n}×{k})ᵀ | {ours:.2} | {:.0} | {packed:.2} | {:.0} | {bf16:.2} | {:.0} | {cand:.2} | {:.0} |",
            fl / ours * 1e3,
            fl / packed * 1e3,
            fl / bf16 * 1e3,
            fl / cand * 1e3
        );
    }
}
