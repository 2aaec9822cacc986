//! The run loop: the one loop every front door drives (`facecast stream`, `facecast live` and
//! the plugin's engine thread). A [`Source`] delivers model-rate audio and transport events; the
//! [`Runner`] feeds the chunk scheduler, keeps up with real time by one policy ([`catch_up`]),
//! places every committed frame on the receiver's timeline, runs the rig adapters and hands the
//! frames to the sinks.
//!
//! The loop is driven by [`run`]; a [`Controller`] lets the front door change settings between
//! two events (the plugin's parameters) and decide what a model error means.

mod catch_up;
mod stats;

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use facecast_protocol::clock::SAMPLE_RATE;
use facecast_protocol::osc::new_stream_id;
use facecast_protocol::{Frame, Layout};

pub use catch_up::CatchUp;
pub(crate) use stats::percentile;
pub use stats::{add_send_report, load_average, rss_kb, Adaptation, StreamStats};

use crate::rig::{AdapterChain, RigConfig};
use crate::scheduler::{Committed, Scheduler, WindowModel};
use crate::sink::{OscSender, Recorder, Timing};
use crate::source::{Arrival, Event, Segment, Source};
use crate::{Error, Result};

/// How a run behaves.
#[derive(Debug, Clone)]
pub struct StreamOptions {
    /// Adapt (fewer steps, then longer hops) when the engine falls behind real time.
    pub adapt: bool,
    /// Longest hop adaptation may reach, in frames.
    pub max_hop: usize,
    /// In real time, the engine may trail the input by this much (seconds) before it skips the
    /// audio waiting and starts afresh.
    pub max_backlog_s: f64,
    /// Print a one-line status to stderr twice a second.
    pub status_line: bool,
    /// Wait while the OSC sender's queue is full instead of dropping frames (a caller that
    /// must lose none and may wait, as the plugin's engine thread in an offline render).
    pub wait_for_sender: bool,
}

impl Default for StreamOptions {
    fn default() -> Self {
        Self {
            adapt: true,
            max_hop: 32,
            max_backlog_s: 4.0,
            status_line: false,
            wait_for_sender: false,
        }
    }
}

/// What the front door does to the model's motion before the rig adapters.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct Shaping {
    /// Gain on every value (expressiveness); 1 leaves the motion as generated.
    pub gain: f32,
    /// Head motion on; off holds the head still (global and neck pose at zero).
    pub head: bool,
    /// Gain on the head's rotations, on top of `gain` (characters differ in how much they
    /// move); 0 holds the head as `head` off does.
    pub head_gain: f32,
}

impl Default for Shaping {
    fn default() -> Self {
        Self {
            gain: 1.0,
            head: true,
            head_gain: 1.0,
        }
    }
}

impl Shaping {
    fn apply(&self, frame: &mut Frame) {
        if self.gain != 1.0 {
            frame.values_mut().iter_mut().for_each(|v| *v *= self.gain);
        }
        // Weights go out in their range whatever the gain (the rig adapters keep it).
        frame.clamp_arkit();
        frame.scale_head(if self.head { self.head_gain } else { 0.0 });
    }
}

/// Whether the loop goes on.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Flow {
    /// Go on.
    Continue,
    /// The input is over (or failed): the loop ends.
    Done,
}

/// The front door's say in the loop, for a model `M` and a source `S`.
pub trait Controller<M: WindowModel, S: Source> {
    /// Called before every event: apply settings that changed (model, plan, sinks, shaping).
    fn refresh(&mut self, _runner: &mut Runner<M>, _source: &mut S) {}

    /// A model or sink error while handling an event. `Err` ends the run with it (the default);
    /// `Ok` goes on (the running segment was already ended without its owed frames).
    fn failed(&mut self, _runner: &mut Runner<M>, error: Error) -> Result<()> {
        Err(error)
    }

    /// When the stop flag is set: send the frames still owed for the audio received (the
    /// default, as Ctrl-C on the command line), or drop them (a plugin being unloaded).
    fn stop_sends_owed_frames(&self) -> bool {
        true
    }
}

/// A controller that changes nothing and stops at the first error (the command line's).
pub struct Fixed;

impl<M: WindowModel, S: Source> Controller<M, S> for Fixed {}

