//! `facecast monitor`: listen on a UDP port, decode facecast OSC frames of one profile, print
//! them compactly, count malformed datagrams (never stopping on them) and summarise at the end.

use std::fmt::Write as _;
use std::io::Write;
use std::net::UdpSocket;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::{Duration, Instant};

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_protocol::osc::{DecodedFrame, Decoder, DecoderConfig, Profile};
use facecast_protocol::{Frame, Group, ARKIT_NAMES};

#[derive(Args, Debug, Clone)]
pub struct MonitorArgs {
    /// UDP port to listen on (VMC: 39539 as a Marionette, 39540 as a Performer).
    #[arg(long)]
    pub port: u16,
    /// Local address to bind.
    #[arg(long, default_value = "0.0.0.0")]
    pub bind: String,
    /// OSC profile of the stream: flame, arkit or vmc.
    #[arg(long, default_value = "arkit")]
    pub profile: String,
    /// Only accept this namespace (flame/arkit), e.g. `/facecast/default`; default: any.
    #[arg(long)]
    pub namespace: Option<String>,
    /// Stop after this many frames.
    #[arg(long)]
    pub count: Option<u64>,
    /// Stop after this many seconds (an error if --count frames have not arrived by then).
    #[arg(long)]
    pub timeout: Option<f64>,
    /// Print only malformed-packet notes and the summary, not every frame.
    #[arg(long, short)]
    pub quiet: bool,
}

/// What a monitoring run saw.
#[derive(Debug, Default, Clone, PartialEq, Eq)]
pub struct Summary {
    pub datagrams: u64,
    pub frames: u64,
    pub malformed: u64,
    /// Frames dropped by the decoder because parts never arrived.
    pub incomplete: u64,
    /// Places where the frame index jumped forward by more than one.
    pub gaps: u64,
    /// Frame indices skipped over in those gaps.
    pub missing: u64,
    /// Frames whose index was not above the previous one.
    pub out_of_order: u64,
    pub first: Option<u64>,
    pub last: Option<u64>,
}

impl Summary {
    fn record(&mut self, index: u64) {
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
        self.frames += 1;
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
        )
    }
}

/// Options of one monitoring run (the CLI's arguments, parsed).
pub struct Options {
    pub profile: Profile,
    pub namespace: Option<String>,
    pub count: Option<u64>,
    pub timeout: Option<Duration>,
    pub quiet: bool,
}

pub fn run(args: MonitorArgs) -> Result<()> {
    let profile: Profile = args.profile.parse()?;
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
    eprintln!(
        "facecast monitor: listening on {} for the {profile} profile",
        socket.local_addr()?
    );
    let opts = Options {
        profile,
        namespace: args.namespace,
        count: args.count,
        timeout,
        quiet: args.quiet,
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
    let mut config = DecoderConfig::any(opts.profile);
    config.namespace = opts.namespace.clone();
    let mut decoder = Decoder::new(config)?;
    // Short read timeouts so --timeout and Ctrl-C are noticed promptly.
    socket.set_read_timeout(Some(Duration::from_millis(50)))?;
    let start = Instant::now();
    let mut summary = Summary::default();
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
        match decoder.push(&buf[..n]) {
            Ok(Some(frame)) => {
                summary.record(frame.frame.index());
                if !opts.quiet {
                    writeln!(out, "{}", describe(&frame))?;
                }
            }
            Ok(None) => {}
            Err(e) => {
                summary.malformed += 1;
                writeln!(err, "malformed datagram ({n} bytes from {from}): {e}")?;
            }
        }
    }
    summary.incomplete = decoder.stats().incomplete;
    out.flush()?;
    Ok(summary)
}

/// One line per frame: index, time, time tag, then a compact view of each group.
pub fn describe(d: &DecodedFrame) -> String {
    let f: &Frame = &d.frame;
    let mut s = format!("frame {:>6} t={:>9.3}s", f.index(), f.time());
    if let Some(tag) = d.time_tag {
        let _ = write!(s, " tag={:.3}", tag.as_unix_secs_f64());
    }
    if d.parts > 1 {
        let _ = write!(s, " parts={}", d.parts);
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
    s
}

#[cfg(test)]
mod tests {
    use super::*;
    use facecast_protocol::osc::{Encoder, NtpTime, OscConfig};
    use facecast_protocol::{Group, Layout};

    fn run_with(
        profile: Profile,
        send: impl FnOnce(&UdpSocket, std::net::SocketAddr),
    ) -> (Summary, String, String) {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
        send(&tx, rx.local_addr().unwrap());
        let opts = Options {
            profile,
            namespace: None,
            count: Some(5),
            timeout: Some(Duration::from_secs(5)),
            quiet: false,
        };
        let (mut out, mut err) = (Vec::new(), Vec::new());
        let s = monitor(&rx, &opts, &mut out, &mut err, &AtomicBool::new(false)).unwrap();
        (
            s,
            String::from_utf8(out).unwrap(),
            String::from_utf8(err).unwrap(),
        )
    }

    fn frame(layout: &Arc<Layout>, k: u64) -> Frame {
        let mut f = Frame::zeros(layout.clone(), k, k as f64 / 30.0).unwrap();
        f.values_mut()[17] = 0.8;
        f
    }

    #[test]
    fn counts_frames_gaps_and_malformed_packets() {
        let layout = Arc::new(Layout::new(vec![Group::Arkit, Group::Jaw, Group::Neck]).unwrap());
        let enc = Encoder::new(OscConfig::vmc()).unwrap();
        let (s, out, err) = run_with(Profile::Vmc, |tx, to| {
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
    fn flame_frames_are_described_per_group() {
        let layout = Arc::new(Layout::flame(10).unwrap());
        let enc = Encoder::new(OscConfig::flame().with_character("bob")).unwrap();
        let (s, out, _) = run_with(Profile::Flame, |tx, to| {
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

    #[test]
    fn timeout_ends_a_quiet_stream() {
        let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
        let opts = Options {
            profile: Profile::Arkit,
            namespace: None,
            count: None,
            timeout: Some(Duration::from_millis(200)),
            quiet: true,
        };
        let (mut out, mut err) = (Vec::new(), Vec::new());
        let s = monitor(&rx, &opts, &mut out, &mut err, &AtomicBool::new(false)).unwrap();
        assert_eq!(s, Summary::default());
    }
}
