//! What a user sets in the host's generic editor, and the text settings kept in the plugin state.

use std::sync::{Arc, Mutex};

use facecast_engine::Preset;
use facecast_protocol::osc::Profile;
use nice_plug::editor::dpi::LogicalSize;
use nice_plug::params::persist::PersistentField;
use nice_plug::plugin::ParamValue;
use nice_plug::prelude::*;
use nice_plug_egui::EguiEditorState;

/// The "Diffusion steps" value that means the preset's count.
pub const PRESET_STEPS: i32 = 1;
/// The "Style" value that means the model's own default (its bundle's `identity`).
pub const MODEL_STYLE: i32 = -1;
/// The highest style: the default model has 8 (0–7), as the official VOCASET-trained ones do. A
/// model with fewer refuses a style it lacks, with an error naming its count.
pub const MAX_STYLE: i32 = 7;

/// OSC dialect, as the host shows it.
#[derive(Enum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum ProfileChoice {
    #[id = "arkit"]
    #[name = "ARKit-52"]
    Arkit,
    #[id = "flame"]
    #[name = "FLAME"]
    Flame,
    #[id = "vmc"]
    #[name = "VMC"]
    Vmc,
    /// Unreal's Live Link Face packets (not OSC; default port 11111).
    #[id = "livelink"]
    #[name = "Live Link Face"]
    LiveLink,
}

impl ProfileChoice {
    /// The OSC profile, or `None` for Live Link Face.
    pub fn profile(self) -> Option<Profile> {
        match self {
            ProfileChoice::Arkit => Some(Profile::Arkit),
            ProfileChoice::Flame => Some(Profile::Flame),
            ProfileChoice::Vmc => Some(Profile::Vmc),
            ProfileChoice::LiveLink => None,
        }
    }
}

/// Window preset, as the host shows it.
#[derive(Enum, Debug, Clone, Copy, PartialEq, Eq)]
pub enum PresetChoice {
    #[id = "quality"]
    #[name = "Quality"]
    Quality,
    #[id = "balanced"]
    #[name = "Balanced"]
    Balanced,
    #[id = "low-latency"]
    #[name = "Low latency"]
    LowLatency,
}

impl PresetChoice {
    pub fn preset(self) -> Preset {
        match self {
            PresetChoice::Quality => Preset::Quality,
            PresetChoice::Balanced => Preset::Balanced,
            PresetChoice::LowLatency => Preset::LowLatency,
        }
    }
}

/// Text settings: hosts' generic editors cannot show strings, so they live in the state (saved with
/// the project) and start from environment variables in a new instance.
#[derive(Debug, Clone, PartialEq, Eq, serde::Serialize, serde::Deserialize)]
pub struct TextSettings {
    /// OSC destination host name or address.
    pub osc_host: String,
    /// Character name in the OSC namespace (`/facecast/<character>/...`).
    pub character: String,
    /// Model bundle (`holistic.json`); empty = the default model built into the plugin.
    pub model_path: String,
    /// Rig map applied to the frames sent (as `facecast stream --map`): a JSON/CSV map file or
    /// `builtin:arkit-vrm0`; empty = none.
    #[serde(default)]
    pub map: String,
}

impl TextSettings {
    /// `FACECAST_OSC_HOST`, `FACECAST_CHARACTER`, `FACECAST_MODEL` and `FACECAST_MAP`, else
    /// 127.0.0.1, `default`, the built-in model and no map.
    pub fn from_env() -> Self {
        let var = |k: &str, d: &str| std::env::var(k).unwrap_or_else(|_| d.to_string());
        Self {
            osc_host: var("FACECAST_OSC_HOST", "127.0.0.1"),
            character: var("FACECAST_CHARACTER", "default"),
            model_path: var("FACECAST_MODEL", ""),
            map: var("FACECAST_MAP", ""),
        }
    }
}

/// The plugin window's size (logical points) and zoom when the project was saved.
#[derive(Debug, Clone, Copy, PartialEq, serde::Serialize, serde::Deserialize)]
pub struct WindowSize {
    pub width: f32,
    pub height: f32,
    pub zoom: f32,
}