/// Everything a committed frame passes through on its way out.
struct Outputs {
    shaping: Shaping,
    rig: Option<AdapterChain>,
    /// Rebuilds the rig chain for each new segment after the first (its state is per stream).
    rig_config: Option<RigConfig>,
    osc: Option<OscSender>,
    recorder: Option<Recorder>,
    wait_for_sender: bool,
    lags: Vec<f64>,
    window_of_last: u64,
    windows: u64,
    frames: u64,
    /// The first rig or recorder error; later frames still go out.
    error: Option<Error>,
}

impl Outputs {
    fn deliver(&mut self, c: Committed, run: &Running, source: &dyn Source) {
        let seg = &run.segment;
        if let Some(ready) = c.audio_ready {
            self.lags.push(ready.elapsed().as_secs_f64());
        }
        let new_chunk = c.window_index != self.window_of_last;
        if new_chunk {
            self.window_of_last = c.window_index;
            self.windows += 1;
        }
        let mut frame = c.frame;
        self.shaping.apply(&mut frame);
        let placed = source.place(seg, frame.index());
        if frame.set_position(placed.index, placed.time).is_err() {
            return;
        }
        if let Some(rig) = self.rig.as_mut() {
            frame = match rig.apply(frame) {
                Ok(f) => f,
                Err(e) => {
                    self.error.get_or_insert(e);
                    return;
                }
            };
        }
        if let Some(r) = self.recorder.as_mut() {
            if new_chunk {
                r.mark_chunk_start(frame.index());
            }
            if let Err(e) = r.push(frame.clone()) {
                self.error.get_or_insert(e);
            }
        }
        if let Some(o) = self.osc.as_mut() {
            let timing = if source.real_time() {
                Timing::At(placed.stamp)
            } else {
                Timing::Immediate
            };
            if self.wait_for_sender {
                o.send_waiting(frame, timing, c.audio_ready, run.stream);
            } else {
                o.send(frame, timing, c.audio_ready, run.stream);
            }
        }
        self.frames += 1;
    }
}

/// The running segment: where it lies, the model-rate samples since the restart at which it
/// began, and the stream id its frames are sent with (a new one per segment: its frame clock
/// starts again, PROTOCOL.md §1.2).
#[derive(Debug, Clone, Copy)]
struct Running {
    segment: Segment,
    fed_at_start: u64,
    stream: u32,
}

/// The loop's state: the scheduler (absent while no model is loaded), the outputs, the
/// catch-up policy and the figures of the run.
pub struct Runner<M: WindowModel> {
    scheduler: Option<Scheduler<M>>,
    out: Outputs,
    opts: StreamOptions,
    catch_up: CatchUp,
    active: bool,
    running: Option<Running>,
    /// Model-rate samples since the last restart.
    fed: u64,
    buf: Vec<f32>,
    t_start: Instant,
    compute: Duration,
    stats: StreamStats,
    max_context_deviation: f32,
    next_rss_s: f64,
    last_status: Instant,
}

impl<M: WindowModel> Runner<M> {
    /// A runner for `scheduler` (or none yet), with no sinks and no rig adapters.
    pub fn new(scheduler: Option<Scheduler<M>>, opts: StreamOptions) -> Self {
        Self {
            scheduler,
            out: Outputs {
                shaping: Shaping::default(),
                rig: None,
                rig_config: None,
                osc: None,
                recorder: None,
                wait_for_sender: opts.wait_for_sender,
                lags: Vec::new(),
                window_of_last: u64::MAX,
                windows: 0,
                frames: 0,
                error: None,
            },
            catch_up: CatchUp::new(&opts),
            opts,
            active: true,
            running: None,
            fed: 0,
            buf: Vec::new(),
            t_start: Instant::now(),
            compute: Duration::ZERO,
            stats: StreamStats::default(),
            max_context_deviation: 0.0,
            next_rss_s: 0.0,
            last_status: Instant::now(),
        }
    }

    /// The scheduler, if a model is loaded.
    pub fn scheduler(&self) -> Option<&Scheduler<M>> {
        self.scheduler.as_ref()
    }

    /// The scheduler, mutably.
    pub fn scheduler_mut(&mut self) -> Option<&mut Scheduler<M>> {
        self.scheduler.as_mut()
    }

