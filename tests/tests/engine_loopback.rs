//! Across crates: the streaming engine end to end on loopback — audio → scheduler → OSC
//! sender → a UDP socket in the test, decoded with the protocol crate. The motion model is a small
//! deterministic test model (speech energy → jaw), so these tests check the engine, not 3DiFACE.

use std::net::UdpSocket;
use std::sync::atomic::AtomicBool;
use std::sync::Arc;
use std::time::Duration;

use facecast_engine::run::{self, run_to_end, Runner, StreamOptions};
use facecast_engine::sink::{OscDestination, OscSender, Recorder, SendMode};
use facecast_engine::source::file::FileSource;
use facecast_engine::source::ring::RingSource;
use facecast_engine::source::Source;
use facecast_engine::{Preset, Scheduler, WindowModel, WindowPlan, WindowRequest};
use facecast_protocol::osc::{Decoder, NtpTime, OscConfig};
use facecast_protocol::{GroupKind, Layout};

struct EnergyJaw {
    layout: Arc<Layout>,
    delay: Duration,
}

impl WindowModel for EnergyJaw {
    fn layout(&self) -> Arc<Layout> {
        self.layout.clone()
    }
    fn frame_multiple(&self) -> usize {
        4
    }
    fn generate(
        &mut self,
        req: &WindowRequest<'_>,
        out: &mut [f32],
    ) -> facecast_engine::Result<()> {
        std::thread::sleep(self.delay);
        let ch = self.layout.len();
        let jaw = self.layout.range(GroupKind::Arkit).unwrap().start
            + facecast_protocol::arkit_index("jawOpen").unwrap();
        let spf = 16_000.0 / 30.0;
        for j in 0..req.frames {
            let f = req.first_frame + j as u64;
            let a = (f as f64 * spf) as u64;
            let b = ((f + 1) as f64 * spf) as u64;
            let lo = (a.saturating_sub(req.audio_start) as usize).min(req.audio.len());
            let hi = (b.saturating_sub(req.audio_start) as usize).min(req.audio.len());
            let rms = (req.audio[lo..hi].iter().map(|x| x * x).sum::<f32>()
                / (hi - lo).max(1) as f32)
                .sqrt();
            out[j * ch + jaw] = (rms * 4.0).min(1.0);
        }
        for (o, c) in out.iter_mut().zip(req.context) {
            *o = *c;
        }
        Ok(())
    }
    fn reset(&mut self) {}
}

fn speech_like(secs: f64, rate: u32) -> Vec<f32> {
    (0..(secs * rate as f64) as usize)
        .map(|i| {
            let t = i as f64 / rate as f64;
            let env = (t * 3.0 * std::f64::consts::TAU).sin().max(0.0);
            (env * (t * 180.0 * std::f64::consts::TAU).sin() * 0.4) as f32
        })
        .collect()
}

/// How a file is fed.
#[derive(Clone, Copy)]
enum Pacing {
    RealTime,
    AsFastAsPossible,
}

fn file_source(samples: Vec<f32>, rate: u32, pacing: Pacing) -> Box<dyn Source> {
    match pacing {
        Pacing::RealTime => Box::new(RingSource::paced_file(samples, rate).unwrap()),
        Pacing::AsFastAsPossible => Box::new(FileSource::new(&samples, rate).unwrap()),
    }
}

