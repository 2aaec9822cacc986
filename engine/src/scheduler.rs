//! The chunk scheduler: turns a stream of 16 kHz audio into committed 30 fps frames, running the
//! models on overlapping windows whose first frames are the frames already sent.
//!
//! It is synchronous and clock-free so that it is deterministic and testable; the run loop in
//! [`crate::run`] feeds it and measures time.

use std::collections::VecDeque;
use std::sync::Arc;
use std::time::Instant;

use facecast_protocol::{Frame, Layout};

use facecast_protocol::clock::{frames_for_samples, sample_of_frame, FPS, SAMPLE_RATE};

use super::plan::WindowPlan;
use crate::{Error, Result};

/// What a model sees for one window.
#[derive(Debug)]
pub struct WindowRequest<'a> {
    /// Global index of the window's first frame.
    pub first_frame: u64,
    /// W, the window length in frames.
    pub frames: usize,
    /// 16 kHz audio from `audio_start` up to the end of the window's last frame. It starts up to
    /// [`WindowModel::audio_context_samples`] before the window's first frame (less at stream start).
    pub audio: &'a [f32],
    /// Global sample index of `audio[0]`.
    pub audio_start: u64,
    /// The first `context_frames` frames of the window, already sent (row-major, frames × channels):
    /// the model must in-paint them and keep them exactly.
    pub context: &'a [f32],
    /// C for this window: how many of its first frames `context` holds (at most the plan's
    /// context; fewer at stream start, before that many frames have been sent).
    pub context_frames: usize,
    /// Counts windows from stream start; models derive their per-window noise seed from it.
    pub window_index: u64,
}

/// A motion model that can fill a window. Implemented by the 3DiFACE face + head pipeline, and by
/// test models.
pub trait WindowModel: Send {
    /// What each frame carries.
    fn layout(&self) -> Arc<Layout>;
    /// Window lengths must be a multiple of this (2^levels of the U-Nets).
    fn frame_multiple(&self) -> usize;
    /// Shortest window the model accepts (e.g. reflect padding needs 2 frames at the deepest
    /// level). Shorter plans get more context frames: compute, not latency.
    fn min_window(&self) -> usize {
        self.frame_multiple()
    }
    /// Window the model streams best at, e.g. the length it was trained on (0: no preference).
    /// Plans grow their context to it, but only as far as frames already sent allow: a stream
    /// starts with the plan's own window, so this costs compute, not start-up latency.
    fn stream_window(&self) -> usize {
        0
    }
    /// Audio before a window's first frame that the model wants to see (feature context).
    fn audio_context_samples(&self) -> u64 {
        0
    }
    /// Writes `frames × layout.len()` values into `out`. Context frames in `out` must equal the
    /// request's context.
    fn generate(&mut self, req: &WindowRequest<'_>, out: &mut [f32]) -> Result<()>;
    /// Forget all stream state (a new stream starts at frame 0).
    fn reset(&mut self);
    /// Make the next windows cheaper (e.g. fewer diffusion steps); `None` when it cannot.
    fn reduce_cost(&mut self) -> Option<String> {
        None
    }
}

/// A frame the scheduler committed, with the wall time at which the audio at its end arrived
/// (when known), for latency measurement.
#[derive(Debug, Clone)]
pub(crate) struct Committed {
    pub frame: Frame,
    pub audio_ready: Option<Instant>,
    /// Index of the window that produced it (for marking chunk boundaries).
    pub window_index: u64,
}

/// The chunk scheduler over one model (see the module doc); the [run loop](crate::run) feeds it
/// audio and takes the committed frames, in order, each exactly once.
pub struct Scheduler<M: WindowModel> {
    model: M,
    plan: WindowPlan,
    /// The shortest window a stream runs: the first, until enough frames have been sent for the
    /// plan's full context (see [`WindowModel::stream_window`]).
    start_window: usize,
    layout: Arc<Layout>,
    channels: usize,
    history: Vec<f32>,
    history_start: u64,
    total_samples: u64,
    emitted: u64,
    /// Values of the last `plan.context` committed frames, oldest first.
    recent: VecDeque<f32>,
    window_index: u64,
    out: Vec<f32>,
    arrivals: VecDeque<(u64, Instant)>,
    flushed: bool,
    max_context_deviation: f32,
    /// The previous window's lookahead frames (generated, not sent), from frame `ahead_first`.
    ahead: Vec<f32>,
    ahead_first: u64,
    /// Longest cross-fade, frames (0: off); never more than the lookahead.
    crossfade: usize,
}

/// Default cross-fade length, frames ([`Scheduler::set_crossfade`]): on the default model's
/// test split, balanced preset, fading over the whole lookahead (2 frames) lost 13 % of the
/// offline lip closures and 1 frame 8 %, at seams of 0.94 and 1.13 (none: 5 %, 2.09).
pub const CROSSFADE_FRAMES: usize = 1;

/// Checks `plan` against the model's window multiple and grows its context to the model's
/// minimum window, then to its streaming window. Returns the grown plan and the window a stream
/// starts with: the plan fitted to the minimum only, as the extra context the streaming window
/// asks for does not exist until that many frames have been sent.
fn fit_plan<M: WindowModel>(model: &M, mut plan: WindowPlan) -> Result<(WindowPlan, usize)> {
    let m = model.frame_multiple();
    if !plan.window().is_multiple_of(m) {
        return Err(Error::Config(format!(
            "window of {} frames is not a multiple of the model's {m}",
            plan.window()
        )));
    }
    let grow = |plan: &mut WindowPlan, min: usize| {
        let min = min.div_ceil(m) * m;
        if plan.window() < min {
            plan.context += min - plan.window();
        }
    };
    grow(&mut plan, model.min_window());
    let start = plan.window();
    grow(&mut plan, model.stream_window());
    Ok((plan, start))
}

impl<M: WindowModel> Scheduler<M> {
    /// `plan`'s context grows when its window is shorter than the model's minimum or streaming
    /// window ([`Scheduler::plan`] tells the plan in use).
    pub fn new(model: M, plan: WindowPlan) -> Result<Self> {
        let (plan, start_window) = fit_plan(&model, plan)?;
        let layout = model.layout();
        let channels = layout.len();
        Ok(Self {
            model,
            plan,
            start_window,
            layout,
            channels,
            history: Vec::new(),
            history_start: 0,
            total_samples: 0,
            emitted: 0,
            recent: VecDeque::new(),
            window_index: 0,
            out: Vec::new(),
            arrivals: VecDeque::new(),
            flushed: false,
            max_context_deviation: 0.0,
            ahead: Vec::new(),
            ahead_first: 0,
            crossfade: CROSSFADE_FRAMES,
        })
    }

