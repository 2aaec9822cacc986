//! The plugin's two worker threads.
//!
//! - ingest: drains the audio ring as fast as `process` fills it (repairs bad samples, resamples to
//!   16 kHz) and queues the result. It does nothing slow, so even an offline render far faster than
//!   real time does not overflow the ring.
//! - engine: loads the model, runs the runtime's chunk scheduler on the queued audio, and hands
//!   every committed frame, in order, to the runtime's OSC sender, with a time tag on the host's
//!   timeline. In an offline render the queue simply grows while the model catches up.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, SystemTime, UNIX_EPOCH};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender};
use facecast_protocol::osc::OscConfig;
use facecast_protocol::GroupKind;
use facecast_runtime::audio::{sanitize, StreamResampler};
use facecast_runtime::engine::plan::{FPS, SAMPLE_RATE};
use facecast_runtime::engine::{Committed, Scheduler, WindowModel, WindowPlan};
use facecast_runtime::sink::{OscDestination, OscSender};
use facecast_runtime::synth::streaming::StreamingSynth;
use nice_plug::prelude::*;

use crate::model::{self, ModelSettings};
use crate::params::FacecastParams;
use crate::shared::{Control, EngineState, Shared};

/// In real time, the engine may trail the audio by this much before it skips ahead.
const MAX_BACKLOG_S: f64 = 4.0;

/// What ingest hands to the engine, in stream order.
enum Item {
    Audio(Vec<f32>),
    Restart {
        at: u64,
        playing: bool,
        host_pos: Option<i64>,
        wall_ns: u64,
    },
    End,
    Anchor {
        at: u64,
        wall_ns: u64,
    },
}

/// Fixed facts of one activation.
#[derive(Debug, Clone, Copy)]
pub struct Setup {
    pub sample_rate: u32,
    /// Offline render: never skip audio to catch up, never rely on the wall clock.
    pub offline: bool,
}

/// The running threads of one activation. Dropping the producers (deactivate) lets them finish
/// the queued audio; [`Worker::abort`] stops them at the next window.
pub struct Worker {
    ingest: Option<JoinHandle<()>>,
    engine: Option<JoinHandle<()>>,
    abort: Arc<AtomicBool>,
}

impl Worker {
    pub fn start(
        setup: Setup,
        audio: rtrb::Consumer<f32>,
        controls: rtrb::Consumer<Control>,
        params: Arc<FacecastParams>,
        shared: Arc<Shared>,
    ) -> std::io::Result<Self> {
        let abort = Arc::new(AtomicBool::new(false));
        let (tx, rx) = crossbeam_channel::unbounded();
        let ingest = {
            let (abort, shared) = (abort.clone(), shared.clone());
            std::thread::Builder::new()
                .name("facecast-ingest".into())
                .spawn(move || ingest(setup, audio, controls, tx, &shared, &abort))?
        };
        let engine = {
            let abort = abort.clone();
            std::thread::Builder::new()
                .name("facecast-engine".into())
                .spawn(move || Engine::new(setup, params, shared).run(rx, &abort))?
        };
        Ok(Self {
            ingest: Some(ingest),
            engine: Some(engine),
            abort,
        })
    }

    pub fn is_finished(&self) -> bool {
        self.ingest.as_ref().is_none_or(|h| h.is_finished())
            && self.engine.as_ref().is_none_or(|h| h.is_finished())
    }

    pub fn abort(&self) {
        self.abort.store(true, Ordering::Release);
    }

    /// Waits for both threads (after the producers are gone or [`Self::abort`]).
    pub fn join(mut self) {
        for h in [self.ingest.take(), self.engine.take()]
            .into_iter()
            .flatten()
        {
            let _ = h.join();
        }
    }
}

