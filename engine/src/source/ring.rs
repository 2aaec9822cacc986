//! A ring filled by a capture callback: a device (behind the `live` feature) or a file's feeder
//! thread that delivers it at its own pace, as a device would. The callback side is
//! [`super::capture::push_block`]; this side reads, fills what the ring dropped with silence (so
//! every later frame keeps time) and
//! resamples to the model clock. A device may not run ahead of the wall clock by more than
//! [`MAX_AHEAD_S`]: what it delivers beyond that (ALSA's `null` device produces samples as fast
//! as it can) is discarded and counted, so memory and time stay bounded.

use std::sync::atomic::{AtomicBool, Ordering};
use std::sync::Arc;
use std::thread::JoinHandle;
use std::time::{Duration, Instant, SystemTime};

use facecast_protocol::clock::SAMPLE_RATE;

use super::capture::{push_block, LiveCounters};
use super::{Arrival, Event, InputStats, Placement, Segment, Source};
use crate::audio::{ChannelSelect, StreamResampler};
use crate::{Error, Result};

/// Frames a file's feeder hands over at a time, as a capture callback would.
const FEEDER_BLOCK: usize = 256;
/// Most input handed on per call, seconds: the run loop sees a stop between calls, so a stream
/// far behind real time still stops within a window or two.
const MAX_CHUNK_S: f64 = 0.1;
/// How far a device's samples may run ahead of the wall clock (its clock drifts, its callback
/// comes in blocks) before the excess is discarded.
pub const MAX_AHEAD_S: f64 = 0.5;

/// What keeps the ring's producer alive and says why it stopped.
enum Producer {
    /// A file fed at real-time pace; `cancel` stops the feeder early.
    Feeder {
        thread: Option<JoinHandle<()>>,
        done: Arc<AtomicBool>,
        cancel: Arc<AtomicBool>,
    },
    /// A capture device (dropping the stream stops it) and the error that ended it, if any.
    #[cfg(feature = "live")]
    Device {
        _stream: cpal::Stream,
        failure: Arc<std::sync::Mutex<Option<String>>>,
    },
}

impl Producer {
    /// Stops a feeder now (the stream ended or was stopped) and waits for its thread.
    fn stop(&mut self) {
        // A single variant without the `live` feature.
        #[allow(irrefutable_let_patterns)]
        if let Producer::Feeder { cancel, thread, .. } = self {
            cancel.store(true, Ordering::Release);
            if let Some(t) = thread.take() {
                let _ = t.join();
            }
        }
    }
}

/// The reading side of a capture ring.
pub struct RingSource {
    consumer: rtrb::Consumer<f32>,
    rate: u32,
    counters: Arc<LiveCounters>,
    producer: Producer,
    resampler: StreamResampler,
    raw: Vec<f32>,
    /// A second of silence, for the samples the ring dropped.
    zeros: Vec<f32>,
    raw_total: u64,
    dropped_seen: u64,
    /// Dropped samples not yet filled with silence.
    pending_gap: u64,
    /// Samples discarded because the device ran ahead of the wall clock.
    ahead_discarded: u64,
    /// Dropped samples filled with silence.
    silence_filled: u64,
    started: Instant,
    wall_start: SystemTime,
}

impl RingSource {
    fn with(
        consumer: rtrb::Consumer<f32>,
        rate: u32,
        counters: Arc<LiveCounters>,
        producer: Producer,
    ) -> Result<Self> {
        Ok(Self {
            consumer,
            rate,
            counters,
            producer,
            resampler: StreamResampler::new(rate, SAMPLE_RATE)?,
            raw: vec![0.0; (rate as f64 * MAX_CHUNK_S).ceil() as usize],
            zeros: vec![0.0; (rate as f64 * MAX_CHUNK_S).ceil() as usize],
            raw_total: 0,
            dropped_seen: 0,
            pending_gap: 0,
            ahead_discarded: 0,
            silence_filled: 0,
            started: Instant::now(),
            wall_start: SystemTime::now(),
        })
    }

