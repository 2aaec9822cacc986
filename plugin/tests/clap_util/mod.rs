//! A headless CLAP host on clack-host, shared by the CLAP tests.
#![allow(dead_code)]

use std::collections::HashMap;
use std::sync::atomic::{AtomicUsize, Ordering};

use clack_extensions::latency::PluginLatency;
use clack_extensions::params::{ParamInfoBuffer, PluginParams};
use clack_extensions::render::{PluginRender, RenderMode};
use clack_extensions::state::PluginState;
use clack_host::events::event_types::{ParamValueEvent, TransportEvent, TransportFlags};
use clack_host::events::{EventFlags, EventHeader, Pckn};
use clack_host::prelude::*;
use clack_host::utils::{BeatTime, ClapId, SecondsTime};

pub const ID: &std::ffi::CStr = c"org.facecast.facecast";

pub struct Shared {
    pub restarts: AtomicUsize,
}
impl SharedHandler<'_> for Shared {
    fn request_restart(&self) {
        self.restarts.fetch_add(1, Ordering::SeqCst);
    }
    fn request_process(&self) {}
    fn request_callback(&self) {}
}
pub struct TestHost;
impl HostHandlers for TestHost {
    type Shared<'a> = Shared;
    type MainThread<'a> = ();
    type AudioProcessor<'a> = ();
}

pub struct Plugin {
    pub instance: PluginInstance<TestHost>,
    /// Parameter name → (id, min, max) as the host sees them.
    pub params: HashMap<String, (ClapId, f64, f64)>,
}

pub fn entry_at(path: &std::path::Path) -> PluginEntry {
    unsafe { PluginEntry::load(path) }.expect("load the CLAP plugin")
}

impl Plugin {
    pub fn new(entry: &PluginEntry) -> Self {
        let host = HostInfo::new(
            "facecast-hosttest",
            "facecast",
            "https://example.invalid",
            "0.1",
        )
        .unwrap();
        let mut instance = PluginInstance::<TestHost>::new(
            |_| Shared {
                restarts: AtomicUsize::new(0),
            },
            |_| (),
            entry,
            ID,
            &host,
        )
        .expect("instantiate");
        let handle = instance.plugin_handle();
        let ext = handle
            .get_extension::<PluginParams>()
            .expect("params extension");
        let mut buf = ParamInfoBuffer::new();
        let mut params = HashMap::new();
        for i in 0..ext.count(&handle) {
            let info = ext.get_info(&handle, i, &mut buf).expect("param info");
            let name = String::from_utf8_lossy(info.name)
                .trim_end_matches('\0')
                .to_string();
            params.insert(name, (info.id, info.min_value, info.max_value));
        }
        Self { instance, params }
    }

    /// Sets parameters (plain values mapped to the host's 0..1 range) while inactive.
    pub fn set(&mut self, values: &[(&str, f64)]) {
        let mut events = EventBuffer::new();
        for (name, norm) in values {
            let (id, min, max) = self.params[*name];
            let v = min + norm * (max - min);
            events.push(&ParamValueEvent::new(0, id, Pckn::match_all(), v));
        }
        let ext = self
            .instance
            .plugin_handle()
            .get_extension::<PluginParams>()
            .unwrap();
        let mut out = EventBuffer::new();
        let mut handle = self.instance.inactive_plugin_handle().expect("inactive");
        ext.flush(
            &mut handle,
            &InputEvents::from_buffer(&events),
            &mut OutputEvents::from_buffer(&mut out),
        );
    }

    pub fn save(&mut self) -> Vec<u8> {
        let handle = self.instance.plugin_handle();
        let ext = handle
            .get_extension::<PluginState>()
            .expect("state extension");
        let mut out = Vec::new();
        ext.save(&handle, &mut out).expect("save state");
        out
    }

    pub fn load(&mut self, state: &[u8]) {
        let handle = self.instance.plugin_handle();
        let ext = handle.get_extension::<PluginState>().unwrap();
        ext.load(&handle, &mut std::io::Cursor::new(state))
            .expect("load state");
    }

    pub fn latency(&mut self) -> u32 {
        let handle = self.instance.plugin_handle();
        let ext = handle
            .get_extension::<PluginLatency>()
            .expect("latency extension");
        ext.get(&handle)
    }

    pub fn set_offline(&mut self, offline: bool) {
        let handle = self.instance.plugin_handle();
        let ext = handle
            .get_extension::<PluginRender>()
            .expect("render extension");
        let mode = if offline {
            RenderMode::Offline
        } else {
            RenderMode::Realtime
        };
        ext.set(&handle, mode).expect("render mode");
    }
}

/// nice-plug's state: an 8-byte length, then JSON with `params` and `fields` (JSON strings).
pub fn state_json(state: &[u8]) -> serde_json::Value {
    let n = u64::from_le_bytes(state[..8].try_into().unwrap()) as usize;
    serde_json::from_slice(&state[8..8 + n]).expect("state JSON")
}

pub fn state_bytes(v: &serde_json::Value) -> Vec<u8> {
    let json = serde_json::to_vec(v).unwrap();
    let mut out = (json.len() as u64).to_le_bytes().to_vec();
    out.extend(json);
    out
}