    /// Replaces the scheduler (a new model or none); the running segment ends without its owed
    /// frames, and the rig chain is rebuilt for the new layout.
    pub fn set_scheduler(&mut self, scheduler: Option<Scheduler<M>>) -> Result<()> {
        self.drop_segment();
        self.scheduler = scheduler;
        self.rebuild_rig()
    }

    /// Frames of the model's layout go through the rig adapters `cfg` (rebuilt, with fresh
    /// state, at every new segment). Errors say which option does not fit the model's layout.
    pub fn set_rig(&mut self, cfg: RigConfig) -> Result<()> {
        self.out.rig_config = Some(cfg);
        self.rebuild_rig()
    }

    fn rebuild_rig(&mut self) -> Result<()> {
        self.out.rig = None;
        let (Some(cfg), Some(s)) = (&self.out.rig_config, &self.scheduler) else {
            return Ok(());
        };
        if !cfg.is_empty() {
            self.out.rig = Some(AdapterChain::new(s.layout().clone(), cfg.clone())?);
        }
        Ok(())
    }

    /// The layout the sinks receive: the rig chain's output, else the model's.
    pub fn output_layout(&self) -> Option<Arc<Layout>> {
        match (&self.out.rig, &self.scheduler) {
            (Some(r), _) => Some(r.output_layout().clone()),
            (None, Some(s)) => Some(s.layout().clone()),
            (None, None) => None,
        }
    }

    /// Sets the shaping of the motion (from the next frame on).
    pub fn set_shaping(&mut self, shaping: Shaping) {
        self.out.shaping = shaping;
    }

    /// The OSC sender, if there is one (e.g. for its [`crate::sink::osc::SendCounters`]).
    pub fn osc(&self) -> Option<&OscSender> {
        self.out.osc.as_ref()
    }

    /// Replaces the OSC sender; returns the old one (which still sends what it has queued).
    pub fn set_osc(&mut self, osc: Option<OscSender>) -> Option<OscSender> {
        std::mem::replace(&mut self.out.osc, osc)
    }

    /// Replaces the recorder; returns the old one.
    pub fn set_recorder(&mut self, recorder: Option<Recorder>) -> Option<Recorder> {
        std::mem::replace(&mut self.out.recorder, recorder)
    }

    /// Whether frames are wanted now (the plugin: enabled, and playing when asked to send only
    /// while playing). Turning it off ends the running segment, sending its owed frames.
    pub fn set_active(&mut self, active: bool) {
        self.active = active;
    }

    /// Longest hop adaptation may reach from now on.
    pub fn set_max_hop(&mut self, frames: usize) {
        self.catch_up.max_hop = frames;
    }

    /// Frames handed to the sinks so far.
    pub fn frames(&self) -> u64 {
        self.out.frames
    }

    /// Time spent in the model so far (pushing audio and flushing): with the input's audio
    /// seconds, the real-time factor.
    pub fn compute_time(&self) -> Duration {
        self.compute
    }

    /// What the engine did to keep up so far.
    pub fn adaptations(&self) -> &[Adaptation] {
        &self.stats.adaptations
    }

    /// Handles one event of `source`.
    fn handle(&mut self, event: Event, source: &mut dyn Source) -> Result<Flow> {
        match event {
            Event::Audio { arrival } => {
                let x = std::mem::take(&mut self.buf);
                let r = self.audio(&x, arrival, source);
                self.buf = x;
                self.buf.clear();
                r?;
            }
            Event::Skipped(n) => {
                self.drop_segment();
                self.fed += n;
            }
            Event::Restart => {
                // A jump: nothing from before it may be sent after it.
                self.drop_segment();
                self.fed = 0;
            }
            Event::End => self.end_segment(source)?,
            Event::Idle => {}
            Event::Finished => {
                self.finish_input(source)?;
                return Ok(Flow::Done);
            }
            Event::Failed(why) => {
                self.stats.stopped_by = Some(why);
                self.finish_input(source)?;
                return Ok(Flow::Done);
            }
        }
        Ok(Flow::Continue)
    }

