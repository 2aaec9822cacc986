//! The OSC sender thread (it also sends Live Link Face packets, Unreal's own face-capture
//! format, to destinations that ask for it). The engine hands frames over a bounded channel and
//! never waits: if the sender falls behind, frames for it are dropped and counted. The thread
//! times each frame ([`SendMode`]: paced at 30 fps by default, see [`super::pacing`]).
//!
//! Every destination has its own non-blocking UDP socket of its address family (so IPv4 and
//! IPv6 receivers can be served together), *connected* to it, so that the OS reports what it
//! knows about that receiver. What is and is not detected ([`DestinationReport`]):
//!
//! - a datagram the OS refuses to send (no route, a broadcast address without permission, a
//!   full buffer, an address family the host lacks) is a failure of its frame;
//! - an ICMP "port unreachable" answer (nothing listening at that port) is a failure of the
//!   frame it answers: on loopback it is back before the send returns, so it is counted for that
//!   frame; from another host it arrives later and is counted for the frame sent before it was
//!   seen. Linux rate-limits ICMP answers from other hosts (about one a second by default), so a
//!   remote closed port shows as some frames refused, not all;
//! - a receiver that silently drops datagrams, a firewall that sends no ICMP, or a datagram lost
//!   on the way cannot be detected by a UDP sender: those frames count as sent.
//!
//! Failures are counted per destination and never stop the stream. Every frame goes out with
//! the stream id of its segment (PROTOCOL.md §1.2), which the engine changes whenever the frame
//! clock starts again; Live Link Face packets have no place for one.

use std::collections::VecDeque;
use std::io::ErrorKind;
use std::net::{Ipv4Addr, Ipv6Addr, SocketAddr, ToSocketAddrs, UdpSocket};
use std::sync::atomic::{AtomicU64, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime, UNIX_EPOCH};

use crossbeam_channel::{Receiver, RecvTimeoutError, Sender, TrySendError};
use facecast_protocol::livelink::{device_id_for, LiveLinkPacket};
use facecast_protocol::osc::{Encoder, NtpTime, OscConfig};
use facecast_protocol::Frame;

use super::pacing::{Pacer, PacerConfig, SendMode};
use crate::{Error, Result};

/// What a receiver reads.
#[derive(Debug, Clone)]
enum Wire {
    /// An OSC profile.
    Osc(OscConfig),
    /// Live Link Face packets for this subject name.
    LiveLink { subject: String, device_id: String },
}

/// One receiver and the format it reads.
#[derive(Debug, Clone)]
pub struct OscDestination {
    addr: SocketAddr,
    wire: Wire,
}

impl Wire {
    /// What the receiver reads, as the summary names it (`arkit`, `vmc`, `livelink`, ...).
    fn label(&self) -> String {
        match self {
            Wire::Osc(c) => c.profile.profile().to_string(),
            Wire::LiveLink { .. } => "livelink".to_string(),
        }
    }
}

fn resolve(target: &str) -> Result<SocketAddr> {
    let addr = target
        .to_socket_addrs()
        .map_err(|e| Error::InvalidInput(format!("destination `{target}`: {e}")))?
        .next()
        .ok_or_else(|| {
            Error::InvalidInput(format!("destination `{target}` resolves to no address"))
        })?;
    if addr.port() == 0 {
        // Nothing can listen on port 0: every datagram would be refused or dropped.
        return Err(Error::InvalidInput(format!(
            "destination `{target}`: port 0 is not a port a receiver can listen on (1..=65535)"
        )));
    }
    Ok(addr)
}

impl OscDestination {
    /// An OSC receiver at `host:port` (e.g. `127.0.0.1:9000`, `localhost:39539`). Errors name
    /// an option out of range (datagram size, namespace, names) before anything starts.
    pub fn new(target: &str, config: OscConfig) -> Result<Self> {
        Encoder::new(config.clone())
            .map_err(|e| Error::InvalidInput(format!("OSC destination `{target}`: {e}")))?;
        Ok(Self {
            addr: resolve(target)?,
            wire: Wire::Osc(config),
        })
    }

