//! The facecast CLAP/VST3 plugin: a thin shell around the engine's run loop.
//!
//! `process` passes the audio through, delayed by the latency it reports (the engine's motion
//! latency for the preset), and hands a mono downmix to a lock-free ring. Worker threads
//! (`worker.rs`) resample it, run the engine and send the animation over OSC. `process` never
//! allocates, locks, logs or waits: when the ring is full it drops samples and counts them.

mod delay;
pub mod editor;
mod log;
pub mod model;
pub mod params;
pub mod shared;
mod transport;
mod worker;

use std::sync::atomic::Ordering;
use std::sync::Arc;

use facecast_engine::Preset;
use facecast_protocol::clock::FPS;
use nice_plug::prelude::*;

use delay::DelayLine;
use facecast_engine::source::host::{wall_ns, Control, HostRing, HostSetup};
pub use params::{FacecastParams, PresetChoice, ProfileChoice, TextSettings};
pub use shared::{EngineState, Shared};
use transport::{Edge, TransportTracker};
use worker::Worker;

/// Highest sample rate the delay line is sized for.
pub const MAX_SAMPLE_RATE: f32 = 192_000.0;
/// Seconds of host audio the ring holds. The ingest thread drains it within a millisecond or so;
/// this is headroom for a descheduled thread.
pub const RING_SECONDS: f32 = 4.0;
/// The same in an offline render, where the host calls `process` back to back, hundreds of times
/// faster than real time: a busy machine that leaves the ingest thread waiting for a few
/// milliseconds must not cost samples.
pub const OFFLINE_RING_SECONDS: f32 = 30.0;
/// How long unloading the plugin waits for the engine to animate the audio it was already given:
/// after an offline render (a headless export that unloads the plugin as soon as the host is
/// done) that can be many seconds of queued audio. Past this the engine is stopped and the
/// frames still owed are lost, with a log line that says so.
pub const UNLOAD_WAIT: std::time::Duration = std::time::Duration::from_secs(300);
/// In real time, anchor the time tags to the wall clock this often (seconds of audio).
const ANCHOR_EVERY_S: f32 = 0.25;
/// Control slots kept free for the messages that matter (restart, end, gap) over anchors.
const CONTROL_RESERVE: usize = 16;

/// The latency facecast reports for a preset, in samples at `sample_rate`: the motion latency,
/// i.e. how long after a frame's first sample its animation can be sent at worst — the first frame
/// of a hop waits for the whole hop (H frames) and the lookahead (L frames).
pub fn latency_samples(preset: Preset, sample_rate: f32) -> u32 {
    let (_, hop, lookahead) = preset.frames();
    ((hop + lookahead) as f64 * sample_rate as f64 / FPS as f64).round() as u32
}

/// Audio-thread state, built in `activate` (all allocation happens there).
struct Realtime {
    ring: HostRing,
    delay: DelayLine,
    transport: TransportTracker,
    sample_rate: f32,
    offline: bool,
    preset: Preset,
    next_anchor: u64,
    /// Send a restart before the next block (after activate and reset).
    restart: bool,
}

impl Realtime {
    /// Queues a control for the engine (counted as lost when its ring is full).
    fn control(&mut self, c: Control, shared: &Shared) {
        if !self.ring.control(c) {
            shared.lost_controls.fetch_add(1, Ordering::Relaxed);
        }
    }

    /// Hands the block's mono downmix to the ring (or counts it as dropped).
    fn hand_over(&mut self, channels: &[&mut [f32]], shared: &Shared) {
        let lost = self.ring.hand_over(channels);
        if lost > 0 {
            shared.dropped_samples.fetch_add(lost, Ordering::Relaxed);
        }
    }
}

pub struct Facecast {
    params: Arc<FacecastParams>,
    shared: Arc<Shared>,
    rt: Option<Realtime>,
    worker: Option<Worker>,
    /// Workers of earlier activations still sending their last frames.
    retired: Vec<Worker>,
}

impl Default for Facecast {
    fn default() -> Self {
        Self::with_params(FacecastParams::default())
    }
}

impl Facecast {
    pub fn with_params(params: FacecastParams) -> Self {
        Self {
            params: Arc::new(params),
            shared: Arc::new(Shared::default()),
            rt: None,
            worker: None,
            retired: Vec::new(),
        }
    }

    pub fn shared(&self) -> &Arc<Shared> {
        &self.shared
    }

    pub fn facecast_params(&self) -> &Arc<FacecastParams> {
        &self.params
    }

