//! The plugin window, headless: its body ([`facecast_plugin::editor::draw`]) runs on a bare
//! `egui::Context` fed synthetic pointer and keyboard events, as a window would feed it, with a
//! host context that records the parameter gestures. Typing in the window changes the settings
//! (the text ones when the field is left, not per keystroke), the settings are saved with the
//! state, and the stream follows: frames move to the character and the port typed, and the window
//! says when the receiver is unreachable.

mod clap_util;
mod common;
mod direct;

use std::sync::atomic::Ordering;
use std::sync::{Arc, Mutex};
use std::time::{Duration, Instant};

use clack_extensions::gui::{GuiApiType, GuiConfiguration, PluginGui};
use clap_util::{entry_at, state_bytes, state_json};
use common::*;
use direct::*;
use egui::{Event, Key, Modifiers, PointerButton, Pos2, RawInput, Rect, Shape};
use facecast_plugin::editor::{draw, View};
use facecast_plugin::params::WindowSize;
use facecast_plugin::{EngineState, Facecast, FacecastParams, Shared, TextSettings};
use facecast_protocol::osc::Profile;
use nice_plug::params::persist::PersistentField;
use nice_plug::prelude::*;

/// What a host's wrapper does with the window's parameter changes: sets the value, and here
/// records the gestures (`begin`/`set`/`end` with the parameter's name) for the test.
#[derive(Default)]
struct Host {
    gestures: Mutex<Vec<(&'static str, String)>>,
}

impl Host {
    fn note(&self, what: &'static str, param: ParamPtr) {
        let name = unsafe { param.name() }.to_string();
        self.gestures.lock().unwrap().push((what, name));
    }

    fn take(&self) -> Vec<(&'static str, String)> {
        std::mem::take(&mut *self.gestures.lock().unwrap())
    }
}

impl GuiContextInner for Host {
    fn plugin_api(&self) -> PluginApi {
        PluginApi::Clap
    }
    unsafe fn raw_begin_set_parameter(&self, param: ParamPtr) {
        self.note("begin", param);
    }
    unsafe fn raw_set_parameter_normalized(&self, param: ParamPtr, normalized: f32) {
        self.note("set", param);
        unsafe { param._internal_set_normalized_value(normalized) };
    }
    unsafe fn raw_end_set_parameter(&self, param: ParamPtr) {
        self.note("end", param);
    }
    // The window changes parameters through gestures only; asking the host for the whole state
    // would be a mistake these tests should catch.
    fn get_state(&self) -> PluginState {
        panic!("the window asked the host for the plugin's state")
    }
    fn set_state(&self, _state: PluginState) {
        panic!("the window asked the host to load a state")
    }
    fn request_restart(&self) {}
}

/// The window without a window: an egui context, its view state and a clock.
struct Window {
    ctx: egui::Context,
    view: View,
    host: Arc<Host>,
    time: f64,
    /// Every text drawn in the last frame.
    texts: Vec<String>,
}

impl Window {
    fn new() -> Self {
        Self {
            ctx: egui::Context::default(),
            view: View::default(),
            host: Arc::new(Host::default()),
            time: 0.0,
            texts: Vec::new(),
        }
    }

    /// Runs one frame with `events`. The screen is tall enough for every setting to be in view.
    fn frame(&mut self, params: &FacecastParams, shared: &Shared, events: Vec<Event>) {
        let input = RawInput {
            screen_rect: Some(Rect::from_min_size(Pos2::ZERO, egui::vec2(900.0, 1000.0))),
            time: Some(self.time),
            events,
            ..RawInput::default()
        };
        self.time += 0.1;
        let host = self.host.clone();
        let setter = ParamSetter::new(&*host);
        let view = &mut self.view;
        let out = self
            .ctx
            .run_ui(input, |ui| draw(ui, params, shared, &setter, view));
        self.texts.clear();
        for s in out.shapes {
            collect_texts(&s.shape, &mut self.texts);
        }
    }

    fn rect(&self, key: &str) -> Rect {
        self.view
            .rect(key)
            .unwrap_or_else(|| panic!("no widget for `{key}` in the window"))
    }

    /// A left click in the middle of `key`'s widget (press and release in two frames).
    fn click(&mut self, params: &FacecastParams, shared: &Shared, key: &str) {
        let at = self.rect(key).center();
        let button = |pressed| Event::PointerButton {
            pos: at,
            button: PointerButton::Primary,
            pressed,
            modifiers: Modifiers::NONE,
        };
        self.frame(params, shared, vec![Event::PointerMoved(at), button(true)]);
        self.frame(params, shared, vec![button(false)]);
    }