    /// A Live Link Face receiver (Unreal, port 11111 by default) at `host:port`, shown there as
    /// the subject `subject`, from a device whose id derives from the subject.
    pub fn live_link(target: &str, subject: &str) -> Result<Self> {
        let device_id = device_id_for(subject);
        // Checks the names' lengths now rather than at the first frame.
        LiveLinkPacket {
            device_id: device_id.clone(),
            subject: subject.to_string(),
            frame: 0,
            subframe: 0.0,
            rate: (facecast_protocol::FPS as i32, 1),
            curves: [0.0; facecast_protocol::livelink::CURVE_COUNT],
        }
        .validate()
        .map_err(|e| Error::InvalidInput(format!("Live Link subject `{subject}`: {e}")))?;
        Ok(Self {
            addr: resolve(target)?,
            wire: Wire::LiveLink {
                subject: subject.to_string(),
                device_id,
            },
        })
    }
}

/// A destination's encoder.
enum WireEncoder {
    Osc(Encoder),
    LiveLink { subject: String, device_id: String },
}

impl WireEncoder {
    fn encode(
        &mut self,
        frame: &Frame,
        tag: NtpTime,
        stream: u32,
    ) -> std::result::Result<Vec<Vec<u8>>, String> {
        match self {
            WireEncoder::Osc(e) => {
                e.set_stream(stream);
                e.encode(frame, tag).map_err(|e| e.to_string())
            }
            WireEncoder::LiveLink { subject, device_id } => {
                LiveLinkPacket::from_frame(frame, subject, device_id)
                    .and_then(|p| p.encode())
                    .map(|d| vec![d])
                    .map_err(|e| e.to_string())
            }
        }
    }
}

/// When a frame's sound is heard, as the sender needs it.
#[derive(Debug, Clone, Copy, PartialEq)]
pub enum Timing {
    /// A real-time stream: the wall-clock time the frame's sound is played or captured.
    At(SystemTime),
    /// Not real time (a file as fast as possible, an offline render): the frame leaves at once
    /// with an immediate time tag, since no wall-clock time belongs to it.
    Immediate,
}

/// A frame on its way out, with what the sender needs for its time tag and the latency figure.
struct Outgoing {
    frame: Frame,
    timing: Timing,
    audio_ready: Option<Instant>,
    /// The stream id of the frame's segment.
    stream: u32,
}

/// Running totals of a sender, readable while it runs (e.g. by a plugin's window), unlike the
/// [`SendReport`] it returns at the end.
#[derive(Debug, Default)]
pub struct SendCounters {
    /// Frames sent (to every destination).
    pub frames_sent: AtomicU64,
    /// Frames of those that failed for at least one destination as the sender knew when they
    /// left: a datagram the OS refused, a port-unreachable answer already back (on loopback it
    /// is), or a frame that could not be encoded. [`DestinationReport::frames_failed`] also
    /// counts answers that come later.
    pub frames_failed: AtomicU64,
}

/// What the sender did, returned when it stops.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SendReport {
    pub(crate) frames_sent: u64,
    pub(crate) datagrams_sent: u64,
    /// Frames the engine could not hand over because the sender was behind.
    pub frames_dropped: u64,
    /// Send failures of every destination together: datagrams the OS refused (buffer full, no
    /// route, no permission, ...), port-unreachable answers, frames that could not be encoded.
    pub send_errors: u64,
    /// The last failure's message, with its destination.
    pub last_send_error: Option<String>,
    /// Per destination, in the order they were given: what reached it and what failed.
    pub destinations: Vec<DestinationReport>,
    /// Per frame: seconds from the arrival of the audio at the frame's end to its first datagram
    /// leaving (frames with a known arrival time only).
    #[serde(skip)]
    pub latencies_s: Vec<f64>,
    /// Frame indices in the order they were sent (for tests and the stats).
    #[serde(skip)]
    pub indices: Vec<u64>,
    /// Seconds from the first frame's sound (its time on the wall clock; for a stream's frame
    /// 0, when the stream started) to its first datagram leaving; negative when it left before
    /// its sound is heard (the plugin's frames). Real-time frames only.
    #[serde(skip)]
    pub first_frame_s: Option<f64>,
    /// How frames were timed (paced frames only: the figures below).
    pub pacing: Option<PacingReport>,
}