impl WindowSize {
    /// The size a new instance opens its window at: every setting and the status fit.
    pub const DEFAULT: WindowSize = WindowSize {
        width: 900.0,
        height: 720.0,
        zoom: 1.0,
    };
    /// The smallest the window may be made.
    pub const MIN: WindowSize = WindowSize {
        width: 400.0,
        height: 300.0,
        zoom: 1.0,
    };
}

/// The window's egui state, saved with the project as a [`WindowSize`].
///
/// nice-plug-egui's `EguiEditorState` tracks the size while the window is open but cannot be
/// changed afterwards, so loading a state puts a new one in its place; the editor takes the one
/// here each time it opens a window.
#[derive(Debug)]
pub struct EditorState(Mutex<Arc<EguiEditorState>>);

impl EditorState {
    pub fn new(size: WindowSize) -> Self {
        let logical = LogicalSize::new(size.width, size.height);
        Self(Mutex::new(EguiEditorState::from_size(logical, size.zoom)))
    }

    /// The state the next window opens with (and resizes).
    pub fn egui(&self) -> Arc<EguiEditorState> {
        match self.0.lock() {
            Ok(s) => s.clone(),
            Err(p) => p.into_inner().clone(),
        }
    }

    /// The size now: the open window's, else the last one's, else the one loaded.
    pub fn size(&self) -> WindowSize {
        let s = self.egui();
        let logical = s.logical_size();
        WindowSize {
            width: logical.width,
            height: logical.height,
            zoom: s.user_scale_factor(),
        }
    }
}

impl PersistentField<'_, WindowSize> for EditorState {
    fn set(&self, size: WindowSize) {
        // A corrupt or hand-edited state must not open a window of no size.
        let (d, min) = (WindowSize::DEFAULT, WindowSize::MIN);
        let valid = |x: f32, min: f32, d: f32| if x.is_finite() && x >= min { x } else { d };
        let size = WindowSize {
            width: valid(size.width, min.width, d.width),
            height: valid(size.height, min.height, d.height),
            zoom: valid(size.zoom, 0.25, d.zoom),
        };
        let new = Self::new(size).egui();
        match self.0.lock() {
            Ok(mut s) => *s = new,
            Err(p) => *p.into_inner() = new,
        }
    }

    fn map<F, R>(&self, f: F) -> R
    where
        F: Fn(&WindowSize) -> R,
    {
        f(&self.size())
    }
}

#[derive(Params)]
pub struct FacecastParams {
    /// Stream animation (audio always passes through).
    #[id = "enable"]
    pub enable: BoolParam,
    /// Run the engine only while the host's transport plays.
    #[id = "only-playing"]
    pub only_while_playing: BoolParam,
    #[id = "port"]
    pub osc_port: IntParam,
    #[id = "profile"]
    pub profile: EnumParam<ProfileChoice>,
    #[id = "preset"]
    pub preset: EnumParam<PresetChoice>,
    /// Diffusion steps, 2–100; [`PRESET_STEPS`] = the preset's count.
    #[id = "steps"]
    pub steps: IntParam,
    #[id = "guidance"]
    pub guidance: FloatParam,
    /// Speaking style (the face model's identity class, as `--identity`); [`MODEL_STYLE`] = the
    /// model's default.
    #[id = "style"]
    pub style: IntParam,
    #[id = "seed"]
    pub seed: IntParam,
    /// Head motion; off holds the head still (applied to the frames sent, so it can be automated).
    #[id = "head"]
    pub head_motion: BoolParam,
    /// How far the head moves when it is on (as `--head-gain`; 1 = as the model moves it).
    #[id = "head_amount"]
    pub head_amount: FloatParam,
    /// Gain on the motion sent (expressiveness).
    #[id = "expressiveness"]
    pub expressiveness: FloatParam,
    /// Procedural blinks on the ARKit eyeBlink channels (as `--blinks`).
    #[id = "blinks"]
    pub blinks: BoolParam,
    /// Procedural gaze with micro-saccades (as `--gaze`).
    #[id = "gaze"]
    pub gaze: BoolParam,
    /// One Euro smoothing of every channel group (as `--smooth one-euro`).
    #[id = "smoothing"]
    pub smoothing: BoolParam,
    /// The audio encoder and face projections in bfloat16 on AMX tiles (`--precision bf16`):
    /// what lets official-size models stream in real time on a CPU that has AMX.
    #[id = "bf16"]
    pub bf16: BoolParam,

