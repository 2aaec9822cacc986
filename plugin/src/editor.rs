//! The plugin window: every setting and the engine's live status, drawn with egui
//! (nice-plug-egui, in a baseview window with OpenGL).
//!
//! Hosts show no string in their generic editors, and some (Ardour) hide the parameters that
//! cannot be automated: this window is where the OSC host, the character, the model and the rig
//! map are set without environment variables.
//!
//! [`FacecastEditor`] is what nice-plug hands the host. The window's body is [`draw`], a plain
//! function of the parameters, the shared counters and a [`ParamSetter`], so that tests run it on
//! a bare `egui::Context`, without a window or an X server. Parameters change through the
//! setter (the host sees the begin/set/end gestures); the text settings change when a field is
//! left (Enter, Tab, a click elsewhere), not on every keystroke, since the engine thread reloads
//! the model or restarts the sender when they change.

use std::collections::HashMap;
use std::error::Error;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::Duration;

use egui::{Color32, ComboBox, Grid, Key, Rect, Response, RichText, ScrollArea, TextEdit, Ui};
use nice_plug::context::gui::GuiContext;
use nice_plug::editor::dpi::{LogicalSize, NativeSize};
use nice_plug::editor::{HostMethods, SpawnedEditor};
use nice_plug::prelude::*;
use nice_plug_egui::baseview::HandlerError;
use nice_plug_egui::widgets::ParamSlider;
use nice_plug_egui::{
    create_egui_editor, EguiEditor, EguiEditorHandle, EguiNiceSettings, Frame, NiceEguiApp,
    RepaintNotifier,
};

use crate::params::{FacecastParams, TextSettings, WindowSize};
use crate::shared::{EngineState, Shared};

/// How often the open window redraws for the status (the counters change all the time; ten times
/// a second reads as live and costs the host's GUI thread next to nothing).
pub const STATUS_REFRESH: Duration = Duration::from_millis(100);
/// A counter that changed this recently (seconds) means "now" (failing, catching up).
const RECENT_S: f64 = 3.0;
const SLIDER_WIDTH: f32 = 180.0;
const FIELD_WIDTH: f32 = 220.0;

const GREEN: Color32 = Color32::from_rgb(110, 200, 110);
const AMBER: Color32 = Color32::from_rgb(230, 180, 70);
const RED: Color32 = Color32::from_rgb(235, 95, 85);

/// The plugin's [`Editor`]: an egui window over the parameters and the shared status.
pub struct FacecastEditor {
    params: Arc<FacecastParams>,
    shared: Arc<Shared>,
    repaint: RepaintNotifier,
}

impl FacecastEditor {
    pub fn new(params: Arc<FacecastParams>, shared: Arc<Shared>) -> Self {
        Self {
            params,
            shared,
            repaint: RepaintNotifier::new(),
        }
    }

    /// A nice-plug-egui editor on the window state saved now. Made for every window, since a
    /// project loaded after the plugin was created brings a new window state (see
    /// [`crate::params::EditorState`]); making one allocates a little and opens nothing.
    fn egui(&self) -> Option<EguiEditor<App>> {
        let min = WindowSize::MIN;
        let settings = EguiNiceSettings::new()
            .with_tile("facecast")
            .with_resize_hint(
                ResizeHint::resizable()
                    .with_min_logical_size(LogicalSize::new(min.width, min.height)),
            );
        let app = App {
            params: self.params.clone(),
            shared: self.shared.clone(),
            view: View::default(),
            gui: None,
        };
        create_egui_editor(
            self.params.editor_state.egui(),
            self.repaint.clone(),
            settings,
            app,
        )
    }
}

impl Editor for FacecastEditor {
    type Handle = EguiEditorHandle;

    fn spawn(
        &self,
        parent: Option<ParentWindowHandle>,
        wait_for_parent: bool,
        fallback_scale_factor: Option<f64>,
        gui_context: GuiContext,
        host: Option<HostMethods>,
    ) -> Result<SpawnedEditor<Self::Handle>, Box<dyn Error>> {
        let editor = self.egui().ok_or("facecast: no egui editor")?;
        editor.spawn(
            parent,
            wait_for_parent,
            fallback_scale_factor,
            gui_context,
            host,
        )
    }

