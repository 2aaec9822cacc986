//! The plugin's engine thread: the engine's run loop ([`facecast_engine::run`]) on the plugin's
//! ring ([`HostSource`]), with the plugin's parameters applied between two events by
//! [`PluginControl`]: the model (reloaded when its settings change), the preset's plan, the OSC
//! destination, the rig adapters (blinks, gaze, smoothing, a map) and the motion's shaping.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant};

use facecast_engine::rig::blinks::BlinkConfig;
use facecast_engine::rig::retarget::{map_from_spec, names_for_map};
use facecast_engine::rig::smoothing::SmoothingConfig;
use facecast_engine::rig::RigConfig;
use facecast_engine::run::{self, Controller, Runner, Shaping, StreamOptions};
use facecast_engine::sink::osc::SendCounters;
use facecast_engine::sink::{OscDestination, OscSender, SendMode};
use facecast_engine::source::host::{Control, HostLink, HostSetup, HostSource};
use facecast_engine::source::Source;
use facecast_engine::{Error, Preset, Scheduler, WindowModel, WindowPlan};
use facecast_model::synth::streaming::StreamingSynth;
use facecast_protocol::osc::{OscConfig, Profile, ProfileOptions};

use crate::log;
use crate::model::{self, ModelSettings};
use crate::params::FacecastParams;
use crate::shared::{EngineState, Shared};

/// In real time, the engine may trail the audio by this much before it skips ahead.
const MAX_BACKLOG_S: f64 = 4.0;
/// The window's real-time factor is measured over this much audio...
const RTF_AUDIO_S: f64 = 1.0;
/// ...and forgotten when no audio came for this long (stopped transport, deactivated).
const RTF_STALE: Duration = Duration::from_secs(2);

/// The running engine thread of one activation. Dropping the ring's producers (deactivate) lets
/// it finish the queued audio; [`Worker::abort`] stops it at the next event.
pub struct Worker {
    engine: Option<JoinHandle<()>>,
    abort: Arc<AtomicBool>,
}

impl Worker {
    /// Starts the ingest and engine threads on the consumer ends of the plugin's ring.
    pub fn start(
        setup: HostSetup,
        audio: rtrb::Consumer<f32>,
        controls: rtrb::Consumer<Control>,
        params: Arc<FacecastParams>,
        shared: Arc<Shared>,
    ) -> std::io::Result<Self> {
        shared
            .sample_rate
            .store(setup.sample_rate, Ordering::Relaxed);
        let source = HostSource::start(setup, audio, controls, shared.clone())?;
        let abort = source.abort_handle();
        let engine = {
            let abort = abort.clone();
            std::thread::Builder::new()
                .name("facecast-engine".into())
                .spawn(move || engine(source, params, shared, &abort))?
        };
        Ok(Self {
            engine: Some(engine),
            abort,
        })
    }

    /// Whether the engine thread has ended.
    pub fn is_finished(&self) -> bool {
        self.engine.as_ref().is_none_or(|h| h.is_finished())
    }

    /// Stops the threads at the next event, without the frames still owed.
    pub fn abort(&self) {
        self.abort.store(true, Ordering::Release);
    }

    /// Waits for the threads (after the producers are gone or [`Self::abort`]).
    pub fn join(mut self) {
        if let Some(h) = self.engine.take() {
            let _ = h.join();
        }
    }
}

impl HostLink for Shared {
    fn latency_samples(&self) -> u32 {
        self.latency.load(Ordering::Acquire)
    }

    fn ingest_paused(&self) -> bool {
        self.pause_ingest.load(Ordering::Acquire)
    }

    fn warn(&self, message: &str) {
        log::warn(message);
    }

    fn skipped(&self, samples: u64) {
        self.skipped_samples.fetch_add(samples, Ordering::Relaxed);
    }
}

