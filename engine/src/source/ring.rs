//! A ring filled by a capture callback: a device (behind the `live` feature) or a file's feeder
//! thread that delivers it at its own pace, as a device would. The callback side is
//! [`super::capture::push_block`]; this side reads, fills what the ring dropped with silence (so
//! every later frame keeps time) and resamples to the model clock.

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
    raw_total: u64,
    dropped_seen: u64,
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
            raw: vec![0.0; rate as usize],
            raw_total: 0,
            dropped_seen: 0,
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
        let n = self.consumer.slots().min(self.raw.len());
        // Keep time: audio the ring had to drop comes back as silence of the same length.
        let dropped = self.counters.dropped.load(Ordering::Relaxed);
        let gap = (dropped - self.dropped_seen) as usize;
        self.dropped_seen = dropped;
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
            let zeros = vec![0.0f32; gap];
            self.resampler.push(&zeros, out)?;
            self.raw_total += gap as u64;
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
        Ok(Event::Audio {
            arrival: Some(Arrival {
                through: self.raw_total * SAMPLE_RATE as u64 / self.rate as u64,
                at: Instant::now(),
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
        self.consumer.slots() as f64 / self.rate as f64
    }

    fn place(&self, _seg: &Segment, k: u64) -> Placement {
        Placement::on_wall_clock(self.wall_start, k)
    }

    fn stats(&self) -> InputStats {
        InputStats {
            audio_s: self.raw_total as f64 / self.rate as f64,
            dropped: self.counters.dropped.load(Ordering::Relaxed),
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
