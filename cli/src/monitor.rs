//! `facecast monitor`: listen on a UDP port, decode OSC frames of one profile, print them
//! compactly, report what could not be read (never stopping on it) and summarise at the end.
//!
//! facecast's own streams (with its frame header) are decoded strictly, exactly as receivers of
//! ours do; streams of other senders without that header (a VMC Performer's `/VMC/Ext/...`, an
//! ARKit app's `<ns>/arkit` or `<ns>/arkit/<name>`) are decoded too
//! ([`facecast_protocol::osc::LenientDecoder`]); their frames are numbered by this receiver.
//! `--profile livelink` reads Live Link Face packets (Unreal's face-capture format).

use std::fmt::Write as _;
use std::io::Write;
use std::net::UdpSocket;
use std::str::FromStr;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_protocol::livelink::LiveLinkPacket;
use facecast_protocol::osc::{
    DecodedFrame, DecoderConfig, LenientDecoder, NameMatching, NameTable, ProblemKind, Profile,
    ReceivedFrame,
};
use facecast_protocol::{Frame, Group, ARKIT_COUNT, ARKIT_NAMES};

#[derive(Args, Debug, Clone)]
pub struct MonitorArgs {
    /// UDP port to listen on (VMC: 39539 as a Marionette, 39540 as a Performer).
    #[arg(long)]
    pub port: u16,
    /// Local address to bind. The default, 127.0.0.1, hears only senders on this machine; to
    /// listen on the LAN (a sender on another machine), pass `--bind 0.0.0.0` (every IPv4
    /// interface), `--bind ::` (IPv6) or one interface's address.
    #[arg(long, default_value = "127.0.0.1")]
    pub bind: String,
    /// Profile of the stream: flame, arkit, vmc (OSC) or livelink (Live Link Face packets).
    #[arg(long, default_value = "arkit")]
    pub profile: String,
    /// Only accept this namespace (flame/arkit), e.g. `/facecast/default`; default: any.
    #[arg(long)]
    pub namespace: Option<String>,
    /// Blendshape names to accept: auto (every set: ARKit, Perfect Sync, VRM0 presets), arkit,
    /// perfect-sync or vrm0 (what `stream --names` sent). Matched ignoring case.
    #[arg(long, default_value = "auto")]
    pub names: String,
    /// Stop after this many frames.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds (an error if --count frames have not arrived by then).
    #[arg(long)]
    pub timeout: Option<f64>,
    /// Print only problem notes and the summary, not every frame.
    #[arg(long, short)]
    pub quiet: bool,
    /// Print every value of each frame (shortest exact form) after its compact view.
    #[arg(long)]
    pub values: bool,
}

/// The shape names monitor accepts (`--names`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Default)]
pub enum Names {
    /// Every name set ([`NameMatching::AnySet`]).
    #[default]
    Auto,
    /// The names of one table, as `stream --names` sends them.
    Table(NameTable),
}

impl FromStr for Names {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Names> {
        if s.eq_ignore_ascii_case("auto") {
            return Ok(Names::Auto);
        }
        s.parse::<NameTable>().map(Names::Table).map_err(|_| {
            anyhow::anyhow!("--names `{s}`: expected auto, arkit, perfect-sync or vrm0")
        })
    }
}

/// How many unmapped names the summary lists.
const SUMMARY_NAMES: usize = 8;