    /// The last audio the source holds, then the frames still owed.
    fn finish_input(&mut self, source: &mut dyn Source) -> Result<()> {
        let mut tail = std::mem::take(&mut self.buf);
        tail.clear();
        let r = source
            .close(&mut tail)
            .and_then(|_| self.audio(&tail, None, source))
            .and_then(|_| self.end_segment(source));
        tail.clear();
        self.buf = tail;
        r
    }

    fn audio(&mut self, x: &[f32], arrival: Option<Arrival>, source: &dyn Source) -> Result<()> {
        if x.is_empty() {
            return Ok(());
        }
        let want = self.active && self.scheduler.is_some();
        match (self.running.is_some(), want) {
            (true, false) => self.end_segment(source)?,
            (false, true) => self.start_segment(source)?,
            _ => {}
        }
        self.fed += x.len() as u64;
        let (Some(run), Some(s)) = (self.running, self.scheduler.as_mut()) else {
            return Ok(());
        };
        if let Some(a) = arrival {
            s.note_arrival(a.through.saturating_sub(run.fed_at_start), a.at);
        }
        let before = self.out.lags.len();
        let t = Instant::now();
        let out = &mut self.out;
        let r = s.push_audio(x, &mut |c| out.deliver(c, &run, source));
        self.compute += t.elapsed();
        if let Err(e) = r {
            self.drop_segment();
            return Err(e);
        }
        let at_frame = self.out.frames;
        if source.real_time() {
            let lags = &self.out.lags[before..];
            if let Some(a) = self.catch_up.after_audio(lags, s, at_frame)? {
                self.stats.adaptations.push(a);
            }
        }
        let audio_s = source.stats().audio_s;
        if audio_s >= self.next_rss_s {
            self.next_rss_s += 60.0;
            if let Some(kb) = rss_kb() {
                self.stats.rss_kb.push((audio_s, kb));
            }
        }
        if self.opts.status_line && self.last_status.elapsed() > Duration::from_millis(500) {
            self.last_status = Instant::now();
            stats::print_status(
                self.out.frames,
                self.t_start,
                self.compute,
                &source.stats(),
                self.catch_up.skipped as f64 / SAMPLE_RATE as f64,
                &self.out.lags,
            );
        }
        Ok(())
    }

    fn start_segment(&mut self, source: &dyn Source) -> Result<()> {
        if let Some(s) = self.scheduler.as_mut() {
            // A scheduler that has seen audio starts again at frame 0.
            if s.samples() > 0 || s.emitted() > 0 {
                self.max_context_deviation =
                    self.max_context_deviation.max(s.max_context_deviation());
                s.reset();
                self.rebuild_rig()?;
            }
        }
        self.running = Some(Running {
            segment: source.segment(self.fed),
            fed_at_start: self.fed,
            stream: new_stream_id(),
        });
        Ok(())
    }

    /// Ends the running segment, sending the frames still owed for audio already given
    /// (transport stop, disable, end of input).
    fn end_segment(&mut self, source: &dyn Source) -> Result<()> {
        let Some(run) = self.running.take() else {
            return Ok(());
        };
        let Some(s) = self.scheduler.as_mut() else {
            return Ok(());
        };
        let t = Instant::now();
        let out = &mut self.out;
        let r = s.flush(&mut |c| out.deliver(c, &run, source));
        self.compute += t.elapsed();
        r
    }

    /// Ends the running segment without its owed frames (a jump made them stale).
    fn drop_segment(&mut self) {
        self.running = None;
    }

    /// Ends the running segment without its owed frames: the next audio starts a new stream
    /// (e.g. a new window geometry).
    pub fn interrupt(&mut self) {
        self.drop_segment();
    }

    /// Real time only: when the input has run ahead by more than the policy allows, make the
    /// model cheaper and skip the audio waiting.
    fn keep_up(&mut self, source: &mut dyn Source) {
        let at_frame = self.out.frames;
        let behind = source.backlog_s();
        if let Some(a) = self
            .catch_up
            .on_backlog(behind, source, self.scheduler.as_mut(), at_frame)
        {
            self.stats.adaptations.push(a);
        }
    }

