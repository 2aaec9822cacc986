//! Drives the plugin's `process` directly, as a host's wrapper would (for the real-time tests and
//! the `process` benchmark): hand-made activate/process contexts and a transport.
#![allow(dead_code)]

use std::cell::Cell;

use facecast_plugin::{Facecast, FacecastParams};
use nice_plug::context::process::SendEventError;
use nice_plug::prelude::*;

pub struct Activate {
    pub latency: Cell<Option<u32>>,
}

impl ActivateContext<Facecast> for Activate {
    fn plugin_api(&self) -> PluginApi {
        PluginApi::Clap
    }
    fn execute(&self, _task: ()) {}
    fn set_latency_samples(&self, samples: u32) {
        self.latency.set(Some(samples));
    }
    fn set_current_voice_capacity(&self, _capacity: u32) {}
}

pub struct Process {
    pub api: PluginApi,
    pub transport: Transport,
    pub latency: Cell<Option<u32>>,
    pub restarts: Cell<u32>,
}

impl Process {
    pub fn new(api: PluginApi, transport: Transport) -> Self {
        Self {
            api,
            transport,
            latency: Cell::new(None),
            restarts: Cell::new(0),
        }
    }
}

impl ProcessContext<Facecast> for Process {
    fn plugin_api(&self) -> PluginApi {
        self.api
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
    fn set_latency_samples(&self, samples: u32) {
        self.latency.set(Some(samples));
    }
    fn request_restart(&self) {
        self.restarts.set(self.restarts.get() + 1);
    }
    fn set_current_voice_capacity(&self, _capacity: u32) {}
}

/// Sets a parameter to a plain value, as the host's wrapper does between blocks.
pub fn set_param(params: &FacecastParams, id: &str, plain: f32) {
    let map = params.param_map();
    let (_, ptr, _) = map
        .iter()
        .find(|(i, _, _)| i == id)
        .unwrap_or_else(|| panic!("no parameter {id}"));
    unsafe {
        let norm = ptr.preview_normalized(plain);
        ptr._internal_set_normalized_value(norm);
    }
}

/// Activates `plugin` for `channels` channels; returns the latency it reported.
pub fn activate(
    plugin: &mut Facecast,
    channels: u32,
    rate: f32,
    max_block: u32,
    mode: ProcessMode,
) -> u32 {
    let layout = Facecast::AUDIO_IO_LAYOUTS
        .iter()
        .find(|l| l.main_output_channels.map(|c| c.get()) == Some(channels))
        .expect("layout");
    let config = BufferConfig {
        sample_rate: rate,
        min_buffer_size: None,
        max_buffer_size: max_block,
        process_mode: mode,
    };
    let mut ctx = Activate {
        latency: Cell::new(None),
    };
    assert!(plugin.activate(layout, &config, &mut ctx));
    plugin.reset();
    ctx.latency.get().expect("activate reports the latency")
}

/// Calls `process` on one block of `channels` (in place).
pub fn process_block(
    plugin: &mut Facecast,
    ctx: &mut Process,
    channels: &mut [Vec<f32>],
    range: std::ops::Range<usize>,
    check: &mut dyn FnMut(&mut dyn FnMut()),
) {
    let mut buffer = Buffer::default();
    let n = range.len();
    unsafe {
        buffer.set_slices(n, |s| {
            s.clear();
            for c in channels.iter_mut() {
                s.push(&mut c[range.clone()]);
            }
        });
    }
    let mut aux = AuxiliaryBuffers {
        inputs: &mut [],
        outputs: &mut [],
    };
    check(&mut || {
        plugin.process(&mut buffer, &mut aux, ctx);
    });
}