    /// The geometry in use (the requested plan, its context grown to fit the model).
    pub fn plan(&self) -> WindowPlan {
        self.plan
    }

    /// Cross-fade over at most `frames` frames, never more than the lookahead (0: off;
    /// [`CROSSFADE_FRAMES`] by default). A window's first new frames are blended from the
    /// previous window's lookahead prediction of them (continuous with what was sent) into the
    /// new window's, linearly over n + 1 frames, so a window's change of mind does not land as
    /// a jump at the boundary. Context frames are never touched. A longer fade gives smoother
    /// seams but keeps more of the previous prediction, which had not heard the audio after
    /// those frames (a lip closure it could not foresee); the default model's TRAINING.md
    /// measures both.
    pub fn set_crossfade(&mut self, frames: usize) {
        self.crossfade = frames;
    }

    /// The model's frame layout.
    pub fn layout(&self) -> &Arc<Layout> {
        &self.layout
    }

    /// The model, e.g. to make it cheaper between windows ([`WindowModel::reduce_cost`]).
    pub fn model_mut(&mut self) -> &mut M {
        &mut self.model
    }

    /// Frames committed so far.
    pub fn emitted(&self) -> u64 {
        self.emitted
    }

    /// Largest difference between a context frame as sent and as the model returned it.
    pub fn max_context_deviation(&self) -> f32 {
        self.max_context_deviation
    }

    /// 16 kHz samples received so far.
    pub fn samples(&self) -> u64 {
        self.total_samples
    }

    /// Frames whose audio has fully arrived but that are not yet committed.
    pub fn backlog_frames(&self) -> u64 {
        (self.total_samples * FPS as u64 / SAMPLE_RATE as u64).saturating_sub(self.emitted)
    }

    /// Changes the geometry between windows (adaptation). The new window must fit the model.
    pub fn set_plan(&mut self, plan: WindowPlan) -> Result<()> {
        (self.plan, self.start_window) = fit_plan(&self.model, plan)?;
        Ok(())
    }