fn engine(
    mut source: HostSource,
    params: Arc<FacecastParams>,
    shared: Arc<Shared>,
    abort: &AtomicBool,
) {
    shared.set_state(EngineState::Loading);
    let opts = StreamOptions {
        max_backlog_s: MAX_BACKLOG_S,
        // An offline render must lose no frame; the engine thread may wait for the sender.
        wait_for_sender: true,
        ..StreamOptions::default()
    };
    let mut runner = Runner::<StreamingSynth>::new(None, opts);
    let mut control = PluginControl::new(params, shared.clone());
    if let Err(e) = run::run(&mut runner, &mut source, abort, &mut control) {
        log::error(&format!("facecast: engine: {e}"));
    }
    control.count(&runner, &source);
    shared.set_real_time_factor(None);
    // Everything queued was handled (or we were told to stop): send what is still waiting.
    let (_, parts) = runner.finish(&source);
    if let Some(e) = parts.error {
        log::error(&format!("facecast: {e}"));
    }
    if let Some(o) = parts.osc {
        let counters = o.counters();
        let finished = o.finish();
        control.count_failed(&counters);
        match finished {
            Ok(r) if r.frames_dropped > 0 || r.send_errors > 0 => log::warn(&format!(
                "facecast: OSC: {} frames dropped, {} send errors{}",
                r.frames_dropped,
                r.send_errors,
                r.last_send_error
                    .map(|e| format!(" (last: {e})"))
                    .unwrap_or_default()
            )),
            Ok(_) => {}
            Err(e) => log::error(&format!("facecast: OSC: {e}")),
        }
    }
    shared.set_state(EngineState::Idle);
}

/// OSC destination as the parameters describe it.
#[derive(Debug, Clone, PartialEq)]
struct OscSettings {
    host: String,
    port: u16,
    /// The OSC profile, or `None` for Live Link Face.
    profile: Option<Profile>,
    character: String,
    /// The map spec: the `arkit-vrm0` map selects VRM0 names (or is refused).
    map: String,
}

/// Rig adapters as the parameters describe them.
#[derive(Debug, Clone, PartialEq)]
struct RigSettings {
    blinks: bool,
    gaze: bool,
    smoothing: bool,
    map: String,
    seed: u64,
}

impl RigSettings {
    fn config(&self) -> Result<RigConfig, Error> {
        let mut cfg = RigConfig::default();
        if !self.map.trim().is_empty() {
            cfg.map = Some(map_from_spec(self.map.trim())?);
        }
        let rate = BlinkConfig::default().rate_per_min;
        cfg.set_eyes(self.blinks.then_some(rate), self.gaze, self.seed);
        let mut sm = SmoothingConfig::default();
        if self.smoothing {
            sm.add_smooth("one-euro")?;
        }
        cfg.smoothing = sm;
        Ok(cfg)
    }
}

/// The plugin's parameters, applied to the run loop between two events.
struct PluginControl {
    params: Arc<FacecastParams>,
    shared: Arc<Shared>,
    model_settings: Option<ModelSettings>,
    plan_preset: Option<Preset>,
    osc_settings: Option<OscSettings>,
    rig_settings: Option<RigSettings>,
    model_error: String,
    osc_error: String,
    rig_error: String,
    adaptations_seen: usize,
    frames_seen: u64,
    /// The running sender's counters, and its failed frames already added to the shared figure.
    send_counters: Option<Arc<SendCounters>>,
    failed_seen: u64,
    rtf: RtfMeter,
}

/// Measures the engine's real-time factor: the model's compute time over the audio it was given.
struct RtfMeter {
    /// Compute time and audio seconds where the measurement under way began.
    compute_from: Duration,
    audio_from: f64,
    /// When audio last came.
    audio_at: Instant,
}

impl PluginControl {
    fn new(params: Arc<FacecastParams>, shared: Arc<Shared>) -> Self {
        Self {
            params,
            shared,
            model_settings: None,
            plan_preset: None,
            osc_settings: None,
            rig_settings: None,
            model_error: String::new(),
            osc_error: String::new(),
            rig_error: String::new(),
            adaptations_seen: 0,
            frames_seen: 0,
            send_counters: None,
            failed_seen: 0,
            rtf: RtfMeter {
                compute_from: Duration::ZERO,
                audio_from: 0.0,
                audio_at: Instant::now(),
            },
        }
    }

    fn publish_error(&self) {
        let e: Vec<&str> = [&self.model_error, &self.osc_error, &self.rig_error]
            .into_iter()
            .filter(|e| !e.is_empty())
            .map(String::as_str)
            .collect();
        self.params.set_error(&e.join("; "));
    }