/// What the sender knows about one destination (see the module documentation for what a UDP
/// sender can and cannot detect).
#[derive(Debug, Clone, Default, PartialEq, serde::Serialize)]
pub struct DestinationReport {
    /// The receiver's address, e.g. `127.0.0.1:9000` or `[::1]:9001`.
    pub address: String,
    /// What it reads: `flame`, `arkit`, `vmc` or `livelink`.
    pub profile: String,
    /// Frames the sender tried to send to it.
    pub frames: u64,
    /// Frames of those that failed: one of its datagrams was refused by the OS, or the
    /// receiver's host answered that nothing listens at the port, or it could not be encoded.
    pub frames_failed: u64,
    /// Datagrams the OS accepted for it.
    pub datagrams_sent: u64,
    /// Datagrams the OS refused.
    pub datagrams_failed: u64,
    /// "Port unreachable" answers seen (ICMP, reported by the connected socket).
    pub refused: u64,
    /// Whether its socket is connected, so that port-unreachable answers are seen at all (when
    /// `connect` itself failed, the reason is in [`Self::last_error`] and datagrams are sent
    /// unconnected).
    pub connected: bool,
    /// The OS's message for its last failure.
    pub last_error: Option<String>,
}

impl DestinationReport {
    /// Whether the receiver got nothing: frames were sent to it and every one failed.
    pub fn got_nothing(&self) -> bool {
        self.frames > 0 && self.frames_failed == self.frames
    }

    /// `receiver 127.0.0.1:9 (arkit): 371 of 371 frames failed: Connection refused ...`, or
    /// `None` when nothing failed.
    pub fn problem(&self) -> Option<String> {
        (self.frames_failed > 0).then(|| {
            format!(
                "receiver {} ({}): {} of {} frames failed: {}",
                self.address,
                self.profile,
                self.frames_failed,
                self.frames,
                self.last_error.as_deref().unwrap_or("unknown error")
            )
        })
    }
}

impl SendReport {
    /// One line per destination that had failures ([`DestinationReport::problem`]).
    pub fn problems(&self) -> Vec<String> {
        self.destinations
            .iter()
            .filter_map(DestinationReport::problem)
            .collect()
    }

    /// The destinations that got nothing ([`DestinationReport::got_nothing`]).
    pub fn unreached(&self) -> Vec<&DestinationReport> {
        self.destinations
            .iter()
            .filter(|d| d.got_nothing())
            .collect()
    }
}

/// What pacing did.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct PacingReport {
    /// Frames sent paced (real-time frames in paced mode).
    pub frames: u64,
    /// Per paced frame, ms it waited in the sender: the delay pacing adds to the engine's
    /// latency (median, 95th percentile, largest).
    pub added_delay_ms_p50: Option<f64>,
    /// See [`Self::added_delay_ms_p50`].
    pub added_delay_ms_p95: Option<f64>,
    /// See [`Self::added_delay_ms_p50`].
    pub added_delay_ms_max: Option<f64>,
    /// The shared delay from a frame's sound to its leaving at the end, and its largest value
    /// (ms).
    pub delay_ms_last: Option<f64>,
    /// See [`Self::delay_ms_last`].
    pub delay_ms_max: f64,
    /// Frames that came after their due time (each raised the delay once).
    pub late_frames: u64,
    /// Per paced frame, ms it waited (for the percentiles above).
    #[serde(skip)]
    pub added_delay_ms: Vec<f64>,
}

/// The sender thread's handle: frames go in through [`Self::send`], [`Self::finish`] stops it.
pub struct OscSender {
    tx: Option<Sender<Outgoing>>,
    handle: Option<JoinHandle<Result<SendReport>>>,
    dropped: u64,
    counters: Arc<SendCounters>,
}