    /// The run's figures, the sinks and the first rig or recorder error.
    pub fn finish(mut self, source: &dyn Source) -> (StreamStats, Parts<M>) {
        if self.opts.status_line {
            eprintln!();
        }
        let input = source.stats();
        let mut stats = std::mem::take(&mut self.stats);
        stats.wall_s = self.t_start.elapsed().as_secs_f64();
        stats.compute_s = self.compute.as_secs_f64();
        stats.audio_s = input.audio_s;
        stats.real_time_factor = if input.audio_s > 0.0 {
            stats.compute_s / input.audio_s
        } else {
            0.0
        };
        stats.frames = self.out.frames;
        stats.windows = self.out.windows;
        stats.dropped_audio_samples = input.dropped;
        stats.silence_filled_s = input.silence_s;
        stats.ahead_discarded_s = input.ahead_discarded_s;
        stats.repaired_samples = input.repaired;
        stats.clipped_samples = input.clipped;
        stats.skipped_audio_samples = self.catch_up.skipped;
        stats.lost_audio_s = input.lost_s() + self.catch_up.skipped as f64 / SAMPLE_RATE as f64;
        if let Some(s) = &self.scheduler {
            stats.final_plan = Some(s.plan());
            stats.max_context_deviation = self.max_context_deviation.max(s.max_context_deviation());
        }
        let parts = Parts {
            scheduler: self.scheduler,
            rig: self.out.rig,
            osc: self.out.osc,
            recorder: self.out.recorder,
            error: self.out.error,
        };
        (stats, parts)
    }
}

/// What a finished run hands back.
pub struct Parts<M: WindowModel> {
    /// The scheduler (and its model).
    pub scheduler: Option<Scheduler<M>>,
    /// The last segment's rig chain (its figures).
    pub rig: Option<AdapterChain>,
    /// The OSC sender, still holding what it has queued ([`OscSender::finish`] sends it).
    pub osc: Option<OscSender>,
    /// The recorder, with every frame sent.
    pub recorder: Option<Recorder>,
    /// The first rig or recorder error; the frames after it were still sent.
    pub error: Option<Error>,
}

/// Runs `source` through `runner` until the input ends, `stop` is set, or the controller
/// gives up on an error. Frames owed for audio already received are sent before it returns.
pub fn run<M: WindowModel, S: Source>(
    runner: &mut Runner<M>,
    source: &mut S,
    stop: &AtomicBool,
    controller: &mut dyn Controller<M, S>,
) -> Result<()> {
    loop {
        controller.refresh(runner, source);
        if stop.load(Ordering::Acquire) {
            runner.stats.stopped_by = Some("stopped by the user".into());
            if !controller.stop_sends_owed_frames() {
                runner.drop_segment();
                return Ok(());
            }
            return runner.finish_input(source);
        }
        if source.real_time() {
            runner.keep_up(source);
        }
        let result = source
            .next(&mut runner.buf)
            .and_then(|event| runner.handle(event, source));
        match result {
            Ok(Flow::Continue) => {}
            Ok(Flow::Done) => return Ok(()),
            Err(e) => controller.failed(runner, e)?,
        }
    }
}

/// [`run`] with a [`Fixed`] controller, then [`Runner::finish`]: the whole of a run that
/// changes no setting on the way (a file, a device). Errors if the loop stopped with one, or a
/// rig adapter or the recorder failed on a frame.
pub fn run_to_end<M: WindowModel, S: Source>(
    mut runner: Runner<M>,
    source: &mut S,
    stop: &AtomicBool,
) -> Result<(StreamStats, Parts<M>)> {
    run(&mut runner, source, stop, &mut Fixed)?;
    let (stats, mut parts) = runner.finish(source);
    if let Some(e) = parts.error.take() {
        return Err(e);
    }
    Ok((stats, parts))
}

#[cfg(test)]
mod tests {
    use std::collections::VecDeque;
    use std::time::SystemTime;

    use facecast_protocol::clock::{frame_time, frames_for_samples};
    use facecast_protocol::{GroupKind, Layout};

    use super::*;
    use crate::plan::{Preset, WindowPlan};
    use crate::scheduler::WindowRequest;
    use crate::sink::Recorder;
    use crate::source::{InputStats, Placement};

    /// Writes each frame's global index into every channel.
    struct Indexer(Arc<Layout>);

