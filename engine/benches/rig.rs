//! Rig adapter costs per 30 fps frame on one core: the FLAME fit at FLAME's size (5023 vertices,
//! synthetic model) with 50 and 100 expressions, linear only and with Gauss-Newton; a FLAME →
//! ARKit retarget map; One Euro smoothing; blinks + gaze. Baselines in the same run: one full
//! FLAME forward pass (LBS) and a plain f32 mat-vec of the pseudo-inverse's size.
//! Run with `cargo bench -p facecast-engine --bench rig`. Prints medians.

#[path = "../tests/rig_common/mod.rs"]
mod rig_common;

use std::sync::Arc;
use std::time::Instant;

use facecast_engine::rig::blinks::{BlinkConfig, GazeConfig};
use facecast_engine::rig::flame_fit::{FitBase, FitConfig, FlameFit};
use facecast_engine::rig::retarget::{LinearMap, MapFile, MAP_FORMAT};
use facecast_engine::rig::smoothing::SmoothingConfig;
use facecast_engine::rig::{AdapterChain, RigConfig};
use facecast_protocol::{Frame, Group, Layout};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const N: usize = 5023;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// Median µs of `f(i)` over `iters` calls (after 3 warm-up calls).
fn time_us(iters: usize, mut f: impl FnMut(usize)) -> f64 {
    for i in 0..3 {
        f(i);
    }
    median(
        (0..iters)
            .map(|i| {
                let t = Instant::now();
                f(i);
                t.elapsed().as_secs_f64() * 1e6
            })
            .collect(),
    )
}

fn main() {
    let model = Arc::new(rig_common::synthetic(7, N, 20, 100, 3e-3).model);
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let frames: Vec<Vec<f32>> = (0..32)
        .map(|_| {
            let (psi, jaw) = rig_common::random_params(&mut rng, 100, 0.35);
            let mut pose = [0.0f32; 15];
            pose[6..9].copy_from_slice(&jaw);
            model.forward(&[], &psi, &pose).unwrap()
        })
        .collect();
    println!("rig adapters, {N} vertices, one core; medians");
    println!("(frames made with 100 expression coefficients and jaw up to 0.35 rad: a K=50 fit leaves the other 50 as residual)");
    let pose = [
        0.0f32, 0.0, 0.0, 0.0, 0.0, 0.0, 0.3, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0, 0.0,
    ];
    let expr = vec![0.05f32; 100];
    let base_fwd = time_us(20, |_| {
        std::hint::black_box(model.forward(&[], &expr, &pose).unwrap());
    });
    println!("baseline  FLAME forward pass (100 expr, LBS)          {base_fwd:9.1} µs");
    for k in [50usize, 100] {
        let rows = 3 * N;
        let p = k + 3;
        let mat: Vec<f32> = (0..p * rows).map(|i| (i % 7) as f32 * 1e-3).collect();
        let x = &frames[0];
        let base_mv = time_us(50, |_| {
            let y: Vec<f32> = (0..p)
                .map(|r| {
                    mat[r * rows..(r + 1) * rows]
                        .iter()
                        .zip(x)
                        .map(|(a, b)| a * b)
                        .sum()
                })
                .collect();
            std::hint::black_box(y);
        });
        println!("baseline  plain mat-vec {p}×{rows}                   {base_mv:9.1} µs");
        let t = Instant::now();
        let mut fit = FlameFit::new(
            model.clone(),
            FitBase::FlameTemplate,
            FitConfig {
                expressions: k,
                gauss_newton: 0,
                ..FitConfig::default()
            },
        )
        .unwrap();
        println!(
            "setup     FLAME fit K={k:<3} (once per stream)          {:9.1} ms",
            t.elapsed().as_secs_f64() * 1e3
        );
        for gn in [0usize, 1, 2] {
            fit.set_gauss_newton(gn);
            let mut res = Vec::new();
            let us = time_us(40, |i| {
                let r = fit.fit(&frames[i % frames.len()]).unwrap();
                res.push(r.residual_mm);
            });
            let worst = res.iter().copied().fold(0.0f32, f32::max);
            println!(
                "FLAME fit K={k:<3} Gauss-Newton {gn}                      {us:9.1} µs   (max residual {worst:.2e} mm)"
            );
        }
    }
    // FLAME (100 expr + jaw + neck) → ARKit-52, dense.
    let input = Arc::new(
        Layout::new(vec![
            Group::Expression { count: 100 },
            Group::Neck,
            Group::Jaw,
        ])
        .unwrap(),
    );
    let columns = input.channel_names();
    let rows: Vec<String> = facecast_protocol::ARKIT_NAMES
        .iter()
        .map(|n| format!("arkit.{n}"))
        .collect();
    let map = MapFile {
        format: MAP_FORMAT.into(),
        version: 1,
        matrix: (0..rows.len())
            .map(|r| {
                (0..columns.len())
                    .map(|c| ((r * 31 + c * 17) % 13) as f32 * 0.01)
                    .collect()
            })
            .collect(),
        offset: vec![0.0; rows.len()],
        rows,
        columns,
        pass: vec!["neck".into()],
        metadata: Default::default(),
    };
    let lm = LinearMap::new(&map, input.clone()).unwrap();
    let f = Frame::new(input.clone(), 0, 0.0, vec![0.1; input.len()]).unwrap();
    let us = time_us(2000, |_| {
        std::hint::black_box(lm.apply(&f).unwrap());
    });
    println!("retarget  FLAME 106 → ARKit 52 + neck                 {us:9.2} µs");
    // One Euro on every channel of the default model's layout (jaw + ARKit + neck = 58).
    let layout = Arc::new(Layout::new(vec![Group::Jaw, Group::Arkit, Group::Neck]).unwrap());
    let mut sm = SmoothingConfig::default();
    sm.add_smooth("one-euro").unwrap();
    let mut chain = AdapterChain::new(
        layout.clone(),
        RigConfig {
            smoothing: sm,
            ..RigConfig::default()
        },
    )
    .unwrap();
    let frames58: Vec<Frame> = (0..4000)
        .map(|i| {
            Frame::new(
                layout.clone(),
                i as u64,
                i as f64 / 30.0,
                vec![((i % 17) as f32) * 0.05; 58],
            )
            .unwrap()
        })
        .collect();
    let us = time_us(2000, |i| {
        std::hint::black_box(chain.apply(frames58[i].clone()).unwrap());
    });
    println!("One Euro  58 channels                                 {us:9.2} µs");
    let mut chain = AdapterChain::new(
        layout.clone(),
        RigConfig {
            blinks: Some(BlinkConfig::default()),
            gaze: Some(GazeConfig::default()),
            ..RigConfig::default()
        },
    )
    .unwrap();
    let us = time_us(2000, |i| {
        std::hint::black_box(chain.apply(frames58[i].clone()).unwrap());
    });
    println!("blinks + gaze (jaw + ARKit + neck)                    {us:9.2} µs");
    let identity = time_us(2000, |i| {
        std::hint::black_box(frames58[i].clone());
    });
    println!("baseline  frame clone (58 channels)                   {identity:9.2} µs");
}
