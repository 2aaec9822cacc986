//! Options shared by every command that runs the models.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_model::diffusion::{Sampling, StepSubset};
use facecast_model::models::manifest::limits::DIFFUSION_STEPS;
use facecast_model::synth::bundle::{GUIDANCE_RANGE, MAX_IDENTITY};
use facecast_model::synth::{Bundle, Holistic, SynthOptions};

#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Model bundle: its `holistic.json`, or the folder holding it (see `facecast bundle`).
    #[arg(long, short = 'm')]
    pub model: Option<PathBuf>,
    /// Random seed of the diffusion noise.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Classifier-free guidance scale s (uncond + s·(cond − uncond)); below 1 = more diverse.
    /// 0 to 10. Default: the bundle's (0.5 for 3DiFACE).
    #[arg(long, value_parser = parse_guidance)]
    pub guidance: Option<f64>,
    /// Diffusion steps: `full` (all T, as the authors), `N` (respaced to N steps), `ddimN`
    /// (N at most the model's T, itself at most 10000).
    /// Default offline: the bundle's `offline_steps` (50 for the default model), else `full`;
    /// when streaming: the preset's count.
    #[arg(long, value_parser = parse_steps)]
    pub steps: Option<String>,
    /// DDIM eta (with `--steps ddimN`): 0 = deterministic, 1 = as noisy as DDPM.
    #[arg(long, default_value_t = 0.0, value_parser = parse_eta)]
    pub eta: f64,
    /// Speaking style (identity class, below the model's count of styles). Default: the
    /// bundle's.
    #[arg(long, value_parser = parse_identity)]
    pub identity: Option<usize>,
    /// Leave the head still (no head model).
    #[arg(long)]
    pub no_head: bool,
    /// Gain on the head's rotations, 0 to 4: 0 holds the head still, 1 moves it as the model
    /// does, 2 twice as far (characters differ in how much they move). Applied to the frames
    /// written or sent, after the model: a stream's in-painted context stays the model's own.
    #[arg(long, default_value_t = 1.0, value_parser = parse_head_gain)]
    pub head_gain: f32,
    /// Arithmetic of the audio encoder and the face model's motion projections: `f32` (exact),
    /// or `bf16`: weights and activations rounded to bfloat16 and multiplied on Intel AMX tiles
    /// (sums in f32), for faster streaming of large models; features within about 1 % RMS.
    /// Needs a CPU with AMX-BF16 (Sapphire Rapids or later); elsewhere it warns and stays f32.
    #[arg(long, value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
}

/// A finite number in `range` (clap names the option in its error).
fn in_range(s: &str, range: std::ops::RangeInclusive<f64>) -> std::result::Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("`{s}`: {e}"))?;
    if range.contains(&v) {
        Ok(v)
    } else {
        Err(format!(
            "{} is outside the accepted {}..={}",
            s.trim(),
            range.start(),
            range.end()
        ))
    }
}

fn parse_guidance(s: &str) -> std::result::Result<f64, String> {
    in_range(s, GUIDANCE_RANGE)
}

fn parse_identity(s: &str) -> std::result::Result<usize, String> {
    let v: usize = s.trim().parse().map_err(|e| format!("`{s}`: {e}"))?;
    if v <= MAX_IDENTITY {
        Ok(v)
    } else {
        Err(format!("{v} is outside the accepted 0..={MAX_IDENTITY}"))
    }
}

/// The accepted `--head-gain` values.
pub const HEAD_GAIN_RANGE: std::ops::RangeInclusive<f64> = 0.0..=4.0;

fn parse_head_gain(s: &str) -> std::result::Result<f32, String> {
    in_range(s, HEAD_GAIN_RANGE).map(|v| v as f32)
}

fn parse_eta(s: &str) -> std::result::Result<f64, String> {
    in_range(s, 0.0..=1.0)
}

/// `--steps` asking for at most the most steps any model may have (a malformed value is
/// reported when the sampling is built, [`ModelArgs::sampling`]).
fn parse_steps(s: &str) -> std::result::Result<String, String> {
    let Ok(sampling) = Sampling::parse(s, 0.0) else {
        return Ok(s.to_string());
    };
    let most = *DIFFUSION_STEPS.end();
    let counts: Vec<usize> = match &sampling {
        Sampling::Full => vec![],
        Sampling::Respaced { steps } | Sampling::Ddim { steps, .. } => match steps {
            StepSubset::Count(n) | StepSubset::DdimStride(n) => vec![*n],
            StepSubset::Sections(v) | StepSubset::List(v) => v.clone(),
        },
    };
    let total = counts.iter().fold(0usize, |a, n| a.saturating_add(*n));
    if total > most {
        return Err(format!(
            "`{s}` asks for {total} steps, more than the {most} any model may have"
        ));
    }
    Ok(s.to_string())
}

#[derive(clap::ValueEnum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum Precision {
    F32,
    Bf16,
}

/// The default model shipped in the repository.
pub fn default_model() -> PathBuf {
    PathBuf::from(concat!(
        env!("CARGO_MANIFEST_DIR"),
        "/../models/default/holistic.json"
    ))
}

impl ModelArgs {
    /// `--model`, else the default model of this source tree (`models/default/holistic.json`).
    pub fn bundle_path(&self) -> Result<PathBuf> {
        if let Some(p) = &self.model {
            if !p.is_dir() {
                return Ok(p.clone());
            }
            let json = p.join("holistic.json");
            if json.is_file() {
                return Ok(json);
            }
            bail!(
                "--model {}: a folder without holistic.json; pass a bundle's holistic.json or its folder",
                p.display()
            );
        }
        let default = default_model();
        if default.exists() {
            return Ok(default);
        }
        bail!(
            "no model given and no default model at {}: pass --model path/to/holistic.json",
            default.display()
        )
    }