/// What a monitoring run saw.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Summary {
    pub datagrams: u64,
    pub frames: u64,
    /// Datagrams of which something could not be read.
    pub malformed: u64,
    /// Frames dropped by the decoder because parts never arrived.
    pub incomplete: u64,
    /// Places where the frame index jumped forward by more than one within a stream (frames
    /// with facecast's header only: the others carry no index of the sender's).
    pub gaps: u64,
    /// Frame indices skipped over in those gaps.
    pub missing: u64,
    /// Frames whose index was not above the previous one of their stream.
    pub out_of_order: u64,
    /// First and last sender frame index of the last stream (frames with facecast's header).
    pub first: Option<u64>,
    pub last: Option<u64>,
    /// facecast streams seen: a sender starts a new one, with a new stream id, whenever its
    /// frame clock starts again (PROTOCOL.md §1.2); indices compare within a stream only.
    pub streams: u64,
    /// The stream id of the last frame with facecast's header (`None`: none, or a sender that
    /// sends no id).
    pub stream: Option<u32>,
    /// Datagrams dropped because their stream had been replaced by a newer one.
    pub superseded: u64,
    /// Frames that came with facecast's frame header.
    pub with_header: u64,
    /// Frames without it (numbered by this receiver).
    pub without_header: u64,
    /// Messages accepted and ignored (VMC Root/Pos, OK, T, other bones, ...).
    pub ignored: u64,
    /// Distinct blendshape names without an ARKit slot (as remembered by the decoder).
    pub unmapped_distinct: usize,
    /// Whether more distinct unmapped names came than the decoder remembers.
    pub unmapped_more: bool,
    /// The first few of them.
    pub unmapped_names: Vec<String>,
    /// What could not be read, per reason (only reasons seen, in a fixed order).
    pub unreadable: Vec<(&'static str, u64)>,
    /// Live Link Face packets (which carry their frame number; no OSC header, names or ignored
    /// messages to report).
    pub live_link: bool,
}

impl Summary {
    fn record(&mut self, f: &ReceivedFrame) {
        self.frames += 1;
        if !f.with_header {
            self.without_header += 1;
            return;
        }
        let index = f.decoded.frame.index();
        if self.with_header == 0 || f.decoded.stream != self.stream {
            self.streams += u64::from(f.decoded.stream.is_some() || self.with_header == 0);
            // A new stream: its indices start again.
            (self.first, self.last) = (None, None);
            self.stream = f.decoded.stream;
        }
        self.with_header += 1;
        if let Some(last) = self.last {
            if index > last + 1 {
                self.gaps += 1;
                self.missing += index - last - 1;
            } else if index <= last {
                self.out_of_order += 1;
            }
        }
        self.first.get_or_insert(index);
        if self.last.is_none_or(|l| index > l) {
            self.last = Some(index);
        }
    }
}

impl std::fmt::Display for Summary {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        let range = match (self.first, self.last) {
            (Some(a), Some(b)) => format!("{a}..={b}"),
            _ => "none".to_string(),
        };
        write!(
            f,
            "summary: frames {} (indices {range}), datagrams {}, malformed {}, incomplete {}, gaps {} ({} frames missing), out of order {}",
            self.frames,
            self.datagrams,
            self.malformed,
            self.incomplete,
            self.gaps,
            self.missing,
            self.out_of_order
        )?;
        if self.live_link {
            return match self.unreadable.first() {
                Some((k, n)) => write!(f, "; unreadable {k} {n}"),
                None => f.write_str("; unreadable none"),
            };
        }
        write!(
            f,
            "; with facecast's header {}, without {}",
            self.with_header, self.without_header
        )?;
        if self.without_header > 0 {
            f.write_str(
                " (numbered by this receiver: their index is its count of frames, not the sender's)",
            )?;
        }
        if self.with_header > 0 {
            write!(
                f,
                "; streams {}, superseded datagrams {}",
                self.streams, self.superseded
            )?;
            if self.streams > 1 {
                f.write_str(" (indices, gaps and order are per stream; the range is the last's)")?;
            }
        }
        write!(f, "; ignored messages {}", self.ignored)?;
        if self.unmapped_distinct == 0 {
            f.write_str("; unmapped names none")?;
        } else {
            let more = if self.unmapped_more { "+" } else { "" };
            let tail = if self.unmapped_distinct > self.unmapped_names.len() {
                ", …"
            } else {
                ""
            };
            write!(
                f,
                "; unmapped names {}{more} ({}{tail})",
                self.unmapped_distinct,
                self.unmapped_names.join(", ")
            )?;
        }
        if self.unreadable.is_empty() {
            f.write_str("; unreadable none")
        } else {
            let parts: Vec<String> = self
                .unreadable
                .iter()
                .map(|(k, n)| format!("{k} {n}"))
                .collect();
            write!(f, "; unreadable {}", parts.join(", "))
        }
    }
}