fn ingest(
    setup: Setup,
    mut audio: rtrb::Consumer<f32>,
    mut controls: rtrb::Consumer<Control>,
    tx: Sender<Item>,
    shared: &Shared,
    abort: &AtomicBool,
) {
    let mut resampler = match StreamResampler::new(setup.sample_rate, SAMPLE_RATE) {
        Ok(r) => Some(r),
        Err(e) => {
            nice_error!("facecast: {e}");
            None
        }
    };
    let mut raw = vec![0.0f32; 8192];
    let mut out = Vec::new();
    let mut pos = 0u64;
    let push = |x: &[f32], r: &mut Option<StreamResampler>, out: &mut Vec<f32>| {
        if let Some(r) = r.as_mut() {
            if let Err(e) = r.push(x, out) {
                nice_error!("facecast: resampling: {e}");
            }
        }
    };
    while !abort.load(Ordering::Acquire) {
        if shared.pause_ingest.load(Ordering::Acquire) {
            std::thread::sleep(Duration::from_millis(1));
            continue;
        }
        // Samples first, then the next control: a control not yet visible was pushed after
        // every sample counted here, so none of them lies past it.
        let avail = audio.slots();
        let next = controls.peek().ok().copied();
        let limit = match next {
            Some(c) => avail.min(c.at().saturating_sub(pos) as usize),
            None => avail,
        };
        if limit > 0 {
            let n = limit.min(raw.len());
            let Ok(chunk) = audio.read_chunk(n) else {
                break;
            };
            let (a, b) = chunk.as_slices();
            raw[..a.len()].copy_from_slice(a);
            raw[a.len()..n].copy_from_slice(b);
            chunk.commit_all();
            sanitize(&mut raw[..n]);
            push(&raw[..n], &mut resampler, &mut out);
            pos += n as u64;
            if !out.is_empty() && tx.send(Item::Audio(std::mem::take(&mut out))).is_err() {
                return;
            }
            continue;
        }
        if let Some(c) = next.filter(|c| c.at() <= pos) {
            let _ = controls.pop();
            let item = match c {
                Control::Restart {
                    playing,
                    host_pos,
                    wall_ns,
                    ..
                } => {
                    if let Some(r) = resampler.as_mut() {
                        r.reset();
                    }
                    Some(Item::Restart {
                        at: pos,
                        playing,
                        host_pos,
                        wall_ns,
                    })
                }
                Control::End { .. } => {
                    if let Some(r) = resampler.as_mut() {
                        if let Err(e) = r.flush(&mut out) {
                            nice_error!("facecast: resampling: {e}");
                        }
                        r.reset();
                    }
                    let _ = tx.send(Item::Audio(std::mem::take(&mut out)));
                    Some(Item::End)
                }
                Control::Anchor { wall_ns, .. } => Some(Item::Anchor { at: pos, wall_ns }),
                Control::Gap { samples, .. } => {
                    nice_warn!(
                        "facecast: cannot keep up{}: {samples} samples did not fit the ring and \
                         are animated as silence",
                        if setup.offline {
                            " with the offline render"
                        } else {
                            ""
                        }
                    );
                    // Silence of the same length keeps every later frame on the host's clock.
                    let zeros = [0.0f32; 1024];
                    let mut left = samples;
                    while left > 0 {
                        let m = left.min(zeros.len() as u64) as usize;
                        push(&zeros[..m], &mut resampler, &mut out);
                        left -= m as u64;
                    }
                    pos += samples;
                    Some(Item::Audio(std::mem::take(&mut out)))
                }
            };
            if let Some(item) = item {
                if tx.send(item).is_err() {
                    return;
                }
            }
            continue;
        }
        if audio.is_abandoned() && audio.is_empty() && controls.is_empty() {
            // Deactivated: the last frames still go out.
            if let Some(r) = resampler.as_mut() {
                let _ = r.flush(&mut out);
            }
            let _ = tx.send(Item::Audio(out));
            let _ = tx.send(Item::End);
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

/// Where the current animation stream sits on the host's timeline.
#[derive(Debug, Clone, Copy)]
struct Segment {
    /// Host-rate stream position of the segment's first sample.
    start: u64,
    /// Host timeline seconds of that sample (0 when the transport is stopped or unknown).
    time0: f64,
    /// Frame index the segment starts at (its time on the 30 fps grid).
    index0: u64,
}

/// OSC destination as the parameters describe it.
#[derive(Debug, Clone, PartialEq)]
struct OscSettings {
    host: String,
    port: u16,
    profile: facecast_protocol::osc::Profile,
    character: String,
}

struct Engine {
    setup: Setup,
    params: Arc<FacecastParams>,
    shared: Arc<Shared>,
    model_settings: Option<ModelSettings>,
    scheduler: Option<Scheduler<StreamingSynth>>,
    plan_preset: Option<facecast_runtime::engine::Preset>,
    osc_settings: Option<OscSettings>,
    osc: Option<OscSender>,
    osc_error: String,
    model_error: String,
    /// 16 kHz samples since the last restart, and the host-rate stream position of that restart.
    fed_since_restart: u64,
    restart_at: u64,
    playing: bool,
    host_pos_at_restart: Option<i64>,
    /// The running segment, when the engine is producing frames.
    segment: Option<Segment>,
    anchors: VecDeque<(u64, u64)>,
    backlog: VecDeque<Item>,
    backlog_samples: u64,
}

impl Engine {
    fn new(setup: Setup, params: Arc<FacecastParams>, shared: Arc<Shared>) -> Self {
        Self {
            setup,
            params,
            shared,
            model_settings: None,
            scheduler: None,
            plan_preset: None,
            osc_settings: None,
            osc: None,
            osc_error: String::new(),
            model_error: String::new(),
            fed_since_restart: 0,
            restart_at: 0,
            playing: false,
            host_pos_at_restart: None,
            segment: None,
            anchors: VecDeque::new(),
            backlog: VecDeque::new(),
            backlog_samples: 0,
        }
    }

    fn run(mut self, rx: Receiver<Item>, abort: &AtomicBool) {
        self.shared.set_state(EngineState::Loading);
        let mut disconnected = false;
        while !abort.load(Ordering::Acquire) {
            loop {
                match rx.try_recv() {
                    Ok(item) => self.queue(item),
                    Err(crossbeam_channel::TryRecvError::Empty) => break,
                    Err(crossbeam_channel::TryRecvError::Disconnected) => {
                        disconnected = true;
                        break;
                    }
                }
            }
            // Once deactivated, only the queued audio is left to finish, with the settings it
            // was played with (an offline render can end before the model is even loaded).
            if !disconnected || self.model_settings.is_none() {
                self.refresh();
            }
            if !self.setup.offline {
                self.keep_up();
            }
            match self.backlog.pop_front() {
                Some(item) => {
                    if let Item::Audio(x) = &item {
                        self.backlog_samples -= x.len() as u64;
                    }
                    self.handle(item);
                }
                None if disconnected => break,
                None => match rx.recv_timeout(Duration::from_millis(5)) {
                    Ok(item) => self.queue(item),
                    Err(RecvTimeoutError::Timeout) => {}
                    Err(RecvTimeoutError::Disconnected) => disconnected = true,
                },
            }
        }
        // Everything queued was handled (or we were told to stop): send what is still waiting.
        if let Some(o) = self.osc.take() {
            match o.finish() {
                Ok(r) if r.frames_dropped > 0 || r.send_errors > 0 => nice_warn!(
                    "facecast: OSC: {} frames dropped, {} send errors{}",
                    r.frames_dropped,
                    r.send_errors,
                    r.last_send_error
                        .map(|e| format!(" (last: {e})"))
                        .unwrap_or_default()
                ),
                Ok(_) => {}
                Err(e) => nice_error!("facecast: OSC: {e}"),
            }
        }
        self.shared.set_state(EngineState::Idle);
    }

    fn queue(&mut self, item: Item) {
        if let Item::Audio(x) = &item {
            self.backlog_samples += x.len() as u64;
        }
        self.backlog.push_back(item);
    }

    /// Real time only: if the model cannot keep up, make it cheaper; if it trails by seconds,
    /// skip the queued audio (the frames would arrive long after the sound) and start afresh.
    fn keep_up(&mut self) {
        let behind = self.backlog_samples as f64 / SAMPLE_RATE as f64;
        if behind < MAX_BACKLOG_S {
            return;
        }
        if let Some(s) = self.scheduler.as_mut() {
            if let Some(what) = s.model_mut().reduce_cost() {
                nice_warn!("facecast: the engine is {behind:.1} s behind: {what}");
            }
        }
        // Markers still apply in order; only the audio is skipped, and counted so that the
        // timeline stays right.
        self.end_segment(false);
        let items: Vec<Item> = self.backlog.drain(..).collect();
        self.backlog_samples = 0;
        let mut skipped = 0u64;
        for item in items {
            match item {
                Item::Audio(x) => {
                    skipped += x.len() as u64;
                    self.fed_since_restart += x.len() as u64;
                }
                other => self.handle(other),
            }
        }
        self.shared
            .skipped_samples
            .fetch_add(skipped, Ordering::Relaxed);
        nice_warn!("facecast: skipped {behind:.1} s of audio to catch up");
    }

    /// Picks up parameter changes: model settings (reload), preset (new plan), OSC destination.
    fn refresh(&mut self) {
        let p = self.params.clone();
        let text = p.text();
        let preset = p.preset.value().preset();
        let wanted = ModelSettings {
            bf16: p.bf16.value(),
            ..ModelSettings::new(
                text.model_path.clone(),
                preset,
                p.steps.value(),
                p.guidance.value(),
                p.seed.value(),
            )
        };
        if self.model_settings.as_ref() != Some(&wanted) {
            self.end_segment(false);
            self.shared.set_state(EngineState::Loading);
            self.scheduler = None;
            self.plan_preset = None;
            match model::load(&wanted) {
                Ok(m) => {
                    let plan = WindowPlan::from_preset(preset, m.frame_multiple());
                    match plan.and_then(|plan| Scheduler::new(m, plan)) {
                        Ok(s) => {
                            nice_log!("facecast: model loaded ({} steps)", wanted.steps);
                            self.model_error.clear();
                            self.scheduler = Some(s);
                            self.plan_preset = Some(preset);
                        }
                        Err(e) => self.model_error = e.to_string(),
                    }
                }
                Err(e) => {
                    nice_error!("facecast: {e}");
                    self.model_error = e;
                }
            }
            self.model_settings = Some(wanted);
            self.publish_error();
        }
        if self.plan_preset != Some(preset) {
            // A new geometry is a new stream.
            self.end_segment(false);
            if let Some(s) = self.scheduler.as_mut() {
                let m = s.model_mut().frame_multiple();
                match WindowPlan::from_preset(preset, m).and_then(|plan| s.set_plan(plan)) {
                    Ok(()) => self.plan_preset = Some(preset),
                    Err(e) => {
                        self.model_error = format!("preset {}: {e}", preset.name());
                        self.scheduler = None;
                        self.publish_error();
                    }
                }
            }
        }
        self.shared.set_state(if self.scheduler.is_some() {
            EngineState::Running
        } else {
            EngineState::Failed
        });

        let osc = OscSettings {
            host: text.osc_host,
            port: p.osc_port.value().clamp(1, 65535) as u16,
            profile: p.profile.value().profile(),
            character: text.character,
        };
        if self.osc_settings.as_ref() != Some(&osc) {
            // The old sender sends what it has queued before the new one starts.
            drop(self.osc.take());
            let target = format!("{}:{}", osc.host.trim(), osc.port);
            let cfg = OscConfig::new(osc.profile).with_character(&osc.character);
            match OscDestination::new(&target, cfg).and_then(|d| OscSender::start(vec![d])) {
                Ok(s) => {
                    self.osc = Some(s);
                    self.osc_error.clear();
                }
                Err(e) => {
                    nice_error!("facecast: {e}");
                    self.osc_error = e.to_string();
                }
            }
            self.osc_settings = Some(osc);
            self.publish_error();
        }
    }

    fn publish_error(&self) {
        let e = match (self.model_error.is_empty(), self.osc_error.is_empty()) {
            (true, true) => String::new(),
            (false, true) => self.model_error.clone(),
            (true, false) => self.osc_error.clone(),
            (false, false) => format!("{}; {}", self.model_error, self.osc_error),
        };
        self.params.set_error(&e);
    }

    fn handle(&mut self, item: Item) {
        match item {
            Item::Restart {
                at,
                playing,
                host_pos,
                wall_ns,
            } => {
                // A jump: nothing from before it may be sent after it.
                self.end_segment(false);
                self.restart_at = at;
                self.fed_since_restart = 0;
                self.playing = playing;
                self.host_pos_at_restart = host_pos;
                self.anchors.clear();
                self.anchors.push_back((at, wall_ns));
            }
            Item::End => {
                self.end_segment(true);
                self.playing = false;
                self.host_pos_at_restart = None;
            }
            Item::Anchor { at, wall_ns } => {
                self.anchors.push_back((at, wall_ns));
                // Keep a few behind the oldest frame still to come.
                while self.anchors.len() > 64 {
                    self.anchors.pop_front();
                }
            }
            Item::Audio(x) => self.feed(&x),
        }
    }

    /// Host-rate stream position after `fed` 16 kHz samples since the last restart.
    fn host_pos_of(&self, fed: u64) -> u64 {
        self.restart_at + fed * self.setup.sample_rate as u64 / SAMPLE_RATE as u64
    }

    fn wants_frames(&self) -> bool {
        self.scheduler.is_some()
            && self.params.enable.value()
            && (self.playing || !self.params.only_while_playing.value())
    }

    fn feed(&mut self, x: &[f32]) {
        if x.is_empty() {
            return;
        }
        let want = self.wants_frames();
        match (self.segment.is_some(), want) {
            (true, false) => self.end_segment(true),
            (false, true) => {
                let start = self.host_pos_of(self.fed_since_restart);
                let sr = self.setup.sample_rate as f64;
                let time0 = match (self.playing, self.host_pos_at_restart) {
                    (true, Some(p)) => (p as f64 + (start - self.restart_at) as f64) / sr,
                    _ => 0.0,
                };
                self.segment = Some(Segment {
                    start,
                    time0,
                    index0: (time0.max(0.0) * FPS as f64).round() as u64,
                });
                if let Some(s) = self.scheduler.as_mut() {
                    s.reset();
                }
            }
            _ => {}
        }
        self.fed_since_restart += x.len() as u64;
        if self.segment.is_none() {
            return;
        }
        let Some(mut s) = self.scheduler.take() else {
            return;
        };
        // Short slices, so that a long queue never runs many windows between two looks at the
        // parameters.
        let slice = (s.plan().hop * SAMPLE_RATE as usize / FPS as usize).max(1);
        let mut out = Vec::new();
        let mut failed = None;
        for part in x.chunks(slice) {
            if let Err(e) = s.push_audio(part, &mut |c| out.push(c)) {
                failed = Some(e);
                break;
            }
            for c in out.drain(..) {
                self.deliver(c);
            }
        }
        self.scheduler = Some(s);
        if let Some(e) = failed {
            nice_error!("facecast: engine: {e}");
            self.model_error = e.to_string();
            self.publish_error();
            self.end_segment(false);
        }
    }

    /// Ends the running segment: `commit` sends the frames still owed for audio already given
    /// (transport stop, disable); without it they are dropped (a jump makes them stale).
    fn end_segment(&mut self, commit: bool) {
        if self.segment.is_none() {
            return;
        }
        if let Some(mut s) = self.scheduler.take() {
            if commit {
                let mut out = Vec::new();
                if let Err(e) = s.flush(&mut |c| out.push(c)) {
                    nice_error!("facecast: engine: {e}");
                }
                for c in out {
                    self.deliver(c);
                }
            }
            s.reset();
            self.scheduler = Some(s);
        }
        self.segment = None;
    }

    fn deliver(&mut self, c: Committed) {
        let Some(seg) = self.segment else { return };
        let mut frame = c.frame;
        let k = frame.index();
        let gain = self.params.expressiveness.value();
        if gain != 1.0 {
            frame.values_mut().iter_mut().for_each(|v| *v *= gain);
        }
        if !self.params.head_motion.value() {
            for kind in [GroupKind::Global, GroupKind::Neck] {
                if let Some(g) = frame.group_mut(kind) {
                    g.fill(0.0);
                }
            }
        }
        let time = seg.time0 + k as f64 / FPS as f64;
        if frame.set_position(seg.index0 + k, time.max(0.0)).is_err() {
            return;
        }
        // The frame's sound is heard when its first sample leaves the delay line.
        let sr = self.setup.sample_rate as f64;
        let at = seg.start + k * self.setup.sample_rate as u64 / FPS as u64;
        let (apos, awall) = self
            .anchors
            .iter()
            .rev()
            .find(|(p, _)| *p <= at)
            .or(self.anchors.front())
            .copied()
            .unwrap_or((seg.start, crate::shared::wall_ns()));
        let latency = self.shared.latency.load(Ordering::Acquire);
        let heard_s = (at as f64 - apos as f64 + latency as f64) / sr;
        let stamp: SystemTime =
            UNIX_EPOCH + Duration::from_nanos(awall) + Duration::from_secs_f64(heard_s.max(0.0));
        if let Some(o) = self.osc.as_mut() {
            o.send_waiting(frame, stamp, None);
            self.shared.frames_sent.fetch_add(1, Ordering::Relaxed);
        }
    }
}