    fn size(&self) -> NativeSize<u32> {
        match self.egui() {
            Some(e) => e.size(),
            None => {
                let s = WindowSize::DEFAULT;
                NativeSize::new(s.width as u32, s.height as u32)
            }
        }
    }

    fn resize_hint(&self) -> ResizeHint {
        self.egui()
            .map_or_else(ResizeHint::default, |e| e.resize_hint())
    }

    unsafe fn assume_standalone_in_process(&self) {
        if let Some(e) = self.egui() {
            // SAFETY: the caller's promise, passed on unchanged.
            unsafe { e.assume_standalone_in_process() }
        }
    }
}

/// The egui app of one open window.
struct App {
    params: Arc<FacecastParams>,
    shared: Arc<Shared>,
    view: View,
    /// The host's context while the window is open (for the [`ParamSetter`]).
    gui: Option<GuiContext>,
}

impl NiceEguiApp for App {
    fn build(
        &mut self,
        _egui_ctx: egui::Context,
        gui: GuiContext,
        _frame: &mut Frame,
    ) -> Result<(), HandlerError> {
        self.gui = Some(gui);
        Ok(())
    }

    fn ui(&mut self, ui: &mut Ui, _frame: &mut Frame) {
        if let Some(gui) = &self.gui {
            let setter = gui.param_setter();
            draw(ui, &self.params, &self.shared, &setter, &mut self.view);
        }
    }

    fn editor_closed(&mut self) {
        self.gui = None;
    }
}

/// What the window keeps from frame to frame: the text being typed, the trends of the counters,
/// and where the widgets are (for the tests).
#[derive(Default)]
pub struct View {
    drafts: HashMap<&'static str, String>,
    failed: Trend,
    sent: Trend,
    behind: Trend,
    rects: HashMap<&'static str, Rect>,
}

impl View {
    /// Where the widget of a setting was drawn in the last frame: a parameter's id (`"port"`,
    /// `"enable"`, ...) or a text setting (`"host"`, `"character"`, `"model"`, `"map"`).
    pub fn rect(&self, key: &str) -> Option<Rect> {
        self.rects.get(key).copied()
    }

    fn keep(&mut self, key: &'static str, r: &Response) {
        self.rects.insert(key, r.rect);
    }
}

/// When a counter last grew.
#[derive(Default)]
struct Trend {
    last: Option<u64>,
    grew_at: Option<f64>,
}

impl Trend {
    /// Notes the counter's value at `now` (seconds); the first look only sets the baseline, so a
    /// window opened late does not report old failures as news.
    fn update(&mut self, value: u64, now: f64) {
        if self.last.is_some_and(|v| value > v) {
            self.grew_at = Some(now);
        }
        self.last = Some(value);
    }

    fn recent(&self, now: f64) -> bool {
        self.grew_at.is_some_and(|t| now - t < RECENT_S)
    }
}

/// The window's body: the status, then every setting.
pub fn draw(
    ui: &mut Ui,
    params: &FacecastParams,
    shared: &Shared,
    setter: &ParamSetter,
    view: &mut View,
) {
    // The status changes without any input: redraw at a modest rate while the window is open.
    ui.ctx().request_repaint_after(STATUS_REFRESH);
    egui::Frame::central_panel(ui.style()).show(ui, |ui| {
        // A window made small scrolls rather than hiding settings.
        ScrollArea::both()
            .auto_shrink([false, false])
            .show(ui, |ui| {
                ui.heading("facecast");
                ui.label("Speech to face animation over OSC; the audio passes through.");
                ui.add_space(6.0);
                section(ui, "Status");
                status(ui, params, shared, view);
                ui.add_space(10.0);
                // The settings side by side, so that all of them fit the window at once.
                ui.columns(2, |cols| {
                    let [left, right] = cols else {
                        return;
                    };
                    section(left, "Output");
                    output(left, params, setter, view);
                    section(right, "Motion");
                    motion(right, params, setter, view);
                    right.add_space(10.0);
                    section(right, "Model");
                    model(right, params, setter, view);
                });
            });
    });
}