    #[persist = "text"]
    pub text: Mutex<TextSettings>,
    /// The engine's last error (model load, OSC destination), for the user; empty when fine.
    #[persist = "error"]
    pub error: Mutex<String>,
    /// The plugin window's size.
    #[persist = "editor-state"]
    pub editor_state: EditorState,
}

impl Default for FacecastParams {
    fn default() -> Self {
        Self::with_text(TextSettings::from_env())
    }
}

/// The parameters and persisted fields as a [`PluginState`], in the form nice-plug's wrappers save
/// (plain values by id, enums by index), for hosts of the window that have no wrapper: the
/// example window and the tests.
pub fn plugin_state(params: &FacecastParams) -> PluginState {
    let values = params
        .param_map()
        .into_iter()
        .map(|(id, ptr, _)| {
            // SAFETY: a parameter of `params`, alive for this call.
            let plain = unsafe { ptr.unmodulated_plain_value() };
            let value = match ptr {
                ParamPtr::FloatParam(_) => ParamValue::F32(plain),
                ParamPtr::BoolParam(_) => ParamValue::Bool(plain >= 0.5),
                ParamPtr::IntParam(_) | ParamPtr::EnumParam(_) => {
                    ParamValue::I32(plain.round() as i32)
                }
            };
            (id, value)
        })
        .collect();
    PluginState {
        version: env!("CARGO_PKG_VERSION").to_string(),
        params: values,
        fields: params.serialize_fields(),
    }
}

/// Loads a [`plugin_state`] (or a wrapper's) into `params`; unknown ids and values of another
/// type are ignored, as nice-plug's wrappers ignore them.
pub fn load_plugin_state(params: &FacecastParams, state: &PluginState) {
    for (id, ptr, _) in params.param_map() {
        let plain = match (ptr, state.params.get(&id)) {
            (ParamPtr::FloatParam(_), Some(ParamValue::F32(v))) => *v,
            (ParamPtr::BoolParam(_), Some(ParamValue::Bool(b))) => f32::from(u8::from(*b)),
            (ParamPtr::IntParam(_) | ParamPtr::EnumParam(_), Some(ParamValue::I32(v))) => *v as f32,
            _ => continue,
        };
        // SAFETY: a parameter of `params`, alive for this call.
        unsafe { ptr._internal_set_normalized_value(ptr.preview_normalized(plain)) };
    }
    params.deserialize_fields(&state.fields);
}

