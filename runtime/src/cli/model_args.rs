//! Options shared by every command that runs the models.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_runtime::diffusion::{Sampling, StepSubset};
use facecast_runtime::synth::{Holistic, SynthOptions};

#[derive(Args, Debug, Clone)]
pub struct ModelArgs {
    /// Model bundle: its `holistic.json`, or the folder holding it (see `facecast bundle`).
    #[arg(long, short = 'm')]
    pub model: Option<PathBuf>,
    /// Random seed of the diffusion noise.
    #[arg(long, default_value_t = 10)]
    pub seed: u64,
    /// Classifier-free guidance scale s (uncond + s·(cond − uncond)); below 1 = more diverse.
    /// Default: the bundle's (0.5 for 3DiFACE).
    #[arg(long)]
    pub guidance: Option<f64>,
    /// Diffusion steps: `full` (all T, as the authors), `N` (respaced to N steps), `ddimN`.
    /// Default: `full` offline; the preset's count when streaming.
    #[arg(long)]
    pub steps: Option<String>,
    /// DDIM eta (with `--steps ddimN`): 0 = deterministic, 1 = as noisy as DDPM.
    #[arg(long, default_value_t = 0.0)]
    pub eta: f64,
    /// Speaking style (identity class). Default: the bundle's.
    #[arg(long)]
    pub identity: Option<usize>,
    /// Leave the head still (no head model).
    #[arg(long)]
    pub no_head: bool,
    /// Arithmetic of the audio encoder and the face model's motion projections: `f32` (exact),
    /// or `bf16`: weights and activations rounded to bfloat16 and multiplied on Intel AMX tiles
    /// (sums in f32), for faster streaming of large models; features within about 1 % RMS.
    /// Needs a CPU with AMX-BF16 (Sapphire Rapids or later); elsewhere it warns and stays f32.
    #[arg(long, value_enum, default_value_t = Precision::F32)]
    pub precision: Precision,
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

/// `full`, `50`, `ddim25`, `10,20,30`.
pub fn parse_steps(spec: &str, eta: f64) -> Result<Sampling> {
    let s = spec.trim();
    if s.eq_ignore_ascii_case("full") {
        return Ok(Sampling::Full);
    }
    if let Some(n) = s.strip_prefix("ddim") {
        if n.parse::<usize>().map_or(true, |n| n == 0) {
            bail!("--steps {spec}: expected ddimN with N ≥ 1");
        }
        return Ok(Sampling::Ddim {
            steps: StepSubset::Spec(s.to_string()),
            eta,
        });
    }
    if s.split(',')
        .all(|p| p.trim().parse::<usize>().is_ok_and(|n| n > 0))
    {
        return Ok(Sampling::Respaced {
            steps: StepSubset::Spec(s.to_string()),
        });
    }
    bail!("--steps {spec}: expected `full`, a step count such as `50`, or `ddim25`")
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

    /// Loads the model; `default_steps` applies when `--steps` was not given.
    pub fn load(&self, default_steps: &str) -> Result<Holistic> {
        let path = self.bundle_path()?;
        let bundle = facecast_runtime::synth::Bundle::read(&path)?;
        let steps = self.steps.as_deref().unwrap_or(default_steps);
        let opts = SynthOptions {
            sampling: parse_steps(steps, self.eta)?,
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

    #[test]
    fn steps_parse() {
        assert_eq!(parse_steps("full", 0.0).unwrap(), Sampling::Full);
        assert!(matches!(
            parse_steps("50", 0.0).unwrap(),
            Sampling::Respaced { .. }
        ));
        assert!(
            matches!(parse_steps("ddim25", 0.5).unwrap(), Sampling::Ddim { eta, .. } if eta == 0.5)
        );
        for bad in ["", "fast", "ddim", "ddim0", "0", "1,x"] {
            assert!(parse_steps(bad, 0.0).is_err(), "{bad}");
        }
    }

    #[test]
    fn a_model_folder_means_its_holistic_json() {
        #[derive(clap::Parser)]
        struct Cli {
            #[command(flatten)]
            m: ModelArgs,
        }
        let path = |arg: &std::path::Path| {
            use clap::Parser;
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
