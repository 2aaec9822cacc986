//! `facecast convert`: an official 3DiFACE checkpoint (`model*.pt` + `args.yml`) to facecast's
//! safetensors + manifest, checked against the tensor shapes and by loading it.

use std::path::PathBuf;

use anyhow::Context;
use clap::Args;
use facecast_model::models::manifest::{convert_checkpoint, ModelKind};

#[derive(Args, Debug)]
pub struct ConvertArgs {
    /// Checkpoint: a `model*.pt` flat state dict (torch.save) or a `.safetensors` file.
    pub checkpoint: PathBuf,
    /// The training run's `args.yml` (default: `../args.yml` beside the `checkpoints/` folder,
    /// if present). Without it, what tensor shapes cannot show takes the official defaults.
    #[arg(long)]
    pub args: Option<PathBuf>,
    /// Output folder for `model.safetensors` and `manifest.json`.
    #[arg(long, short)]
    pub out: PathBuf,
}

pub fn run(a: ConvertArgs) -> anyhow::Result<()> {
    let args = a.args.clone().or_else(|| {
        // Official layout: <run>/args.yml and <run>/checkpoints/model*.pt.
        let p = a.checkpoint.parent()?.parent()?.join("args.yml");
        p.exists().then_some(p)
    });
    let m = convert_checkpoint(&a.checkpoint, args.as_deref(), &a.out)
        .with_context(|| format!("converting {}", a.checkpoint.display()))?;
    let what = match (m.kind, &m.face, &m.head) {
        (ModelKind::Face, Some(f), _) => format!(
            "face model: {} outputs, width {}, ch_multi {:?}{}",
            f.out_channel,
            f.ch,
            f.ch_multi,
            if m.has_audio_encoder {
                ", with its wav2vec2 (audio_encoder.*)"
            } else {
                ""
            }
        ),
        (_, _, Some(h)) => format!(
            "head model: {} outputs, width {}, ch_multi {:?}",
            h.out_channel, h.ch, h.ch_multi
        ),
        _ => "model".to_string(),
    };
    println!("{what}");
    println!("configuration: {}", m.config_source);
    if let Some(d) = &m.diffusion {
        println!(
            "diffusion: {:?} schedule, {} steps, {:?}, clamp {}",
            d.noise_schedule, d.diffusion_steps, d.model_var_type, d.clip_denoised
        );
    }
    println!("wrote {}", a.out.join("manifest.json").display());
    Ok(())
}
