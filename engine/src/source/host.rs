//! The plugin's ring: a host's `process` hands a mono downmix and transport messages to
//! [`HostRing`] (lock-free, allocation-free), and the run loop reads them back through
//! [`HostSource`].
//!
//! Between the two an ingest thread drains the ring as fast as `process` fills it (repairs bad
//! samples, resamples to the model clock) and queues the result, so that even an offline render
//! far faster than real time does not overflow the ring; in an offline render the queue simply
//! grows while the models catch up.

use std::collections::VecDeque;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TryRecvError};
use facecast_protocol::clock::{FPS, SAMPLE_RATE};

use super::{Arrival, Event, InputStats, Placement, Segment, Source};
use crate::audio::{sanitize, StreamResampler};
use crate::Result;

/// A message from `process` to the engine, placed at a position of the mono stream (samples
/// handed over plus samples dropped), so the engine applies it between exactly the right samples.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Control {
    /// A new animation stream starts here (activation, reset, transport start or jump). `host_pos`
    /// is the host's timeline position of this sample when the transport plays and says.
    Restart {
        /// Stream position.
        at: u64,
        /// Whether the transport plays.
        playing: bool,
        /// The host's timeline position of this sample, in samples.
        host_pos: Option<i64>,
        /// Wall clock (ns since the Unix epoch) when the sample reached the plugin.
        wall_ns: u64,
    },
    /// The transport stopped: the stream so far ends here and its last frames are sent.
    End {
        /// Stream position.
        at: u64,
    },
    /// Sample `at` reached the plugin at this wall-clock time (time tags follow the wall clock).
    Anchor {
        /// Stream position.
        at: u64,
        /// Wall clock, ns since the Unix epoch.
        wall_ns: u64,
    },
    /// The ring was full: `samples` samples from `at` were dropped; the engine puts silence in
    /// their place so the animation keeps time with the host.
    Gap {
        /// Stream position of the first dropped sample.
        at: u64,
        /// How many were dropped.
        samples: u64,
    },
}

impl Control {
    /// The stream position the message applies at.
    pub fn at(&self) -> u64 {
        match *self {
            Control::Restart { at, .. }
            | Control::End { at }
            | Control::Anchor { at, .. }
            | Control::Gap { at, .. } => at,
        }
    }
}

/// Wall-clock nanoseconds since the Unix epoch (a vDSO read: no lock, no allocation).
pub fn wall_ns() -> u64 {
    SystemTime::now()
        .duration_since(UNIX_EPOCH)
        .map(|d| d.as_nanos() as u64)
        .unwrap_or(0)
}

/// The audio thread's end of the plugin's ring. Every method is real-time safe: no allocation,
/// no lock, no wait; when a ring is full, samples are dropped (and announced as a gap) and
/// controls are reported lost.
pub struct HostRing {
    audio: rtrb::Producer<f32>,
    controls: rtrb::Producer<Control>,
    /// Mono samples handed over or dropped so far (the stream position controls refer to).
    pos: u64,
    /// Samples dropped and not yet announced.
    gap: u64,
}

impl HostRing {
    /// A ring of `audio_slots` mono samples and `control_slots` messages, and the consumer ends
    /// that [`HostSource::start`] takes.
    pub fn new(
        audio_slots: usize,
        control_slots: usize,
    ) -> (Self, rtrb::Consumer<f32>, rtrb::Consumer<Control>) {
        let (audio, audio_rx) = rtrb::RingBuffer::new(audio_slots);
        let (controls, controls_rx) = rtrb::RingBuffer::new(control_slots);
        (
            Self {
                audio,
                controls,
                pos: 0,
                gap: 0,
            },
            audio_rx,
            controls_rx,
        )
    }

    /// Samples handed over or dropped so far.
    pub fn pos(&self) -> u64 {
        self.pos
    }

    /// Samples dropped and not yet announced (0 while the ring keeps up).
    pub fn pending_gap(&self) -> u64 {
        self.gap
    }

    /// Free control slots.
    pub fn control_slots(&self) -> usize {
        self.controls.slots()
    }

    /// Queues a control. A pending gap is announced first, so that controls and samples reach
    /// the engine in stream order. False when the control ring was full (the control is lost).
    pub fn control(&mut self, c: Control) -> bool {
        self.announce_gap() && self.controls.push(c).is_ok()
    }

