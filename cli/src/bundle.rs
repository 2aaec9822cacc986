//! `facecast bundle`: tie converted face (and head) models into a `holistic.json` that the other
//! commands take as `--model`.

use std::path::{Path, PathBuf};

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_model::models::manifest::{ModelKind, ModelManifest};
use facecast_model::synth::bundle::{
    Bundle, HeadSampler, BUNDLE_FORMAT, BUNDLE_VERSION, HDTF_HEAD_MEAN, HDTF_HEAD_STD,
};
use facecast_model::synth::{Holistic, SynthOptions};
use facecast_protocol::{Group, Layout};

use crate::output;

#[derive(Args, Debug)]
pub struct BundleArgs {
    /// Face model manifest (from `facecast convert`), with its embedded Wav2Vec2.
    #[arg(long)]
    pub face: PathBuf,
    /// Hugging Face `config.json` of that Wav2Vec2 (for the official models: the one of
    /// facebook/wav2vec2-base-960h).
    #[arg(long)]
    pub audio_encoder: PathBuf,
    /// Head model manifest (FLAME neck pose), optional.
    #[arg(long)]
    pub head: Option<PathBuf>,
    /// What the face outputs, as groups: `vertices:5023` (default: vertices, out_channel/3),
    /// or e.g. `arkit,jaw`, `expression:50,jaw`.
    #[arg(long)]
    pub face_layout: Option<String>,
    /// `.safetensors` holding a `template` tensor added to the face output (vertex models).
    #[arg(long)]
    pub template: Option<PathBuf>,
    /// Default speaking style.
    #[arg(long, default_value_t = 0)]
    pub identity: usize,
    /// Default guidance scale.
    #[arg(long, default_value_t = 0.5)]
    pub guidance: f64,
    /// Streaming window, frames: presets with shorter windows get more context once a stream
    /// has sent that many frames (e.g. 30, the official face's training window: its output
    /// depends on the window length). It costs compute per window, not start-up latency.
    #[arg(long)]
    pub stream_window: Option<usize>,
    /// Diffusion steps of offline `render`/`edit` without `--steps` (`full`, `N`, `ddimN`).
    /// Default: `full`, as the authors sample.
    #[arg(long)]
    pub offline_steps: Option<String>,
    /// How the head is sampled at the face's steps: `ancestral` (as the authors) or `ddim`
    /// (η 0; keeps a streamed head stable, see the default model's TRAINING.md).
    #[arg(long, value_enum, default_value_t = HeadSamplerArg::Ancestral)]
    pub head_sampler: HeadSamplerArg,
    /// Share (0 to 0.5) by which the head's in-painted context is drawn toward the mean pose
    /// before each window, so a streamed head settles instead of walking onto its bound.
    #[arg(long)]
    pub head_context_pull: Option<f32>,
    /// Output file.
    #[arg(long, short)]
    pub out: PathBuf,
}

/// `--head-sampler` values ([`HeadSampler`]).
#[derive(Debug, Clone, Copy, PartialEq, Eq, clap::ValueEnum)]
pub enum HeadSamplerArg {
    Ancestral,
    Ddim,
}

/// `arkit,jaw`, `vertices:5023`, `expression:50,jaw,neck`.
pub fn parse_layout(spec: &str) -> Result<Layout> {
    let mut groups = Vec::new();
    for part in spec.split(',').map(str::trim).filter(|p| !p.is_empty()) {
        let (name, count) = match part.split_once(':') {
            Some((n, c)) => (
                n,
                Some(
                    c.parse::<usize>()
                        .with_context(|| format!("layout `{part}`: bad count"))?,
                ),
            ),
            None => (part, None),
        };
        groups.push(match (name, count) {
            ("vertices", Some(count)) => Group::Vertices { count },
            ("expression", Some(count)) => Group::Expression { count },
            ("arkit", None) => Group::Arkit,
            ("jaw", None) => Group::Jaw,
            ("neck", None) => Group::Neck,
            ("global", None) => Group::Global,
            ("eyes", None) => Group::Eyes,
            _ => bail!(
                "layout group `{part}`: expected vertices:N, expression:N, arkit, jaw, neck, global or eyes"
            ),
        });
    }
    Ok(Layout::new(groups)?)
}