impl OscSender {
    /// Starts the sender thread for `destinations` (at least one), timing frames by `mode`.
    pub fn start(destinations: Vec<OscDestination>, mode: SendMode) -> Result<Self> {
        if destinations.is_empty() {
            return Err(Error::InvalidInput("no OSC destination given".into()));
        }
        let mut targets = Vec::with_capacity(destinations.len());
        for d in destinations {
            let label = d.wire.label();
            let enc = match d.wire {
                Wire::Osc(config) => WireEncoder::Osc(Encoder::new(config).map_err(|e| {
                    Error::InvalidInput(format!("OSC destination {}: {e}", d.addr))
                })?),
                Wire::LiveLink { subject, device_id } => {
                    WireEncoder::LiveLink { subject, device_id }
                }
            };
            targets.push(Target::open(d.addr, label, enc));
        }
        // A few seconds of frames: enough to ride out a scheduling hiccup, bounded so memory is too.
        let (tx, rx) = crossbeam_channel::bounded(256);
        let counters = Arc::new(SendCounters::default());
        let live = counters.clone();
        let handle = std::thread::Builder::new()
            .name("facecast-osc".into())
            .spawn(move || run(rx, targets, mode, &live))
            .map_err(|e| Error::InvalidInput(format!("cannot start the OSC thread: {e}")))?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            dropped: 0,
            counters,
        })
    }

    /// Its running totals.
    pub fn counters(&self) -> Arc<SendCounters> {
        self.counters.clone()
    }

    /// Hands a frame of stream `stream` to the sender without waiting.
    pub fn send(
        &mut self,
        frame: Frame,
        timing: Timing,
        audio_ready: Option<Instant>,
        stream: u32,
    ) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(Outgoing {
            frame,
            timing,
            audio_ready,
            stream,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => self.dropped += 1,
        }
    }

    /// Hands a frame to the sender, waiting while its queue is full: for callers that must lose
    /// no frame and may wait (the plugin's engine thread in an offline render), never for a
    /// real-time thread.
    pub fn send_waiting(
        &mut self,
        frame: Frame,
        timing: Timing,
        audio_ready: Option<Instant>,
        stream: u32,
    ) {
        let Some(tx) = &self.tx else { return };
        let out = Outgoing {
            frame,
            timing,
            audio_ready,
            stream,
        };
        if tx.send(out).is_err() {
            self.dropped += 1;
        }
    }

    /// Sends what is queued, stops the thread and reports.
    pub fn finish(mut self) -> Result<SendReport> {
        self.finish_inner()
    }

    fn finish_inner(&mut self) -> Result<SendReport> {
        self.tx.take();
        let Some(h) = self.handle.take() else {
            return Ok(SendReport::default());
        };
        let mut report = h
            .join()
            .map_err(|_| Error::InvalidInput("the OSC thread panicked".into()))??;
        report.frames_dropped += self.dropped;
        Ok(report)
    }
}

impl Drop for OscSender {
    fn drop(&mut self) {
        let _ = self.finish_inner();
    }
}

/// Nanoseconds since the Unix epoch (saturating; the pacer's clock).
fn ns(t: SystemTime) -> i64 {
    match t.duration_since(UNIX_EPOCH) {
        Ok(d) => i64::try_from(d.as_nanos()).unwrap_or(i64::MAX),
        Err(e) => -i64::try_from(e.duration().as_nanos()).unwrap_or(i64::MAX),
    }
}

fn from_ns(t: i64) -> SystemTime {
    if t >= 0 {
        UNIX_EPOCH + Duration::from_nanos(t as u64)
    } else {
        UNIX_EPOCH - Duration::from_nanos(t.unsigned_abs())
    }
}

/// A frame waiting for its time.
struct Queued {
    out: Outgoing,
    /// When it leaves (ns on the wall clock); `None` leaves at once.
    due: Option<i64>,
    tag: NtpTime,
    arrived: i64,
}

/// One destination on the sender thread: its socket, encoder and counts.
struct Target {
    addr: SocketAddr,
    /// `None` when no socket of its address family could be opened (the reason is in the
    /// report's `last_error`; every frame to it fails).
    socket: Option<UdpSocket>,
    enc: WireEncoder,
    report: DestinationReport,
    /// Whether the last frame sent to it counted as sent (a later port-unreachable answer then
    /// marks it failed).
    last_ok: bool,
    /// Why no socket is open, repeated as each frame's failure.
    open_error: Option<String>,
}

