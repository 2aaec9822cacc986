//! `facecast stream` (a file through the streaming engine), `facecast live` (a capture device) and
//! `facecast devices`.

use std::path::PathBuf;
use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::time::Duration;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_engine::audio::live::{self, LiveOptions};
use facecast_engine::audio::{read_audio, to_mono, ChannelSelect};
use facecast_engine::rig::retarget::names_for_map;
use facecast_engine::run::{
    self, add_send_report, Fixed, Runner, Shaping, StreamOptions, StreamStats,
};
use facecast_engine::sink::{OscDestination, OscSender, Recorder, SendMode};
use facecast_engine::source::file::FileSource;
use facecast_engine::source::ring::RingSource;
use facecast_engine::source::Source;
use facecast_engine::{Preset, Scheduler, WindowModel, WindowPlan, CROSSFADE_FRAMES};
use facecast_model::synth::streaming::{FeatureOptions, StreamingSynth};
use facecast_protocol::osc::{ArkitMode, OscConfig, Packing, Profile, ProfileOptions};

use crate::model_args::ModelArgs;

#[derive(Args, Debug, Clone)]
pub struct OutputArgs {
    /// Destination `[PROFILE@]HOST:PORT`, e.g. `127.0.0.1:9000`, `vmc@127.0.0.1:39539`,
    /// `livelink@192.168.1.20:11111`. Repeat for several receivers. PROFILE defaults to
    /// --profile.
    #[arg(long = "to", value_name = "DEST")]
    pub to: Vec<String>,
    /// Profile for destinations that do not name one: flame, arkit, vmc (OSC) or livelink
    /// (Live Link Face packets for Unreal, port 11111; the subject is --character).
    #[arg(long, default_value = "arkit")]
    pub profile: String,
    /// Character name in the OSC namespace (`/facecast/<character>/...`).
    #[arg(long, default_value = "default")]
    pub character: String,
    /// When frames leave: `paced` (one every 1/30 s after a constant delay, tagged with the time
    /// they leave: for receivers that apply the latest value they got) or `burst` (each hop as
    /// soon as it is computed, tagged with its sound's time: for receivers that buffer by tag).
    /// With --fast frames always leave at once, tagged "immediately".
    #[arg(long, default_value = "paced", value_name = "MODE")]
    pub send: String,
    /// ARKit profile: one `<ns>/arkit` message of 52 floats (`array`) or one `<ns>/arkit/<name>`
    /// message per shape (`per-shape`).
    #[arg(long, default_value = "array", value_name = "MODE")]
    pub arkit_mode: String,
    /// `bundled` (time-tagged bundles) or `unbundled` (every message its own datagram, for
    /// receivers that mishandle bundles).
    #[arg(long, default_value = "bundled")]
    pub packing: String,
    /// Largest datagram in bytes (576..=65507; 1472 fits a LAN's MTU; OscJack reads at most
    /// 4096).
    #[arg(long, default_value_t = facecast_protocol::osc::DEFAULT_MAX_DATAGRAM)]
    pub max_datagram: usize,
    /// VMC: local position sent with the `Neck` bone, `X,Y,Z` in metres (Unity frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3)]
    pub vmc_neck_position: Option<[f32; 3]>,
    /// VMC: local position sent with the `Head` bone, `X,Y,Z` in metres (Unity frame).
    #[arg(long, value_name = "X,Y,Z", value_parser = parse_vec3)]
    pub vmc_head_position: Option<[f32; 3]>,
    /// Also record every frame (`.json` recording or `.csv`).
    #[arg(long)]
    pub record: Option<PathBuf>,
    /// Write the run's statistics (latency, real-time factor, adaptations) as JSON at exit.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    /// Window preset: quality, balanced or low-latency.
    #[arg(long, default_value = "balanced")]
    pub preset: String,
    /// Override the preset: context frames C (already sent, in-painted).
    #[arg(long)]
    pub context: Option<usize>,
    /// Override the preset: new frames per window H.
    #[arg(long)]
    pub hop: Option<usize>,
    /// Override the preset: lookahead frames L (generated, thrown away).
    #[arg(long)]
    pub lookahead: Option<usize>,
    /// Audio before each window that the Wav2Vec2 transformer sees, frames (30 fps): more
    /// context gives features closer to an offline render's, at more compute per window.
    #[arg(long, default_value_t = FeatureOptions::default().encoder_context)]
    pub encoder_context: usize,
    /// Never reduce steps or lengthen hops when falling behind real time.
    #[arg(long)]
    pub no_adapt: bool,
    /// Cross-fade each window's first N new frames from the previous window's prediction of
    /// them (at most the lookahead): more gives smoother seams and fewer lip closures.
    #[arg(long, default_value_t = CROSSFADE_FRAMES)]
    pub crossfade_frames: usize,
    /// Send each window's first new frames as generated (as --crossfade-frames 0).
    #[arg(long)]
    pub no_crossfade: bool,
    /// No status line.
    #[arg(long, short)]
    pub quiet: bool,
    #[command(flatten)]
    pub rig: crate::retarget::RigArgs,
}