/// `target` relative to the folder of `from` (bundles stay valid when the folder moves).
fn relative(target: &Path, from: &Path) -> PathBuf {
    let base = from.parent().unwrap_or(Path::new("."));
    let (Ok(t), Ok(b)) = (target.canonicalize(), base.canonicalize()) else {
        return target.to_path_buf();
    };
    let (tc, bc): (Vec<_>, Vec<_>) = (t.components().collect(), b.components().collect());
    let common = tc.iter().zip(&bc).take_while(|(a, b)| a == b).count();
    let mut p = PathBuf::new();
    for _ in common..bc.len() {
        p.push("..");
    }
    for c in &tc[common..] {
        p.push(c);
    }
    p
}

pub fn run(a: BundleArgs) -> Result<()> {
    let out = &a.out;
    if let Some(dir) = out.parent().filter(|d| !d.as_os_str().is_empty()) {
        std::fs::create_dir_all(dir).with_context(|| format!("creating {}", dir.display()))?;
    }
    // The bundle's temporary file, next to it, is created first (an unwritable -o fails at once).
    let mut inputs = vec![
        ("--face", a.face.as_path()),
        ("--audio-encoder", &a.audio_encoder),
    ];
    inputs.extend(a.head.as_deref().map(|h| ("--head", h)));
    inputs.extend(a.template.as_deref().map(|t| ("--template", t)));
    let mut file = output::create_all(&[("-o", out)], &inputs)?
        .pop()
        .context("the output file")?;
    let fm = ModelManifest::read(&a.face)?;
    let face = fm
        .face
        .as_ref()
        .filter(|_| fm.kind == ModelKind::Face)
        .with_context(|| format!("{} is not a face model", a.face.display()))?;
    if !fm.has_audio_encoder {
        bail!(
            "{} has no embedded Wav2Vec2 (audio_encoder.*); facecast uses the face checkpoint's own",
            a.face.display()
        );
    }
    let face_layout = match &a.face_layout {
        Some(s) => parse_layout(s)?,
        None if face.out_channel % 3 == 0 => Layout::new(vec![Group::Vertices {
            count: face.out_channel / 3,
        }])?,
        None => bail!(
            "the face model outputs {} values, not vertices: say what they are with --face-layout",
            face.out_channel
        ),
    };
    // Written next to the final path (so relative paths resolve) as the temporary file, checked
    // to load from there, and only then renamed onto -o: a bundle that does not load never
    // replaces a good one.
    let b = Bundle {
        format: BUNDLE_FORMAT.into(),
        version: BUNDLE_VERSION,
        face: relative(&a.face, out),
        audio_encoder: relative(&a.audio_encoder, out),
        face_layout,
        face_template: a.template.as_ref().map(|t| relative(t, out)),
        head: a.head.as_ref().map(|h| relative(h, out)),
        head_mean: a.head.as_ref().map(|_| HDTF_HEAD_MEAN),
        head_std: a.head.as_ref().map(|_| HDTF_HEAD_STD),
        identity: a.identity,
        guidance: a.guidance,
        description: String::new(),
        stream_window: a.stream_window,
        offline_steps: a.offline_steps.clone(),
        head_context_pull: a.head_context_pull,
        head_sampler: match a.head_sampler {
            HeadSamplerArg::Ancestral => HeadSampler::Ancestral,
            HeadSamplerArg::Ddim => HeadSampler::Ddim,
        },
    };
    serde_json::to_writer_pretty(&mut file, &b)
        .map_err(std::io::Error::from)
        .and_then(|()| file.sync())
        .with_context(|| format!("writing {}", out.display()))?;
    let check = b.offline_sampling(0.0).and_then(|sampling| {
        Holistic::load(
            file.temp_path(),
            SynthOptions {
                sampling,
                guidance: a.guidance,
                seed: 0,
                identity: a.identity,
                head: true,
            },
        )
    });
    if let Err(e) = check {
        return Err(anyhow::Error::new(e).context(format!(
            "the bundle does not load; {} is left as it was",
            out.display()
        )));
    }
    file.commit()?;
    println!("wrote {}", out.display());
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layouts_parse() {
        assert_eq!(parse_layout("arkit,jaw").unwrap().len(), 55);
        assert_eq!(parse_layout("vertices:5023").unwrap().len(), 15_069);
        assert!(parse_layout("arkit,arkit").is_err());
        assert!(parse_layout("mouth").is_err());
        assert!(parse_layout("vertices").is_err());
    }
}
