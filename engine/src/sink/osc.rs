//! The OSC sender thread (it also sends Live Link Face packets, Unreal's own face-capture
//! format, to destinations that ask for it). The engine hands frames over a bounded channel and
//! never waits: if the sender falls behind, frames for it are dropped and counted. The thread
//! times each frame ([`SendMode`]: paced at 30 fps by default, see [`super::pacing`]). Sockets
//! are non-blocking; an unreachable destination (ICMP port unreachable shows up as
//! `ConnectionRefused` on the next send) is counted and never stops the stream.

use std::collections::VecDeque;
use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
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

fn resolve(target: &str) -> Result<SocketAddr> {
    target
        .to_socket_addrs()
        .map_err(|e| Error::InvalidInput(format!("destination `{target}`: {e}")))?
        .next()
        .ok_or_else(|| {
            Error::InvalidInput(format!("destination `{target}` resolves to no address"))
        })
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
    fn encode(&self, frame: &Frame, tag: NtpTime) -> std::result::Result<Vec<Vec<u8>>, String> {
        match self {
            WireEncoder::Osc(e) => e.encode(frame, tag).map_err(|e| e.to_string()),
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
}

/// What the sender did, returned when it stops.
#[derive(Debug, Clone, Default, serde::Serialize)]
pub struct SendReport {
    pub(crate) frames_sent: u64,
    pub(crate) datagrams_sent: u64,
    /// Frames the engine could not hand over because the sender was behind.
    pub frames_dropped: u64,
    /// Datagrams the OS refused (buffer full, destination unreachable, ...).
    pub send_errors: u64,
    /// The OS's message for the last refused datagram.
    pub last_send_error: Option<String>,
    /// Per frame: seconds from the arrival of the audio at the frame's end to its first datagram
    /// leaving (frames with a known arrival time only).
    #[serde(skip)]
    pub latencies_s: Vec<f64>,
    /// Frame indices in the order they were sent (for tests and the stats).
    #[serde(skip)]
    pub indices: Vec<u64>,
    /// How frames were timed (paced frames only: the figures below).
    pub pacing: Option<PacingReport>,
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
}

impl OscSender {
    /// Starts the sender thread for `destinations` (at least one), timing frames by `mode`.
    pub fn start(destinations: Vec<OscDestination>, mode: SendMode) -> Result<Self> {
        if destinations.is_empty() {
            return Err(Error::InvalidInput("no OSC destination given".into()));
        }
        let mut encoders = Vec::with_capacity(destinations.len());
        for d in destinations.iter().cloned() {
            let enc = match d.wire {
                Wire::Osc(config) => WireEncoder::Osc(Encoder::new(config).map_err(|e| {
                    Error::InvalidInput(format!("OSC destination {}: {e}", d.addr))
                })?),
                Wire::LiveLink { subject, device_id } => {
                    WireEncoder::LiveLink { subject, device_id }
                }
            };
            encoders.push((d.addr, enc));
        }
        let bind: SocketAddr = if destinations.iter().all(|d| d.addr.is_ipv6()) {
            "[::]:0".parse().expect("literal address")
        } else {
            "0.0.0.0:0".parse().expect("literal address")
        };
        let socket = UdpSocket::bind(bind)
            .map_err(|e| Error::InvalidInput(format!("cannot open a UDP socket: {e}")))?;
        socket.set_nonblocking(true).map_err(|e| {
            Error::InvalidInput(format!("cannot make the UDP socket non-blocking: {e}"))
        })?;
        // A few seconds of frames: enough to ride out a scheduling hiccup, bounded so memory is too.
        let (tx, rx) = crossbeam_channel::bounded(256);
        let handle = std::thread::Builder::new()
            .name("facecast-osc".into())
            .spawn(move || run(rx, socket, encoders, mode))
            .map_err(|e| Error::InvalidInput(format!("cannot start the OSC thread: {e}")))?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            dropped: 0,
        })
    }

    /// Hands a frame to the sender without waiting.
    pub fn send(&mut self, frame: Frame, timing: Timing, audio_ready: Option<Instant>) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(Outgoing {
            frame,
            timing,
            audio_ready,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => self.dropped += 1,
        }
    }

    /// Hands a frame to the sender, waiting while its queue is full: for callers that must lose
    /// no frame and may wait (the plugin's engine thread in an offline render), never for a
    /// real-time thread.
    pub fn send_waiting(&mut self, frame: Frame, timing: Timing, audio_ready: Option<Instant>) {
        let Some(tx) = &self.tx else { return };
        let out = Outgoing {
            frame,
            timing,
            audio_ready,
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

fn run(
    rx: Receiver<Outgoing>,
    socket: UdpSocket,
    encoders: Vec<(SocketAddr, WireEncoder)>,
    mode: SendMode,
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
                send_frame(&socket, &encoders, q.out, q.tag, &mut report);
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
    Ok(report)
}

fn send_frame(
    socket: &UdpSocket,
    encoders: &[(SocketAddr, WireEncoder)],
    out: Outgoing,
    tag: NtpTime,
    report: &mut SendReport,
) {
    let mut first_sent: Option<Instant> = None;
    for (addr, enc) in encoders {
        let datagrams = match enc.encode(&out.frame, tag) {
            Ok(d) => d,
            Err(e) => {
                report.send_errors += 1;
                report.last_send_error = Some(format!("frame {}: {e}", out.frame.index()));
                continue;
            }
        };
        for d in &datagrams {
            match socket.send_to(d, addr) {
                Ok(_) => {
                    report.datagrams_sent += 1;
                    first_sent.get_or_insert_with(Instant::now);
                }
                Err(e) => {
                    report.send_errors += 1;
                    report.last_send_error = Some(format!("{addr}: {e}"));
                }
            }
        }
    }
    report.frames_sent += 1;
    report.indices.push(out.frame.index());
    if let (Some(ready), Some(sent)) = (out.audio_ready, first_sent) {
        report
            .latencies_s
            .push(sent.saturating_duration_since(ready).as_secs_f64());
    }
}
