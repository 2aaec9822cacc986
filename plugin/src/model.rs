//! Finding and loading the model on the engine thread: the user's bundle, or the default model
//! built into the plugin (a bundled plugin is copied away from the source tree, so the default
//! model travels inside it and is unpacked to the user's cache folder on first use).

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::OnceLock;

use facecast_engine::sink::AtomicFile;
use facecast_engine::Preset;
use facecast_model::diffusion::Sampling;
use facecast_model::synth::streaming::{FeatureOptions, StreamingSynth};
use facecast_model::synth::{Bundle, Holistic, SynthOptions};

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
    /// Speaking style (identity class); `None`: the bundle's.
    pub style: Option<usize>,
    /// Encoder and face projections in bfloat16 on AMX tiles (ignored, with a log line, where
    /// the CPU has no AMX).
    pub bf16: bool,
}

impl ModelSettings {
    /// `steps` below 2 (the parameter's [`crate::params::PRESET_STEPS`]) means the preset's count.
    pub fn new(path: String, preset: Preset, steps: i32, guidance: f32, seed: i32) -> Self {
        Self {
            path,
            steps: if steps >= 2 {
                steps as usize
            } else {
                preset.steps()
            },
            guidance: guidance as f64,
            seed: seed.max(0) as u64,
            style: None,
            bf16: false,
        }
    }
}

/// FNV-1a over the default model's files: names the unpacked copy, so a plugin with other
/// weights never reads another version's.
fn fingerprint() -> u64 {
    static HASH: OnceLock<u64> = OnceLock::new();
    *HASH.get_or_init(|| {
        let mut h = 0xcbf2_9ce4_8422_2325u64;
        for (name, bytes) in DEFAULT_MODEL {
            for b in name.bytes().chain(bytes.iter().copied()) {
                h = (h ^ b as u64).wrapping_mul(0x100_0000_01b3);
            }
        }
        h
    })
}

/// Where the built-in model is unpacked: the user's cache folder (`$XDG_CACHE_HOME` or
/// `~/.cache` on Linux, `~/Library/Caches` on macOS, `%LOCALAPPDATA%` on Windows), one folder per
/// model version; no other user's copy is ever read.
pub fn default_model_dir() -> Result<PathBuf, String> {
    let cache = dirs::cache_dir().ok_or(
        "no cache folder for this user (set XDG_CACHE_HOME or HOME) to unpack the built-in model to",
    )?;
    Ok(cache
        .join("facecast")
        .join(format!("default-model-{:016x}", fingerprint())))
}

/// Unpacks the built-in model (once per version) and returns its `holistic.json`. Every file
/// already there is compared with the built-in bytes, and rewritten when it differs (a partial
/// or altered copy is never loaded); each is written to a temporary file and renamed, so two
/// instances unpacking at once never read half a file.
pub fn default_model_path() -> Result<PathBuf, String> {
    unpack_default_model(&default_model_dir()?)
}

fn unpack_default_model(dir: &Path) -> Result<PathBuf, String> {
    for (name, bytes) in DEFAULT_MODEL {
        let path = dir.join(name);
        if std::fs::read(&path).is_ok_and(|b| b == *bytes) {
            continue;
        }
        let parent = path.parent().unwrap_or(dir);
        std::fs::create_dir_all(parent)
            .map_err(|e| format!("cannot create {}: {e}", parent.display()))?;
        let write = || -> std::io::Result<()> {
            let mut f = AtomicFile::create(&path)?;
            f.write_all(bytes)?;
            f.commit()
        };
        write().map_err(|e| format!("cannot write {}: {e}", path.display()))?;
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
        identity: s.style.unwrap_or(bundle.identity),
        head: true,
    };
    let mut synth = Holistic::load(path, opts)?;
    if s.bf16 && !synth.use_bf16() {
        crate::log::warn(
            "facecast: bf16 needs AMX-BF16, which this CPU or OS does not offer; running f32",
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
        // The parameter's lowest value, and 0 from projects saved before it was 1, mean the preset.
        for preset_steps in [0, 1] {
            let p = ModelSettings::new(String::new(), Preset::Quality, preset_steps, 1.0, 3);
            assert_eq!(p.steps, Preset::Quality.steps());
        }
        let m = load(&s).unwrap();
        use facecast_engine::WindowModel;
        assert!(!m.layout().is_empty());
    }

    #[test]
    fn every_style_of_the_parameter_loads_with_the_built_in_model() {
        let at = |style| ModelSettings {
            style,
            ..ModelSettings::new(String::new(), Preset::LowLatency, 0, 1.0, 3)
        };
        for style in [None, Some(0), Some(crate::params::MAX_STYLE as usize)] {
            assert!(load(&at(style)).is_ok(), "{style:?}");
        }
        // One past the range: the model says how many it has.
        let e = load(&at(Some(crate::params::MAX_STYLE as usize + 1)))
            .err()
            .unwrap();
        assert!(e.contains("outside the model's 8 styles"), "{e}");
    }

    #[test]
    fn an_altered_or_partial_copy_is_rewritten_before_it_is_read() {
        let dir = std::env::temp_dir().join(format!("facecast-unpack-{}", std::process::id()));
        let p = unpack_default_model(&dir).unwrap();
        let weights = dir.join("face/model.safetensors");
        let good = std::fs::read(&weights).unwrap();
        // Same size, other bytes (what a size check let through), then a truncated copy.
        let mut bad = good.clone();
        bad[good.len() / 2] ^= 0xff;
        std::fs::write(&weights, &bad).unwrap();
        assert_eq!(unpack_default_model(&dir).unwrap(), p);
        assert!(std::fs::read(&weights).unwrap() == good);
        std::fs::write(&weights, &good[..100]).unwrap();
        unpack_default_model(&dir).unwrap();
        assert!(std::fs::read(&weights).unwrap() == good);
        // No temporary file is left beside the model.
        let names: Vec<String> = std::fs::read_dir(dir.join("face"))
            .unwrap()
            .map(|e| e.unwrap().file_name().to_string_lossy().into_owned())
            .collect();
        assert_eq!(names.len(), 4, "{names:?}");
        std::fs::remove_dir_all(&dir).unwrap();
    }

    #[test]
    fn the_cache_is_the_users() {
        let d = default_model_dir().unwrap();
        assert!(d.starts_with(dirs::cache_dir().unwrap()), "{}", d.display());
        assert!(!d.starts_with(std::env::temp_dir()), "{}", d.display());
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