    /// Frames sent, frames that failed, adaptations and the real-time factor since the last look,
    /// for the counters, the window and the host's log.
    fn count(&mut self, runner: &Runner<StreamingSynth>, source: &HostSource) {
        let frames = runner.frames();
        self.shared
            .frames_sent
            .fetch_add(frames - self.frames_seen, Ordering::Relaxed);
        self.frames_seen = frames;
        if let Some(c) = self.send_counters.clone() {
            self.count_failed(&c);
        }
        let adaptations = &runner.adaptations()[self.adaptations_seen..];
        for a in adaptations {
            log::warn(&format!("facecast: the engine fell behind: {}", a.action));
        }
        self.shared
            .adaptations
            .fetch_add(adaptations.len() as u64, Ordering::Relaxed);
        self.adaptations_seen = runner.adaptations().len();
        self.measure_rtf(runner, source);
    }

    /// Adds the frames `counters` failed since the last look to the shared figure.
    fn count_failed(&mut self, counters: &SendCounters) {
        let failed = counters.frames_failed.load(Ordering::Relaxed);
        self.shared
            .frames_failed
            .fetch_add(failed.saturating_sub(self.failed_seen), Ordering::Relaxed);
        self.failed_seen = failed;
    }

    /// The real-time factor over the last [`RTF_AUDIO_S`] of audio, for the window.
    fn measure_rtf(&mut self, runner: &Runner<StreamingSynth>, source: &HostSource) {
        let m = &mut self.rtf;
        let compute = runner.compute_time();
        let audio_s = source.stats().audio_s;
        let audio = audio_s - m.audio_from;
        if audio > 0.0 {
            m.audio_at = Instant::now();
        }
        let restart = if audio >= RTF_AUDIO_S {
            let busy = compute.saturating_sub(m.compute_from);
            self.shared
                .set_real_time_factor(Some((busy.as_secs_f64() / audio) as f32));
            true
        } else if m.audio_at.elapsed() > RTF_STALE {
            self.shared.set_real_time_factor(None);
            true
        } else {
            false
        };
        if restart {
            m.compute_from = compute;
            m.audio_from = audio_s;
        }
    }

    /// Reloads the model when its settings changed.
    fn model(&mut self, runner: &mut Runner<StreamingSynth>, preset: Preset) {
        let p = &self.params;
        let wanted = ModelSettings {
            bf16: p.bf16.value(),
            style: usize::try_from(p.style.value()).ok(),
            ..ModelSettings::new(
                p.text().model_path,
                preset,
                p.steps.value(),
                p.guidance.value(),
                p.seed.value(),
            )
        };
        if self.model_settings.as_ref() == Some(&wanted) {
            return;
        }
        self.shared.set_state(EngineState::Loading);
        let _ = runner.set_scheduler(None);
        self.plan_preset = None;
        match model::load(&wanted) {
            Ok(m) => {
                let plan = WindowPlan::from_preset(preset, m.frame_multiple());
                match plan.and_then(|plan| Scheduler::new(m, plan)) {
                    Ok(s) => {
                        log::info(&format!("facecast: model loaded ({} steps)", wanted.steps));
                        self.model_error.clear();
                        let hop = s.plan().hop;
                        // The reported latency follows the preset's hop: never lengthen it.
                        runner.set_max_hop(hop);
                        if let Err(e) = runner.set_scheduler(Some(s)) {
                            self.rig_error = format!("rig: {e}");
                            self.rig_settings = None;
                        }
                        self.plan_preset = Some(preset);
                    }
                    Err(e) => self.model_error = e.to_string(),
                }
            }
            Err(e) => {
                log::error(&format!("facecast: {e}"));
                self.model_error = e;
            }
        }
        self.model_settings = Some(wanted);
        self.publish_error();
    }

    /// A new preset is a new geometry, and a new stream.
    fn plan(&mut self, runner: &mut Runner<StreamingSynth>, preset: Preset) {
        if self.plan_preset == Some(preset) {
            return;
        }
        let Some(s) = runner.scheduler_mut() else {
            return;
        };
        let m = s.model_mut().frame_multiple();
        match WindowPlan::from_preset(preset, m).and_then(|plan| s.set_plan(plan)) {
            Ok(()) => {
                let hop = s.plan().hop;
                runner.interrupt();
                runner.set_max_hop(hop);
                self.plan_preset = Some(preset);
            }
            Err(e) => {
                self.model_error = format!("preset {}: {e}", preset.name());
                let _ = runner.set_scheduler(None);
                self.publish_error();
            }
        }
    }

