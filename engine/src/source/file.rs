//! A file as fast as possible: resampled once, handed out a second at a time (as a long file
//! would be read). Paced files go through a [`super::ring::RingSource`] instead.

use std::time::SystemTime;

use facecast_protocol::clock::SAMPLE_RATE;

use super::{Event, InputStats, Placement, Segment, Source};
use crate::Result;

/// Mono samples of a file, read as fast as the models go: latency means nothing here.
pub struct FileSource {
    audio: Vec<f32>,
    next: usize,
    wall_start: SystemTime,
}

impl FileSource {
    /// `samples` (mono) at `rate` Hz, resampled to the model clock.
    pub fn new(samples: &[f32], rate: u32) -> Result<Self> {
        Ok(Self {
            audio: crate::audio::resample_offline(samples, rate, SAMPLE_RATE)?,
            next: 0,
            wall_start: SystemTime::now(),
        })
    }
}

impl Source for FileSource {
    fn next(&mut self, out: &mut Vec<f32>) -> Result<Event> {
        if self.next >= self.audio.len() {
            return Ok(Event::Finished);
        }
        let end = (self.next + SAMPLE_RATE as usize).min(self.audio.len());
        out.extend_from_slice(&self.audio[self.next..end]);
        self.next = end;
        Ok(Event::Audio { arrival: None })
    }

    fn real_time(&self) -> bool {
        false
    }

    fn place(&self, _seg: &Segment, k: u64) -> Placement {
        Placement::on_wall_clock(self.wall_start, k)
    }

    fn stats(&self) -> InputStats {
        InputStats {
            audio_s: self.next as f64 / SAMPLE_RATE as f64,
            ..InputStats::default()
        }
    }
}
