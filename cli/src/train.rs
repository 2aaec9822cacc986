//! `facecast train` (face and head denoisers on a facecast dataset → a model folder) and
//! `facecast finetune` (personalise a trained model's style maps and output layer).

use std::path::PathBuf;

use anyhow::{Context, Result};
use clap::Args;
use facecast_train::diffusion_train::{
    finetune, train_model, Encoder, FinetuneConfig, TrainConfig,
};

/// Channel multipliers as the options write them (`1,2`).
fn multipliers(m: &[usize]) -> String {
    m.iter().map(usize::to_string).collect::<Vec<_>>().join(",")
}

fn parse_multi(what: &str, s: &str) -> Result<Vec<usize>> {
    s.split(',')
        .map(|p| {
            p.trim()
                .parse::<usize>()
                .with_context(|| format!("--{what}: `{p}` in `{s}` is not a count"))
        })
        .collect()
}

/// Every default below is `TrainConfig::default()`'s: training's defaults are defined once.
#[derive(Args, Debug)]
pub struct TrainArgs {
    /// Dataset folder (manifest.json, clips/; see DATASET.md).
    #[arg(long)]
    pub data: PathBuf,
    /// Model folder to write (holistic.json, face/, head/, checkpoint/, training.json).
    #[arg(long)]
    pub out: PathBuf,
    /// Face training steps.
    #[arg(long, default_value_t = TrainConfig::default().face_steps)]
    pub steps: usize,
    /// Head training steps (default: half the face steps; 0 = no head model).
    #[arg(long)]
    pub head_steps: Option<usize>,
    #[arg(long, default_value_t = TrainConfig::default().batch)]
    pub batch: usize,
    #[arg(long, default_value_t = TrainConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = TrainConfig::default().seed)]
    pub seed: u64,
    /// Frozen audio encoder folder (config.json + model.safetensors, Hugging Face names).
    /// Without it a small seeded random Wav2Vec2 is used.
    #[arg(long)]
    pub encoder: Option<PathBuf>,
    /// Denoiser width (face and head; the head reads the face's `ch`-wide features).
    #[arg(long, default_value_t = TrainConfig::default().ch)]
    pub ch: usize,
    /// Face channel multipliers, e.g. `1,2` (must be 1,2,4,…).
    #[arg(long, default_value_t = multipliers(&TrainConfig::default().ch_multi))]
    pub ch_multi: String,
    /// Head channel multipliers, e.g. `1,2`.
    #[arg(long, default_value_t = multipliers(&TrainConfig::default().head_ch_multi))]
    pub head_ch_multi: String,
    /// Diffusion steps T (cosine schedule).
    #[arg(long, default_value_t = TrainConfig::default().diffusion_steps)]
    pub diffusion_steps: usize,
    /// Face window, frames (the longest, with --window-min).
    #[arg(long, default_value_t = TrainConfig::default().window)]
    pub window: usize,
    /// Shortest face window, frames: each step draws its window length from WINDOW-MIN to
    /// WINDOW (facecast's option; the official face's output depends on the window length, and
    /// the streaming presets run 8 to 32 frames).
    #[arg(long)]
    pub window_min: Option<usize>,
    /// Head window, frames (the longest, with --head-window-min).
    #[arg(long, default_value_t = TrainConfig::default().head_window)]
    pub head_window: usize,
    /// Shortest head window, frames: each head step draws its window length from
    /// HEAD-WINDOW-MIN to HEAD-WINDOW (the streaming presets run 8 to 32 frames).
    #[arg(long)]
    pub head_window_min: Option<usize>,
    /// Share of the head's in-painting samples whose known frames are a prefix, the streaming
    /// engine's pattern (0 to 1; 0: only the authors' gap and keyframe masks).
    #[arg(long, default_value_t = TrainConfig::default().head_prefix_share)]
    pub head_prefix_share: f64,
    /// Write a checkpoint every N steps.
    #[arg(long, default_value_t = TrainConfig::default().checkpoint_every)]
    pub checkpoint_every: usize,
    /// Validation loss every N steps.
    #[arg(long, default_value_t = TrainConfig::default().val_every)]
    pub val_every: usize,
    /// Leave out the augmented variants of the train clips.
    #[arg(long)]
    pub no_augmented: bool,
    /// Use only the first N clean train clips (and their variants); 0 = all.
    #[arg(long, default_value_t = TrainConfig::default().max_clips)]
    pub max_clips: usize,
    /// Give the face the style one-hot at its input too (facecast's extension; the official
    /// model adds it only before the output layer, where a style can offset the motion but not
    /// scale it).
    #[arg(long)]
    pub style_input: bool,
    /// Give the face's lower levels frame-aligned audio (facecast's extension; the official
    /// row-major reshape makes the output depend on the window length).
    #[arg(long)]
    pub aligned_audio: bool,
    /// Feed the face the encoder's phoneme posteriors (its frozen lm_head and a softmax)
    /// instead of its hidden states (facecast's extension; needs an --encoder from
    /// train-encoder).
    #[arg(long)]
    pub audio_posteriors: bool,
    /// With --audio-posteriors: on a share of the face's training samples, divide the posterior
    /// logits by a temperature drawn from 1 to MAX, so the face also learns to follow the less
    /// certain posteriors of unheard voices (facecast's extension; 1 = off).
    #[arg(long, value_name = "MAX", default_value_t = TrainConfig::default().posterior_tempering)]
    pub posterior_tempering: f64,
    /// Share of the face's training samples that --posterior-tempering tempers.
    #[arg(long, value_name = "P", default_value_t = TrainConfig::default().posterior_tempering_share)]
    pub posterior_tempering_share: f64,
    /// Weight of the face's x0 loss at frames where the target's lips are closed, against 1
    /// elsewhere (facecast's extension; 1 = the paper's plain mean).
    #[arg(long, value_name = "W", default_value_t = TrainConfig::default().closure_weight)]
    pub closure_weight: f64,
    /// Keep an exponential moving average of the weights with this decay (e.g. 0.999, about
    /// the last 1000 steps) and write it as the model; validation reads it too (0 = off).
    #[arg(long, value_name = "DECAY", default_value_t = TrainConfig::default().ema_decay)]
    pub ema: f64,
    /// The head's own --ema decay (default: the same as --ema; 0 = the head's last weights).
    #[arg(long, value_name = "DECAY")]
    pub head_ema: Option<f64>,
    /// Continue from OUT/checkpoint (same options required).
    #[arg(long)]
    pub resume: bool,
}