impl FacecastParams {
    pub fn with_text(text: TextSettings) -> Self {
        Self {
            enable: BoolParam::new("Enable", true),
            only_while_playing: BoolParam::new("Send only while playing", false),
            osc_port: IntParam::new("OSC port", 9000, IntRange::Linear { min: 1, max: 65535 })
                .non_automatable(),
            profile: EnumParam::new("Profile", ProfileChoice::Arkit).non_automatable(),
            preset: EnumParam::new("Preset", PresetChoice::Balanced).non_automatable(),
            // 1 means the preset's count: one step is not a diffusion (the model needs at least
            // 2), and projects saved when 0 meant the preset clamp to 1, the same setting.
            steps: IntParam::new(
                "Diffusion steps",
                PRESET_STEPS,
                IntRange::Linear {
                    min: PRESET_STEPS,
                    max: 100,
                },
            )
            .with_value_to_string(Arc::new(|v| {
                if v <= PRESET_STEPS {
                    "preset".to_string()
                } else {
                    v.to_string()
                }
            }))
            .with_string_to_value(Arc::new(|s| match s.trim() {
                "preset" => Some(PRESET_STEPS),
                t => t.parse().ok(),
            }))
            .non_automatable(),
            guidance: FloatParam::new(
                "Guidance scale",
                1.0,
                FloatRange::Linear { min: 0.0, max: 2.0 },
            )
            .with_step_size(0.01)
            .non_automatable(),
            style: IntParam::new(
                "Style",
                MODEL_STYLE,
                IntRange::Linear {
                    min: MODEL_STYLE,
                    max: MAX_STYLE,
                },
            )
            .with_value_to_string(Arc::new(|v| {
                if v <= MODEL_STYLE {
                    "model's".to_string()
                } else {
                    v.to_string()
                }
            }))
            .with_string_to_value(Arc::new(|s| match s.trim() {
                "model's" => Some(MODEL_STYLE),
                t => t.parse().ok(),
            }))
            .non_automatable(),
            seed: IntParam::new("Seed", 10, IntRange::Linear { min: 0, max: 9999 })
                .non_automatable(),
            head_motion: BoolParam::new("Head motion", true),
            head_amount: FloatParam::new(
                "Head amount",
                1.0,
                FloatRange::Linear { min: 0.0, max: 2.0 },
            )
            .with_step_size(0.01)
            .with_unit(" ×"),
            blinks: BoolParam::new("Blinks", false).non_automatable(),
            gaze: BoolParam::new("Gaze", false).non_automatable(),
            smoothing: BoolParam::new("Smoothing", false).non_automatable(),
            bf16: BoolParam::new("Precision bf16 (AMX)", false).non_automatable(),
            expressiveness: FloatParam::new(
                "Expressiveness",
                1.0,
                FloatRange::Linear { min: 0.0, max: 2.0 },
            )
            .with_step_size(0.01)
            .with_unit(" ×"),
            text: Mutex::new(text),
            error: Mutex::new(String::new()),
            editor_state: EditorState::new(WindowSize::DEFAULT),
        }
    }

    /// The text settings now (main or worker thread only: it takes a lock).
    pub fn text(&self) -> TextSettings {
        match self.text.lock() {
            Ok(t) => t.clone(),
            Err(p) => p.into_inner().clone(),
        }
    }

    /// Changes the text settings (main thread; the engine picks them up within a few ms).
    pub fn set_text(&self, text: TextSettings) {
        match self.text.lock() {
            Ok(mut t) => *t = text,
            Err(p) => *p.into_inner() = text,
        }
    }

    pub fn error(&self) -> String {
        match self.error.lock() {
            Ok(e) => e.clone(),
            Err(p) => p.into_inner().clone(),
        }
    }

    pub(crate) fn set_error(&self, e: &str) {
        match self.error.lock() {
            Ok(mut x) if *x != e => *x = e.to_string(),
            Ok(_) => {}
            Err(p) => *p.into_inner() = e.to_string(),
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_state_round_trips_every_kind_of_parameter_and_the_text() {
        let a = FacecastParams::default();
        let set = |p: ParamPtr, plain: f32| unsafe {
            p._internal_set_normalized_value(p.preview_normalized(plain));
        };
        set(a.osc_port.as_ptr(), 39539.0);
        set(a.style.as_ptr(), 5.0);
        set(a.guidance.as_ptr(), 0.35);
        set(a.enable.as_ptr(), 0.0);
        set(a.profile.as_ptr(), 2.0);
        a.text.lock().unwrap().character = "ada".into();
        let state = plugin_state(&a);
        let b = FacecastParams::default();
        load_plugin_state(&b, &state);
        assert_eq!(b.osc_port.value(), 39539);
        assert_eq!(b.style.value(), 5);
        assert!((b.guidance.value() - 0.35).abs() < 1e-6);
        assert!(!b.enable.value());
        assert_eq!(b.profile.value(), a.profile.value());
        assert_ne!(b.profile.value(), FacecastParams::default().profile.value());
        assert_eq!(b.text().character, "ada");
    }
}