fn section(ui: &mut Ui, title: &str) {
    ui.label(RichText::new(title).strong().size(15.0));
    ui.separator();
}

fn grid(ui: &mut Ui, id: &str, rows: impl FnOnce(&mut Ui)) {
    Grid::new(id)
        .num_columns(2)
        .spacing([12.0, 6.0])
        .min_col_width(120.0)
        .striped(true)
        .show(ui, rows);
}

fn status(ui: &mut Ui, params: &FacecastParams, shared: &Shared, view: &mut View) {
    let now = ui.input(|i| i.time);
    let sent = shared.frames_sent.load(Ordering::Relaxed);
    let failed = shared.frames_failed.load(Ordering::Relaxed);
    let skipped = shared.skipped_samples.load(Ordering::Relaxed);
    let adaptations = shared.adaptations.load(Ordering::Relaxed);
    let dropped = shared.dropped_samples.load(Ordering::Relaxed);
    view.sent.update(sent, now);
    view.failed.update(failed, now);
    // Any of these growing means the engine is not keeping up right now.
    view.behind.update(skipped + adaptations + dropped, now);
    let state = shared.state();

    grid(ui, "status", |ui| {
        ui.label("Engine");
        let (text, color) = match state {
            EngineState::Idle => ("Idle (not active)", Color32::GRAY),
            EngineState::Loading => ("Loading the model…", AMBER),
            EngineState::Running => ("Running", GREEN),
            EngineState::Failed => ("Failed (see the error)", RED),
        };
        ui.label(RichText::new(text).color(color));
        ui.end_row();

        ui.label("Frames sent");
        ui.label(sent.to_string());
        ui.end_row();

        ui.label("Receiver");
        let text = params.text();
        let dest = format!("{}:{}", text.osc_host.trim(), params.osc_port.value());
        if view.failed.recent(now) {
            ui.label(
                RichText::new(format!("{dest}: unreachable ({failed} frames failed)")).color(RED),
            );
        } else if view.sent.recent(now) {
            ui.label(RichText::new(format!("{dest}: sending, no errors")).color(GREEN));
        } else if failed > 0 {
            ui.label(format!(
                "{dest}: nothing sent lately ({failed} frames failed before)"
            ));
        } else {
            ui.label(format!("{dest}: nothing sent lately"));
        }
        ui.end_row();

        ui.label("Latency");
        let latency = shared.latency.load(Ordering::Acquire);
        let rate = shared.sample_rate.load(Ordering::Relaxed);
        ui.label(if rate > 0 {
            let ms = latency as f64 * 1000.0 / rate as f64;
            format!("{ms:.0} ms ({latency} samples at {rate} Hz)")
        } else {
            "not active yet".to_string()
        });
        ui.end_row();

        ui.label("Real-time factor");
        match shared.real_time_factor() {
            Some(f) => {
                let color = if f < 0.8 {
                    GREEN
                } else if f < 1.0 {
                    AMBER
                } else {
                    RED
                };
                ui.label(
                    RichText::new(format!("{f:.2} (compute / audio time; below 1 keeps up)"))
                        .color(color),
                )
            }
            None => ui.label("no audio lately"),
        };
        ui.end_row();

        ui.label("Keeping up");
        let totals = format!(
            "{:.1} s skipped, {adaptations} adaptations, {dropped} samples dropped",
            skipped as f64 / facecast_protocol::clock::SAMPLE_RATE as f64
        );
        if view.behind.recent(now) {
            ui.label(RichText::new(format!("catching up: {totals}")).color(AMBER));
        } else if skipped + adaptations + dropped > 0 {
            ui.label(format!("yes (before: {totals})"));
        } else {
            ui.label("yes");
        }
        ui.end_row();

        ui.label("Last error");
        let error = params.error();
        if error.is_empty() {
            ui.label("none");
        } else {
            ui.label(RichText::new(error).color(RED));
        }
        ui.end_row();
    });
}