/// What the stream is.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Listen {
    /// An OSC profile.
    Osc(Profile),
    /// Live Link Face packets.
    LiveLink,
}

impl FromStr for Listen {
    type Err = anyhow::Error;
    fn from_str(s: &str) -> Result<Listen> {
        match s {
            "livelink" => Ok(Listen::LiveLink),
            p => Ok(Listen::Osc(p.parse().map_err(|_| {
                anyhow::anyhow!("profile `{p}`: expected flame, arkit, vmc or livelink")
            })?)),
        }
    }
}

impl std::fmt::Display for Listen {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        match self {
            Listen::Osc(p) => write!(f, "{p}"),
            Listen::LiveLink => f.write_str("livelink"),
        }
    }
}

/// A Live Link Face packet as a received frame (index and time from the packet).
fn live_link_frame(p: &LiveLinkPacket) -> facecast_protocol::Result<ReceivedFrame> {
    let frame = p.to_frame()?;
    Ok(ReceivedFrame {
        sender_time: Some(frame.time()),
        decoded: DecodedFrame {
            frame,
            time_tag: None,
            namespace: None,
            parts: 1,
            stream: None,
        },
        with_header: true,
        shapes: ARKIT_COUNT,
        unmapped: 0,
        ignored: 0,
    })
}

/// The decoder for the stream being listened to.
enum StreamDecoder {
    Osc(Box<LenientDecoder>),
    /// Live Link Face, with the count of packets that could not be read.
    LiveLink {
        unreadable: u64,
    },
}

/// Options of one monitoring run (the CLI's arguments, parsed).
pub struct Options {
    pub profile: Listen,
    pub namespace: Option<String>,
    pub names: Names,
    pub count: Option<u64>,
    pub timeout: Option<Duration>,
    pub quiet: bool,
    pub values: bool,
}

pub fn run(args: MonitorArgs) -> Result<()> {
    let profile: Listen = args.profile.parse()?;
    let names: Names = args.names.parse()?;
    let timeout = match args.timeout {
        Some(s) if !(s.is_finite() && s > 0.0) => {
            bail!("--timeout must be a positive number of seconds, got {s}")
        }
        Some(s) => Some(Duration::from_secs_f64(s)),
        None => None,
    };
    let socket = UdpSocket::bind((args.bind.as_str(), args.port))
        .with_context(|| format!("cannot bind UDP {}:{}", args.bind, args.port))?;
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    let _ = ctrlc::set_handler(move || s.store(true, Ordering::Release));
    match profile {
        Listen::Osc(_) => eprintln!(
            "facecast monitor: listening on {} for the {profile} profile (names: {}; with or without facecast's frame header)",
            socket.local_addr()?,
            args.names.to_ascii_lowercase()
        ),
        Listen::LiveLink => eprintln!(
            "facecast monitor: listening on {} for Live Link Face packets",
            socket.local_addr()?
        ),
    }
    let opts = Options {
        profile,
        namespace: args.namespace,
        names,
        count: args.count,
        timeout,
        quiet: args.quiet,
        values: args.values,
    };
    let stdout = std::io::stdout();
    let summary = monitor(
        &socket,
        &opts,
        &mut stdout.lock(),
        &mut std::io::stderr(),
        &stop,
    )?;
    println!("{summary}");
    if let Some(n) = opts.count {
        if summary.frames < n && !stop.load(Ordering::Acquire) {
            bail!(
                "timed out after {:.1} s with {} of {n} frames",
                args.timeout.unwrap_or_default(),
                summary.frames
            );
        }
    }
    Ok(())
}

