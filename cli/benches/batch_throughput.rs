//! `facecast batch` throughput on this machine's cores: the repository's default model at its
//! own offline steps, 24 lines of 1–3 s cut from the generated speech in `assets/speech`.
//! One worker (on one thread, and on every core through the models' own threads) against one
//! worker per core (processes and threads). Prints the median of 5 runs of each: lines per
//! minute and audio seconds rendered per second.
//! Run with `cargo bench -p facecast --bench batch_throughput`.

use std::path::{Path, PathBuf};
use std::process::Command;
use std::time::Instant;

use facecast_engine::run::load_average;

const LINES: usize = 24;
const RUNS: usize = 5;

fn median(mut v: Vec<f64>) -> f64 {
    v.sort_by(f64::total_cmp);
    v[v.len() / 2]
}

/// `LINES` clips of 1–3 s from different places of the speech; their total length, seconds.
fn clips(dir: &Path) -> f64 {
    let src = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/speech/hello.wav");
    let mut total = 0.0;
    std::fs::create_dir_all(dir).unwrap();
    for i in 0..LINES {
        let mut r = hound::WavReader::open(&src).unwrap();
        let spec = r.spec();
        let rate = spec.sample_rate as f64;
        let secs = 1.0 + (i % 5) as f64 * 0.5;
        let start = (i as f64 * 0.37) % (12.0 - secs);
        let skip = (start * rate) as usize * spec.channels as usize;
        let n = (secs * rate) as usize * spec.channels as usize;
        let mut w = hound::WavWriter::create(dir.join(format!("line_{i:02}.wav")), spec).unwrap();
        for v in r.samples::<i16>().skip(skip).take(n) {
            w.write_sample(v.unwrap()).unwrap();
        }
        w.finalize().unwrap();
        total += n as f64 / spec.channels as f64 / rate;
    }
    total
}

fn cpu_name() -> String {
    let info = std::fs::read_to_string("/proc/cpuinfo").unwrap_or_default();
    let name = info
        .lines()
        .find_map(|l| l.strip_prefix("model name"))
        .map(|l| l.trim_start_matches([' ', '\t', ':']).to_string())
        .unwrap_or_else(|| "unknown CPU".into());
    let avx2 = info.contains(" avx2");
    format!(
        "{name}, {} cores{}",
        std::thread::available_parallelism().map_or(1, |n| n.get()),
        if avx2 { ", AVX2" } else { "" }
    )
}

/// CPU seconds used by the waited-for children so far (their own waited-for children
/// included): utime + stime of `/proc/self/stat`'s cutime and cstime, at 100 ticks a second.
fn children_cpu_seconds() -> f64 {
    let stat = std::fs::read_to_string("/proc/self/stat").unwrap_or_default();
    // Fields after the command name, which is in parentheses and may hold spaces.
    let rest = stat.rsplit_once(')').map_or("", |(_, r)| r);
    let f: Vec<f64> = rest
        .split_whitespace()
        .map(|v| v.parse().unwrap_or(0.0))
        .collect();
    // cutime and cstime are fields 16 and 17 of the whole line, 14 and 15 after `) `.
    (f.get(13).copied().unwrap_or(0.0) + f.get(14).copied().unwrap_or(0.0)) / 100.0
}

fn main() {
    let dir: PathBuf =
        std::env::temp_dir().join(format!("facecast-bench-batch-{}", std::process::id()));
    let audio = dir.join("audio");
    let seconds = clips(&audio);
    let cores = std::thread::available_parallelism().map_or(1, |n| n.get());
    let model = Path::new(env!("CARGO_MANIFEST_DIR")).join("../models/default/holistic.json");
    println!(
        "facecast batch: {LINES} lines, {seconds:.1} s of speech, default model at its offline steps; {}",
        cpu_name()
    );
    println!(
        "median of {RUNS} runs; wall time includes starting the workers and loading the models; load average before: {}",
        load_average().unwrap_or_default()
    );
    let c = cores.to_string();
    let configs: Vec<(&str, &str, String, String)> = vec![
        ("1 worker, 1 thread", "process", "1".into(), "1".into()),
        (
            "1 worker, all cores' threads",
            "process",
            "1".into(),
            c.clone(),
        ),
        (
            "1 process per core, 1 thread each",
            "process",
            c.clone(),
            "1".into(),
        ),
        (
            "1 thread worker per core, 1 thread each",
            "thread",
            c.clone(),
            "1".into(),
        ),
    ];
    // Runs interleaved (each round runs every arrangement once), so a busy spell on a shared
    // machine slows all of them alike.
    let out = dir.join("out");
    let mut walls = vec![Vec::new(); configs.len()];
    let mut cpu = vec![Vec::new(); configs.len()];
    for _ in 0..RUNS {
        for (k, (_, kind, workers, threads)) in configs.iter().enumerate() {
            let c0 = children_cpu_seconds();
            let t = Instant::now();
            let o = Command::new(env!("CARGO_BIN_EXE_facecast"))
                .args([
                    "batch",
                    audio.to_str().unwrap(),
                    "-o",
                    out.to_str().unwrap(),
                ])
                .args(["--model", model.to_str().unwrap(), "--force"])
                .args([
                    "--worker-kind",
                    kind,
                    "--workers",
                    workers,
                    "--threads",
                    threads,
                ])
                .output()
                .unwrap();
            assert!(o.status.success(), "{}", String::from_utf8_lossy(&o.stderr));
            walls[k].push(t.elapsed().as_secs_f64());
            cpu[k].push(children_cpu_seconds() - c0);
        }
    }
    for (k, (label, ..)) in configs.iter().enumerate() {
        let wall = median(walls[k].clone());
        println!(
            "{label:<42} {:>7.1} lines/min {:>7.2} audio-s/s ({wall:.2} s wall, {:.2} CPU-s)",
            LINES as f64 / wall * 60.0,
            seconds / wall,
            median(cpu[k].clone()),
        );
    }
    println!("load average after: {}", load_average().unwrap_or_default());
    let _ = std::fs::remove_dir_all(&dir);
}