    /// Tells the engine about samples dropped since the last announcement; false when the
    /// control ring is full (the gap stays pending).
    pub fn announce_gap(&mut self) -> bool {
        if self.gap == 0 {
            return true;
        }
        let at = self.pos - self.gap;
        let samples = self.gap;
        if self.controls.push(Control::Gap { at, samples }).is_err() {
            return false;
        }
        self.gap = 0;
        true
    }

    /// Hands the block's mono downmix to the ring; returns the samples it had no room for.
    pub fn hand_over(&mut self, channels: &[&mut [f32]]) -> u64 {
        let n = channels.first().map_or(0, |c| c.len());
        // While samples are being dropped the gap stays open; once there is room again it is
        // announced and the samples follow it.
        let room = self.audio.slots();
        let fit = if room > 0 && self.announce_gap() {
            n.min(room)
        } else {
            0
        };
        if let Ok(chunk) = self.audio.write_chunk_uninit(fit) {
            let scale = 1.0 / channels.len().max(1) as f32;
            // Subnormal input is zeroed with bit tests before any arithmetic touches it: on many
            // CPUs an add or multiply on a subnormal takes a slow path many times as long.
            let flush = |x: f32| if x.is_subnormal() { 0.0 } else { x };
            chunk.fill_from_iter(
                (0..fit).map(|i| channels.iter().map(|c| flush(c[i])).sum::<f32>() * scale),
            );
        }
        self.pos += n as u64;
        let lost = (n - fit) as u64;
        self.gap += lost;
        lost
    }
}

/// What the plugin tells the engine's side of the ring, and is told by it. Called from the
/// ingest and engine threads, never from `process`.
pub trait HostLink: Send + Sync {
    /// The latency `process` applies and reports now, in host samples (for the time tags).
    fn latency_samples(&self) -> u32;
    /// Test hook: while true the ingest thread stops reading the ring (a stalled worker).
    fn ingest_paused(&self) -> bool {
        false
    }
    /// Something the user should know (a warning for the host's log).
    fn warn(&self, message: &str);
    /// Model-rate samples skipped to catch up with real time.
    fn skipped(&self, _samples: u64) {}
}

/// Fixed facts of one activation.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct HostSetup {
    /// The host's sample rate.
    pub sample_rate: u32,
    /// Offline render: never skip audio to catch up, never rely on the wall clock.
    pub offline: bool,
}

/// What ingest hands to the engine, in stream order.
enum Item {
    Audio(Vec<f32>, Instant),
    /// Audio dropped to catch up (model-rate samples), in its place in the stream.
    Skip(u64),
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

/// The engine's end of the plugin's ring.
pub struct HostSource {
    setup: HostSetup,
    link: Arc<dyn HostLink>,
    rx: Receiver<Item>,
    ingest: Option<JoinHandle<()>>,
    abort: Arc<AtomicBool>,
    disconnected: bool,
    backlog: VecDeque<Item>,
    backlog_samples: u64,
    anchors: VecDeque<(u64, u64)>,
    /// Model-rate samples since the last restart, and the host-rate position of that restart.
    fed_since_restart: u64,
    restart_at: u64,
    playing: bool,
    host_pos_at_restart: Option<i64>,
    received: u64,
    pace: Pace,
    /// Whether the user was told that the host renders faster than real time.
    told_rendering: bool,
}

/// Anchors kept behind the oldest frame still to come.
const ANCHORS_KEPT: usize = 64;

/// Audio delivered ahead of the wall clock (seconds) past which the host is rendering offline,
/// whatever mode it set: a real-time host is never more than a block or two ahead. Hosts signal
/// an export in each process call, and a plugin wrapper may keep the mode of an earlier one.
pub const RENDER_LEAD_S: f64 = 1.0;
/// The lead below which a host found rendering is taken to play in real time again.
const REAL_TIME_LEAD_S: f64 = 0.25;

/// How long (seconds of wall time) the lead remembers: an interface whose clock runs a little
/// fast against the system's (1 % is far more than any drifts) adds at most 1 % of this.
const LEAD_MEMORY_S: f64 = 10.0;

/// How far the host's audio runs ahead of the wall clock, from the (position, wall time) pairs
/// `process` stamps on restarts and anchors: the audio between two minus the wall time between
/// them, summed with a memory of [`LEAD_MEMORY_S`] and never below zero (a stall banks no credit,
/// a clock stepped back adds at most one anchor's audio).
#[derive(Debug, Default)]
struct Pace {
    lead_s: f64,
    last: Option<(u64, u64)>,
    rendering: bool,
}

impl Pace {
    fn anchor(&mut self, at: u64, wall_ns: u64, sample_rate: u32) {
        // Whether this stretch came at least twice as fast as real time: a render that restarts
        // (a jump resets the lead) stays a render.
        let mut fast = false;
        if let Some((p0, w0)) = self.last {
            let audio_s = at.saturating_sub(p0) as f64 / sample_rate as f64;
            let wall_s = wall_ns.saturating_sub(w0) as f64 * 1e-9;
            let leak = (-wall_s / LEAD_MEMORY_S).exp();
            self.lead_s = (self.lead_s * leak + audio_s - wall_s).max(0.0);
            fast = audio_s > 2.0 * wall_s;
        }
        self.last = Some((at, wall_ns));
        if self.lead_s > RENDER_LEAD_S {
            self.rendering = true;
        } else if self.lead_s < REAL_TIME_LEAD_S && !fast {
            self.rendering = false;
        }
    }

