//! `facecast train-encoder`: pre-train the small Wav2Vec2 audio encoder on a dataset with
//! phoneme timings (frame-wise phoneme classification at 50 Hz), to be frozen afterwards.

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use facecast_model::models::wav2vec2::Wav2Vec2Config;
use facecast_train::encoder::{self, OptimOptions, RunOptions};
use facecast_train::encoder_augment::EncoderAugment;

#[derive(Args, Debug)]
pub struct TrainEncoderArgs {
    /// Dataset folder (manifest.json, clips with ID.phonemes.json; see DATASET.md).
    #[arg(long)]
    pub data: PathBuf,
    /// Output folder: config.json, model.safetensors (best validation accuracy), metrics.json.
    #[arg(long, short, required_unless_present = "evaluate")]
    pub out: Option<PathBuf>,
    /// Train nothing: measure the encoder in this folder (config.json, model.safetensors with
    /// its lm_head, as train-encoder writes them) on the dataset's splits and print the figures.
    #[arg(long, conflicts_with = "out")]
    pub evaluate: Option<PathBuf>,
    /// Hugging Face config.json of the encoder to train (default: the small built-in one).
    #[arg(long, conflicts_with = "init")]
    pub config: Option<PathBuf>,
    /// Continue training the encoder in this folder (as train-encoder writes it: config.json,
    /// model.safetensors with its lm_head) instead of starting from random weights; the
    /// optimiser and its schedule start afresh.
    #[arg(long)]
    pub init: Option<PathBuf>,
    /// Optimiser steps (also the length of the cosine schedule).
    #[arg(long, default_value_t = 4000)]
    pub steps: usize,
    /// Stop earlier after this many minutes of training.
    #[arg(long)]
    pub max_minutes: Option<f64>,
    /// Crops per batch.
    #[arg(long, default_value_t = 8)]
    pub batch: usize,
    /// Crop length in CNN frames (50 per second).
    #[arg(long, default_value_t = 80)]
    pub crop_frames: usize,
    /// Peak learning rate (AdamW).
    #[arg(long, default_value_t = 1e-3)]
    pub lr: f64,
    #[arg(long, default_value_t = 0.01)]
    pub weight_decay: f64,
    #[arg(long, default_value_t = 200)]
    pub warmup: usize,
    /// Validate (and keep the best weights) every this many steps.
    #[arg(long, default_value_t = 100)]
    pub eval_every: usize,
    /// Use at most this many clips per split (quick runs).
    #[arg(long)]
    pub max_clips: Option<usize>,
    #[arg(long, default_value_t = 1)]
    pub seed: u64,
    /// Every other step, train in the 3DiFACE order (CNN features interpolated to this
    /// video rate before the projection), as the face model uses the encoder; 0: 50 Hz only.
    #[arg(long, default_value_t = 30.0)]
    pub video_fps: f64,
    /// Probability that a training crop goes through a random equaliser (three peaking bands
    /// of ±9 dB and a ±6 dB high shelf), for speakers and channels the corpus lacks.
    #[arg(long, default_value_t = 0.0)]
    pub eq_prob: f64,
    /// wav2vec2's time masking while training (`mask_time_prob`; 0 = off): about this share
    /// of the projected feature frames is zeroed, in spans of --time-mask-len frames.
    #[arg(long, default_value_t = 0.0)]
    pub time_mask_prob: f64,
    /// Frames per masked span (`mask_time_length`).
    #[arg(long, default_value_t = 10)]
    pub time_mask_len: usize,
    /// Cross-entropy weight of the frames labelled P, B or M against 1 for the others: the
    /// face needs those phonemes to close the lips.
    #[arg(long, default_value_t = 1.0)]
    pub bilabial_weight: f64,
}

pub fn run(a: TrainEncoderArgs) -> Result<()> {
    let cfg = match (&a.config, a.evaluate.as_ref().or(a.init.as_ref())) {
        (Some(p), _) => Wav2Vec2Config::from_hf_json(p)?,
        (None, Some(dir)) => Wav2Vec2Config::from_hf_json(dir.join("config.json"))?,
        (None, None) => encoder::small_config(),
    };
    eprintln!("loading {} ...", a.data.display());
    let corpus = encoder::load_corpus(&a.data, &cfg, a.max_clips)
        .with_context(|| format!("reading the dataset in {}", a.data.display()))?;
    let fps = (a.video_fps > 0.0).then_some(a.video_fps);
    let opts = RunOptions {
        optim: OptimOptions {
            lr: a.lr,
            weight_decay: a.weight_decay,
            warmup_steps: a.warmup,
            total_steps: a.steps,
            clip_norm: 1.0,
        },
        batch: a.batch,
        crop_frames: a.crop_frames,
        eval_every: a.eval_every,
        seed: a.seed,
        video_fps: fps,
        max_seconds: a.max_minutes.map(|m| m * 60.0),
        augment: EncoderAugment {
            eq_prob: a.eq_prob,
            time_mask_prob: a.time_mask_prob,
            time_mask_len: a.time_mask_len,
        },
        init: a.init.clone(),
        bilabial_weight: a.bilabial_weight,
    };
    if let Some(dir) = &a.evaluate {
        let f = encoder::measure(dir, &corpus, fps)
            .with_context(|| format!("measuring the encoder in {}", dir.display()))?;
        print_figures(&f);
        return Ok(());
    }
    let out = a.out.context("--out is required")?;
    let r = encoder::run(&corpus, &cfg, &opts, &out, |l| println!("{l}"))?;
    print_figures(&r.figures);
    println!(
        "done: {} steps in {:.0} s, best at step {} (majority class: {:.4}, {:.4}, {:.4})",
        r.steps,
        r.seconds,
        r.best_step,
        r.majority_validation,
        r.majority_test,
        r.majority_test_voice
    );
    Ok(())
}

fn print_figures(f: &encoder::Figures) {
    println!(
        "frame accuracy at 50 Hz: validation {:.4}, test {:.4}, test_voice {:.4}",
        f.validation_accuracy, f.test_accuracy, f.test_voice_accuracy
    );
    if let (Some(fps), Some(v), Some(t), Some(tv)) = (
        f.video_fps,
        f.validation_accuracy_video,
        f.test_accuracy_video,
        f.test_voice_accuracy_video,
    ) {
        println!(
            "3DiFACE order at {fps} fps: frame accuracy validation {v:.4}, test {t:.4}, test_voice {tv:.4}"
        );
    }
    for v in &f.test_voice_by_voice {
        println!(
            "test_voice {}: {} clips, {} frames, accuracy {:.4}, P/B/M found {} of {}",
            if v.voice.is_empty() {
                "(no voice)"
            } else {
                &v.voice
            },
            v.clips,
            v.frames,
            v.accuracy,
            v.bilabials_found,
            v.bilabial_runs
        );
    }
}
