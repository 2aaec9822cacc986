//! `cargo xtask corpus`: a synthetic speech corpus with exact phoneme timings and procedural
//! motion targets, the training data of facecast's own default model. Format: DATASET.md.
//!
//! Data flow, one module per stage: [`text`] sentences → [`voices`] → [`espeak`] / [`festival`]
//! speech + phoneme timeline → [`audio`] 16 kHz + prosody → [`articulation`] (mouth, jaw) and
//! [`head`] (neck, brows) in a given [`styles`] style → [`motion`] recording → [`augment`]ed
//! variants → [`dataset`] files, splits and manifest.

pub mod articulation;
pub mod audio;
pub mod augment;
pub mod dataset;
pub mod espeak;
pub mod festival;
pub mod head;
pub mod motion;
pub mod phonemes;
pub mod rng;
pub mod styles;
pub mod text;
pub mod voices;

use std::path::PathBuf;

use anyhow::{bail, Result};
use clap::Args;

/// Options of `cargo xtask corpus`.
#[derive(Args, Debug, Clone)]
pub struct CorpusArgs {
    /// Output folder (created; must be empty or not exist unless --overwrite).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Number of sentences. Each is spoken once by a training voice; test sentences are also
    /// spoken by held-out voices.
    #[arg(long, default_value_t = 400)]
    pub sentences: usize,
    /// Augmented variants per training clip (0–4: noise at 36 dB and 24 dB below the speech,
    /// reverb, gain), chosen in rotation.
    #[arg(long, default_value_t = 2)]
    pub augment: usize,
    /// Voice-warped variants per training clip (0–4), on top of --augment: the clean clip with
    /// its vocal tract made longer (α 0.85–0.95), shorter (1.05–1.2), much longer (0.78–0.85) and
    /// much shorter (1.2–1.28), in that order, pitch moving with it (VTLP). They stand in for
    /// speakers the synthesizers do not have.
    #[arg(long, default_value_t = 0)]
    pub warp: usize,
    /// Voices held out of train/validation/test (the `test_voice` split), as `festival:NAME`,
    /// `espeak:ACCENT` (all its variants) or `espeak:ACCENT+VARIANT`. Repeat the option for
    /// more than one.
    #[arg(long = "held-out-voice", default_values_t = voices::DEFAULT_HELD_OUT.map(String::from))]
    pub held_out: Vec<String>,
    /// Share of sentences for validation and for test (each).
    #[arg(long, default_value_t = 0.1)]
    pub holdout_share: f64,
    /// Word list for the sentence templates (Debian package `wamerican`).
    #[arg(long, default_value = text::DEFAULT_WORDS)]
    pub words: PathBuf,
    /// Random seed: the same seed gives the same corpus.
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Worker threads.
    #[arg(long, default_value_t = 2)]
    pub jobs: usize,
    /// Also write noisy copies of the test clips (noise 36 dB and 24 dB below the speech, the
    /// 3DiFACE noise-robustness levels) as extra `test` entries with an `augmentation` field.
    #[arg(long)]
    pub noisy_test: bool,
    /// Replace the contents of an existing output folder.
    #[arg(long)]
    pub overwrite: bool,
}

pub fn run(args: &CorpusArgs) -> Result<()> {
    if args.sentences == 0 {
        bail!("--sentences must be at least 1");
    }
    if args.augment > 4 {
        bail!(
            "--augment is {}, at most 4 (there are four kinds)",
            args.augment
        );
    }
    if args.warp > augment::WARP_RANGES.len() {
        bail!(
            "--warp is {}, at most {} (the warp ranges)",
            args.warp,
            augment::WARP_RANGES.len()
        );
    }
    if !(0.0..0.5).contains(&args.holdout_share) {
        bail!(
            "--holdout-share is {}, expected 0 ≤ x < 0.5",
            args.holdout_share
        );
    }
    if args.jobs == 0 {
        bail!("--jobs must be at least 1");
    }
    let summary = dataset::build(args)?;
    println!("{summary}");
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    fn args() -> CorpusArgs {
        CorpusArgs {
            out: std::env::temp_dir().join("facecast-corpus-args-unused"),
            sentences: 3,
            augment: 2,
            warp: 0,
            held_out: vec![],
            holdout_share: 0.1,
            words: PathBuf::from("/nonexistent/words"),
            seed: 1,
            jobs: 1,
            noisy_test: false,
            overwrite: false,
        }
    }

    #[test]
    fn bad_options_are_named_in_the_error() {
        type Change = fn(&mut CorpusArgs);
        let cases: [(Change, &str); 5] = [
            (|a| a.sentences = 0, "--sentences"),
            (|a| a.augment = 5, "--augment"),
            (|a| a.warp = 5, "--warp"),
            (|a| a.holdout_share = 0.7, "--holdout-share"),
            (|a| a.jobs = 0, "--jobs"),
        ];
        for (change, name) in cases {
            let mut a = args();
            change(&mut a);
            let err = run(&a).unwrap_err().to_string();
            assert!(err.contains(name), "{err}");
        }
        // A missing word list is reported with the package that provides it.
        let err = format!("{:#}", run(&args()).unwrap_err());
        assert!(err.contains("wamerican"), "{err}");
    }
}