/// A state whose text settings send to 127.0.0.1 as `character`, from `model` (empty: built-in).
pub fn with_text(p: &mut Plugin, character: &str, model: &str) {
    let mut v = state_json(&p.save());
    let text = serde_json::json!({
        "osc_host": "127.0.0.1",
        "character": character,
        "model_path": model,
    });
    v["fields"]["text"] = serde_json::Value::String(text.to_string());
    p.load(&state_bytes(&v));
}

pub fn port_norm(port: u16) -> f64 {
    (port as f64 - 1.0) / 65534.0
}

pub fn transport(playing: bool, pos: i64, rate: u32) -> TransportEvent {
    let mut flags = TransportFlags::HAS_SECONDS_TIMELINE;
    if playing {
        flags |= TransportFlags::IS_PLAYING;
    }
    TransportEvent {
        header: EventHeader::new_core(0, EventFlags::empty()),
        flags,
        song_pos_beats: BeatTime::from_int(0),
        song_pos_seconds: SecondsTime::from_float(pos as f64 / rate as f64),
        tempo: 120.0,
        tempo_inc: 0.0,
        loop_start_beats: BeatTime::from_int(0),
        loop_end_beats: BeatTime::from_int(0),
        loop_start_seconds: SecondsTime::from_int(0),
        loop_end_seconds: SecondsTime::from_int(0),
        bar_start: BeatTime::from_int(0),
        bar_number: 0,
        time_signature_numerator: 4,
        time_signature_denominator: 4,
    }
}

/// One activation: `input` (per channel) in blocks of `block`, transport position from
/// `positions(sample)` (None: stopped), returns the output.
pub fn run(
    p: &mut Plugin,
    rate: u32,
    block: usize,
    input: &[Vec<f32>],
    positions: &(dyn Fn(usize) -> Option<i64> + Sync),
) -> Vec<Vec<f32>> {
    run_automated(p, rate, block, input, positions, &|_| Vec::new())
}

/// [`run`], with parameter changes (name, 0..1) sent as events in the block starting at a sample.
pub fn run_automated(
    p: &mut Plugin,
    rate: u32,
    block: usize,
    input: &[Vec<f32>],
    positions: &(dyn Fn(usize) -> Option<i64> + Sync),
    automation: &(dyn Fn(usize) -> Vec<(&'static str, f64)> + Sync),
) -> Vec<Vec<f32>> {
    let params = p.params.clone();
    let config = PluginAudioConfiguration {
        sample_rate: rate as f64,
        min_frames_count: 1,
        max_frames_count: block as u32,
    };
    let processor = p.instance.activate(|_, _| (), config).expect("activate");
    let channels = input.len();
    let n = input[0].len();
    let mut output = vec![vec![0.0f32; n]; channels];
    let stopped = std::thread::scope(|s| {
        s.spawn(|| {
            let mut proc = processor.start_processing().expect("start_processing");
            let mut in_ports = AudioPorts::with_capacity(channels, 1);
            let mut out_ports = AudioPorts::with_capacity(channels, 1);
            let mut in_events = EventBuffer::new();
            let mut out_events = EventBuffer::new();
            let mut inb = vec![vec![0.0f32; block]; channels];
            let mut outb = vec![vec![0.0f32; block]; channels];
            let mut at = 0;
            while at < n {
                let m = block.min(n - at);
                for c in 0..channels {
                    inb[c][..m].copy_from_slice(&input[c][at..at + m]);
                }
                in_events.clear();
                for (name, norm) in automation(at) {
                    let (id, min, max) = params[name];
                    let v = min + norm * (max - min);
                    in_events.push(&ParamValueEvent::new(0, id, Pckn::match_all(), v));
                }
                let t = positions(at)
                    .map_or(transport(false, 0, rate), |pos| transport(true, pos, rate));
                let inputs = in_ports.with_input_buffers([AudioPortBuffer {
                    latency: 0,
                    channels: AudioPortBufferType::f32_input_only(
                        inb.iter_mut().map(|b| InputChannel::variable(&mut b[..m])),
                    ),
                }]);
                let mut outputs = out_ports.with_output_buffers([AudioPortBuffer {
                    latency: 0,
                    channels: AudioPortBufferType::f32_output_only(
                        outb.iter_mut().map(|b| &mut b[..m]),
                    ),
                }]);
                proc.process(
                    &inputs,
                    &mut outputs,
                    &InputEvents::from_buffer(&in_events),
                    &mut OutputEvents::from_buffer(&mut out_events),
                    None,
                    Some(&t),
                )
                .expect("process");
                for c in 0..channels {
                    output[c][at..at + m].copy_from_slice(&outb[c][..m]);
                }
                at += m;
            }
            proc.stop_processing()
        })
        .join()
        .unwrap()
    });
    p.instance.call_on_main_thread_callback();
    p.instance.deactivate(stopped);
    output
}

pub fn stereo(mono: &[f32]) -> Vec<Vec<f32>> {
    vec![mono.to_vec(), mono.iter().map(|x| -0.5 * x).collect()]
}