fn output(ui: &mut Ui, params: &FacecastParams, setter: &ParamSetter, view: &mut View) {
    grid(ui, "output", |ui| {
        toggle(
            ui,
            setter,
            view,
            "enable",
            &params.enable,
            "Stream animation (audio always passes through)",
        );
        toggle(
            ui,
            setter,
            view,
            "only-playing",
            &params.only_while_playing,
            "Run the engine only while the host's transport plays",
        );
        text_setting(ui, params, view, "host", "OSC host", "127.0.0.1", |t| {
            &mut t.osc_host
        });
        port(ui, params, setter, view);
        choice(
            ui,
            setter,
            view,
            "profile",
            &params.profile,
            "The receiver's dialect",
        );
        text_setting(ui, params, view, "character", "Character", "default", |t| {
            &mut t.character
        });
        text_setting(
            ui,
            params,
            view,
            "map",
            "Rig map",
            "none (builtin:arkit-vrm0 or a file)",
            |t| &mut t.map,
        );
    });
}

fn motion(ui: &mut Ui, params: &FacecastParams, setter: &ParamSetter, view: &mut View) {
    grid(ui, "motion", |ui| {
        toggle(
            ui,
            setter,
            view,
            "head",
            &params.head_motion,
            "Off holds the head still",
        );
        slider(
            ui,
            setter,
            view,
            "head_amount",
            &params.head_amount,
            "How far the head moves when it is on (1: as the model moves it)",
        );
        slider(
            ui,
            setter,
            view,
            "expressiveness",
            &params.expressiveness,
            "Gain on the motion sent",
        );
        toggle(
            ui,
            setter,
            view,
            "blinks",
            &params.blinks,
            "Procedural blinks on the eyeBlink channels",
        );
        toggle(
            ui,
            setter,
            view,
            "gaze",
            &params.gaze,
            "Procedural gaze with micro-saccades",
        );
        toggle(
            ui,
            setter,
            view,
            "smoothing",
            &params.smoothing,
            "One Euro smoothing of every channel group",
        );
    });
}

fn model(ui: &mut Ui, params: &FacecastParams, setter: &ParamSetter, view: &mut View) {
    grid(ui, "model", |ui| {
        text_setting(
            ui,
            params,
            view,
            "model",
            "Model path",
            "built-in model",
            |t| &mut t.model_path,
        );
        choice(
            ui,
            setter,
            view,
            "preset",
            &params.preset,
            "Window preset: quality against latency",
        );
        slider(
            ui,
            setter,
            view,
            "steps",
            &params.steps,
            "Diffusion steps; \"preset\" = the preset's count",
        );
        slider(
            ui,
            setter,
            view,
            "guidance",
            &params.guidance,
            "Guidance scale",
        );
        slider(
            ui,
            setter,
            view,
            "style",
            &params.style,
            "Speaking style (the face model's identity class); \"model's\" = the model's default",
        );
        slider(
            ui,
            setter,
            view,
            "seed",
            &params.seed,
            "Seed of the diffusion noise",
        );
        toggle(
            ui,
            setter,
            view,
            "bf16",
            &params.bf16,
            "Encoder and projections in bfloat16 on AMX tiles (CPUs that have AMX)",
        );
    });
}

/// The parameter's name, with what it does on hover.
fn name(ui: &mut Ui, param: &impl Param, help: &str) {
    ui.label(param.name()).on_hover_text(help);
}

/// One host gesture: what a click or an Enter is to the host (automation records it).
fn gesture<P: Param>(setter: &ParamSetter, param: &P, value: P::Plain) {
    setter.begin_set_parameter(param);
    setter.set_parameter(param, value);
    setter.end_set_parameter(param);
}