    /// Records that audio up to (not including) 16 kHz sample `end` had arrived at `at`.
    pub fn note_arrival(&mut self, end: u64, at: Instant) {
        self.arrivals.push_back((end, at));
    }

    /// Appends audio and commits every frame that the new audio completes.
    pub(crate) fn push_audio(
        &mut self,
        samples: &[f32],
        sink: &mut dyn FnMut(Committed),
    ) -> Result<usize> {
        if self.flushed {
            return Err(Error::InvalidInput(
                "audio pushed after the end of the stream; reset first".into(),
            ));
        }
        self.history.extend_from_slice(samples);
        self.total_samples += samples.len() as u64;
        let mut windows = 0;
        while self.run_window(false, sink)? {
            windows += 1;
        }
        Ok(windows)
    }

    /// Ends the stream: pads the end with silence and commits the remaining frames, so the animation
    /// covers the audio up to its last sample.
    pub(crate) fn flush(&mut self, sink: &mut dyn FnMut(Committed)) -> Result<()> {
        if self.flushed {
            return Ok(());
        }
        self.flushed = true;
        while self.run_window(true, sink)? {}
        Ok(())
    }

    /// Starts a new stream at frame 0 (transport jump, new input).
    pub fn reset(&mut self) {
        self.model.reset();
        self.history.clear();
        self.history_start = 0;
        self.total_samples = 0;
        self.emitted = 0;
        self.recent.clear();
        self.window_index = 0;
        self.arrivals.clear();
        self.flushed = false;
        self.max_context_deviation = 0.0;
        self.ahead.clear();
        self.ahead_first = 0;
    }

    /// Runs one window if its audio is available; returns whether it ran.
    fn run_window(&mut self, end: bool, sink: &mut dyn FnMut(Committed)) -> Result<bool> {
        let total_frames = frames_for_samples(self.total_samples);
        if end && self.emitted >= total_frames {
            return Ok(false);
        }
        let ctx = self.plan.context.min(self.recent.len() / self.channels);
        // Short of the plan's context (stream start, a plan with more context), the window
        // shrinks to the context there is, but not below the start window: extra frames are
        // committed. Always a multiple of the model's, as both bounds are.
        let m = self.model.frame_multiple();
        let w = ((ctx + self.plan.hop + self.plan.lookahead).div_ceil(m) * m)
            .clamp(self.start_window, self.plan.window());
        let first = self.emitted - ctx as u64;
        let need = sample_of_frame(first + w as u64);
        if self.total_samples < need {
            if !end {
                return Ok(false);
            }
            // Silence after the last sample, for the lookahead of the final windows.
            let pad = (need - self.total_samples) as usize;
            self.history.resize(self.history.len() + pad, 0.0);
        }
        let mut commit = w - ctx - self.plan.lookahead;
        if end {
            commit = commit.min((total_frames - self.emitted) as usize);
        }

        let want_start = sample_of_frame(first).saturating_sub(self.model.audio_context_samples());
        let audio_start = want_start.max(self.history_start);
        let lo = (audio_start - self.history_start) as usize;
        let hi = (need - self.history_start) as usize;
        let context: Vec<f32> = self.recent.iter().copied().collect();
        debug_assert_eq!(context.len(), ctx * self.channels);
        self.out.clear();
        self.out.resize(w * self.channels, 0.0);
        let req = WindowRequest {
            first_frame: first,
            frames: w,
            audio: &self.history[lo..hi],
            audio_start,
            context: &context,
            context_frames: ctx,
            window_index: self.window_index,
        };
        self.model.generate(&req, &mut self.out)?;
        // The sent frames are the truth: record how far the model strayed from them, then restore
        // them so the next context is exactly what receivers have.
        for (o, c) in self.out.iter_mut().zip(&context) {
            self.max_context_deviation = self.max_context_deviation.max((*o - c).abs());
            *o = *c;
        }

        if self.crossfade > 0 {
            self.blend_with_previous_lookahead(first, ctx, commit);
        }
        for j in ctx..ctx + commit {
            let index = first + j as u64;
            let values = self.out[j * self.channels..(j + 1) * self.channels].to_vec();
            if let Some(bad) = values.iter().position(|v| !v.is_finite()) {
                return Err(Error::InvalidInput(format!(
                    "the model produced {} for channel {} of frame {index}",
                    values[bad],
                    self.layout.channel_names()[bad]
                )));
            }
            let frame = Frame::new(
                self.layout.clone(),
                index,
                index as f64 / FPS as f64,
                values,
            )
            .map_err(|e| Error::Config(e.to_string()))?;
            let ready = self.arrival_of(sample_of_frame(index + 1));
            sink(Committed {
                frame,
                audio_ready: ready,
                window_index: self.window_index,
            });
        }
        self.emitted += commit as u64;
        self.window_index += 1;
        self.ahead.clear();
        self.ahead
            .extend_from_slice(&self.out[(ctx + commit) * self.channels..]);
        self.ahead_first = self.emitted;

        // Keep the last C committed frames as the next window's context.
        let keep = self.plan.context.min(ctx + commit);
        let from = ctx + commit - keep;
        self.recent.clear();
        self.recent
            .extend(self.out[from * self.channels..(from + keep) * self.channels].iter());

        // Drop audio no future window will read.
        let next_first = self.emitted - keep as u64;
        let keep_from = sample_of_frame(next_first)
            .saturating_sub(self.model.audio_context_samples())
            .max(self.history_start);
        let drop = (keep_from - self.history_start) as usize;
        if drop > 0 {
            self.history.drain(..drop);
            self.history_start = keep_from;
        }
        Ok(true)
    }