/// The training configuration the options describe.
fn config(a: &TrainArgs) -> Result<TrainConfig> {
    Ok(TrainConfig {
        seed: a.seed,
        face_steps: a.steps,
        head_steps: a.head_steps.unwrap_or(a.steps / 2),
        batch: a.batch,
        lr: a.lr,
        diffusion_steps: a.diffusion_steps,
        ch: a.ch,
        ch_multi: parse_multi("ch-multi", &a.ch_multi)?,
        head_ch_multi: parse_multi("head-ch-multi", &a.head_ch_multi)?,
        window: a.window,
        window_min: a.window_min.unwrap_or(0),
        head_window: a.head_window,
        head_window_min: a.head_window_min.unwrap_or(0),
        head_prefix_share: a.head_prefix_share,
        checkpoint_every: a.checkpoint_every,
        val_every: a.val_every,
        augmented: !a.no_augmented,
        max_clips: a.max_clips,
        style_input: a.style_input,
        aligned_audio: a.aligned_audio,
        audio_posteriors: a.audio_posteriors,
        posterior_tempering: a.posterior_tempering,
        posterior_tempering_share: a.posterior_tempering_share,
        closure_weight: a.closure_weight,
        ema_decay: a.ema,
        head_ema_decay: a.head_ema,
        ..TrainConfig::default()
    })
}

pub fn run_train(a: TrainArgs) -> Result<()> {
    let encoder = match &a.encoder {
        Some(d) => Encoder::from_dir(d)
            .with_context(|| format!("loading the audio encoder from {}", d.display()))?,
        None => {
            eprintln!(
                "no --encoder: using a seeded random small Wav2Vec2 (seed {})",
                a.seed
            );
            Encoder::random(a.seed)?
        }
    };
    let cfg = config(&a)?;
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let p = train_model(&a.data, &a.out, &encoder, &cfg, a.resume, &mut |l| {
        eprintln!("{l}")
    })
    .with_context(|| format!("training on {}", a.data.display()))?;
    println!("{}", p.display());
    Ok(())
}

#[derive(Args, Debug)]
pub struct FinetuneArgs {
    /// The trained model's holistic.json.
    #[arg(long)]
    pub model: PathBuf,
    /// The target speaker's dataset (30–100 s is enough).
    #[arg(long)]
    pub data: PathBuf,
    /// Folder for the personalised model.
    #[arg(long)]
    pub out: PathBuf,
    #[arg(long, default_value_t = FinetuneConfig::default().steps)]
    pub steps: usize,
    #[arg(long, default_value_t = FinetuneConfig::default().batch)]
    pub batch: usize,
    #[arg(long, default_value_t = FinetuneConfig::default().lr)]
    pub lr: f64,
    #[arg(long, default_value_t = FinetuneConfig::default().seed)]
    pub seed: u64,
    /// Identity slot trained for the target (the authors personalise into slot 2).
    #[arg(long, default_value_t = FinetuneConfig::default().identity)]
    pub identity: usize,
    #[arg(long, default_value_t = FinetuneConfig::default().window)]
    pub window: usize,
}

pub fn run_finetune(a: FinetuneArgs) -> Result<()> {
    let fc = FinetuneConfig {
        steps: a.steps,
        batch: a.batch,
        lr: a.lr,
        seed: a.seed,
        identity: a.identity,
        window: a.window,
        ..FinetuneConfig::default()
    };
    std::fs::create_dir_all(&a.out).with_context(|| format!("creating {}", a.out.display()))?;
    let p = finetune(&a.model, &a.data, &a.out, &fc, &mut |l| eprintln!("{l}"))
        .with_context(|| format!("personalising {}", a.model.display()))?;
    println!("{}", p.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(Parser)]
    struct Train {
        #[command(flatten)]
        a: TrainArgs,
    }

    #[derive(Parser)]
    struct Finetune {
        #[command(flatten)]
        a: FinetuneArgs,
    }

    #[test]
    fn the_options_default_to_the_training_crates_defaults() {
        let a = Train::parse_from(["t", "--data", "d", "--out", "o"]).a;
        let json = |c: &TrainConfig| serde_json::to_value(c).unwrap();
        assert_eq!(json(&config(&a).unwrap()), json(&TrainConfig::default()));
        let f = Finetune::parse_from(["t", "--model", "m", "--data", "d", "--out", "o"]).a;
        let d = FinetuneConfig::default();
        assert_eq!(
            (f.steps, f.batch, f.lr, f.seed, f.identity, f.window),
            (d.steps, d.batch, d.lr, d.seed, d.identity, d.window)
        );
    }
}