    fn restart(&mut self, at: u64, wall_ns: u64) {
        self.lead_s = 0.0;
        self.last = Some((at, wall_ns));
    }
}

impl HostSource {
    /// Starts the ingest thread on the consumer ends of a [`HostRing`]. The stream ends when the
    /// ring's producers are dropped (deactivation) and everything queued was read, or at
    /// [`HostSource::abort_handle`].
    pub fn start(
        setup: HostSetup,
        audio: rtrb::Consumer<f32>,
        controls: rtrb::Consumer<Control>,
        link: Arc<dyn HostLink>,
    ) -> std::io::Result<Self> {
        let abort = Arc::new(AtomicBool::new(false));
        let (tx, rx) = crossbeam_channel::unbounded();
        let ingest = {
            let (abort, link) = (abort.clone(), link.clone());
            std::thread::Builder::new()
                .name("facecast-ingest".into())
                .spawn(move || ingest(setup, audio, controls, tx, &*link, &abort))?
        };
        Ok(Self {
            setup,
            link,
            rx,
            ingest: Some(ingest),
            abort,
            disconnected: false,
            backlog: VecDeque::new(),
            backlog_samples: 0,
            anchors: VecDeque::new(),
            fed_since_restart: 0,
            restart_at: 0,
            playing: false,
            host_pos_at_restart: None,
            received: 0,
            pace: Pace::default(),
            told_rendering: false,
        })
    }

    /// Set to stop the ingest thread at once (the queued audio is then left unread).
    pub fn abort_handle(&self) -> Arc<AtomicBool> {
        self.abort.clone()
    }

    /// Whether the host has ended the stream (deactivated); queued audio may still be left.
    pub fn is_disconnected(&self) -> bool {
        self.disconnected
    }

    /// Whether the host's transport plays at the point the stream has reached.
    pub fn playing(&self) -> bool {
        self.playing
    }

    fn queue(&mut self, item: Item) {
        match &item {
            Item::Audio(x, _) => self.backlog_samples += x.len() as u64,
            Item::Restart { at, wall_ns, .. } => self.pace.restart(*at, *wall_ns),
            Item::Anchor { at, wall_ns } => {
                self.pace
                    .anchor(*at, *wall_ns, self.setup.sample_rate.max(1));
                if self.pace.rendering && !self.told_rendering {
                    self.told_rendering = true;
                    self.link.warn(
                        "facecast: the host delivers audio faster than real time: treated as an \
                         offline render (no audio skipped, frames sent at once)",
                    );
                }
            }
            _ => {}
        }
        self.backlog.push_back(item);
    }

    fn drain_channel(&mut self) {
        loop {
            match self.rx.try_recv() {
                Ok(item) => self.queue(item),
                Err(TryRecvError::Empty) => break,
                Err(TryRecvError::Disconnected) => {
                    self.disconnected = true;
                    break;
                }
            }
        }
    }

