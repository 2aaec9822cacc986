//! Developer tasks: `cargo xtask <command>`.

use std::path::PathBuf;
use std::process::Command;

use anyhow::{bail, Context, Result};
use clap::{Parser, Subcommand};

mod bundle;
mod corpus;
mod deps;
mod eval;

#[derive(Parser)]
#[command(name = "xtask", about = "facecast developer tasks")]
struct Cli {
    #[command(subcommand)]
    command: Task,
}

#[derive(Subcommand)]
enum Task {
    /// Synthesise a speech clip with espeak-ng (Debian package `espeak-ng`) as 16-bit mono WAV.
    Speech {
        /// Text to speak.
        #[arg(long)]
        text: String,
        /// espeak-ng voice, e.g. `en-us`, `en-gb+f3`.
        #[arg(long, default_value = "en-us")]
        voice: String,
        /// Words per minute.
        #[arg(long, default_value_t = 160)]
        rate: u32,
        #[arg(long, short)]
        out: PathBuf,
    },
    /// Build the synthetic training corpus: speech with exact phoneme timings and procedural
    /// motion targets (see DATASET.md).
    Corpus(corpus::CorpusArgs),
    /// Build the real-voice test set (one real speaker, test only): 16 kHz and 8 kHz datasets
    /// from Debian's Asterisk recordings and the committed phone timings.
    RealVoice(eval::real_voice::RealVoiceArgs),
    /// Measure a trained model on a dataset split (jawOpen correlation vs an energy baseline,
    /// lip closure on p/b/m), rendering with the facecast binary.
    Eval(Box<eval::EvalArgs>),
    /// Bundle the plugin: `cargo xtask bundle facecast-plugin --release` makes
    /// `target/bundled/facecast.clap` and `facecast.vst3`.
    Bundle {
        /// Package and `cargo build` flags, passed to nice-plug's bundler.
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
    /// Check the crate graph: fails when a dependency edge docs/ARCHITECTURE.md forbids exists
    /// (e.g. engine → candle, plugin → cpal).
    Deps,
    /// Run a benchmark that prints its table: `stream` (RTF, latency, seams per preset, official
    /// size and default model), `motion` (denoisers and sampling), `wav2vec2`, `wav2vec2-kernels`,
    /// `rig`. Extra arguments go to the benchmark (e.g. `stream --quick`).
    Bench {
        name: String,
        #[arg(trailing_var_arg = true, allow_hyphen_values = true)]
        args: Vec<String>,
    },
}

fn main() -> Result<()> {
    match Cli::parse().command {
        Task::Speech {
            text,
            voice,
            rate,
            out,
        } => speech(&text, &voice, rate, &out),
        Task::Corpus(args) => corpus::run(&args),
        Task::RealVoice(args) => eval::real_voice::run(&args),
        Task::Eval(args) => eval::run(&args),
        Task::Bundle { args } => bundle::run(&args),
        Task::Deps => deps::run(),
        Task::Bench { name, args } => bench(&name, &args),
    }
}

fn bench(name: &str, args: &[String]) -> Result<()> {
    const BENCHES: [&str; 5] = ["stream", "motion", "wav2vec2", "wav2vec2-kernels", "rig"];
    if !BENCHES.contains(&name) {
        bail!(
            "no benchmark `{name}`: choose one of {}",
            BENCHES.join(", ")
        );
    }
    // Each benchmark lives with the crate it measures.
    let package = match name {
        "rig" => "facecast-engine",
        _ => "facecast-model",
    };
    let cargo = std::env::var("CARGO").unwrap_or_else(|_| "cargo".into());
    let status = Command::new(cargo)
        .args(["bench", "-p", package, "--bench"])
        .arg(name.replace('-', "_"))
        .arg("--")
        .args(args)
        .status()
        .context("running cargo bench")?;
    if !status.success() {
        bail!("benchmark `{name}` failed ({status})");
    }
    Ok(())
}

fn speech(text: &str, voice: &str, rate: u32, out: &std::path::Path) -> Result<()> {
    let status = Command::new("espeak-ng")
        .args(["-v", voice, "-s", &rate.to_string(), "-w"])
        .arg(out)
        .arg(text)
        .status()
        .context("running espeak-ng (install it with `apt-get install espeak-ng`)")?;
    if !status.success() {
        bail!("espeak-ng failed with {status}");
    }
    println!("wrote {}", out.display());
    Ok(())
}