    impl WindowModel for Indexer {
        fn layout(&self) -> Arc<Layout> {
            self.0.clone()
        }
        fn frame_multiple(&self) -> usize {
            4
        }
        fn generate(&mut self, req: &WindowRequest<'_>, out: &mut [f32]) -> Result<()> {
            let ch = self.0.len();
            for (j, f) in out.chunks_mut(ch).enumerate() {
                f.fill((req.first_frame + j as u64) as f32);
            }
            Ok(())
        }
        fn reset(&mut self) {}
        fn reduce_cost(&mut self) -> Option<String> {
            Some("cheaper".into())
        }
    }

    /// A scripted source: events in order (audio as sample counts of a constant signal), the
    /// n-th segment placed at `index0 = 1000 · n`, and a backlog the test sets.
    struct Script {
        events: VecDeque<(Event, usize)>,
        segments: std::cell::Cell<u64>,
        backlog_s: f64,
        skipped: u64,
        real_time: bool,
    }

    impl Script {
        fn new(events: Vec<(Event, usize)>) -> Self {
            Self {
                events: events.into(),
                segments: std::cell::Cell::new(0),
                backlog_s: 0.0,
                skipped: 0,
                real_time: false,
            }
        }
    }

    impl Source for Script {
        fn next(&mut self, out: &mut Vec<f32>) -> Result<Event> {
            let Some((e, n)) = self.events.pop_front() else {
                return Ok(Event::Finished);
            };
            out.extend(std::iter::repeat_n(0.1, n));
            Ok(e)
        }
        fn real_time(&self) -> bool {
            self.real_time
        }
        fn backlog_s(&self) -> f64 {
            self.backlog_s
        }
        fn skip_backlog(&mut self) -> u64 {
            self.backlog_s = 0.0;
            self.skipped += 8000;
            8000
        }
        fn segment(&self, _offset: u64) -> Segment {
            let n = self.segments.get();
            self.segments.set(n + 1);
            Segment {
                start: 0,
                time0: 1000.0 * n as f64 / 30.0,
                index0: 1000 * n,
            }
        }
        fn place(&self, seg: &Segment, k: u64) -> Placement {
            Placement {
                index: seg.index0 + k,
                time: seg.time0 + frame_time(k),
                stamp: SystemTime::UNIX_EPOCH,
            }
        }
        fn stats(&self) -> InputStats {
            InputStats::default()
        }
    }

    /// A balanced runner of an [`Indexer`] with `layout`, recording every frame.
    fn runner_for(layout: Arc<Layout>) -> Runner<Indexer> {
        let model = Indexer(layout.clone());
        let plan = WindowPlan::from_preset(Preset::Balanced, 4).unwrap();
        let mut r = Runner::new(
            Some(Scheduler::new(model, plan).unwrap()),
            StreamOptions::default(),
        );
        r.set_recorder(Some(Recorder::for_layout((*layout).clone()).unwrap()));
        r
    }

    fn runner() -> Runner<Indexer> {
        // Jaw values are not clamped, so the index survives the shaping.
        runner_for(Arc::new(
            Layout::new(vec![facecast_protocol::Group::Jaw]).unwrap(),
        ))
    }

    /// (index, value of the first channel) of every frame recorded.
    fn recorded(runner: Runner<Indexer>, source: &Script) -> Vec<(u64, f32)> {
        let (_, parts) = runner.finish(source);
        let rec = parts.recorder.unwrap().into_recording();
        rec.frames()
            .iter()
            .map(|f| (f.index(), f.values()[0]))
            .collect()
    }

    const SECOND: usize = SAMPLE_RATE as usize;