/// Receive and print frames until `count` frames, `timeout`, or `stop`.
pub fn monitor(
    socket: &UdpSocket,
    opts: &Options,
    out: &mut dyn Write,
    err: &mut dyn Write,
    stop: &AtomicBool,
) -> Result<Summary> {
    let mut decoder = match opts.profile {
        Listen::Osc(profile) => {
            let mut config = DecoderConfig::any(profile);
            config.namespace = opts.namespace.clone();
            let matching = match opts.names {
                Names::Auto => NameMatching::AnySet,
                Names::Table(t) => {
                    config.names = t.shape_names();
                    NameMatching::Configured
                }
            };
            StreamDecoder::Osc(Box::new(LenientDecoder::new(config, matching)?))
        }
        Listen::LiveLink => StreamDecoder::LiveLink { unreadable: 0 },
    };
    // Short read timeouts so --timeout and Ctrl-C are noticed promptly.
    socket.set_read_timeout(Some(Duration::from_millis(50)))?;
    let start = Instant::now();
    let mut summary = Summary {
        live_link: opts.profile == Listen::LiveLink,
        ..Summary::default()
    };
    let mut buf = vec![0u8; 65_536];
    loop {
        if stop.load(Ordering::Acquire)
            || opts.count.is_some_and(|n| summary.frames >= n)
            || opts.timeout.is_some_and(|t| start.elapsed() >= t)
        {
            break;
        }
        let (n, from) = match socket.recv_from(&mut buf) {
            Ok(x) => x,
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::WouldBlock | std::io::ErrorKind::TimedOut
                ) =>
            {
                continue
            }
            // ICMP errors from earlier sends and interrupted calls are not fatal for a listener.
            Err(e)
                if matches!(
                    e.kind(),
                    std::io::ErrorKind::ConnectionRefused | std::io::ErrorKind::Interrupted
                ) =>
            {
                continue
            }
            Err(e) => return Err(e).context("receiving from the UDP socket"),
        };
        summary.datagrams += 1;
        let decoder = match &mut decoder {
            StreamDecoder::Osc(d) => d,
            StreamDecoder::LiveLink { unreadable } => {
                match LiveLinkPacket::decode(&buf[..n]).and_then(|p| live_link_frame(&p)) {
                    Ok(f) => {
                        if opts.count.is_none_or(|c| summary.frames < c) {
                            summary.record(&f);
                            if !opts.quiet {
                                writeln!(out, "{}", describe(&f, opts.values))?;
                            }
                        }
                    }
                    Err(e) => {
                        summary.malformed += 1;
                        *unreadable += 1;
                        writeln!(err, "unreadable datagram ({n} bytes from {from}): {e}")?;
                    }
                }
                continue;
            }
        };
        let r = decoder.push(&buf[..n]);
        for f in &r.frames {
            // --count stops at exactly that many frames even if a datagram completes more.
            if opts.count.is_some_and(|c| summary.frames >= c) {
                break;
            }
            if f.with_header && summary.with_header > 0 && f.decoded.stream != summary.stream {
                let id = |s: Option<u32>| s.map_or("none".to_string(), |s| format!("{s:08x}"));
                writeln!(
                    err,
                    "new stream {} at frame {} (after stream {} ended at frame {}): the sender \
                     restarted its frame clock",
                    id(f.decoded.stream),
                    f.decoded.frame.index(),
                    id(summary.stream),
                    summary.last.map_or("none".to_string(), |l| l.to_string())
                )?;
            }
            summary.record(f);
            if !opts.quiet {
                writeln!(out, "{}", describe(f, opts.values))?;
            }
        }
        if !r.problems.is_empty() {
            summary.malformed += 1;
            for p in &r.problems {
                writeln!(err, "malformed datagram ({n} bytes from {from}): {p}")?;
            }
            if r.more_problems > 0 {
                writeln!(
                    err,
                    "malformed datagram ({n} bytes from {from}): … and {} more problems",
                    r.more_problems
                )?;
            }
        }
    }
    let decoder = match decoder {
        StreamDecoder::Osc(d) => d,
        StreamDecoder::LiveLink { unreadable } => {
            if unreadable > 0 {
                summary.unreadable = vec![("not-live-link", unreadable)];
            }
            out.flush()?;
            return Ok(summary);
        }
    };
    let stats = decoder.stats();
    summary.incomplete = stats.incomplete;
    summary.superseded = stats.superseded;
    summary.ignored = stats.ignored;
    summary.unmapped_distinct = decoder.unmapped_names().len();
    summary.unmapped_more = decoder.unmapped_forgotten() > 0;
    summary.unmapped_names = decoder
        .unmapped_names()
        .iter()
        .take(SUMMARY_NAMES)
        .map(|(n, _)| n.clone())
        .collect();
    summary.unreadable = ProblemKind::ALL
        .iter()
        .map(|k| (k.name(), stats.problem_count(*k)))
        .filter(|(_, n)| *n > 0)
        .collect();
    out.flush()?;
    Ok(summary)
}