    /// A file (mono, `rate` Hz) delivered in blocks at its own pace by a feeder thread, with a
    /// ring of four seconds: latency is meaningful, as from a device.
    pub fn paced_file(samples: Vec<f32>, rate: u32) -> Result<Self> {
        if rate == 0 {
            return Err(Error::InvalidInput("a sample rate of 0 Hz".into()));
        }
        let (mut producer, consumer) = rtrb::RingBuffer::<f32>::new((rate as usize) * 4);
        let counters = Arc::new(LiveCounters::default());
        let done = Arc::new(AtomicBool::new(false));
        let cancel = Arc::new(AtomicBool::new(false));
        let thread = {
            let (counters, done, cancel) = (counters.clone(), done.clone(), cancel.clone());
            std::thread::Builder::new()
                .name("facecast-feeder".into())
                .spawn(move || {
                    let start = Instant::now();
                    for (i, chunk) in samples.chunks(FEEDER_BLOCK).enumerate() {
                        if cancel.load(Ordering::Acquire) {
                            break;
                        }
                        // Block i is delivered when its last sample has "happened".
                        let due =
                            Duration::from_secs_f64(((i + 1) * FEEDER_BLOCK) as f64 / rate as f64);
                        if let Some(wait) = due.checked_sub(start.elapsed()) {
                            std::thread::sleep(wait);
                        }
                        push_block(
                            chunk,
                            1,
                            ChannelSelect::Downmix,
                            &mut producer,
                            &counters,
                            |s| s,
                        );
                    }
                    done.store(true, Ordering::Release);
                })
                .map_err(|e| Error::Config(format!("cannot start the feeder thread: {e}")))?
        };
        Self::with(
            consumer,
            rate,
            counters,
            Producer::Feeder {
                thread: Some(thread),
                done,
                cancel,
            },
        )
    }

    /// A running capture device (kept running by this source).
    #[cfg(feature = "live")]
    pub fn device(input: crate::audio::live::LiveInput) -> Result<Self> {
        let crate::audio::live::LiveInput {
            stream,
            consumer,
            sample_rate,
            counters,
            failure,
            ..
        } = input;
        Self::with(
            consumer,
            sample_rate,
            counters,
            Producer::Device {
                _stream: stream,
                failure,
            },
        )
    }

    /// Input samples the wall clock allows so far (with [`MAX_AHEAD_S`] of slack).
    fn allowed(&self) -> u64 {
        ((self.started.elapsed().as_secs_f64() + MAX_AHEAD_S) * self.rate as f64) as u64
    }

    fn finished(&self) -> bool {
        match &self.producer {
            Producer::Feeder { done, .. } => done.load(Ordering::Acquire),
            #[cfg(feature = "live")]
            Producer::Device { .. } => false,
        }
    }

    fn failure(&self) -> Option<String> {
        if !self.counters.lost.load(Ordering::Acquire) {
            return None;
        }
        Some(match &self.producer {
            #[cfg(feature = "live")]
            Producer::Device { failure, .. } => failure
                .lock()
                .ok()
                .and_then(|f| f.clone())
                .unwrap_or_else(|| "the input device disappeared".into()),
            _ => "the input device disappeared".into(),
        })
    }
}

impl Source for RingSource {
    fn next(&mut self, out: &mut Vec<f32>) -> Result<Event> {
        let mut n = self.consumer.slots().min(self.raw.len());
        // Keep time: audio the ring had to drop comes back as silence of the same length.
        let dropped = self.counters.dropped.load(Ordering::Relaxed);
        self.pending_gap += dropped - self.dropped_seen;
        self.dropped_seen = dropped;
        // Nothing beyond the wall clock (+ slack): the excess is no audio of this moment.
        let ahead = (self.raw_total + self.pending_gap + n as u64).saturating_sub(self.allowed());
        if ahead > 0 {
            let from_gap = ahead.min(self.pending_gap);
            self.pending_gap -= from_gap;
            let from_ring = ((ahead - from_gap) as usize).min(n);
            if from_ring > 0 {
                self.consumer
                    .read_chunk(from_ring)
                    .map_err(|e| Error::InvalidInput(format!("audio ring: {e}")))?
                    .commit_all();
                n -= from_ring;
            }
            self.ahead_discarded += from_gap + from_ring as u64;
        }
        let gap = (self.pending_gap as usize).min(self.zeros.len());
        self.pending_gap -= gap as u64;
        if n == 0 && gap == 0 {
            if let Some(why) = self.failure() {
                return Ok(Event::Failed(why));
            }
            if self.finished() && self.consumer.is_empty() {
                return Ok(Event::Finished);
            }
            std::thread::sleep(Duration::from_millis(2));
            return Ok(Event::Idle);
        }
        if gap > 0 {
            self.resampler.push(&self.zeros[..gap], out)?;
            self.raw_total += gap as u64;
            self.silence_filled += gap as u64;
        }
        if n > 0 {
            let chunk = self
                .consumer
                .read_chunk(n)
                .map_err(|e| Error::InvalidInput(format!("audio ring: {e}")))?;
            let (a, b) = chunk.as_slices();
            self.raw[..a.len()].copy_from_slice(a);
            self.raw[a.len()..a.len() + b.len()].copy_from_slice(b);
            chunk.commit_all();
            self.resampler.push(&self.raw[..n], out)?;
            self.raw_total += n as u64;
        }
        // The last sample handed on came before everything still waiting in the ring (which
        // arrives at the input's rate): the engine's lateness counts the time audio waited.
        let waiting = Duration::from_secs_f64(self.backlog_s());
        let now = Instant::now();
        Ok(Event::Audio {
            arrival: Some(Arrival {
                through: self.raw_total * SAMPLE_RATE as u64 / self.rate as u64,
                at: now.checked_sub(waiting).unwrap_or(now),
            }),
        })
    }