    /// See [`Scheduler::set_crossfade`]. Frame `ahead_first + i` of the first `n` predicted
    /// ones gets weight `(i + 1) / (n + 1)` for the new window.
    fn blend_with_previous_lookahead(&mut self, first: u64, ctx: usize, commit: usize) {
        let ch = self.channels;
        let n = (self.ahead.len() / ch).min(self.crossfade);
        for j in ctx..ctx + commit {
            let index = first + j as u64;
            if index < self.ahead_first || index >= self.ahead_first + n as u64 {
                continue;
            }
            let i = (index - self.ahead_first) as usize;
            let w = (i + 1) as f32 / (n + 1) as f32;
            let old = &self.ahead[i * ch..(i + 1) * ch];
            for (o, &p) in self.out[j * ch..(j + 1) * ch].iter_mut().zip(old) {
                *o = p + w * (*o - p);
            }
        }
    }

    fn arrival_of(&mut self, sample_end: u64) -> Option<Instant> {
        while let Some(&(end, _)) = self.arrivals.front() {
            if end >= sample_end {
                break;
            }
            self.arrivals.pop_front();
        }
        self.arrivals.front().map(|&(_, t)| t)
    }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::plan::Preset;

    /// A model whose output is a function of the audio under each frame and of its context, so
    /// tests can check what the scheduler hands over.
    struct Probe {
        layout: Arc<Layout>,
        multiple: usize,
        audio_ctx: u64,
        /// (first_frame, frames, context_frames) of every window.
        seen: Vec<(u64, usize, usize)>,
        context_ok: bool,
        last: std::collections::HashMap<u64, Vec<f32>>,
        min_window: usize,
        stream_window: usize,
    }

    impl Probe {
        fn new(multiple: usize) -> Self {
            Self {
                layout: Arc::new(Layout::arkit()),
                multiple,
                audio_ctx: 800,
                seen: vec![],
                context_ok: true,
                last: Default::default(),
                min_window: multiple,
                stream_window: 0,
            }
        }
        fn value(audio: &[f32], audio_start: u64, frame: u64, c: usize) -> f32 {
            let a = sample_of_frame(frame);
            let b = sample_of_frame(frame + 1);
            let lo = (a.max(audio_start) - audio_start) as usize;
            let hi = ((b - audio_start) as usize).min(audio.len());
            let e: f32 = audio[lo..hi].iter().map(|x| x * x).sum();
            e + c as f32 * 1e-3 + frame as f32
        }
    }