/// One line per frame: index (the sender's, or this receiver's count for frames without
/// facecast's header), time, time tag, then a compact view of each group; with `values`, every
/// value.
pub fn describe(r: &ReceivedFrame, values: bool) -> String {
    let d = &r.decoded;
    let f: &Frame = &d.frame;
    let mut s = format!("frame {:>6}", f.index());
    if !r.with_header {
        s.push_str(" (receiver's count)");
    }
    match r.sender_time {
        Some(t) => {
            let _ = write!(s, " t={t:>9.3}s");
        }
        None => s.push_str(" t=        ?"),
    }
    if let Some(tag) = d.time_tag {
        let _ = write!(s, " tag={:.3}", tag.as_unix_secs_f64());
    }
    if d.parts > 1 {
        let _ = write!(s, " parts={}", d.parts);
    }
    if let Some(ns) = d.namespace.as_deref().filter(|_| !r.with_header) {
        let _ = write!(s, " ns={ns}");
    }
    for (group, v) in f.groups() {
        s.push_str("  ");
        match group {
            Group::Expression { count } => {
                let peak = v.iter().fold(0f32, |m, x| m.max(x.abs()));
                let _ = write!(s, "expression[{count}] max|x|={peak:.3}");
            }
            Group::Vertices { count } => {
                let peak = v.iter().fold(0f32, |m, x| m.max(x.abs()));
                let _ = write!(s, "vertices[{count}] max|x|={peak:.3}");
            }
            Group::Arkit => {
                let mut idx: Vec<usize> = (0..v.len()).collect();
                idx.sort_by(|&a, &b| v[b].total_cmp(&v[a]));
                s.push_str("arkit");
                if r.shapes < ARKIT_COUNT {
                    let _ = write!(s, "[{}/{ARKIT_COUNT}]", r.shapes);
                }
                for &i in idx.iter().take(3) {
                    let _ = write!(s, " {}={:.2}", ARKIT_NAMES[i], v[i]);
                }
            }
            _ => {
                let name = group.kind().name();
                let vals: Vec<String> = v.iter().map(|x| format!("{x:+.3}")).collect();
                let _ = write!(s, "{name}({})", vals.join(","));
            }
        }
    }
    if r.unmapped > 0 {
        let _ = write!(s, "  unmapped={}", r.unmapped);
    }
    if values {
        let vals: Vec<String> = f.values().iter().map(|x| x.to_string()).collect();
        let _ = write!(s, "  values=[{}]", vals.join(","));
    }
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use facecast_protocol::osc::{Encoder, NtpTime, OscConfig};
    use facecast_protocol::{Group, Layout};

    /// Monitors what `send` sends with `opts`: the summary, stdout and stderr.
    fn run_opts(
        opts: Options,
        send: impl FnOnce(&UdpSocket, std::net::SocketAddr),
    ) -> (Summary, String, String) {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        send(&tx, rx.local_addr().unwrap());
        let (mut out, mut err) = (Vec::new(), Vec::new());
        let s = monitor(&rx, &opts, &mut out, &mut err, &AtomicBool::new(false)).unwrap();
        (
            s,
            String::from_utf8(out).unwrap(),
            String::from_utf8(err).unwrap(),
        )
    }

    fn run_with(
        profile: Listen,
        send: impl FnOnce(&UdpSocket, std::net::SocketAddr),
    ) -> (Summary, String, String) {
        let opts = Options {
            profile,
            namespace: None,
            names: Names::Auto,
            count: Some(5),
            timeout: Some(Duration::from_secs(5)),
            quiet: false,
            values: false,
        };
        run_opts(opts, send)
    }

    fn frame(layout: &Arc<Layout>, k: u64) -> Frame {
        let mut f = Frame::zeros(layout.clone(), k, k as f64 / 30.0).unwrap();
        f.values_mut()[17] = 0.8;
        f
    }

    #[test]
    fn a_restarted_stream_starts_its_indices_again_and_its_old_tail_is_dropped() {
        let layout = Arc::new(Layout::new(vec![Group::Arkit]).unwrap());
        let mut enc = Encoder::new(OscConfig::arkit()).unwrap();
        let first = enc.stream();
        let (s, _out, err) = run_with(Listen::Osc(Profile::Arkit), |tx, to| {
            let send = |enc: &Encoder, k: u64| {
                for d in enc
                    .encode(&frame(&layout, k), NtpTime::IMMEDIATELY)
                    .unwrap()
                {
                    tx.send_to(&d, to).unwrap();
                }
            };
            send(&enc, 40);
            send(&enc, 41);
            enc.set_stream(first.wrapping_add(1));
            send(&enc, 0);
            // The old stream's frame 42, late: dropped, neither a frame nor out of order.
            enc.set_stream(first);
            send(&enc, 42);
            enc.set_stream(first.wrapping_add(1));
            for k in 1..3 {
                send(&enc, k);
            }
        });
        assert_eq!(s.frames, 5);
        assert_eq!((s.streams, s.superseded), (2, 1));
        assert_eq!((s.gaps, s.out_of_order), (0, 0));
        assert_eq!((s.first, s.last), (Some(0), Some(2)));
        assert!(
            err.contains(&format!(
                "new stream {:08x} at frame 0 (after stream {first:08x} ended at frame 41)",
                first.wrapping_add(1)
            )),
            "{err}"
        );
        assert!(
            s.to_string().contains("streams 2, superseded datagrams 1"),
            "{s}"
        );
    }

    #[test]
    fn counts_frames_gaps_and_malformed_packets() {
        let layout = Arc::new(Layout::new(vec![Group::Arkit, Group::Jaw, Group::Neck]).unwrap());
        let enc = Encoder::new(OscConfig::vmc()).unwrap();
        let (s, out, err) = run_with(Listen::Osc(Profile::Vmc), |tx, to| {
            for k in [0u64, 1, 2, 5, 6] {
                if k == 2 {
                    tx.send_to(b"garbage!", to).unwrap();
                }
                for d in enc
                    .encode(&frame(&layout, k), NtpTime::IMMEDIATELY)
                    .unwrap()
                {
                    tx.send_to(&d, to).unwrap();
                }
            }
        });
        assert_eq!(s.frames, 5);
        assert_eq!(s.malformed, 1);
        assert_eq!((s.gaps, s.missing, s.out_of_order), (1, 2, 0));
        assert_eq!((s.first, s.last), (Some(0), Some(6)));
        assert_eq!(out.lines().count(), 5);
        assert!(out.contains("jawOpen=0.80"), "{out}");
        assert!(err.contains("malformed datagram (8 bytes"), "{err}");
        let line = s.to_string();
        assert!(
            line.contains("frames 5") && line.contains("malformed 1"),
            "{line}"
        );
    }

    #[test]
    fn live_link_face_packets_are_read_and_bad_ones_reported() {
        let layout = Arc::new(Layout::arkit());
        let (s, out, err) = run_with(Listen::LiveLink, |tx, to| {
            tx.send_to(b"not a packet", to).unwrap();
            for k in 0..5 {
                let p = LiveLinkPacket::from_frame(&frame(&layout, k), "Ada", "dev-1").unwrap();
                tx.send_to(&p.encode().unwrap(), to).unwrap();
            }
        });
        assert_eq!(
            (s.frames, s.with_header, s.malformed),
            (5, 5, 1),
            "{out}{err}"
        );
        assert_eq!((s.first, s.last), (Some(0), Some(4)));
        assert_eq!(s.unreadable, vec![("not-live-link", 1)]);
        assert!(out.contains("arkit"), "{out}");
        assert!(err.contains("unreadable datagram (12 bytes"), "{err}");
    }

    #[test]
    fn flame_frames_are_described_per_group() {
        let layout = Arc::new(Layout::flame(10).unwrap());
        let enc = Encoder::new(OscConfig::flame().with_character("bob")).unwrap();
        let (s, out, _) = run_with(Listen::Osc(Profile::Flame), |tx, to| {
            for k in 0..5u64 {
                let mut f = Frame::zeros(layout.clone(), k, k as f64 / 30.0).unwrap();
                f.values_mut()[16] = 0.25; // jaw.x
                for d in enc.encode(&f, NtpTime::IMMEDIATELY).unwrap() {
                    tx.send_to(&d, to).unwrap();
                }
            }
        });
        assert_eq!(s.frames, 5);
        let first = out.lines().next().unwrap();
        assert!(
            first.contains("expression[10]") && first.contains("jaw(+0.250,+0.000,+0.000)"),
            "{first}"
        );
    }

    /// A hand-made OSC message (no facecast header): `f`, `i` and `s` arguments.
    enum Arg<'a> {
        F(f32),
        I(i32),
        S(&'a str),
    }

    fn pad(out: &mut Vec<u8>, s: &str) {
        out.extend_from_slice(s.as_bytes());
        out.push(0);
        while !out.len().is_multiple_of(4) {
            out.push(0);
        }
    }

    fn osc(addr: &str, args: &[Arg]) -> Vec<u8> {
        let mut out = Vec::new();
        pad(&mut out, addr);
        let tags: String = std::iter::once(',')
            .chain(args.iter().map(|a| match a {
                Arg::F(_) => 'f',
                Arg::I(_) => 'i',
                Arg::S(_) => 's',
            }))
            .collect();
        pad(&mut out, &tags);
        for a in args {
            match a {
                Arg::F(v) => out.extend_from_slice(&v.to_be_bytes()),
                Arg::I(v) => out.extend_from_slice(&v.to_be_bytes()),
                Arg::S(v) => pad(&mut out, v),
            }
        }
        out
    }

    fn osc_bundle(messages: &[Vec<u8>]) -> Vec<u8> {
        let mut out = b"#bundle\0\0\0\0\0\0\0\0\x01".to_vec();
        for m in messages {
            out.extend_from_slice(&(m.len() as u32).to_be_bytes());
            out.extend_from_slice(m);
        }
        out
    }

    /// A VMC Performer's frame: OK, Root/Pos, Neck, jawOpen by its Perfect Sync name, `Joy`
    /// (a VRM0 preset without an ARKit slot), Apply.
    fn performer(k: u64) -> Vec<u8> {
        let bone = |name| {
            let mut a = vec![Arg::S(name), Arg::F(0.0), Arg::F(0.0), Arg::F(0.0)];
            a.extend([Arg::F(0.0), Arg::F(0.0), Arg::F(0.0), Arg::F(1.0)]);
            a
        };
        osc_bundle(&[
            osc("/VMC/Ext/OK", &[Arg::I(1)]),
            osc("/VMC/Ext/Root/Pos", &bone("root")),
            osc("/VMC/Ext/Bone/Pos", &bone("Neck")),
            osc(
                "/VMC/Ext/Blend/Val",
                &[Arg::S("JawOpen"), Arg::F(0.1 * k as f32)],
            ),
            osc("/VMC/Ext/Blend/Val", &[Arg::S("Joy"), Arg::F(1.0)]),
            osc("/VMC/Ext/Blend/Apply", &[]),
        ])
    }

    fn run_names(
        names: Names,
        send: impl FnOnce(&UdpSocket, std::net::SocketAddr),
    ) -> (Summary, String, String) {
        let opts = Options {
            profile: Listen::Osc(Profile::Vmc),
            namespace: None,
            names,
            count: None,
            timeout: Some(Duration::from_millis(700)),
            quiet: false,
            values: true,
        };
        run_opts(opts, send)
    }

    fn vrm0_stream(tx: &UdpSocket, to: std::net::SocketAddr) {
        let layout = Arc::new(Layout::new(vec![Group::Arkit]).unwrap());
        let mut cfg = OscConfig::vmc();
        if let facecast_protocol::osc::ProfileOptions::Vmc(v) = &mut cfg.profile {
            v.names = NameTable::Vrm0.shape_names();
        }
        let enc = Encoder::new(cfg).unwrap();
        for k in 0..2 {
            for d in enc
                .encode(&frame(&layout, k), NtpTime::IMMEDIATELY)
                .unwrap()
            {
                tx.send_to(&d, to).unwrap();
            }
        }
    }

    #[test]
    fn third_party_vmc_and_vrm0_named_facecast_frames_are_read_in_auto_mode() {
        let (s, out, err) = run_names(Names::Auto, |tx, to| {
            for k in 0..3 {
                tx.send_to(&performer(k), to).unwrap();
            }
            vrm0_stream(tx, to);
            tx.send_to(&osc("/elsewhere", &[]), to).unwrap();
        });
        assert_eq!(err.lines().count(), 1, "{err}");
        assert!(
            err.starts_with("malformed datagram (16 bytes from 127.0.0.1:")
                && err.contains("unknown-address: unknown address /elsewhere"),
            "{err}"
        );
        assert_eq!((s.frames, s.with_header, s.without_header), (5, 2, 3));
        assert_eq!((s.first, s.last, s.gaps), (Some(0), Some(1), 0));
        assert_eq!(s.unmapped_names, ["Joy"]);
        assert_eq!(s.ignored, 6);
        assert_eq!(s.unreadable, [("unknown-address", 1)]);
        let lines: Vec<&str> = out.lines().collect();
        assert_eq!(lines.len(), 5, "{out}");
        assert!(
            lines[1].starts_with("frame      1 (receiver's count) t=        ?"),
            "{}",
            lines[1]
        );
        assert!(
            lines[1].contains("arkit[1/52] jawOpen=0.10"),
            "{}",
            lines[1]
        );
        assert!(lines[1].contains("unmapped=1"), "{}", lines[1]);
        assert!(lines[3].starts_with("frame      0 t="), "{}", lines[3]);
        assert!(lines[3].contains("jawOpen=0.80"), "{}", lines[3]);
        // --values: the 6 bone values then the 52 weights, exactly.
        let values = lines[2]
            .split("values=[")
            .nth(1)
            .unwrap()
            .trim_end_matches(']');
        let v: Vec<f32> = values.split(',').map(|x| x.parse().unwrap()).collect();
        assert_eq!(v.len(), 6 + 52);
        assert_eq!(v[6 + 17], 0.2f32);
        let line = s.to_string();
        for want in [
            "frames 5 (indices 0..=1)",
            "with facecast's header 2, without 3 (numbered by this receiver",
            "unmapped names 1 (Joy)",
            "unreadable unknown-address 1",
            "malformed 1",
        ] {
            assert!(line.contains(want), "{want}: {line}");
        }
    }

    #[test]
    fn names_told_decode_their_table_only() {
        let (s, _, _) = run_names(Names::Table(NameTable::Vrm0), vrm0_stream);
        assert_eq!((s.frames, s.malformed), (2, 0));
        let (s, _, err) = run_names(Names::Table(NameTable::Arkit), vrm0_stream);
        assert_eq!(s.frames, 0);
        assert_eq!(s.unreadable, [("facecast-frame", 2)]);
        assert!(err.contains("unknown shape `Blink_L`"), "{err}");
        assert!(s.to_string().contains("unreadable facecast-frame 2"));
        assert_eq!("AUTO".parse::<Names>().unwrap(), Names::Auto);
        assert_eq!(
            "perfect-sync".parse::<Names>().unwrap(),
            Names::Table(NameTable::PerfectSync)
        );
        let e = "vrm1".parse::<Names>().unwrap_err().to_string();
        assert!(e.contains("expected auto, arkit"), "{e}");
    }

    #[test]
    fn timeout_ends_a_quiet_stream() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let opts = Options {
            profile: Listen::Osc(Profile::Arkit),
            namespace: None,
            names: Names::Auto,
            count: None,
            timeout: Some(Duration::from_millis(200)),
            quiet: true,
            values: false,
        };
        let (mut out, mut err) = (Vec::new(), Vec::new());
        let s = monitor(&rx, &opts, &mut out, &mut err, &AtomicBool::new(false)).unwrap();
        assert_eq!(s, Summary::default());
    }
}