    #[test]
    fn an_end_sends_what_is_owed_and_a_restart_drops_it() {
        let mut src = Script::new(vec![
            (Event::Audio { arrival: None }, SECOND),
            (Event::End, 0),
            (Event::Restart, 0),
            (Event::Audio { arrival: None }, SECOND * 3 / 4),
            (Event::Restart, 0),
            (Event::Audio { arrival: None }, SECOND / 2),
        ]);
        let mut r = runner();
        run(&mut r, &mut src, &AtomicBool::new(false), &mut Fixed).unwrap();
        let got = recorded(r, &src);
        let half = frames_for_samples(SECOND as u64 / 2);
        let owed = frames_for_samples(SECOND as u64 * 3 / 4);
        // Segment 1: all 30 frames (the end flushes); segment 2: cut at the restart, before its
        // owed frames; segment 3: every frame, flushed at the end of the input.
        let first: Vec<(u64, f32)> = (0..30).map(|k| (k, k as f32)).collect();
        assert_eq!(&got[..30], first.as_slice());
        let second: Vec<&(u64, f32)> = got.iter().filter(|f| (1000..2000).contains(&f.0)).collect();
        assert!(
            !second.is_empty() && (second.len() as u64) < owed,
            "{second:?}"
        );
        let third: Vec<(u64, f32)> = got.iter().copied().filter(|f| f.0 >= 2000).collect();
        let want: Vec<(u64, f32)> = (0..half).map(|k| (2000 + k, k as f32)).collect();
        assert_eq!(third, want);
    }