impl Target {
    /// Opens a socket of `addr`'s family and connects it to `addr`. Failures are kept, not
    /// returned: the stream goes on for the other destinations and this one's frames fail.
    fn open(addr: SocketAddr, profile: String, enc: WireEncoder) -> Target {
        let mut report = DestinationReport {
            address: addr.to_string(),
            profile,
            ..DestinationReport::default()
        };
        let bind: SocketAddr = match addr {
            SocketAddr::V4(_) => (Ipv4Addr::UNSPECIFIED, 0).into(),
            SocketAddr::V6(_) => (Ipv6Addr::UNSPECIFIED, 0).into(),
        };
        let family = if addr.is_ipv6() { "IPv6" } else { "IPv4" };
        let socket = UdpSocket::bind(bind)
            .map_err(|e| format!("cannot open an {family} UDP socket: {e}"))
            .and_then(|s| {
                s.set_nonblocking(true)
                    .map_err(|e| format!("cannot make the UDP socket non-blocking: {e}"))?;
                Ok(s)
            });
        let (socket, open_error) = match socket {
            Ok(s) => {
                match s.connect(addr) {
                    Ok(()) => report.connected = true,
                    // E.g. a broadcast address without permission: sent unconnected, so each
                    // datagram reports the reason itself.
                    Err(e) => report.last_error = Some(e.to_string()),
                }
                (Some(s), None)
            }
            Err(e) => {
                report.last_error = Some(e.clone());
                (None, Some(e))
            }
        };
        Target {
            addr,
            socket,
            enc,
            report,
            last_ok: false,
            open_error,
        }
    }

    /// A failure of this destination, also counted in the run's totals.
    fn fail(&mut self, message: String, totals: &mut SendReport) {
        totals.send_errors += 1;
        totals.last_send_error = Some(format!("{}: {message}", self.addr));
        self.report.last_error = Some(message);
    }

    /// A port-unreachable (or other asynchronous) error the socket has seen since it was last
    /// asked.
    fn pending_error(&self) -> Option<std::io::Error> {
        let s = self.socket.as_ref().filter(|_| self.report.connected)?;
        match s.take_error() {
            Ok(e) => e,
            Err(e) => Some(e),
        }
    }

    fn note_async(&mut self, e: std::io::Error, totals: &mut SendReport) {
        if e.kind() == ErrorKind::ConnectionRefused {
            self.report.refused += 1;
        }
        self.fail(e.to_string(), totals);
    }

    /// An error that arrived after the last frame belongs to it: counted as failed if it was not.
    fn check_late_error(&mut self, totals: &mut SendReport) {
        if let Some(e) = self.pending_error() {
            self.note_async(e, totals);
            if self.last_ok {
                self.report.frames_failed += 1;
                self.last_ok = false;
            }
        }
    }

    /// Sends one frame's datagrams; `Some(when)` the first one left, and whether every
    /// datagram went out.
    fn send(
        &mut self,
        out: &Outgoing,
        tag: NtpTime,
        totals: &mut SendReport,
    ) -> (Option<Instant>, bool) {
        let frame = &out.frame;
        self.check_late_error(totals);
        self.report.frames += 1;
        let mut ok = true;
        let mut first_sent = None;
        match self.enc.encode(frame, tag, out.stream) {
            Err(e) => {
                ok = false;
                self.fail(format!("frame {}: {e}", frame.index()), totals);
            }
            Ok(datagrams) => {
                for d in &datagrams {
                    let sent = match &self.socket {
                        None => Err(self.open_error.clone().unwrap_or_default()),
                        Some(s) if self.report.connected => s.send(d).map_err(|e| {
                            if e.kind() == ErrorKind::ConnectionRefused {
                                self.report.refused += 1;
                            }
                            e.to_string()
                        }),
                        Some(s) => s.send_to(d, self.addr).map_err(|e| e.to_string()),
                    };
                    match sent {
                        Ok(_) => {
                            self.report.datagrams_sent += 1;
                            totals.datagrams_sent += 1;
                            first_sent.get_or_insert_with(Instant::now);
                        }
                        Err(e) => {
                            ok = false;
                            self.report.datagrams_failed += 1;
                            self.fail(e, totals);
                        }
                    }
                }
            }
        }
        // On loopback a port-unreachable answer is back before the send returns.
        if let Some(e) = self.pending_error() {
            ok = false;
            self.note_async(e, totals);
        }
        if !ok {
            self.report.frames_failed += 1;
        }
        self.last_ok = ok;
        (first_sent, ok)
    }
}