    /// Host-rate stream position after `fed` model-rate samples since the last restart.
    fn host_pos_of(&self, fed: u64) -> u64 {
        self.restart_at + fed * self.setup.sample_rate as u64 / SAMPLE_RATE as u64
    }
}

impl Source for HostSource {
    fn next(&mut self, out: &mut Vec<f32>) -> Result<Event> {
        self.drain_channel();
        loop {
            match self.backlog.pop_front() {
                Some(Item::Audio(x, at)) => {
                    self.backlog_samples -= x.len() as u64;
                    self.fed_since_restart += x.len() as u64;
                    self.received += x.len() as u64;
                    out.extend_from_slice(&x);
                    let arrival = self.real_time().then_some(Arrival {
                        through: self.fed_since_restart,
                        at,
                    });
                    return Ok(Event::Audio { arrival });
                }
                Some(Item::Skip(n)) => {
                    self.fed_since_restart += n;
                    return Ok(Event::Skipped(n));
                }
                Some(Item::Restart {
                    at,
                    playing,
                    host_pos,
                    wall_ns,
                }) => {
                    self.restart_at = at;
                    self.fed_since_restart = 0;
                    self.playing = playing;
                    self.host_pos_at_restart = host_pos;
                    self.anchors.clear();
                    self.anchors.push_back((at, wall_ns));
                    return Ok(Event::Restart);
                }
                Some(Item::End) => {
                    self.playing = false;
                    self.host_pos_at_restart = None;
                    return Ok(Event::End);
                }
                Some(Item::Anchor { at, wall_ns }) => {
                    self.anchors.push_back((at, wall_ns));
                    while self.anchors.len() > ANCHORS_KEPT {
                        self.anchors.pop_front();
                    }
                }
                None if self.disconnected => return Ok(Event::Finished),
                None => {
                    match self.rx.recv_timeout(Duration::from_millis(5)) {
                        Ok(item) => self.queue(item),
                        Err(RecvTimeoutError::Timeout) => return Ok(Event::Idle),
                        Err(RecvTimeoutError::Disconnected) => self.disconnected = true,
                    }
                    self.drain_channel();
                }
            }
        }
    }

    fn real_time(&self) -> bool {
        !self.setup.offline && !self.pace.rendering
    }

    fn backlog_s(&self) -> f64 {
        self.backlog_samples as f64 / SAMPLE_RATE as f64
    }

    fn skip_backlog(&mut self) -> u64 {
        // Markers stay in order; only the audio is dropped, and counted so that the timeline
        // stays right.
        let mut skipped = 0;
        for item in self.backlog.iter_mut() {
            if let Item::Audio(x, _) = item {
                let n = x.len() as u64;
                skipped += n;
                *item = Item::Skip(n);
            }
        }
        self.backlog_samples = 0;
        if skipped > 0 {
            self.link.skipped(skipped);
        }
        skipped
    }

    fn segment(&self, offset: u64) -> Segment {
        let start = self.host_pos_of(offset);
        let sr = self.setup.sample_rate as f64;
        let time0 = match (self.playing, self.host_pos_at_restart) {
            (true, Some(p)) => (p as f64 + (start - self.restart_at) as f64) / sr,
            _ => 0.0,
        };
        Segment {
            start,
            time0,
            index0: (time0.max(0.0) * FPS as f64).round() as u64,
        }
    }

    fn place(&self, seg: &Segment, k: u64) -> Placement {
        let time = seg.time0 + k as f64 / FPS as f64;
        // The frame's sound is heard when its first sample leaves the plugin's delay line.
        let sr = self.setup.sample_rate as f64;
        let at = seg.start + k * self.setup.sample_rate as u64 / FPS as u64;
        let (apos, awall) = self
            .anchors
            .iter()
            .rev()
            .find(|(p, _)| *p <= at)
            .or(self.anchors.front())
            .copied()
            .unwrap_or((seg.start, wall_ns()));
        let latency = self.link.latency_samples();
        let heard_s = (at as f64 - apos as f64 + latency as f64) / sr;
        Placement {
            index: seg.index0 + k,
            time: time.max(0.0),
            stamp: UNIX_EPOCH
                + Duration::from_nanos(awall)
                + Duration::from_secs_f64(heard_s.max(0.0)),
        }
    }

