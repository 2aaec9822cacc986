//! Finding and loading the model on the engine thread: the user's bundle, or the default model
//! built into the plugin (a bundled plugin is copied away from the source tree, so the default
//! model travels inside it and is unpacked to the temp folder on first use).

use std::path::{Path, PathBuf};

use facecast_engine::Preset;
use facecast_model::diffusion::Sampling;
use facecast_model::synth::streaming::{FeatureOptions, StreamingSynth};
use facecast_model::synth::{Bundle, Holistic, SynthOptions};
use nice_plug::prelude::nice_warn;

macro_rules! default_file {
    ($p:literal) => {
        (
            $p,
            include_bytes!(concat!(
                env!("CARGO_MANIFEST_DIR"),
                "/../models/default/",
                $p
            ))
            .as_slice(),
        )
    };
}

/// The files `models/default/holistic.json` needs, by path relative to it.
const DEFAULT_MODEL: &[(&str, &[u8])] = &[
    default_file!("holistic.json"),
    default_file!("face/manifest.json"),
    default_file!("face/model.safetensors"),
    default_file!("face/template.safetensors"),
    default_file!("face/wav2vec2_config.json"),
    default_file!("head/manifest.json"),
    default_file!("head/model.safetensors"),
];

/// What the model is built from; a change means loading again.
#[derive(Debug, Clone, PartialEq)]
pub struct ModelSettings {
    /// Empty: the built-in default model.
    pub path: String,
    /// Respaced diffusion steps.
    pub steps: usize,
    pub guidance: f64,
    pub seed: u64,
    /// Encoder and face projections in bfloat16 on AMX tiles (ignored, with a log line, where
    /// the CPU has no AMX).
    pub bf16: bool,
}

impl ModelSettings {
    /// `steps` 0 means the preset's count.
    pub fn new(path: String, preset: Preset, steps: i32, guidance: f32, seed: i32) -> Self {
        Self {
            path,
            steps: if steps > 0 {
                steps as usize
            } else {
                preset.steps()
            },
            guidance: guidance as f64,
            seed: seed.max(0) as u64,
            bf16: false,
        }
    }
}

/// FNV-1a over the default model's files: names the unpacked copy, so a plugin with other
/// weights never reads a stale one.
fn fingerprint() -> u64 {
    let mut h = 0xcbf2_9ce4_8422_2325u64;
    for (name, bytes) in DEFAULT_MODEL {
        for b in name.bytes().chain(bytes.iter().copied()) {
            h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
        }
    }
    h
}

/// Unpacks the built-in model (once per version; a copy from another instance is reused) and
/// returns its `holistic.json`.
pub fn default_model_path() -> Result<PathBuf, String> {
    let dir = std::env::temp_dir().join(format!("facecast-default-model-{:016x}", fingerprint()));
    for (name, bytes) in DEFAULT_MODEL {
        let path = dir.join(name);
        if std::fs::metadata(&path).is_ok_and(|m| m.len() == bytes.len() as u64) {
            continue;
        }
        let parent = path.parent().unwrap_or(&dir);
        std::fs::create_dir_all(parent)
            .map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
        // Write aside and rename, so that two instances unpacking at once never read half a file.
        let tmp = path.with_extension(format!("part-{}", std::process::id()));
        std::fs::write(&tmp, bytes).map_err(|e| format!("cannot write {}: {e}", tmp.display()))?;
        std::fs::rename(&tmp, &path)
            .map_err(|e| format!("cannot write {}: {e}", path.display()))?;
    }
    Ok(dir.join("holistic.json"))
}

/// Loads the model the settings name, ready for the scheduler.
pub fn load(s: &ModelSettings) -> Result<StreamingSynth, String> {
    let path = if s.path.trim().is_empty() {
        default_model_path()?
    } else {
        PathBuf::from(s.path.trim())
    };
    load_from(&path, s).map_err(|e| format!("model {}: {e}", path.display()))
}

fn load_from(path: &Path, s: &ModelSettings) -> facecast_model::Result<StreamingSynth> {
    let bundle = Bundle::read(path)?;
    let opts = SynthOptions {
        sampling: Sampling::respaced(s.steps),
        guidance: s.guidance,
        seed: s.seed,
        identity: bundle.identity,
        head: true,
    };
    let mut synth = Holistic::load(path, opts)?;
    if s.bf16 && !synth.use_bf16() {
        nice_warn!(
            "facecast: bf16 needs AMX-BF16, which this CPU or OS does not offer; running f32"
        );
    }
    StreamingSynth::new(synth, FeatureOptions::default())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn the_built_in_model_unpacks_and_loads() {
        let p = default_model_path().unwrap();
        // A second call finds the files in place.
        assert_eq!(default_model_path().unwrap(), p);
        let s = ModelSettings::new(String::new(), Preset::LowLatency, 0, 1.0, 3);
        assert_eq!(s.steps, 5);
        let m = load(&s).unwrap();
        use facecast_engine::WindowModel;
        assert!(!m.layout().is_empty());
    }

    #[test]
    fn a_missing_model_is_an_error_naming_the_file() {
        let s = ModelSettings::new(
            "/nonexistent/holistic.json".into(),
            Preset::Balanced,
            7,
            1.0,
            0,
        );
        assert_eq!(s.steps, 7);
        let e = load(&s).err().unwrap();
        assert!(e.contains("/nonexistent/holistic.json"), "{e}");
    }
}