fn run(
    rx: Receiver<Outgoing>,
    mut targets: Vec<Target>,
    mode: SendMode,
    counters: &SendCounters,
) -> Result<SendReport> {
    let mut report = SendReport::default();
    let mut pacing = PacingReport::default();
    let mut pacer = Pacer::new(PacerConfig::default());
    let mut queue: VecDeque<Queued> = VecDeque::new();
    let mut open = true;
    while open || !queue.is_empty() {
        // Send what is due.
        let now = ns(SystemTime::now());
        if let Some(q) = queue.front() {
            if q.due.is_none_or(|d| d <= now) {
                let q = queue.pop_front().expect("front exists");
                if q.due.is_some() {
                    pacing.frames += 1;
                    pacing
                        .added_delay_ms
                        .push((now - q.arrived).max(0) as f64 / 1e6);
                }
                send_frame(&mut targets, q.out, q.tag, &mut report, counters);
                continue;
            }
        }
        // Wait for the next frame, or until the first queued one is due.
        let next = match queue.front().and_then(|q| q.due) {
            Some(due) if open => {
                match rx.recv_timeout(Duration::from_nanos((due - now).max(0) as u64)) {
                    Ok(out) => Some(out),
                    Err(RecvTimeoutError::Timeout) => None,
                    Err(RecvTimeoutError::Disconnected) => {
                        open = false;
                        None
                    }
                }
            }
            Some(due) => {
                // Closed: the frames still queued leave at their times, not in a burst.
                std::thread::sleep(Duration::from_nanos((due - now).max(0) as u64));
                None
            }
            None if open => match rx.recv() {
                Ok(out) => Some(out),
                Err(_) => {
                    open = false;
                    None
                }
            },
            None => None,
        };
        if let Some(out) = next {
            let arrived = ns(SystemTime::now());
            let (due, tag) = match (out.timing, mode) {
                (Timing::Immediate, _) => (None, NtpTime::IMMEDIATELY),
                (Timing::At(stamp), SendMode::Burst) => (
                    None,
                    NtpTime::from_system_time(stamp).unwrap_or(NtpTime::IMMEDIATELY),
                ),
                (Timing::At(stamp), SendMode::Paced) => {
                    let due = pacer.due(ns(stamp), arrived);
                    let tag =
                        NtpTime::from_system_time(from_ns(due)).unwrap_or(NtpTime::IMMEDIATELY);
                    (Some(due), tag)
                }
            };
            queue.push_back(Queued {
                out,
                due,
                tag,
                arrived,
            });
        }
    }
    if pacing.frames > 0 {
        let mut d = pacing.added_delay_ms.clone();
        d.sort_by(f64::total_cmp);
        pacing.added_delay_ms_p50 = crate::run::percentile(&d, 0.5);
        pacing.added_delay_ms_p95 = crate::run::percentile(&d, 0.95);
        pacing.added_delay_ms_max = d.last().copied();
        pacing.delay_ms_last = pacer.delay_ns().map(|d| d as f64 / 1e6);
        pacing.delay_ms_max = pacer.max_delay_ns() as f64 / 1e6;
        pacing.late_frames = pacer.late_frames();
        report.pacing = Some(pacing);
    }
    for mut t in targets {
        // An answer to the last frame that came in while nothing else was sent.
        t.check_late_error(&mut report);
        report.destinations.push(t.report);
    }
    Ok(report)
}