    fn osc(&mut self, runner: &mut Runner<StreamingSynth>) {
        let p = &self.params;
        let text = p.text();
        let osc = OscSettings {
            host: text.osc_host,
            port: p.osc_port.value().clamp(1, 65535) as u16,
            profile: p.profile.value().profile(),
            character: text.character,
            map: text.map,
        };
        if self.osc_settings.as_ref() == Some(&osc) {
            return;
        }
        // The old sender sends what it has queued before the new one starts.
        drop(runner.set_osc(None));
        if let Some(c) = self.send_counters.take() {
            self.count_failed(&c);
        }
        let target = format!("{}:{}", osc.host.trim(), osc.port);
        let map = Some(osc.map.trim()).filter(|m| !m.is_empty());
        let dest = match osc.profile {
            Some(p) => names_for_map(p.name(), p == Profile::Vmc, None, map).and_then(|names| {
                let mut cfg = OscConfig::new(p).with_character(&osc.character);
                if let (ProfileOptions::Vmc(v), Some(t)) = (&mut cfg.profile, names) {
                    v.names = t.shape_names();
                }
                OscDestination::new(&target, cfg)
            }),
            None => names_for_map("livelink", false, None, map)
                .and_then(|_| OscDestination::live_link(&target, &osc.character)),
        };
        match dest.and_then(|d| OscSender::start(vec![d], SendMode::Paced)) {
            Ok(s) => {
                // The window reads the sender's failures (an unreachable receiver) from these.
                self.send_counters = Some(s.counters());
                self.failed_seen = 0;
                runner.set_osc(Some(s));
                self.osc_error.clear();
            }
            Err(e) => {
                log::error(&format!("facecast: {e}"));
                self.osc_error = e.to_string();
            }
        }
        self.osc_settings = Some(osc);
        self.publish_error();
    }

    fn rig(&mut self, runner: &mut Runner<StreamingSynth>) {
        let p = &self.params;
        let rig = RigSettings {
            blinks: p.blinks.value(),
            gaze: p.gaze.value(),
            smoothing: p.smoothing.value(),
            map: p.text().map,
            seed: p.seed.value().max(0) as u64,
        };
        if self.rig_settings.as_ref() == Some(&rig) {
            return;
        }
        match rig.config().and_then(|cfg| runner.set_rig(cfg)) {
            Ok(()) => self.rig_error.clear(),
            Err(e) => {
                log::error(&format!("facecast: rig: {e}"));
                self.rig_error = format!("rig: {e}");
                let _ = runner.set_rig(RigConfig::default());
            }
        }
        self.rig_settings = Some(rig);
        self.publish_error();
    }
}

impl Controller<StreamingSynth, HostSource> for PluginControl {
    fn refresh(&mut self, runner: &mut Runner<StreamingSynth>, source: &mut HostSource) {
        self.count(runner, source);
        // Once deactivated, only the queued audio is left to finish, with the settings it was
        // played with (an offline render can end before the model is even loaded).
        if !(source.is_disconnected() && self.model_settings.is_some()) {
            let preset = self.params.preset.value().preset();
            self.model(runner, preset);
            self.plan(runner, preset);
            self.shared.set_state(if runner.scheduler().is_some() {
                EngineState::Running
            } else {
                EngineState::Failed
            });
            self.osc(runner);
            self.rig(runner);
        }
        let p = &self.params;
        runner.set_shaping(Shaping {
            gain: p.expressiveness.value(),
            head: p.head_motion.value(),
            head_gain: p.head_amount.value(),
        });
        runner.set_active(p.enable.value() && (source.playing() || !p.only_while_playing.value()));
    }

    fn failed(&mut self, _runner: &mut Runner<StreamingSynth>, error: Error) -> Result<(), Error> {
        // Audio still passes through; the user sees the error, and the next segment tries again.
        log::error(&format!("facecast: engine: {error}"));
        self.model_error = error.to_string();
        self.publish_error();
        Ok(())
    }

    fn stop_sends_owed_frames(&self) -> bool {
        false
    }
}