fn toggle(
    ui: &mut Ui,
    setter: &ParamSetter,
    view: &mut View,
    key: &'static str,
    param: &BoolParam,
    help: &str,
) {
    name(ui, param, help);
    let mut on = param.value();
    let r = ui.checkbox(&mut on, "");
    if r.changed() {
        gesture(setter, param, on);
    }
    view.keep(key, &r);
    ui.end_row();
}

fn slider<P: Param>(
    ui: &mut Ui,
    setter: &ParamSetter,
    view: &mut View,
    key: &'static str,
    param: &P,
    help: &str,
) {
    name(ui, param, help);
    // Drag, or click the value to type one (Enter applies); double-click resets.
    let r = ui.add(ParamSlider::for_param(param, setter).with_width(SLIDER_WIDTH));
    view.keep(key, &r);
    ui.end_row();
}

fn choice<T: Enum + PartialEq + 'static>(
    ui: &mut Ui,
    setter: &ParamSetter,
    view: &mut View,
    key: &'static str,
    param: &EnumParam<T>,
    help: &str,
) {
    name(ui, param, help);
    let current = param.value();
    let mut picked = None;
    let r = ComboBox::from_id_salt(key)
        .selected_text(param.to_string())
        .width(SLIDER_WIDTH)
        .show_ui(ui, |ui| {
            for (i, label) in T::variants().iter().enumerate() {
                let v = T::from_index(i);
                if ui.selectable_label(v == current, *label).clicked() {
                    picked = Some(v);
                }
            }
        })
        .response;
    if let Some(v) = picked.filter(|v| *v != current) {
        gesture(setter, param, v);
    }
    view.keep(key, &r);
    ui.end_row();
}

/// A single-line field that applies what was typed when it is left; Escape gives it up. While
/// it is not being edited it shows the value now (a loaded project, another window).
fn field(
    ui: &mut Ui,
    view: &mut View,
    key: &'static str,
    current: &str,
    hint: &str,
) -> Option<String> {
    let id = egui::Id::unique(("facecast-field", key));
    let editing = ui.memory(|m| m.has_focus(id));
    let draft = view.drafts.entry(key).or_default();
    if !editing {
        draft.clear();
        draft.push_str(current);
    }
    let r = ui.add(
        TextEdit::singleline(draft)
            .id(id)
            .hint_text(hint)
            .desired_width(FIELD_WIDTH),
    );
    let done = r.lost_focus() && !ui.input(|i| i.key_pressed(Key::Escape));
    let typed = (done && draft.as_str() != current).then(|| draft.clone());
    view.keep(key, &r);
    typed
}

fn text_setting(
    ui: &mut Ui,
    params: &FacecastParams,
    view: &mut View,
    key: &'static str,
    label: &str,
    hint: &str,
    part: impl Fn(&mut TextSettings) -> &mut String,
) {
    ui.label(label);
    let mut text = params.text();
    if let Some(typed) = field(ui, view, key, part(&mut text), hint) {
        *part(&mut text) = typed.trim().to_string();
        // The engine thread picks the new settings up at its next event.
        params.set_text(text);
    }
    ui.end_row();
}

/// The OSC port as a number field (a slider over 1–65535 cannot hit a port).
fn port(ui: &mut Ui, params: &FacecastParams, setter: &ParamSetter, view: &mut View) {
    let param = &params.osc_port;
    name(ui, param, "The receiver's UDP port (Enter applies)");
    let current = param.value().to_string();
    if let Some(typed) = field(ui, view, "port", &current, "9000") {
        // Anything but a port keeps the one set (the field shows it again next frame).
        if let Ok(p @ 1..=65535) = typed.trim().parse::<i32>() {
            gesture(setter, param, p);
        }
    }
    ui.end_row();
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn a_trend_is_recent_only_after_growing() {
        let mut t = Trend::default();
        t.update(5, 0.0);
        assert!(!t.recent(0.0), "the first look is the baseline");
        t.update(5, 1.0);
        assert!(!t.recent(1.0));
        t.update(6, 2.0);
        assert!(t.recent(2.5));
        assert!(!t.recent(2.0 + RECENT_S + 0.1));
    }
}