fn send_frame(
    targets: &mut [Target],
    out: Outgoing,
    tag: NtpTime,
    report: &mut SendReport,
    counters: &SendCounters,
) {
    let mut first_sent: Option<Instant> = None;
    let mut all_ok = true;
    for t in targets.iter_mut() {
        let (at, ok) = t.send(&out, tag, report);
        all_ok &= ok;
        if let Some(at) = at {
            first_sent.get_or_insert(at);
        }
    }
    report.frames_sent += 1;
    counters.frames_sent.fetch_add(1, Ordering::Relaxed);
    if !all_ok {
        counters.frames_failed.fetch_add(1, Ordering::Relaxed);
    }
    report.indices.push(out.frame.index());
    if let (None, Timing::At(stamp), Some(_)) = (report.first_frame_s, out.timing, first_sent) {
        report.first_frame_s = Some(match SystemTime::now().duration_since(stamp) {
            Ok(after) => after.as_secs_f64(),
            Err(before) => -before.duration().as_secs_f64(),
        });
    }
    if let (Some(ready), Some(sent)) = (out.audio_ready, first_sent) {
        report
            .latencies_s
            .push(sent.saturating_duration_since(ready).as_secs_f64());
    }
}

#[cfg(test)]
mod tests {
    use std::sync::Arc;

    use facecast_protocol::osc::OscConfig;
    use facecast_protocol::{Group, Layout};

    use super::*;

    fn frames(n: u64) -> Vec<Frame> {
        let layout = Arc::new(Layout::new(vec![Group::Arkit]).unwrap());
        (0..n)
            .map(|k| Frame::zeros(layout.clone(), k, k as f64 / 30.0).unwrap())
            .collect()
    }

    fn received(rx: &UdpSocket) -> usize {
        rx.set_read_timeout(Some(Duration::from_millis(300)))
            .unwrap();
        let mut buf = [0u8; 4096];
        let mut n = 0;
        while rx.recv(&mut buf).is_ok() {
            n += 1;
        }
        n
    }

    #[test]
    fn each_destination_gets_a_socket_of_its_family_and_its_own_counts() {
        let v4 = UdpSocket::bind("127.0.0.1:0").unwrap();
        let v6 = UdpSocket::bind("[::1]:0")
            .unwrap_or_else(|e| panic!("this test needs IPv6 loopback ([::1]) enabled: {e}"));
        let closed = UdpSocket::bind("127.0.0.1:0")
            .unwrap()
            .local_addr()
            .unwrap();
        let dest = |a: SocketAddr| OscDestination::new(&a.to_string(), OscConfig::arkit()).unwrap();
        let mut sender = OscSender::start(
            vec![
                dest(v4.local_addr().unwrap()),
                dest(v6.local_addr().unwrap()),
                dest(closed),
                OscDestination::new("255.255.255.255:9000", OscConfig::arkit()).unwrap(),
            ],
            SendMode::Paced,
        )
        .unwrap();
        for f in frames(20) {
            sender.send_waiting(f, Timing::Immediate, None, 1);
        }
        let report = sender.finish().unwrap();
        assert_eq!((received(&v4), received(&v6)), (20, 20));
        let d = &report.destinations;
        assert_eq!(d.len(), 4);
        for ok in &d[..2] {
            assert_eq!(
                (ok.frames, ok.frames_failed, ok.datagrams_sent),
                (20, 0, 20),
                "{ok:?}"
            );
            assert!(ok.connected && ok.problem().is_none());
        }
        // Nothing listens: the connected socket sees every port-unreachable answer on loopback.
        assert_eq!((d[2].frames, d[2].frames_failed), (20, 20), "{:?}", d[2]);
        assert_eq!(d[2].refused, 20);
        // Broadcast without SO_BROADCAST: connect and every send are refused by the OS.
        assert!(!d[3].connected);
        assert_eq!((d[3].frames_failed, d[3].datagrams_failed), (20, 20));
        let unreached: Vec<&str> = report
            .unreached()
            .iter()
            .map(|d| d.address.as_str())
            .collect();
        assert_eq!(
            unreached,
            [closed.to_string().as_str(), "255.255.255.255:9000"]
        );
        assert_eq!(
            report.problems()[0],
            format!("receiver {closed} (arkit): 20 of 20 frames failed: Connection refused (os error 111)")
        );
        assert_eq!(report.send_errors, 40);
    }

    #[test]
    fn port_zero_is_not_a_destination() {
        let e = OscDestination::new("127.0.0.1:0", OscConfig::arkit()).unwrap_err();
        assert!(e.to_string().contains("port 0"), "{e}");
        let e = OscDestination::live_link("[::1]:0", "Face").unwrap_err();
        assert!(e.to_string().contains("port 0"), "{e}");
    }
}
