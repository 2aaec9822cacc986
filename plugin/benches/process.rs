//! CPU time of `process` per block, as a host's audio thread sees it: the stereo block is
//! downmixed into the ring and delayed by the reported latency while the engine runs the default
//! model on its own threads. Baseline in the same run: copying the block (the least a
//! pass-through does). Prints medians; `cargo bench -p facecast-plugin --bench process`.

#[path = "../tests/direct/mod.rs"]
mod direct;

use std::time::{Duration, Instant};

use direct::*;
use facecast_plugin::{Facecast, FacecastParams, TextSettings};
use nice_plug::prelude::*;

fn median(mut v: Vec<Duration>) -> Duration {
    v.sort();
    v[v.len() / 2]
}

fn main() {
    let rate = 48_000.0f32;
    // Frames go to a closed port: sending costs the engine, not `process`.
    let sink = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = sink.local_addr().unwrap().port();
    println!("process() per block, 48 kHz stereo, balanced preset, engine running (median of blocks over 4 s of audio each)");
    println!(
        "{:>6} {:>14} {:>14} {:>10}",
        "block", "process", "copy baseline", "of budget"
    );
    for block in [64usize, 512, 4096] {
        let params = FacecastParams::with_text(TextSettings {
            osc_host: "127.0.0.1".into(),
            character: "bench".into(),
            model_path: String::new(),
            map: String::new(),
        });
        set_param(&params, "port", port as f32);
        let mut p = Facecast::with_params(params);
        activate(&mut p, 2, rate, block as u32, ProcessMode::Realtime);
        let blocks = (4.0 * rate) as usize / block;
        let signal: Vec<f32> = (0..block * blocks)
            .map(|i| (i as f32 * 0.013).sin() * 0.3)
            .collect();
        let mut audio = vec![signal.clone(), signal.clone()];
        let mut ctx = Process::new(PluginApi::Clap, Transport::new(rate));
        let mut times = Vec::with_capacity(blocks);
        let mut copies = Vec::with_capacity(blocks);
        let mut scratch = vec![vec![0.0f32; block]; 2];
        for b in 0..blocks {
            let range = b * block..(b + 1) * block;
            let t = Instant::now();
            for (s, c) in scratch.iter_mut().zip(&audio) {
                s.copy_from_slice(&c[range.clone()]);
            }
            std::hint::black_box(&scratch);
            copies.push(t.elapsed());
            let mut timed = |f: &mut dyn FnMut()| {
                let t = Instant::now();
                f();
                times.push(t.elapsed());
            };
            process_block(&mut p, &mut ctx, &mut audio, range, &mut timed);
            // Real-time pace, so the engine competes with `process` as it would in a host.
            std::thread::sleep(Duration::from_secs_f64(block as f64 / rate as f64));
        }
        let budget = Duration::from_secs_f64(block as f64 / rate as f64);
        let m = median(times);
        println!(
            "{block:>6} {:>11.2} µs {:>11.2} µs {:>9.4}%",
            m.as_secs_f64() * 1e6,
            median(copies).as_secs_f64() * 1e6,
            100.0 * m.as_secs_f64() / budget.as_secs_f64()
        );
        p.deactivate();
    }
}