fn run_to_socket(pacing: Pacing, rate: u32, secs: f64) -> (Vec<u64>, run::StreamStats) {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_millis(1500)))
        .unwrap();
    let port = rx.local_addr().unwrap().port();
    let model = EnergyJaw {
        layout: Arc::new(Layout::arkit()),
        delay: Duration::from_millis(1),
    };
    let plan = WindowPlan::from_preset(Preset::Balanced, model.frame_multiple()).unwrap();
    let sched = Scheduler::new(model, plan).unwrap();
    let dest = OscDestination::new(&format!("127.0.0.1:{port}"), OscConfig::arkit()).unwrap();
    let osc = OscSender::start(vec![dest], SendMode::Paced).unwrap();
    let rec = Recorder::for_layout(Layout::arkit()).unwrap();
    let receiver = std::thread::spawn(move || {
        let mut dec = Decoder::new(OscConfig::arkit().decoder()).unwrap();
        let mut buf = [0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(Some(f)) = dec.push(&buf[..n]) {
                got.push((f.frame.index(), f.time_tag));
            }
        }
        got
    });
    let mut runner = Runner::new(Some(sched), StreamOptions::default());
    runner.set_osc(Some(osc));
    runner.set_recorder(Some(rec));
    let mut source = file_source(speech_like(secs, rate), rate, pacing);
    let (mut stats, parts) = run_to_end(runner, &mut source, &AtomicBool::new(false)).unwrap();
    run::add_send_report(&mut stats, parts.osc.unwrap().finish().unwrap());
    let rec = parts.recorder.unwrap();
    let got = receiver.join().unwrap();
    assert_eq!(rec.recording().frames().len() as u64, stats.frames);
    match pacing {
        // Frames of a file read as fast as possible belong to no wall-clock time.
        Pacing::AsFastAsPossible => {
            assert!(got.iter().all(|g| g.1 == Some(NtpTime::IMMEDIATELY)))
        }
        // Paced: tagged with when they leave, never closer than 22 ms (the shared delay
        // falls by at most a third of a frame per frame while the first window's extra delay
        // is worked off), a frame period apart in the median of the last second.
        Pacing::RealTime => {
            let gaps: Vec<f64> = got
                .windows(2)
                .map(|w| w[1].1.unwrap().as_secs_f64() - w[0].1.unwrap().as_secs_f64())
                .collect();
            assert!(gaps.iter().all(|g| *g > 0.022 - 1e-4), "{gaps:?}");
            let mut last: Vec<f64> = gaps[gaps.len() - 30..].to_vec();
            last.sort_by(f64::total_cmp);
            let median = last[last.len() / 2];
            assert!(
                (median - 1.0 / 30.0).abs() < 1e-3,
                "median gap {median}: {gaps:?}"
            );
        }
    }
    (got.into_iter().map(|g| g.0).collect(), stats)
}

#[test]
fn file_as_fast_as_possible_sends_every_frame_in_order() {
    let (indices, stats) = run_to_socket(Pacing::AsFastAsPossible, 44_100, 3.0);
    assert_eq!(stats.frames, 90);
    assert_eq!(indices, (0..90).collect::<Vec<_>>());
    assert!(stats.latency_ms_p50.is_none());
}

#[test]
fn paced_file_measures_latency_and_sends_every_frame() {
    let (indices, stats) = run_to_socket(Pacing::RealTime, 48_000, 4.0);
    assert_eq!(stats.frames, 120);
    assert_eq!(indices, (0..120).collect::<Vec<_>>());
    let p50 = stats.latency_ms_p50.unwrap();
    // Balanced buffers (H − 1 + L) = 5 frames ≈ 167 ms at worst; the median frame waits less.
    assert!(p50 > 0.0 && p50 < 1_000.0, "p50 {p50} ms");
    assert_eq!(stats.dropped_audio_samples, 0);
    assert!(stats.adaptations.is_empty());
}

#[test]
fn a_slow_model_makes_the_engine_adapt_instead_of_falling_behind() {
    let model = EnergyJaw {
        layout: Arc::new(Layout::arkit()),
        // 4-frame hops are 133 ms of audio; 200 ms per window cannot keep up.
        delay: Duration::from_millis(200),
    };
    let plan = WindowPlan::from_preset(Preset::Balanced, 4).unwrap();
    let sched = Scheduler::new(model, plan).unwrap();
    let runner = Runner::new(Some(sched), StreamOptions::default());
    let mut source = file_source(speech_like(6.0, 16_000), 16_000, Pacing::RealTime);
    let (stats, _) = run_to_end(runner, &mut source, &AtomicBool::new(false)).unwrap();
    assert_eq!(stats.frames, 180);
    assert!(!stats.adaptations.is_empty(), "no adaptation: {stats:?}");
    assert!(stats.final_plan.unwrap().hop > plan.hop);
}