    /// Stops the workers of the current activation after the audio already handed over.
    fn retire_worker(&mut self) {
        if let Some(rt) = self.rt.as_mut() {
            // Samples dropped at the very end still count: the worker sends their frames (made
            // from silence), so the animation covers all the audio the host played.
            if !rt.ring.announce_gap() {
                self.shared.lost_controls.fetch_add(1, Ordering::Relaxed);
            }
        }
        // Dropping the producers tells the worker the stream ended.
        self.rt = None;
        if let Some(w) = self.worker.take() {
            self.retired.push(w);
        }
        let (done, running): (Vec<_>, Vec<_>) =
            self.retired.drain(..).partition(|w| w.is_finished());
        done.into_iter().for_each(Worker::join);
        self.retired = running;
    }
}

impl Drop for Facecast {
    fn drop(&mut self) {
        // Dropping the producers ends every stream: the workers animate the audio they hold and
        // send its frames (a bounce's last seconds may still be queued when the host unloads).
        self.rt = None;
        let workers: Vec<Worker> = self
            .worker
            .take()
            .into_iter()
            .chain(self.retired.drain(..))
            .collect();
        let start = std::time::Instant::now();
        if workers.iter().any(|w| !w.is_finished()) {
            log::info("facecast: unloading: sending the frames for the audio already played");
        }
        while workers.iter().any(|w| !w.is_finished()) && start.elapsed() < UNLOAD_WAIT {
            std::thread::sleep(std::time::Duration::from_millis(5));
        }
        // The library may be unloaded right after: no thread may outlive the instance.
        for w in workers {
            if !w.is_finished() {
                log::warn(&format!(
                    "facecast: unloading: the engine had not finished after {} s; the frames for \
                     the rest of the audio were not sent",
                    UNLOAD_WAIT.as_secs()
                ));
                w.abort();
            }
            w.join();
        }
    }
}

impl Plugin for Facecast {
    const NAME: &'static str = "facecast";
    const VENDOR: &'static str = "facecast";
    const URL: &'static str = "https://github.com/facecast/facecast";
    const EMAIL: &'static str = "facecast@users.noreply.github.com";
    const VERSION: &'static str = env!("CARGO_PKG_VERSION");