    impl WindowModel for Probe {
        fn layout(&self) -> Arc<Layout> {
            self.layout.clone()
        }
        fn frame_multiple(&self) -> usize {
            self.multiple
        }
        fn min_window(&self) -> usize {
            self.min_window
        }
        fn stream_window(&self) -> usize {
            self.stream_window
        }
        fn audio_context_samples(&self) -> u64 {
            self.audio_ctx
        }
        fn generate(&mut self, req: &WindowRequest<'_>, out: &mut [f32]) -> Result<()> {
            let ch = self.layout.len();
            assert_eq!(
                req.audio_start + req.audio.len() as u64,
                sample_of_frame(req.first_frame + req.frames as u64)
            );
            assert!(req.audio_start + self.audio_ctx >= sample_of_frame(req.first_frame));
            self.seen
                .push((req.first_frame, req.frames, req.context_frames));
            for j in 0..req.frames {
                let f = req.first_frame + j as u64;
                for c in 0..ch {
                    out[j * ch + c] = Self::value(req.audio, req.audio_start, f, c);
                }
                if j < req.context_frames {
                    let sent = &req.context[j * ch..(j + 1) * ch];
                    if self.last.get(&f).map(|v| v.as_slice()) != Some(sent) {
                        self.context_ok = false;
                    }
                }
                self.last.insert(f, out[j * ch..(j + 1) * ch].to_vec());
            }
            Ok(())
        }
        fn reset(&mut self) {
            self.seen.clear();
            self.last.clear();
        }
    }

    #[test]
    fn short_plans_get_context_up_to_the_models_minimum_window() {
        let mut probe = Probe::new(4);
        probe.min_window = 16;
        let plan = WindowPlan::new(2, 2, 0, 4).unwrap(); // window 4
        let mut s = Scheduler::new(probe, plan).unwrap();
        let p = s.plan();
        assert_eq!((p.context, p.hop, p.lookahead, p.window()), (14, 2, 0, 16));
        // Adaptation's plans are fitted too; long enough ones are left alone.
        s.set_plan(WindowPlan::new(2, 4, 2, 4).unwrap()).unwrap();
        assert_eq!(s.plan().window(), 16);
        s.set_plan(WindowPlan::new(10, 8, 2, 4).unwrap()).unwrap();
        assert_eq!(s.plan().context, 10);
        let audio = speechish(16_000);
        for b in audio.chunks(700) {
            s.push_audio(b, &mut |_| {}).unwrap();
        }
        assert!(s.model_mut().seen.iter().all(|w| w.1 >= 16));
    }

    fn speechish(n: usize) -> Vec<f32> {
        (0..n)
            .map(|i| ((i as f32 * 0.01).sin() * (i as f32 * 0.0003).cos()) * 0.5)
            .collect()
    }

    fn run(
        plan: WindowPlan,
        multiple: usize,
        audio: &[f32],
        block: usize,
    ) -> (Vec<Committed>, Scheduler<Probe>) {
        let mut s = Scheduler::new(Probe::new(multiple), plan).unwrap();
        let mut got = vec![];
        for b in audio.chunks(block) {
            s.push_audio(b, &mut |c| got.push(c)).unwrap();
        }
        s.flush(&mut |c| got.push(c)).unwrap();
        (got, s)
    }

    #[test]
    fn every_frame_once_in_order_whatever_the_blocks() {
        for preset in Preset::ALL {
            for multiple in [1, 4, 8] {
                let plan = WindowPlan::from_preset(preset, multiple).unwrap();
                for n in [1usize, 533, 534, 16_000, 40_001] {
                    let audio = speechish(n);
                    let mut reference: Option<Vec<Vec<f32>>> = None;
                    for block in [1usize, 64, 1000, 7919] {
                        let (got, s) = run(plan, multiple, &audio, block);
                        assert_eq!(
                            got.len() as u64,
                            frames_for_samples(n as u64),
                            "{preset:?} n={n}"
                        );
                        for (i, c) in got.iter().enumerate() {
                            assert_eq!(c.frame.index(), i as u64);
                            assert_eq!(c.frame.time(), i as f64 / 30.0);
                        }
                        assert!(s.model.context_ok, "context differs from what was sent");
                        assert_eq!(s.max_context_deviation(), 0.0);
                        for &(_, w, _) in &s.model.seen {
                            assert_eq!(w, plan.window());
                        }
                        // Frames do not depend on how the audio was chunked.
                        let vals: Vec<Vec<f32>> =
                            got.iter().map(|c| c.frame.values().to_vec()).collect();
                        match &reference {
                            None => reference = Some(vals),
                            Some(r) => assert_eq!(r, &vals, "{preset:?} n={n} block={block}"),
                        }
                    }
                }
            }
        }
    }

    /// Each window predicts the value of its own index for every frame: consecutive windows
    /// disagree by 1 everywhere, the worst case for a seam.
    struct Stepper {
        layout: Arc<Layout>,
    }