    fn close(&mut self, out: &mut Vec<f32>) -> Result<()> {
        self.producer.stop();
        self.resampler.flush(out)
    }

    fn real_time(&self) -> bool {
        true
    }

    fn backlog_s(&self) -> f64 {
        // Only what real time allows is waiting; the rest will be discarded, not computed.
        let real = self.allowed().saturating_sub(self.raw_total);
        (self.consumer.slots() as u64).min(real) as f64 / self.rate as f64
    }

    fn place(&self, _seg: &Segment, k: u64) -> Placement {
        Placement::on_wall_clock(self.wall_start, k)
    }

    fn stats(&self) -> InputStats {
        let dropped = self.counters.dropped.load(Ordering::Relaxed);
        InputStats {
            audio_s: self.raw_total as f64 / self.rate as f64,
            dropped,
            silence_s: self.silence_filled as f64 / self.rate as f64,
            ahead_discarded_s: self.ahead_discarded as f64 / self.rate as f64,
            repaired: self.counters.non_finite.load(Ordering::Relaxed),
            clipped: self.counters.clipped.load(Ordering::Relaxed),
        }
    }
}

impl Drop for RingSource {
    fn drop(&mut self) {
        self.producer.stop();
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    /// A "device" that produces samples as fast as it can (as ALSA's `null` device does), into
    /// a one-second ring, until stopped.
    fn flooding_device(rate: u32) -> (RingSource, Arc<AtomicBool>, JoinHandle<()>) {
        let (mut producer, consumer) = rtrb::RingBuffer::<f32>::new(rate as usize);
        let counters = Arc::new(LiveCounters::default());
        let stop = Arc::new(AtomicBool::new(false));
        let thread = {
            let (counters, stop) = (counters.clone(), stop.clone());
            std::thread::spawn(move || {
                let block = vec![0.25f32; 512];
                while !stop.load(Ordering::Acquire) {
                    push_block(
                        &block,
                        1,
                        ChannelSelect::Downmix,
                        &mut producer,
                        &counters,
                        |s| s,
                    );
                }
            })
        };
        let done = Arc::new(AtomicBool::new(false));
        let producer = Producer::Feeder {
            thread: None,
            done,
            cancel: Arc::new(AtomicBool::new(false)),
        };
        let source = RingSource::with(consumer, rate, counters, producer).unwrap();
        (source, stop, thread)
    }

    #[test]
    fn a_device_faster_than_real_time_is_held_to_the_wall_clock() {
        let rate = 48_000;
        let (mut src, stop, thread) = flooding_device(rate);
        let t0 = Instant::now();
        let mut out = Vec::new();
        let mut calls = 0;
        while t0.elapsed() < Duration::from_millis(600) {
            src.next(&mut out).unwrap();
            calls += 1;
            // Each call hands over a tenth of a second of input and as much silence at most
            // (a stop is seen between calls), give or take the resampler's block.
            let most = (2.0 * MAX_CHUNK_S + 0.1) * SAMPLE_RATE as f64;
            assert!(out.len() as f64 <= most, "{} samples", out.len());
            out.clear();
        }
        stop.store(true, Ordering::Release);
        thread.join().unwrap();
        let s = src.stats();
        let wall = t0.elapsed().as_secs_f64();
        assert!(calls > 10);
        // What was handed on is bounded by the wall clock plus the slack ...
        assert!(
            s.audio_s <= wall + MAX_AHEAD_S + 0.05,
            "{} s in {wall} s",
            s.audio_s
        );
        assert!(s.audio_s >= wall * 0.5, "{} s in {wall} s", s.audio_s);
        // ... the rest was discarded and counted, and nothing waits beyond real time.
        assert!(s.ahead_discarded_s > 0.0);
        assert!(src.backlog_s() <= MAX_AHEAD_S + 1e-9);
    }
}