#[derive(Args, Debug)]
pub struct StreamArgs {
    /// Speech: WAV, FLAC, MP3 or Ogg Vorbis, any rate and channel count; `-` reads standard input.
    pub audio: PathBuf,
    /// Feed the file as fast as possible instead of at its real-time pace.
    #[arg(long)]
    pub fast: bool,
    #[arg(long, default_value = "mix")]
    pub channel: String,
    #[command(flatten)]
    pub out: OutputArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

#[derive(Args, Debug)]
pub struct LiveArgs {
    /// Audio host: alsa or jack (default: the system's default host).
    #[arg(long)]
    pub host: Option<String>,
    /// Input device (id substring or exact name; see `facecast devices`).
    #[arg(long)]
    pub device: Option<String>,
    /// Input channel: `mix` or a channel number from 0.
    #[arg(long, default_value = "mix")]
    pub channel: String,
    /// Sample rate to request from the device.
    #[arg(long)]
    pub rate: Option<u32>,
    /// Callback size in frames to request from the device.
    #[arg(long)]
    pub buffer: Option<u32>,
    /// Stop after this many seconds (default: run until Ctrl-C).
    #[arg(long)]
    pub duration: Option<f64>,
    #[command(flatten)]
    pub out: OutputArgs,
    #[command(flatten)]
    pub model: ModelArgs,
}

/// What a `--to` destination reads.
#[derive(Debug, Clone, Copy, PartialEq)]
enum Speaks {
    Osc(Profile),
    /// Live Link Face packets (Unreal's own ARKit face source).
    LiveLink,
}

fn parse_profile(s: &str) -> Result<Speaks> {
    match s.to_ascii_lowercase().as_str() {
        "flame" => Ok(Speaks::Osc(Profile::Flame)),
        "arkit" => Ok(Speaks::Osc(Profile::Arkit)),
        "vmc" => Ok(Speaks::Osc(Profile::Vmc)),
        "livelink" => Ok(Speaks::LiveLink),
        _ => bail!("profile `{s}`: expected flame, arkit, vmc or livelink"),
    }
}

/// `X,Y,Z` as three finite floats.
fn parse_vec3(s: &str) -> std::result::Result<[f32; 3], String> {
    let v: Vec<f32> = s
        .split(',')
        .map(|p| p.trim().parse::<f32>())
        .collect::<std::result::Result<_, _>>()
        .map_err(|e| format!("`{s}`: {e}"))?;
    match v[..] {
        [x, y, z] if v.iter().all(|c| c.is_finite()) => Ok([x, y, z]),
        _ => Err(format!("`{s}`: expected three finite numbers X,Y,Z")),
    }
}

fn destinations(o: &OutputArgs) -> Result<Vec<OscDestination>> {
    let default = parse_profile(&o.profile)?;
    let names = o.rig.name_table()?;
    let arkit_mode = match o.arkit_mode.as_str() {
        "array" => ArkitMode::Array,
        "per-shape" => ArkitMode::PerShape,
        m => bail!("--arkit-mode `{m}`: expected array or per-shape"),
    };
    let packing = match o.packing.as_str() {
        "bundled" => Packing::Bundled,
        "unbundled" => Packing::Unbundled,
        m => bail!("--packing `{m}`: expected bundled or unbundled"),
    };
    o.to.iter()
        .map(|d| {
            let (speaks, addr) = match d.split_once('@') {
                Some((p, a)) => (parse_profile(p)?, a),
                None => (default, d.as_str()),
            };
            let by_name = speaks == Speaks::Osc(Profile::Vmc)
                || (speaks == Speaks::Osc(Profile::Arkit) && arkit_mode == ArkitMode::PerShape);
            let receiver = match speaks {
                Speaks::Osc(Profile::Arkit) => "arkit (array mode)".to_string(),
                Speaks::Osc(p) => p.to_string(),
                Speaks::LiveLink => "livelink".to_string(),
            };
            let names = names_for_map(&receiver, by_name, names, o.rig.map.as_deref())
                .with_context(|| format!("--to {d} (--map, --names)"))?;
            let profile = match speaks {
                Speaks::LiveLink => return Ok(OscDestination::live_link(addr, &o.character)?),
                Speaks::Osc(p) => p,
            };
            let mut cfg = OscConfig::new(profile).with_character(&o.character);
            cfg.max_datagram = o.max_datagram;
            cfg.packing = packing;
            match &mut cfg.profile {
                ProfileOptions::Arkit(a) => {
                    a.mode = arkit_mode;
                    if let Some(t) = names {
                        a.names = t.shape_names();
                    }
                }
                ProfileOptions::Vmc(v) => {
                    v.neck_position = o.vmc_neck_position.unwrap_or(v.neck_position);
                    v.head_position = o.vmc_head_position.unwrap_or(v.head_position);
                    if let Some(t) = names {
                        v.names = t.shape_names();
                    }
                }
                ProfileOptions::Flame(_) => {}
            }
            Ok(OscDestination::new(addr, cfg)?)
        })
        .collect()
}

fn plan(o: &OutputArgs, multiple: usize) -> Result<WindowPlan> {
    let preset: Preset = o.preset.parse()?;
    let (c, h, l) = preset.frames();
    Ok(WindowPlan::new(
        o.context.unwrap_or(c),
        o.hop.unwrap_or(h),
        o.lookahead.unwrap_or(l),
        multiple,
    )?)
}

fn ctrl_c() -> Arc<AtomicBool> {
    let stop = Arc::new(AtomicBool::new(false));
    let s = stop.clone();
    // Ctrl-C, SIGTERM and SIGHUP stop the stream within a window and keep the recording and the
    // stats; a second one ends the process at once.
    let _ = ctrlc::set_handler(move || {
        if s.swap(true, Ordering::AcqRel) {
            std::process::exit(130);
        }
    });
    stop
}

/// `duration_reached` is set when `stop` was set by `--duration`, not by the user.
fn run_engine<S: Source>(
    source: &mut S,
    o: &OutputArgs,
    m: &ModelArgs,
    stop: &AtomicBool,
    duration_reached: Option<&AtomicBool>,
) -> Result<StreamStats> {
    let preset: Preset = o.preset.parse()?;
    // Options are checked before the model loads.
    let dests = destinations(o)?;
    let send: SendMode = o.send.parse()?;
    // Output files are distinct and writable: their temporary files are created now.
    let mut outputs = Vec::new();
    outputs.extend(o.record.as_deref().map(|p| ("--record", p)));
    outputs.extend(o.stats.as_deref().map(|p| ("--stats", p)));
    let mut files = crate::output::create_all(&outputs, &[])?.into_iter();
    let record_file = o.record.as_ref().and_then(|_| files.next());
    let stats_file = o.stats.as_ref().and_then(|_| files.next());
    let synth = m.load(Some(preset.steps()))?;
    let model = StreamingSynth::new(
        synth,
        FeatureOptions {
            encoder_context: o.encoder_context,
            ..FeatureOptions::default()
        },
    )?;
    let plan = plan(o, model.frame_multiple())?;
    let mut sched = Scheduler::new(model, plan)?;
    sched.set_crossfade(if o.no_crossfade {
        0
    } else {
        o.crossfade_frames
    });
    // The scheduler may lengthen the context to the models' shortest window.
    let plan = sched.plan();
    let opts = StreamOptions {
        adapt: !o.no_adapt,
        status_line: !o.quiet,
        ..StreamOptions::default()
    };
    let mut runner = Runner::new(Some(sched), opts);
    runner.set_shaping(Shaping {
        head_gain: m.head_gain,
        ..Shaping::default()
    });
    // Rig adapters between the models and the sinks (none unless asked for).
    runner.set_rig(o.rig.config(Some(&m.bundle_path()?), m.seed)?)?;
    let layout = runner
        .output_layout()
        .context("the scheduler has a layout")?;
    if !dests.is_empty() {
        runner.set_osc(Some(OscSender::start(dests, send)?));
    }
    if let Some(f) = record_file {
        // Every frame goes to disk as it is committed (a crash keeps them in the temporary file).
        let r = Recorder::to_file(f, (*layout).clone()).context("--record")?;
        runner.set_recorder(Some(r));
    }
    if !o.quiet {
        eprintln!(
            "window {} frames (context {}, hop {}, lookahead {}); buffering {:.0} ms",
            plan.window(),
            plan.context,
            plan.hop,
            plan.lookahead,
            plan.buffering_s() * 1e3
        );
    }
    // Whatever happens, keep what was produced: the recording and the stats are written even
    // when the stream stops with an error.
    let result = run::run(&mut runner, source, stop, &mut Fixed);
    let (mut stats, parts) = runner.finish(&*source);
    if stats.stopped_by.is_some() && duration_reached.is_some_and(|d| d.load(Ordering::Acquire)) {
        stats.stopped_by = Some("--duration reached".into());
    }
    if let Err(e) = result.and(parts.error.map_or(Ok(()), Err)) {
        stats.stopped_by = Some(format!("error: {e}"));
    }
    if let Some(o) = parts.osc {
        add_send_report(&mut stats, o.finish()?);
    }
    // The recording is completed and renamed onto --record, also after an error; a failed
    // recording is reported after the stats are written.
    let recorded = parts.recorder.map(Recorder::finish).transpose();
    if let Ok(Some(done)) = &recorded {
        if let Some(w) = &done.warning {
            eprintln!("warning: {w}");
        }
        if let Some(p) = &done.path {
            eprintln!("recorded {} frames to {}", done.frames, p.display());
        }
    }
    if let Some(f) = stats_file {
        let mut v = serde_json::to_value(&stats)?;
        if let Some(chain) = parts.rig.as_ref().filter(|c| !c.is_identity()) {
            v["rig"] = serde_json::to_value(chain.stats())?;
        }
        crate::output::write_json(f, &v)?;
    }
    recorded.context("--record")?;
    if !o.quiet {
        eprintln!(
            "{} frames, {:.1} s of audio, real-time factor {:.3}, latency p50/p95/max {} ms{}{}",
            stats.frames,
            stats.audio_s,
            stats.real_time_factor,
            match (
                stats.latency_ms_p50,
                stats.latency_ms_p95,
                stats.latency_ms_max
            ) {
                (Some(a), Some(b), Some(c)) => format!("{a:.0}/{b:.0}/{c:.0}"),
                _ => "–".into(),
            },
            stats
                .first_frame_ms
                .map_or(String::new(), |f| format!(", first frame {f:.0} ms")),
            if stats.adaptations.is_empty() {
                String::new()
            } else {
                format!(", {} adaptations", stats.adaptations.len())
            }
        );
    }
    if stats.lost_audio_s > 0.0 {
        // Frames were still sent for all of it (silence keeps time), so say so even with -q.
        eprintln!(
            "warning: {:.1} s of audio lost ({:.1} s dropped by a full input ring and sent as \
             silence, {:.1} s discarded because the device ran ahead of real time, {:.1} s \
             skipped to catch up)",
            stats.lost_audio_s,
            stats.silence_filled_s,
            stats.ahead_discarded_s,
            stats.skipped_audio_samples as f64 / facecast_protocol::SAMPLE_RATE as f64
        );
    }
    // Send failures are reported even with --quiet: a receiver that got nothing is an error.
    let unreached: Vec<String> = match &stats.osc {
        Some(r) => {
            for p in r.problems() {
                eprintln!("{p}");
            }
            r.unreached()
                .iter()
                .map(|d| {
                    format!(
                        "receiver {} ({}, all {} frames failed)",
                        d.address, d.profile, d.frames
                    )
                })
                .collect()
        }
        None => Vec::new(),
    };
    if let Some(why) = &stats.stopped_by {
        if why.starts_with("error") {
            bail!("stream stopped: {why}");
        }
        eprintln!("stopped: {why}");
    }
    if !unreached.is_empty() {
        bail!("no frame reached {}", unreached.join("; "));
    }
    Ok(stats)
}

pub fn run_stream(a: StreamArgs) -> Result<()> {
    let clip = read_audio(&a.audio)?;
    let mono = to_mono(&clip, a.channel.parse::<ChannelSelect>()?)?;
    let mut source: Box<dyn Source> = if a.fast {
        Box::new(FileSource::new(&mono, clip.sample_rate)?)
    } else {
        Box::new(RingSource::paced_file(mono, clip.sample_rate)?)
    };
    run_engine(&mut source, &a.out, &a.model, &ctrl_c(), None)?;
    Ok(())
}

pub fn run_live(a: LiveArgs) -> Result<()> {
    let input = live::open(&LiveOptions {
        host: a.host.clone(),
        device: a.device.clone(),
        channels: a.channel.parse()?,
        sample_rate: a.rate,
        buffer_frames: a.buffer,
        ring_seconds: 4.0,
    })?;
    if !a.out.quiet {
        eprintln!(
            "capturing {} at {} Hz, {} channel(s)",
            input.device, input.sample_rate, input.device_channels
        );
    }
    let stop = ctrl_c();
    let reached = Arc::new(AtomicBool::new(false));
    if let Some(d) = a.duration {
        if !(d.is_finite() && d > 0.0) {
            bail!("--duration must be a positive number of seconds");
        }
        let (s, r) = (stop.clone(), reached.clone());
        std::thread::spawn(move || {
            std::thread::sleep(Duration::from_secs_f64(d));
            // Unless the user stopped first; the reason is set before the stop is seen.
            if !s.load(Ordering::Acquire) {
                r.store(true, Ordering::Release);
                s.store(true, Ordering::Release);
            }
        });
    }
    let mut source = RingSource::device(input)?;
    run_engine(&mut source, &a.out, &a.model, &stop, Some(&reached))?;
    Ok(())
}

pub fn run_devices() -> Result<()> {
    let devices = live::list_input_devices();
    if devices.is_empty() {
        println!("no input devices found (is a sound card, PipeWire/PulseAudio or a JACK server running?)");
    }
    for d in devices {
        println!(
            "{}{:<6} {:<28} {}{}",
            if d.is_default { "* " } else { "  " },
            d.host,
            d.id,
            d.name,
            match (d.default_rate, d.default_channels) {
                (Some(r), Some(c)) => format!("  ({r} Hz, {c} ch)"),
                _ => String::new(),
            }
        );
    }
    Ok(())
}