    const AUDIO_IO_LAYOUTS: &'static [AudioIOLayout] = &[
        AudioIOLayout {
            main_input_channels: NonZeroU32::new(2),
            main_output_channels: NonZeroU32::new(2),
            ..AudioIOLayout::const_default()
        },
        AudioIOLayout {
            main_input_channels: NonZeroU32::new(1),
            main_output_channels: NonZeroU32::new(1),
            ..AudioIOLayout::const_default()
        },
    ];

    type Editor = editor::FacecastEditor;
    type SysExMessage = ();
    type BackgroundTask = ();

    fn params(&self) -> Arc<dyn Params> {
        self.params.clone()
    }

    fn editor(&mut self, _: AsyncExecutor<Self>) -> Option<Self::Editor> {
        Some(editor::FacecastEditor::new(
            self.params.clone(),
            self.shared.clone(),
        ))
    }

    fn activate(
        &mut self,
        layout: &AudioIOLayout,
        config: &BufferConfig,
        context: &mut impl ActivateContext<Self>,
    ) -> bool {
        self.retire_worker();
        let sr = config.sample_rate;
        if !(sr.is_finite() && sr >= 1.0) {
            log::error(&format!("facecast: cannot run at a sample rate of {sr}"));
            return false;
        }
        let channels = layout.main_output_channels.map_or(0, |c| c.get() as usize);
        let preset = self.params.preset.value().preset();
        let latency = latency_samples(preset, sr);
        let max_latency = latency_samples(Preset::Quality, MAX_SAMPLE_RATE.max(sr)) as usize;
        let mut delay = DelayLine::new(channels, max_latency, config.max_buffer_size as usize);
        delay.set_delay(latency as usize);
        self.shared.latency.store(latency, Ordering::Release);
        context.set_latency_samples(latency);

        let offline = config.process_mode == ProcessMode::Offline;
        let seconds = if offline {
            OFFLINE_RING_SECONDS
        } else {
            RING_SECONDS
        };
        let (ring, audio_rx, controls_rx) = HostRing::new((sr * seconds) as usize, 1024);
        // The model's thread count, fixed for the process without touching the host's
        // environment (where the CLI sets RAYON_NUM_THREADS): counted once here, never per op.
        facecast_model::kernels::set_thread_count(facecast_model::kernels::default_thread_count());
        let setup = HostSetup {
            sample_rate: sr.round() as u32,
            offline,
        };
        match Worker::start(
            setup,
            audio_rx,
            controls_rx,
            self.params.clone(),
            self.shared.clone(),
        ) {
            Ok(w) => self.worker = Some(w),
            Err(e) => {
                // Still a working pass-through: the error is there for the user to see.
                log::error(&format!("facecast: cannot start the engine thread: {e}"));
                self.params
                    .set_error(&format!("cannot start the engine thread: {e}"));
            }
        }
        self.rt = Some(Realtime {
            ring,
            delay,
            transport: TransportTracker::default(),
            sample_rate: sr,
            offline,
            preset,
            next_anchor: 0,
            restart: true,
        });
        true
    }

    fn reset(&mut self) {
        if let Some(rt) = self.rt.as_mut() {
            rt.delay.clear();
            rt.transport.reset();
            rt.restart = true;
        }
    }

    fn deactivate(&mut self) {
        self.retire_worker();
    }

    fn process(
        &mut self,
        buffer: &mut Buffer,
        _aux: &mut AuxiliaryBuffers,
        context: &mut impl ProcessContext<Self>,
    ) -> ProcessStatus {
        let Some(rt) = self.rt.as_mut() else {
            return ProcessStatus::Normal;
        };
        let shared = &*self.shared;
        let n = buffer.samples();

        let preset = self.params.preset.value().preset();
        if preset != rt.preset {
            rt.preset = preset;
            if context.plugin_api() == PluginApi::Clap {
                // CLAP lets the latency change only in `activate`: ask for a restart and keep
                // delaying (and reporting) the old latency until then.
                context.request_restart();
            } else {
                // VST3 hosts re-read the latency when told it changed.
                let latency = latency_samples(preset, rt.sample_rate);
                rt.delay.set_delay(latency as usize);
                shared.latency.store(latency, Ordering::Release);
                context.set_latency_samples(latency);
            }
        }

        let t = context.transport();
        let (playing, host_pos) = (t.playing, t.pos_samples());
        let edge = rt.transport.update(playing, host_pos, n);
        let restart = if rt.restart {
            Some((playing, if playing { host_pos } else { None }))
        } else {
            match edge {
                Edge::Started(p) => Some((true, p)),
                Edge::Jumped(p) => Some((true, Some(p))),
                Edge::Stopped => {
                    let at = rt.ring.pos();
                    rt.control(Control::End { at }, shared);
                    // The stream goes on (stopped transport, e.g. input monitoring) unless the
                    // user asked for frames only while playing.
                    Some((false, None))
                }
                Edge::None => None,
            }
        };
        if let Some((playing, host_pos)) = restart {
            rt.restart = false;
            let c = Control::Restart {
                at: rt.ring.pos(),
                playing,
                host_pos,
                wall_ns: wall_ns(),
            };
            rt.control(c, shared);
            rt.next_anchor = rt.ring.pos() + (rt.sample_rate * ANCHOR_EVERY_S) as u64;
        } else if !rt.offline && rt.ring.pos() >= rt.next_anchor {
            // No anchors while samples are being dropped: the stall is the worker's, not time's.
            if rt.ring.pending_gap() == 0 && rt.ring.control_slots() > CONTROL_RESERVE {
                let c = Control::Anchor {
                    at: rt.ring.pos(),
                    wall_ns: wall_ns(),
                };
                rt.control(c, shared);
            }
            rt.next_anchor = rt.ring.pos() + (rt.sample_rate * ANCHOR_EVERY_S) as u64;
        }

        let channels = buffer.as_slice();
        rt.hand_over(channels, shared);
        rt.delay.process(channels);
        ProcessStatus::Normal
    }
}

impl ClapPlugin for Facecast {
    const CLAP_ID: &'static str = "org.facecast.facecast";
    const CLAP_DESCRIPTION: Option<&'static str> =
        Some("Speech to 3D face animation, streamed over OSC; audio passes through");
    const CLAP_MANUAL_URL: Option<&'static str> = None;
    const CLAP_SUPPORT_URL: Option<&'static str> = None;
    const CLAP_FEATURES: &'static [ClapFeature] = &[
        ClapFeature::AudioEffect,
        ClapFeature::Analyzer,
        ClapFeature::Utility,
        ClapFeature::Stereo,
        ClapFeature::Mono,
    ];
}

impl Vst3Plugin for Facecast {
    const VST3_CLASS_ID: [u8; 16] = *b"facecastPlugin01";
    const VST3_SUBCATEGORIES: &'static [Vst3SubCategory] = &[
        Vst3SubCategory::Fx,
        Vst3SubCategory::Analyzer,
        Vst3SubCategory::Tools,
    ];
}

nice_export_clap!(Facecast);
nice_export_vst3!(Facecast);