    /// The diffusion steps: `--steps`, else `preset_steps` (streaming), else the bundle's
    /// `offline_steps`, else `full`.
    fn sampling(&self, bundle: &Bundle, preset_steps: Option<usize>) -> Result<Sampling> {
        Ok(match (&self.steps, preset_steps) {
            (Some(s), _) => Sampling::parse(s, self.eta).context("--steps")?,
            (None, Some(n)) => Sampling::respaced(n),
            (None, None) => bundle.offline_sampling(self.eta)?,
        })
    }

    /// Loads the model, with the steps of [`Self::sampling`].
    pub fn load(&self, preset_steps: Option<usize>) -> Result<Holistic> {
        let path = self.bundle_path()?;
        let bundle = Bundle::read(&path)?;
        let opts = SynthOptions {
            sampling: self.sampling(&bundle, preset_steps)?,
            guidance: self.guidance.unwrap_or(bundle.guidance),
            seed: self.seed,
            identity: self.identity.unwrap_or(bundle.identity),
            head: !self.no_head,
        };
        let mut synth =
            Holistic::load(&path, opts).with_context(|| format!("loading {}", path.display()))?;
        if self.precision == Precision::Bf16 && !synth.use_bf16() {
            eprintln!(
                "warning: --precision bf16 needs AMX-BF16, which this CPU or OS does not offer; \
                 the models run in f32"
            );
        }
        Ok(synth)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use clap::Parser;

    #[derive(clap::Parser)]
    struct Cli {
        #[command(flatten)]
        m: ModelArgs,
    }

    #[test]
    fn steps_come_from_the_flag_then_the_preset_then_the_bundle() {
        let text = r#"{"format": "facecast-holistic", "version": 1, "face": "f.json",
            "audio_encoder": "w.json", "face_layout": {"groups": [{"kind": "jaw"}]}}"#;
        let mut bundle: Bundle = serde_json::from_str(text).unwrap();
        let args = |a: &[&str]| Cli::parse_from([&["t"], a].concat()).m;
        let respaced = Sampling::respaced;
        let none = args(&[]);
        assert_eq!(none.sampling(&bundle, None).unwrap(), Sampling::Full);
        assert_eq!(none.sampling(&bundle, Some(10)).unwrap(), respaced(10));
        bundle.offline_steps = Some("50".into());
        assert_eq!(none.sampling(&bundle, None).unwrap(), respaced(50));
        assert_eq!(none.sampling(&bundle, Some(10)).unwrap(), respaced(10));
        let flag = args(&["--steps", "full"]);
        assert_eq!(flag.sampling(&bundle, None).unwrap(), Sampling::Full);
        assert_eq!(flag.sampling(&bundle, Some(10)).unwrap(), Sampling::Full);
        let e = args(&["--steps", "fast"])
            .sampling(&bundle, None)
            .unwrap_err();
        assert!(format!("{e:#}").starts_with("--steps: "), "{e:#}");
    }

    #[test]
    fn model_options_out_of_range_are_refused_naming_the_option() {
        let err = |a: &[&str]| match Cli::try_parse_from([&["t"], a].concat()) {
            Ok(_) => panic!("{a:?} accepted"),
            Err(e) => e.to_string(),
        };
        for (args, want) in [
            (
                &["--guidance", "1e30"][..],
                "invalid value '1e30' for '--guidance <GUIDANCE>': 1e30 is outside the accepted 0..=10",
            ),
            (&["--guidance=-0.5"], "-0.5 is outside the accepted 0..=10"),
            (&["--guidance", "nan"], "'--guidance <GUIDANCE>'"),
            (&["--eta", "2"], "'--eta <ETA>': 2 is outside the accepted 0..=1"),
            (
                &["--steps", "1000000000"],
                "'--steps <STEPS>': `1000000000` asks for 1000000000 steps, more than the 10000",
            ),
            (&["--steps", "ddim20000"], "'--steps <STEPS>'"),
            (&["--steps", "5000,6000"], "asks for 11000 steps"),
            (
                &["--identity", "100000"],
                "'--identity <IDENTITY>': 100000 is outside the accepted 0..=4095",
            ),
            (&["--seed=-1"], "'--seed <SEED>'"),
        ] {
            let e = err(args);
            assert!(e.contains(want), "{args:?}: {e}");
        }
        let ok = Cli::try_parse_from(["t", "--guidance", "10", "--eta", "1", "--steps", "ddim50"])
            .unwrap()
            .m;
        assert_eq!((ok.guidance, ok.eta), (Some(10.0), 1.0));
        assert_eq!(ok.steps.as_deref(), Some("ddim50"));
    }

    #[test]
    fn a_model_folder_means_its_holistic_json() {
        let path = |arg: &std::path::Path| {
            Cli::parse_from(["t", "--model", arg.to_str().unwrap()])
                .m
                .bundle_path()
        };
        let dir = std::env::temp_dir().join(format!("facecast-model-arg-{}", std::process::id()));
        std::fs::create_dir_all(&dir).unwrap();
        let e = path(&dir).unwrap_err().to_string();
        assert!(e.contains("without holistic.json"), "{e}");
        std::fs::write(dir.join("holistic.json"), "{}").unwrap();
        assert_eq!(path(&dir).unwrap(), dir.join("holistic.json"));
        // A file is taken as given (read and checked when loaded).
        let other = dir.join("other.json");
        assert_eq!(path(&other).unwrap(), other);
        std::fs::remove_dir_all(&dir).unwrap();
    }
}