    fn stats(&self) -> InputStats {
        InputStats {
            audio_s: self.received as f64 / SAMPLE_RATE as f64,
            ..InputStats::default()
        }
    }
}

impl Drop for HostSource {
    fn drop(&mut self) {
        self.abort.store(true, Ordering::Release);
        if let Some(h) = self.ingest.take() {
            let _ = h.join();
        }
    }
}

fn ingest(
    setup: HostSetup,
    mut audio: rtrb::Consumer<f32>,
    mut controls: rtrb::Consumer<Control>,
    tx: Sender<Item>,
    link: &dyn HostLink,
    abort: &AtomicBool,
) {
    let mut resampler = match StreamResampler::new(setup.sample_rate, SAMPLE_RATE) {
        Ok(r) => Some(r),
        Err(e) => {
            link.warn(&format!("facecast: {e}"));
            None
        }
    };
    let mut raw = vec![0.0f32; 8192];
    let mut out = Vec::new();
    let mut pos = 0u64;
    let push = |x: &[f32], r: &mut Option<StreamResampler>, out: &mut Vec<f32>| {
        if let Some(r) = r.as_mut() {
            if let Err(e) = r.push(x, out) {
                link.warn(&format!("facecast: resampling: {e}"));
            }
        }
    };
    let audio_item = |out: &mut Vec<f32>| Item::Audio(std::mem::take(out), Instant::now());
    while !abort.load(Ordering::Acquire) {
        if link.ingest_paused() {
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
            if !out.is_empty() && tx.send(audio_item(&mut out)).is_err() {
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
                    Item::Restart {
                        at: pos,
                        playing,
                        host_pos,
                        wall_ns,
                    }
                }
                Control::End { .. } => {
                    if let Some(r) = resampler.as_mut() {
                        if let Err(e) = r.flush(&mut out) {
                            link.warn(&format!("facecast: resampling: {e}"));
                        }
                        r.reset();
                    }
                    let _ = tx.send(audio_item(&mut out));
                    Item::End
                }
                Control::Anchor { wall_ns, .. } => Item::Anchor { at: pos, wall_ns },
                Control::Gap { samples, .. } => {
                    link.warn(&format!(
                        "facecast: cannot keep up{}: {samples} samples did not fit the ring and \
                         are animated as silence",
                        if setup.offline {
                            " with the offline render"
                        } else {
                            ""
                        }
                    ));
                    // Silence of the same length keeps every later frame on the host's clock.
                    let zeros = [0.0f32; 1024];
                    let mut left = samples;
                    while left > 0 {
                        let m = left.min(zeros.len() as u64) as usize;
                        push(&zeros[..m], &mut resampler, &mut out);
                        left -= m as u64;
                    }
                    pos += samples;
                    audio_item(&mut out)
                }
            };
            if tx.send(item).is_err() {
                return;
            }
            continue;
        }
        if audio.is_abandoned() && audio.is_empty() && controls.is_empty() {
            // Deactivated: the last frames still go out.
            if let Some(r) = resampler.as_mut() {
                let _ = r.flush(&mut out);
            }
            let _ = tx.send(audio_item(&mut out));
            let _ = tx.send(Item::End);
            return;
        }
        std::thread::sleep(Duration::from_millis(1));
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    const SR: u32 = 48_000;
    /// Anchors every 0.25 s of audio, `speed` times faster than real time, from (`at`, `wall`).
    fn anchors(p: &mut Pace, at: &mut u64, wall: &mut u64, speed: f64, n: usize) -> Vec<bool> {
        (0..n)
            .map(|_| {
                *at += SR as u64 / 4;
                *wall += (0.25e9 / speed) as u64;
                p.anchor(*at, *wall, SR);
                p.rendering
            })
            .collect()
    }

    #[test]
    fn a_host_faster_than_real_time_is_rendering_and_a_real_time_one_never() {
        let (mut at, mut wall) = (0u64, 1_000_000_000u64);
        let mut p = Pace::default();
        p.restart(at, wall);
        // Real time, and a little fast or slow (a drifting sound card), for hours: never a render.
        for (speed, n) in [(1.0, 400), (1.01, 400), (0.99, 400), (1.0001, 100_000)] {
            assert!(!anchors(&mut p, &mut at, &mut wall, speed, n).contains(&true));
        }
        assert!(p.lead_s < 0.11, "{}", p.lead_s);
        // A stall of 3 s, then the host goes on in real time: no credit was banked.
        wall += 3_000_000_000;
        assert!(!anchors(&mut p, &mut at, &mut wall, 1.0, 40).contains(&true));
        // A clock stepped back by 10 s adds at most one anchor's audio.
        wall -= 10_000_000_000;
        assert!(!anchors(&mut p, &mut at, &mut wall, 1.0, 40).contains(&true));
        // 100× real time: a render once the lead passes 1 s (after 1–1.25 s of audio; what is
        // left of the stepped clock's 0.25 s may bring it one anchor forward).
        let r = anchors(&mut p, &mut at, &mut wall, 100.0, 10);
        assert!(matches!(r.iter().position(|&x| x), Some(3 | 4)), "{r:?}");
        assert!(r[4..].iter().all(|&x| x), "{r:?}");
        // A jump restarts the stream mid-render: still a render.
        p.restart(at, wall);
        assert!(anchors(&mut p, &mut at, &mut wall, 100.0, 10)
            .iter()
            .all(|&x| x));
        // The render ends; after a pause the host plays in real time again.
        wall += 30_000_000_000;
        let r = anchors(&mut p, &mut at, &mut wall, 1.0, 4);
        assert!(!r[0] && !r[3], "{r:?}");
    }
}
