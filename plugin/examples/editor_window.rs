//! Opens the plugin's window without a host, as nice-plug's standalone wrapper would (which needs
//! cpal and JACK, and the plugin stays off them): the plugin plays the speech clip in a loop, in
//! real time, to a local receiver, so that the window's status is live. For a look at the window
//! and for `scripts/plugin-window-screenshot.sh`.
//!
//! ```text
//! cargo run -p facecast-plugin --release --example editor_window -- [--seconds N] [--unreachable]
//! ```
//!
//! `--seconds N` exits after N seconds; `--unreachable` sends to a port nothing listens on (the
//! status then says so). The text settings start from the usual `FACECAST_*` variables.

use std::cell::Cell;
use std::net::UdpSocket;
use std::path::Path;
use std::sync::atomic::Ordering;
use std::sync::Arc;
use std::time::{Duration, Instant};

use facecast_engine::audio::{read_audio, resample_offline, to_mono, ChannelSelect};
use facecast_plugin::params::{load_plugin_state, plugin_state};
use facecast_plugin::{EngineState, Facecast, FacecastParams};
use nice_plug::context::gui::GuiContext;
use nice_plug::context::process::SendEventError;
use nice_plug::editor::{EditorHandle, SpawnedEditor};
use nice_plug::prelude::*;

const RATE: f32 = 48_000.0;
const BLOCK: usize = 480;

/// The host side of the window: parameter changes set the values, and the state is read and
/// loaded, as a host's wrapper does.
struct Host {
    params: Arc<FacecastParams>,
}

impl GuiContextInner for Host {
    fn plugin_api(&self) -> PluginApi {
        PluginApi::Clap
    }
    unsafe fn raw_begin_set_parameter(&self, _param: ParamPtr) {}
    unsafe fn raw_set_parameter_normalized(&self, param: ParamPtr, normalized: f32) {
        // SAFETY: the pointer is one of the plugin's parameters, which outlive the window.
        unsafe { param._internal_set_normalized_value(normalized) };
    }
    unsafe fn raw_end_set_parameter(&self, _param: ParamPtr) {}
    fn get_state(&self) -> PluginState {
        plugin_state(&self.params)
    }
    fn set_state(&self, state: PluginState) {
        load_plugin_state(&self.params, &state);
    }
    fn request_restart(&self) {}
}

struct Activate;

impl ActivateContext<Facecast> for Activate {
    fn plugin_api(&self) -> PluginApi {
        PluginApi::Clap
    }
    fn execute(&self, _task: ()) {}
    fn set_latency_samples(&self, _samples: u32) {}
    fn set_current_voice_capacity(&self, _capacity: u32) {}
}

struct Process {
    transport: Transport,
    restart: Cell<bool>,
}

impl ProcessContext<Facecast> for Process {
    fn plugin_api(&self) -> PluginApi {
        PluginApi::Clap
    }
    fn execute_background(&self, _task: ()) {}
    fn execute_gui(&self, _task: ()) {}
    fn transport(&self) -> &Transport {
        &self.transport
    }
    fn next_event(&mut self) -> Option<PluginNoteEvent<Facecast>> {
        None
    }
    fn try_send_event(
        &mut self,
        event: PluginNoteEvent<Facecast>,
    ) -> Result<(), (PluginNoteEvent<Facecast>, SendEventError)> {
        Err((event, SendEventError::NoOutputBuffer))
    }
    fn set_latency_samples(&self, _samples: u32) {}
    fn request_restart(&self) {
        // CLAP: a new preset's latency needs a new activation.
        self.restart.set(true);
    }
    fn set_current_voice_capacity(&self, _capacity: u32) {}
}

fn set_param(params: &FacecastParams, id: &str, plain: f32) {
    if let Some((_, ptr, _)) = params.param_map().into_iter().find(|(i, _, _)| i == id) {
        // SAFETY: a parameter of `params`, set before anything else reads it.
        unsafe { ptr._internal_set_normalized_value(ptr.preview_normalized(plain)) };
    }
}