    impl WindowModel for Stepper {
        fn layout(&self) -> Arc<Layout> {
            self.layout.clone()
        }
        fn frame_multiple(&self) -> usize {
            1
        }
        fn generate(&mut self, req: &WindowRequest<'_>, out: &mut [f32]) -> Result<()> {
            out.fill(req.window_index as f32);
            Ok(())
        }
        fn reset(&mut self) {}
    }

    #[test]
    fn crossfade_ramps_from_the_previous_lookahead() {
        let plan = WindowPlan::new(4, 3, 2, 1).unwrap();
        // `None`: the scheduler's default.
        let committed = |crossfade: Option<usize>| {
            let model = Stepper {
                layout: Arc::new(Layout::arkit()),
            };
            let mut s = Scheduler::new(model, plan).unwrap();
            if let Some(n) = crossfade {
                s.set_crossfade(n);
            }
            let mut got: Vec<f32> = vec![];
            s.push_audio(&speechish(16_000), &mut |c| got.push(c.frame.values()[0]))
                .unwrap();
            got
        };
        let plain = committed(Some(0));
        let faded = committed(Some(usize::MAX));
        assert_eq!(plain.len(), faded.len());
        assert_eq!(faded, committed(Some(2)), "no longer than the lookahead");
        // The first window (no context yet) commits 7 frames, later ones 3. Without: steps of
        // 1 at every boundary. With: window k's first frames go (k-1) + 1/3, (k-1) + 2/3, then
        // k (lookahead 2 -> weights 1/3, 2/3).
        let third = 1.0 / 3.0;
        assert_eq!(
            &plain[..13],
            &[0., 0., 0., 0., 0., 0., 0., 1., 1., 1., 2., 2., 2.]
        );
        let mut want = vec![0f32; 7];
        want.extend([third, 2. * third, 1., 1. + third, 1. + 2. * third, 2.]);
        for (g, w) in faded[..13].iter().zip(&want) {
            assert!((g - w).abs() < 1e-6, "{:?}", &faded[..13]);
        }
        let jump = |v: &[f32]| {
            v.windows(2)
                .map(|p| (p[1] - p[0]).abs())
                .fold(0f32, f32::max)
        };
        assert!(jump(&faded) < 0.34 && jump(&plain) == 1.0);
        // Over one frame (the default): (k-1) + 1/2, then k.
        let one = committed(Some(1));
        let mut want = vec![0f32; 7];
        want.extend([0.5, 1., 1., 1.5, 2., 2.]);
        assert_eq!(&one[..13], &want[..], "{:?}", &one[..13]);
        assert_eq!(committed(None), committed(Some(CROSSFADE_FRAMES)));
    }

    #[test]
    fn windows_overlap_by_the_context() {
        let plan = WindowPlan::new(10, 4, 2, 8).unwrap();
        let (_, s) = run(plan, 8, &speechish(32_000), 512);
        let seen = &s.model.seen;
        assert_eq!(seen[0], (0, 16, 0));
        // First window commits C + H = 14 frames; the next starts C = 10 frames earlier.
        assert_eq!(seen[1], (4, 16, 10));
        assert_eq!(seen[2], (8, 16, 10));
        for w in seen.windows(2).skip(1) {
            assert_eq!(w[1].0 - w[0].0, 4);
        }
    }

    #[test]
    fn a_stream_window_grows_the_context_as_frames_are_sent() {
        let plan = WindowPlan::new(10, 4, 2, 8).unwrap();
        let mut probe = Probe::new(8);
        probe.stream_window = 30; // rounded up to 32
        let mut s = Scheduler::new(probe, plan).unwrap();
        let p = s.plan();
        assert_eq!((p.context, p.hop, p.lookahead, p.window()), (26, 4, 2, 32));
        let mut first_at = None;
        let audio = speechish(32_000);
        let mut pushed = 0;
        for b in audio.chunks(160) {
            pushed += b.len();
            s.push_audio(b, &mut |_| {
                first_at.get_or_insert(pushed);
            })
            .unwrap();
        }
        // The first window is the plan's own (16 frames), so the first frame waits no longer
        // than without a stream window: for the block that completes frame 16's audio.
        assert_eq!(
            first_at,
            Some(sample_of_frame(16).div_ceil(160) as usize * 160)
        );
        let seen = &s.model.seen;
        // Then the window takes in the frames sent (rounded up to the multiple, the surplus
        // committed) until the context is full, and moves on by the hop.
        assert_eq!(
            &seen[..4],
            &[(0, 16, 0), (0, 24, 14), (0, 32, 22), (4, 32, 26)]
        );
        for w in seen[3..].windows(2) {
            assert_eq!((w[1].0 - w[0].0, w[1].1, w[1].2), (4, 32, 26));
        }
        assert!(s.model.context_ok);
        // A new plan with more context ramps up the same way, from its own window.
        s.set_plan(WindowPlan::new(20, 4, 0, 8).unwrap()).unwrap();
        let before = s.model.seen.len();
        s.push_audio(&speechish(8_000), &mut |_| {}).unwrap();
        let (_, w, ctx) = s.model.seen[before];
        assert_eq!(
            (w, ctx),
            (32, 26),
            "the context there is, still under the new 28"
        );
        let (_, w, ctx) = *s.model.seen.last().unwrap();
        assert_eq!((w, ctx), (32, 28));
    }