    #[test]
    fn every_segment_is_sent_as_a_stream_of_its_own() {
        use facecast_protocol::osc::{Decoder, OscConfig};

        use crate::sink::{OscDestination, SendMode};

        let rx = std::net::UdpSocket::bind("127.0.0.1:0").unwrap();
        rx.set_read_timeout(Some(std::time::Duration::from_millis(500)))
            .unwrap();
        let config = OscConfig::flame();
        let to = rx.local_addr().unwrap().to_string();
        let dest = OscDestination::new(&to, config.clone()).unwrap();
        let mut src = Script::new(vec![
            (Event::Audio { arrival: None }, SECOND / 2),
            (Event::End, 0),
            (Event::Audio { arrival: None }, SECOND),
            (Event::Restart, 0),
            (Event::Audio { arrival: None }, SECOND / 2),
        ]);
        let mut r = runner();
        r.set_osc(Some(OscSender::start(vec![dest], SendMode::Burst).unwrap()));
        let counters = r.osc().unwrap().counters();
        run(&mut r, &mut src, &AtomicBool::new(false), &mut Fixed).unwrap();
        let (_, parts) = r.finish(&src);
        let report = parts.osc.unwrap().finish().unwrap();
        let sent = counters.frames_sent.load(Ordering::Relaxed);
        assert_eq!(sent, report.frames_sent);
        assert_eq!(counters.frames_failed.load(Ordering::Relaxed), 0);

        let mut dec = Decoder::new(config.decoder()).unwrap();
        let mut buf = [0u8; 2048];
        let mut got: Vec<(u32, u64)> = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Some(f) = dec.push(&buf[..n]).unwrap() {
                got.push((f.stream.unwrap(), f.frame.index()));
            }
        }
        assert_eq!(got.len() as u64, sent);
        // Three segments (an end, then a restart, between them): three streams, in order, each
        // with consecutive indices from its segment's start.
        let mut streams: Vec<u32> = got.iter().map(|g| g.0).collect();
        streams.dedup();
        assert_eq!(streams.len(), 3, "{got:?}");
        assert!(streams[0] != streams[1] && streams[1] != streams[2] && streams[0] != streams[2]);
        for s in &streams {
            let idx: Vec<u64> = got.iter().filter(|g| g.0 == *s).map(|g| g.1).collect();
            assert!(idx.windows(2).all(|w| w[1] == w[0] + 1), "{idx:?}");
        }
        assert_eq!(dec.stats().streams, 3);
    }

    #[test]
    fn no_frames_while_inactive_and_a_stop_still_sends_the_owed_ones() {
        struct Off;
        impl Controller<Indexer, Script> for Off {
            fn refresh(&mut self, runner: &mut Runner<Indexer>, _: &mut Script) {
                runner.set_active(false);
            }
        }
        let mut src = Script::new(vec![(Event::Audio { arrival: None }, SECOND)]);
        let mut r = runner();
        run(&mut r, &mut src, &AtomicBool::new(false), &mut Off).unwrap();
        assert!(recorded(r, &src).is_empty());

        // Set before the loop starts: the loop ends at once, with nothing owed.
        let mut src = Script::new(vec![(Event::Audio { arrival: None }, SECOND)]);
        let mut r = runner();
        run(&mut r, &mut src, &AtomicBool::new(true), &mut Fixed).unwrap();
        assert_eq!(r.stats.stopped_by.as_deref(), Some("stopped by the user"));
        assert!(recorded(r, &src).is_empty());
    }

    #[test]
    fn a_backlog_in_real_time_is_skipped_once_and_the_model_made_cheaper() {
        let mut src = Script::new(vec![
            (Event::Audio { arrival: None }, SECOND),
            (Event::Skipped(8000), 0),
            (Event::Audio { arrival: None }, SECOND / 2),
        ]);
        src.real_time = true;
        src.backlog_s = 5.0;
        let mut r = runner();
        run(&mut r, &mut src, &AtomicBool::new(false), &mut Fixed).unwrap();
        assert_eq!(src.skipped, 8000);
        let a = r.adaptations().to_vec();
        assert_eq!(a.len(), 1, "{a:?}");
        assert!(a[0].action.contains("5.0 s behind") && a[0].action.contains("cheaper"));
        let (stats, parts) = r.finish(&src);
        assert_eq!(stats.skipped_audio_samples, 8000);
        // The skip ends the first segment without its owed frames; the next starts at 0 again.
        let frames = parts.recorder.unwrap().into_recording();
        let firsts = frames
            .frames()
            .iter()
            .filter(|f| f.values()[0] == 0.0)
            .count();
        assert_eq!(firsts, 2);
    }

    #[test]
    fn arkit_weights_leave_in_range_whatever_the_model_says() {
        use facecast_protocol::Group;
        // The index (0, 1, 2, …) in every channel: ARKit weights above 1 are clamped, the jaw
        // keeps its value.
        let layout = Arc::new(Layout::new(vec![Group::Jaw, Group::Arkit]).unwrap());
        let mut r = runner_for(layout);
        let mut src = Script::new(vec![(Event::Audio { arrival: None }, 16_000)]);
        run(&mut r, &mut src, &AtomicBool::new(false), &mut Fixed).unwrap();
        let (_, parts) = r.finish(&src);
        let rec = parts.recorder.unwrap();
        let frames = rec.recording().frames();
        assert_eq!(frames.len(), 30);
        for f in frames {
            assert_eq!(f.group(GroupKind::Jaw).unwrap()[0], f.index() as f32);
            let w = f.group(GroupKind::Arkit).unwrap();
            assert!(w.iter().all(|v| *v == (f.index() as f32).min(1.0)), "{w:?}");
        }
    }

    /// The frames a one-second run sends with `shaping`, over a jaw + neck layout whose model
    /// writes each frame's index into every channel.
    fn shaped(shaping: Shaping) -> Vec<Frame> {
        use facecast_protocol::Group;
        let layout = Arc::new(Layout::new(vec![Group::Jaw, Group::Neck]).unwrap());
        let mut r = runner_for(layout);
        r.set_shaping(shaping);
        let mut src = Script::new(vec![(Event::Audio { arrival: None }, SECOND)]);
        run(&mut r, &mut src, &AtomicBool::new(false), &mut Fixed).unwrap();
        let (_, parts) = r.finish(&src);
        let rec = parts.recorder.unwrap().into_recording();
        assert_eq!(rec.frames().len(), 30);
        rec.frames().to_vec()
    }

    #[test]
    fn shaping_scales_the_motion_and_holds_the_head() {
        let frames = shaped(Shaping {
            gain: 0.5,
            head: false,
            head_gain: 1.0,
        });
        for f in frames {
            let k = f.index() as f32;
            assert_eq!(f.group(GroupKind::Jaw).unwrap(), &[0.5 * k; 3]);
            assert_eq!(f.group(GroupKind::Neck).unwrap(), &[0.0; 3]);
        }
    }

    #[test]
    fn head_gain_scales_the_head_alone_on_top_of_the_gain() {
        let frames = shaped(Shaping {
            gain: 0.5,
            head: true,
            head_gain: 0.25,
        });
        for f in frames {
            let k = f.index() as f32;
            assert_eq!(f.group(GroupKind::Jaw).unwrap(), &[0.5 * k; 3]);
            assert_eq!(f.group(GroupKind::Neck).unwrap(), &[0.125 * k; 3]);
        }
    }
}
