//! The OSC sender thread. The engine hands frames over a bounded channel and never waits: if the
//! sender falls behind, frames for it are dropped and counted. Sockets are non-blocking; an
//! unreachable destination (ICMP port unreachable shows up as `ConnectionRefused` on the next send)
//! is counted and never stops the stream.

use std::net::{SocketAddr, ToSocketAddrs, UdpSocket};
use std::thread::JoinHandle;
use std::time::{Instant, SystemTime};

use crossbeam_channel::{Receiver, Sender, TrySendError};
use facecast_protocol::osc::{Encoder, NtpTime, OscConfig};
use facecast_protocol::Frame;

use crate::{Error, Result};

/// One receiver and the profile it speaks.
#[derive(Debug, Clone)]
pub struct OscDestination {
    pub(crate) addr: SocketAddr,
    pub(crate) config: OscConfig,
}

impl OscDestination {
    /// Resolves `host:port` (e.g. `127.0.0.1:9000`, `localhost:39539`).
    pub fn new(target: &str, config: OscConfig) -> Result<Self> {
        let addr = target
            .to_socket_addrs()
            .map_err(|e| Error::InvalidInput(format!("OSC destination `{target}`: {e}")))?
            .next()
            .ok_or_else(|| {
                Error::InvalidInput(format!("OSC destination `{target}` resolves to no address"))
            })?;
        Ok(Self { addr, config })
    }
}

/// A frame on its way out, with what the sender needs for its time tag and the latency figure.
struct Outgoing {
    frame: Frame,
    /// Wall-clock time the frame's audio was played or captured (its OSC time tag).
    stamp: SystemTime,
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
}

/// The sender thread's handle: frames go in through [`Self::send`], [`Self::finish`] stops it.
pub struct OscSender {
    tx: Option<Sender<Outgoing>>,
    handle: Option<JoinHandle<Result<SendReport>>>,
    dropped: u64,
}

impl OscSender {
    /// Starts the sender thread for `destinations` (at least one).
    pub fn start(destinations: Vec<OscDestination>) -> Result<Self> {
        if destinations.is_empty() {
            return Err(Error::InvalidInput("no OSC destination given".into()));
        }
        let mut encoders = Vec::with_capacity(destinations.len());
        for d in &destinations {
            let enc = Encoder::new(d.config.clone())
                .map_err(|e| Error::InvalidInput(format!("OSC destination {}: {e}", d.addr)))?;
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
            .spawn(move || run(rx, socket, encoders))
            .map_err(|e| Error::InvalidInput(format!("cannot start the OSC thread: {e}")))?;
        Ok(Self {
            tx: Some(tx),
            handle: Some(handle),
            dropped: 0,
        })
    }

    /// Hands a frame to the sender without waiting.
    pub fn send(&mut self, frame: Frame, stamp: SystemTime, audio_ready: Option<Instant>) {
        let Some(tx) = &self.tx else { return };
        match tx.try_send(Outgoing {
            frame,
            stamp,
            audio_ready,
        }) {
            Ok(()) => {}
            Err(TrySendError::Full(_)) | Err(TrySendError::Disconnected(_)) => self.dropped += 1,
        }
    }

    /// Hands a frame to the sender, waiting while its queue is full: for callers that must lose
    /// no frame and may wait (the plugin's engine thread in an offline render), never for a
    /// real-time thread.
    pub fn send_waiting(&mut self, frame: Frame, stamp: SystemTime, audio_ready: Option<Instant>) {
        let Some(tx) = &self.tx else { return };
        let out = Outgoing {
            frame,
            stamp,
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

fn run(
    rx: Receiver<Outgoing>,
    socket: UdpSocket,
    encoders: Vec<(SocketAddr, Encoder)>,
) -> Result<SendReport> {
    let mut report = SendReport::default();
    for out in rx {
        let tag = NtpTime::from_system_time(out.stamp).unwrap_or(NtpTime::IMMEDIATELY);
        let mut first_sent: Option<Instant> = None;
        for (addr, enc) in &encoders {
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
    Ok(report)
}