    #[test]
    fn history_stays_bounded() {
        let plan = WindowPlan::from_preset(Preset::Balanced, 8).unwrap();
        let mut s = Scheduler::new(Probe::new(8), plan).unwrap();
        let block = speechish(1024);
        let mut n = 0;
        for _ in 0..2_000 {
            s.push_audio(&block, &mut |_| n += 1).unwrap();
            s.model.last.clear();
            assert!(
                s.history.len() < 16_000,
                "history grew to {}",
                s.history.len()
            );
        }
        assert!(n > 3_000);
    }

    #[test]
    fn reset_starts_again_at_zero() {
        let plan = WindowPlan::from_preset(Preset::LowLatency, 4).unwrap();
        let mut s = Scheduler::new(Probe::new(4), plan).unwrap();
        let mut got = vec![];
        s.push_audio(&speechish(8000), &mut |c| got.push(c.frame.index()))
            .unwrap();
        s.flush(&mut |c| got.push(c.frame.index())).unwrap();
        assert!(s.push_audio(&[0.0], &mut |_| {}).is_err());
        s.reset();
        let mut again = vec![];
        s.push_audio(&speechish(8000), &mut |c| again.push(c.frame.index()))
            .unwrap();
        s.flush(&mut |c| again.push(c.frame.index())).unwrap();
        assert_eq!(got, again);
    }

    #[test]
    fn a_model_that_breaks_context_is_measured_and_overruled() {
        struct Drifty(Arc<Layout>);
        impl WindowModel for Drifty {
            fn layout(&self) -> Arc<Layout> {
                self.0.clone()
            }
            fn frame_multiple(&self) -> usize {
                1
            }
            fn generate(&mut self, req: &WindowRequest<'_>, out: &mut [f32]) -> Result<()> {
                out.iter_mut().for_each(|v| *v = req.window_index as f32);
                Ok(())
            }
            fn reset(&mut self) {}
        }
        let plan = WindowPlan::new(2, 2, 0, 1).unwrap();
        let mut s = Scheduler::new(Drifty(Arc::new(Layout::arkit())), plan).unwrap();
        let mut got = vec![];
        s.push_audio(&speechish(16_000), &mut |c| got.push(c.frame.values()[0]))
            .unwrap();
        assert_eq!(s.max_context_deviation(), 1.0);
        // Frames are sent as the window that committed them produced them.
        assert_eq!(&got[..6], &[0.0, 0.0, 0.0, 0.0, 1.0, 1.0]);
    }

    #[test]
    fn non_finite_model_output_is_an_error_naming_the_channel() {
        struct Nan(Arc<Layout>);
        impl WindowModel for Nan {
            fn layout(&self) -> Arc<Layout> {
                self.0.clone()
            }
            fn frame_multiple(&self) -> usize {
                1
            }
            fn generate(&mut self, _: &WindowRequest<'_>, out: &mut [f32]) -> Result<()> {
                out[3] = f32::NAN;
                Ok(())
            }
            fn reset(&mut self) {}
        }
        let mut s = Scheduler::new(
            Nan(Arc::new(Layout::arkit())),
            WindowPlan::new(0, 4, 0, 1).unwrap(),
        )
        .unwrap();
        let err = s
            .push_audio(&speechish(16_000), &mut |_| {})
            .unwrap_err()
            .to_string();
        assert!(err.contains("frame 0"), "{err}");
    }
}