    /// Clicks `key`'s field, replaces its text with `text` (select all, type) and leaves it with
    /// `leave` (Enter, Escape).
    fn type_in(
        &mut self,
        params: &FacecastParams,
        shared: &Shared,
        key: &str,
        text: &str,
        leave: Key,
    ) {
        self.click(params, shared, key);
        self.frame(
            params,
            shared,
            vec![
                key_press(Key::A, Modifiers::COMMAND),
                Event::Text(text.to_string()),
            ],
        );
        self.frame(params, shared, vec![key_press(leave, Modifiers::NONE)]);
        // The frame after: the field shows the value now.
        self.frame(params, shared, vec![]);
    }

    fn says(&self, part: &str) -> bool {
        self.texts.iter().any(|t| t.contains(part))
    }
}

fn key_press(key: Key, modifiers: Modifiers) -> Event {
    Event::Key {
        key,
        physical_key: None,
        pressed: true,
        repeat: false,
        modifiers,
    }
}

fn collect_texts(shape: &Shape, out: &mut Vec<String>) {
    match shape {
        Shape::Text(t) => out.push(t.galley.text().to_string()),
        Shape::Vec(v) => v.iter().for_each(|s| collect_texts(s, out)),
        _ => {}
    }
}

fn text(character: &str) -> TextSettings {
    TextSettings {
        osc_host: "127.0.0.1".into(),
        character: character.into(),
        model_path: String::new(),
        map: String::new(),
    }
}

#[test]
fn every_setting_is_in_the_window_with_the_status() {
    let params = FacecastParams::with_text(text("default"));
    let shared = Shared::default();
    let mut w = Window::new();
    w.frame(&params, &shared, vec![]);
    for (id, _, _) in params.param_map() {
        assert!(
            w.view.rect(&id).is_some(),
            "parameter `{id}` is not in the window"
        );
    }
    for key in ["host", "character", "model", "map"] {
        assert!(
            w.view.rect(key).is_some(),
            "text setting `{key}` is not in the window"
        );
    }
    for label in [
        "Engine",
        "Frames sent",
        "Receiver",
        "Latency",
        "Real-time factor",
        "Keeping up",
        "Last error",
        // The steps' preset value, as the host shows it.
        "preset",
    ] {
        assert!(
            w.says(label),
            "the window does not show `{label}`: {:?}",
            w.texts
        );
    }
}

#[test]
fn typing_and_clicking_in_the_window_changes_the_settings_through_the_host() {
    let params = FacecastParams::with_text(text("default"));
    let shared = Shared::default();
    let mut w = Window::new();
    w.frame(&params, &shared, vec![]);

    // A port: one gesture, applied on Enter.
    w.type_in(&params, &shared, "port", "9123", Key::Enter);
    assert_eq!(params.osc_port.value(), 9123);
    let port = "OSC port".to_string();
    assert_eq!(
        w.host.take(),
        [
            ("begin", port.clone()),
            ("set", port.clone()),
            ("end", port)
        ]
    );

    // A character: nothing changes while typing, the new name applies when the field is left.
    w.click(&params, &shared, "character");
    w.frame(
        &params,
        &shared,
        vec![
            key_press(Key::A, Modifiers::COMMAND),
            Event::Text("ada".into()),
        ],
    );
    assert_eq!(params.text().character, "default", "applied per keystroke");
    w.frame(
        &params,
        &shared,
        vec![key_press(Key::Enter, Modifiers::NONE)],
    );
    assert_eq!(params.text().character, "ada");
    assert!(
        w.host.take().is_empty(),
        "text settings are no host parameters"
    );

    // Escape gives an edit up.
    w.type_in(&params, &shared, "host", "192.0.2.1", Key::Escape);
    assert_eq!(params.text().osc_host, "127.0.0.1");
    // Not a port: the one set stays.
    w.type_in(&params, &shared, "port", "70000", Key::Enter);
    assert_eq!(params.osc_port.value(), 9123);

    // A switch.
    assert!(!params.blinks.value());
    w.click(&params, &shared, "blinks");
    assert!(params.blinks.value());
    let blinks = "Blinks".to_string();
    assert_eq!(
        w.host.take(),
        [
            ("begin", blinks.clone()),
            ("set", blinks.clone()),
            ("end", blinks)
        ]
    );

    // A slider's value typed: click the value text right of the slider, type, Enter.
    let slider = w.rect("seed");
    let value_at = Pos2::new(slider.right() + 12.0, slider.center().y);
    let button = |pressed| Event::PointerButton {
        pos: value_at,
        button: PointerButton::Primary,
        pressed,
        modifiers: Modifiers::NONE,
    };
    w.frame(
        &params,
        &shared,
        vec![Event::PointerMoved(value_at), button(true)],
    );
    w.frame(&params, &shared, vec![button(false)]);
    w.frame(
        &params,
        &shared,
        vec![
            key_press(Key::A, Modifiers::COMMAND),
            Event::Text("4242".into()),
        ],
    );
    w.frame(
        &params,
        &shared,
        vec![key_press(Key::Enter, Modifiers::NONE)],
    );
    assert_eq!(params.seed.value(), 4242);
    assert!(w
        .host
        .take()
        .iter()
        .any(|(g, n)| *g == "set" && n == "Seed"));

    // A state saved after the edits has them; a new instance loading it gets them back, the
    // window's size too.
    params.editor_state.set(WindowSize {
        width: 600.0,
        height: 800.0,
        zoom: 1.25,
    });
    let saved = params.serialize_fields();
    assert!(saved["text"].contains("\"ada\""), "{saved:?}");
    let loaded = FacecastParams::with_text(text("default"));
    loaded.deserialize_fields(&saved);
    assert_eq!(loaded.text(), params.text());
    assert_eq!(loaded.editor_state.size(), params.editor_state.size());
    assert_eq!(loaded.editor_state.size().width, 600.0);
    // The window shows what was loaded.
    let mut again = Window::new();
    again.frame(&loaded, &shared, vec![]);
    again.frame(&loaded, &shared, vec![]);
    assert!(again.says("ada"), "{:?}", again.texts);
}

/// Plays `seconds` of speech through `p` (offline: as fast as it goes, nothing skipped).
fn play(p: &mut Facecast, ctx: &mut Process, speech: &[f32]) {
    let block = 480;
    let n = speech.len() / block * block;
    let mut audio = vec![speech[..n].to_vec(), speech[..n].to_vec()];
    for at in (0..n).step_by(block) {
        process_block(p, ctx, &mut audio, at..at + block, &mut |f| f());
    }
}

/// Until `done` or `timeout`, playing `speech` again and again (a stream needs audio to send).
fn play_until(
    p: &mut Facecast,
    ctx: &mut Process,
    speech: &[f32],
    timeout: Duration,
    done: impl Fn(&Facecast) -> bool,
) -> bool {
    let t0 = Instant::now();
    while !done(p) {
        if t0.elapsed() > timeout {
            return false;
        }
        play(p, ctx, speech);
        std::thread::sleep(Duration::from_millis(50));
    }
    true
}

#[test]
fn the_stream_follows_the_character_and_port_typed_in_the_window() {
    let rate = 48_000.0f32;
    let before = Receiver::start(Profile::Arkit, "before");
    let after = Receiver::start(Profile::Arkit, "after");
    let params = FacecastParams::with_text(text("before"));
    set_param(&params, "port", before.port as f32);
    let mut p = Facecast::with_params(params);
    let params = p.facecast_params().clone();
    let shared = p.shared().clone();
    activate(&mut p, 2, rate, 480, ProcessMode::Offline);
    let mut ctx = Process::new(PluginApi::Clap, Transport::new(rate));
    let speech = speech(rate as u32, 1.0);
    // The window is open from the start (its counters' baselines).
    let mut w = Window::new();
    w.frame(&params, &shared, vec![]);

    // The built-in model loads, and frames come under `/facecast/before/` to the first port.
    let t0 = Instant::now();
    play(&mut p, &mut ctx, &speech);
    let got = before.wait_for(10, Duration::from_secs(180));
    assert!(
        got.len() >= 10,
        "no stream before the change ({:?})",
        params.error()
    );
    assert!(before.errors().is_empty(), "{:?}", before.errors());
    eprintln!("first frames after {:.1} s", t0.elapsed().as_secs_f64());
    // The engine thread counts at its next event (within a few milliseconds).
    let t = Instant::now();
    while shared.frames_sent.load(Ordering::Relaxed) == 0 && t.elapsed() < Duration::from_secs(5) {
        std::thread::sleep(Duration::from_millis(10));
    }
    w.frame(&params, &shared, vec![]);
    assert_eq!(shared.state(), EngineState::Running);
    assert!(w.says("Running"), "{:?}", w.texts);
    // The Balanced preset's latency at 48 kHz.
    assert!(w.says("200 ms (9600 samples at 48000 Hz)"), "{:?}", w.texts);
    assert!(w.says("no errors"), "{:?}", w.texts);

    // The window moves the stream: a new character and a new port.
    w.type_in(&params, &shared, "character", "after", Key::Enter);
    w.type_in(
        &params,
        &shared,
        "port",
        &after.port.to_string(),
        Key::Enter,
    );
    assert_eq!(params.text().character, "after");
    assert_eq!(params.osc_port.value(), after.port as i32);
    let moved = play_until(&mut p, &mut ctx, &speech, Duration::from_secs(60), |_| {
        after.wait_for(10, Duration::ZERO).len() >= 10
    });
    assert!(moved, "no frames at the new port ({:?})", params.error());
    // The second receiver decodes only `/facecast/after/...`: every frame it got was that.
    assert!(after.errors().is_empty(), "{:?}", after.errors());

    // A port nothing listens on: loopback answers "port unreachable", and the window says so.
    let closed = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
    let closed_port = closed.local_addr().unwrap().port();
    drop(closed);
    w.type_in(
        &params,
        &shared,
        "port",
        &closed_port.to_string(),
        Key::Enter,
    );
    let failed = play_until(&mut p, &mut ctx, &speech, Duration::from_secs(60), |p| {
        p.shared().frames_failed.load(Ordering::Relaxed) > 0
    });
    assert!(failed, "no failed frame counted for a closed port");
    w.frame(&params, &shared, vec![]);
    assert!(w.says("unreachable"), "{:?}", w.texts);
    assert!(shared.frames_sent.load(Ordering::Relaxed) > 0);
    // Seconds of audio went through by now: the real-time factor was measured.
    let rtf = shared.real_time_factor().expect("a real-time factor");
    assert!(rtf > 0.0 && rtf < 100.0, "real-time factor {rtf}");
    assert!(w.says("compute / audio"), "{:?}", w.texts);
    eprintln!("real-time factor {rtf:.3}");
    p.deactivate();
}

#[test]
fn a_window_size_from_a_bad_state_falls_back_to_a_usable_one() {
    let params = FacecastParams::with_text(text("default"));
    params.editor_state.set(WindowSize {
        width: f32::NAN,
        height: 10.0,
        zoom: 0.0,
    });
    assert_eq!(params.editor_state.size(), WindowSize::DEFAULT);
}

/// What a CLAP host sees of the window, through the built bundle: an embeddable X11 window that
/// can be resized, of the size saved in the project (a state loaded after the instance was
/// created included).
#[test]
fn a_clap_host_gets_the_window_at_the_size_saved_in_the_project() {
    let entry = entry_at(&clap_bundle());
    let mut p = clap_util::Plugin::new(&entry);
    let size = |p: &mut clap_util::Plugin| {
        let handle = p.instance.plugin_handle();
        let gui = handle
            .get_extension::<PluginGui>()
            .expect("a gui extension");
        let x11 = GuiConfiguration {
            api_type: GuiApiType::X11,
            is_floating: false,
        };
        assert!(gui.is_api_supported(&handle, x11), "no embedded X11 window");
        assert!(gui.can_resize(&handle));
        let s = gui.get_size(&handle).expect("a window size");
        (s.width, s.height)
    };
    let d = WindowSize::DEFAULT;
    assert_eq!(size(&mut p), (d.width as u32, d.height as u32));

    let mut v = state_json(&p.save());
    let saved: WindowSize =
        serde_json::from_str(v["fields"]["editor-state"].as_str().expect("editor-state")).unwrap();
    assert_eq!(saved, d);
    let project = WindowSize {
        width: 700.0,
        height: 500.0,
        zoom: 1.0,
    };
    v["fields"]["editor-state"] = serde_json::to_string(&project).unwrap().into();
    p.load(&state_bytes(&v));
    assert_eq!(size(&mut p), (700, 500));
    assert_eq!(
        state_json(&p.save())["fields"]["editor-state"],
        v["fields"]["editor-state"]
    );
}