fn speech() -> Vec<f32> {
    let path = Path::new(env!("CARGO_MANIFEST_DIR")).join("../assets/speech/hello.wav");
    let clip = read_audio(&path).expect("read assets/speech/hello.wav");
    let mono = to_mono(&clip, ChannelSelect::Downmix).expect("downmix");
    resample_offline(&mono, clip.sample_rate, RATE as u32).expect("resample")
}

/// The host's audio thread: the clip through `process`, block by block, at the real pace.
fn play(mut plugin: Facecast) {
    let layout = &Facecast::AUDIO_IO_LAYOUTS[0];
    let config = BufferConfig {
        sample_rate: RATE,
        min_buffer_size: None,
        max_buffer_size: BLOCK as u32,
        process_mode: ProcessMode::Realtime,
    };
    let speech = speech();
    let mut ctx = Process {
        transport: Transport::new(RATE),
        restart: Cell::new(false),
    };
    let mut left = vec![0.0f32; BLOCK];
    let mut right = vec![0.0f32; BLOCK];
    let start = Instant::now();
    let mut played = 0usize;
    loop {
        assert!(plugin.activate(layout, &config, &mut Activate));
        plugin.reset();
        ctx.restart.set(false);
        while !ctx.restart.get() {
            for (i, (l, r)) in left.iter_mut().zip(right.iter_mut()).enumerate() {
                let x = speech[(played + i) % speech.len()];
                (*l, *r) = (x, x);
            }
            let mut buffer = Buffer::default();
            // SAFETY: the slices outlive the buffer, which is used for this block only.
            unsafe {
                buffer.set_slices(BLOCK, |s| {
                    s.clear();
                    s.push(&mut left[..]);
                    s.push(&mut right[..]);
                });
            }
            let mut aux = AuxiliaryBuffers {
                inputs: &mut [],
                outputs: &mut [],
            };
            plugin.process(&mut buffer, &mut aux, &mut ctx);
            played += BLOCK;
            let due = start + Duration::from_secs_f64(played as f64 / RATE as f64);
            std::thread::sleep(due.saturating_duration_since(Instant::now()));
        }
        plugin.deactivate();
    }
}

fn main() {
    let args: Vec<String> = std::env::args().skip(1).collect();
    let seconds = args
        .iter()
        .position(|a| a == "--seconds")
        .and_then(|i| args.get(i + 1))
        .map(|s| s.parse::<f64>().expect("--seconds N"));
    let unreachable = args.iter().any(|a| a == "--unreachable");

    // A receiver that reads and drops the frames (or, with --unreachable, a port just freed).
    let socket = UdpSocket::bind("127.0.0.1:0").expect("bind a receiver");
    let port = socket.local_addr().unwrap().port();
    if unreachable {
        drop(socket);
    } else {
        std::thread::spawn(move || {
            let mut buf = vec![0u8; 65536];
            while socket.recv(&mut buf).is_ok() {}
        });
    }

    let mut plugin = Facecast::default();
    set_param(plugin.facecast_params(), "port", port as f32);
    // Say once when frames flow (the screenshot script waits for this line).
    let shared = plugin.shared().clone();
    std::thread::spawn(move || loop {
        std::thread::sleep(Duration::from_millis(100));
        let sent = shared.frames_sent.load(Ordering::Relaxed);
        if shared.state() == EngineState::Running && sent > 0 {
            println!("editor_window: running, {sent} frames sent");
            return;
        }
    });
    let host = Host {
        params: plugin.facecast_params().clone(),
    };
    let executor = AsyncExecutor::new(Arc::new(|_| ()), Arc::new(|_| ()));
    let editor = plugin.editor(executor).expect("the plugin has a window");
    std::thread::spawn(move || play(plugin));
    if let Some(s) = seconds {
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(s));
            std::process::exit(0);
        });
    }

    // No parent: a top-level window, run here until it is closed (nice-plug's standalone way).
    let gui = GuiContext::new(Arc::new(host));
    let SpawnedEditor { handle, window } = editor
        .spawn(None, false, None, gui, None)
        .expect("open the window");
    type Handle = <<Facecast as Plugin>::Editor as Editor>::Handle;
    if let Err(e) = Handle::run_until_closed(window) {
        eprintln!("editor_window: {e}");
    }
    drop(handle);
}
