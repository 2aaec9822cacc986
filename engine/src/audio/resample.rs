//! Resampling to the models' rate with rubato's FFT resampler (fixed ratio: device and file rates
//! are constant for the life of a stream; a rate change starts a new stream).

use audioadapter_buffers::direct::InterleavedSlice;
use rubato::{Fft, FixedSync, Resampler};

use crate::{Error, Result};

fn construction(from: u32, to: u32, e: impl std::fmt::Display) -> Error {
    Error::InvalidInput(format!("cannot resample {from} Hz to {to} Hz: {e}"))
}

/// Resamples a whole clip; the output is aligned with the input (the resampler's delay is trimmed)
/// and has `round(len · to / from)` samples.
pub fn resample_offline(samples: &[f32], from: u32, to: u32) -> Result<Vec<f32>> {
    if from == 0 || to == 0 {
        return Err(construction(from, to, "sample rates must be positive"));
    }
    if from == to || samples.is_empty() {
        return Ok(samples.to_vec());
    }
    let mut r = Fft::<f32>::new(from as usize, to as usize, 1024, 1, FixedSync::Both)
        .map_err(|e| construction(from, to, e))?;
    let input =
        InterleavedSlice::new(samples, 1, samples.len()).map_err(|e| construction(from, to, e))?;
    let out = r
        .process_all(&input, samples.len(), None)
        .map_err(|e| construction(from, to, e))?;
    let mut v = out.take_data();
    v.truncate(expected_len(samples.len() as u64, from, to) as usize);
    Ok(v)
}

fn expected_len(n: u64, from: u32, to: u32) -> u64 {
    (n * to as u64 + from as u64 / 2) / from as u64
}

/// Streaming resampler for the worker thread: push any number of samples, get every output sample
/// exactly once, aligned so that streamed output equals [`resample_offline`] of the same audio up to
/// the FFT resampler's block effects. Buffers are allocated once, at construction.
pub struct StreamResampler {
    inner: Option<Fft<f32>>,
    from: u32,
    to: u32,
    chunk_in: Vec<f32>,
    filled: usize,
    out_buf: Vec<f32>,
    /// Output samples still to drop at the start (the resampler's delay).
    skip: usize,
    pushed: u64,
    emitted: u64,
}

impl StreamResampler {
    /// A resampler from `from` Hz to `to` Hz (a pass-through when they are equal). Errors on a
    /// rate of 0 or one rubato cannot build.
    pub fn new(from: u32, to: u32) -> Result<Self> {
        if from == 0 || to == 0 {
            return Err(construction(from, to, "sample rates must be positive"));
        }
        let inner = if from == to {
            None
        } else {
            Some(
                Fft::<f32>::new(from as usize, to as usize, 1024, 1, FixedSync::Input)
                    .map_err(|e| construction(from, to, e))?,
            )
        };
        let (chunk, out_max, skip) = match &inner {
            Some(r) => (
                r.input_frames_next(),
                r.output_frames_max(),
                r.output_delay(),
            ),
            None => (0, 0, 0),
        };
        Ok(Self {
            inner,
            from,
            to,
            chunk_in: vec![0.0; chunk],
            filled: 0,
            out_buf: vec![0.0; out_max],
            skip,
            pushed: 0,
            emitted: 0,
        })
    }

    /// The rate it reads, Hz.
    pub fn input_rate(&self) -> u32 {
        self.from
    }

    /// Appends the resampled samples of `input` to `out`.
    pub fn push(&mut self, mut input: &[f32], out: &mut Vec<f32>) -> Result<()> {
        self.pushed += input.len() as u64;
        let Some(r) = self.inner.as_mut() else {
            self.emitted += input.len() as u64;
            out.extend_from_slice(input);
            return Ok(());
        };
        while !input.is_empty() {
            let take = (self.chunk_in.len() - self.filled).min(input.len());
            self.chunk_in[self.filled..self.filled + take].copy_from_slice(&input[..take]);
            self.filled += take;
            input = &input[take..];
            if self.filled == self.chunk_in.len() {
                self.filled = 0;
                let n = self.chunk_in.len();
                let inp = InterleavedSlice::new(&self.chunk_in, 1, n)
                    .map_err(|e| construction(self.from, self.to, e))?;
                let cap = self.out_buf.len();
                let mut outp = InterleavedSlice::new_mut(&mut self.out_buf, 1, cap)
                    .map_err(|e| construction(self.from, self.to, e))?;
                let (_, written) = r
                    .process_into_buffer(&inp, &mut outp, None)
                    .map_err(|e| construction(self.from, self.to, e))?;
                let drop = self.skip.min(written);
                self.skip -= drop;
                out.extend_from_slice(&self.out_buf[drop..written]);
                self.emitted += (written - drop) as u64;
            }
        }
        Ok(())
    }

    /// Drains the resampler's delay with silence so that, in all, `round(pushed · to / from)`
    /// samples have been emitted. The stream can go on afterwards only after [`Self::reset`].
    pub fn flush(&mut self, out: &mut Vec<f32>) -> Result<()> {
        let target = expected_len(self.pushed, self.from, self.to);
        let pushed = self.pushed;
        let zeros = [0.0f32; 256];
        let mut guard = 0;
        while self.emitted < target && self.inner.is_some() {
            self.push(&zeros, out)?;
            guard += 1;
            if guard > 1 << 16 {
                return Err(construction(self.from, self.to, "resampler did not drain"));
            }
        }
        let extra = (self.emitted - target.min(self.emitted)) as usize;
        out.truncate(out.len() - extra.min(out.len()));
        self.emitted = target;
        self.pushed = pushed;
        Ok(())
    }

    /// Starts a new stream at the same rates: drops buffered input and re-arms the delay trim.
    pub fn reset(&mut self) {
        if let Some(r) = self.inner.as_mut() {
            r.reset();
            self.skip = r.output_delay();
        }
        self.filled = 0;
        self.pushed = 0;
        self.emitted = 0;
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tone(rate: u32, secs: f64, hz: f64) -> Vec<f32> {
        (0..(rate as f64 * secs) as usize)
            .map(|i| (2.0 * std::f64::consts::PI * hz * i as f64 / rate as f64).sin() as f32 * 0.5)
            .collect()
    }

    fn tone_at(rate: u32, n: usize, hz: f64, shift: f64) -> Vec<f32> {
        (0..n)
            .map(|i| {
                (2.0 * std::f64::consts::PI * hz * (i as f64 + shift) / rate as f64).sin() as f32
                    * 0.5
            })
            .collect()
    }

    #[test]
    fn offline_keeps_a_tone_in_place() {
        let x = tone(44_100, 1.0, 440.0);
        let y = resample_offline(&x, 44_100, 16_000).unwrap();
        assert_eq!(y.len(), 16_000);
        // Away from the edges the output is the tone sampled at 16 kHz, shifted by less than half
        // a sample (rubato trims its delay in whole samples; 31 µs is far below a video frame).
        let best = (-10..=10)
            .map(|k| {
                let want = tone_at(16_000, 16_000, 440.0, k as f64 * 0.05);
                y[500..15_500]
                    .iter()
                    .zip(&want[500..15_500])
                    .map(|(a, b)| (a - b).abs())
                    .fold(0.0f32, f32::max)
            })
            .fold(f32::INFINITY, f32::min);
        assert!(best < 3e-3, "max error {best}");
    }

    #[test]
    fn streaming_matches_offline() {
        for rate in [22_050u32, 44_100, 48_000, 96_000] {
            let x = tone(rate, 1.3, 300.0);
            let offline = resample_offline(&x, rate, 16_000).unwrap();
            let mut s = StreamResampler::new(rate, 16_000).unwrap();
            let mut out = Vec::new();
            // Odd block sizes, as hosts and devices deliver them.
            for block in x.chunks(333) {
                s.push(block, &mut out).unwrap();
            }
            s.flush(&mut out).unwrap();
            assert_eq!(out.len(), offline.len(), "rate {rate}");
            let err = out[400..out.len() - 400]
                .iter()
                .zip(&offline[400..offline.len() - 400])
                .map(|(a, b)| (a - b).abs())
                .fold(0.0f32, f32::max);
            assert!(err < 2e-3, "rate {rate}: max error {err}");
        }
    }

    #[test]
    fn same_rate_passes_through() {
        let x = tone(16_000, 0.1, 200.0);
        assert_eq!(resample_offline(&x, 16_000, 16_000).unwrap(), x);
        let mut s = StreamResampler::new(16_000, 16_000).unwrap();
        let mut out = Vec::new();
        s.push(&x, &mut out).unwrap();
        s.flush(&mut out).unwrap();
        assert_eq!(out, x);
    }

    #[test]
    fn zero_rate_is_an_error() {
        assert!(resample_offline(&[0.0], 0, 16_000).is_err());
        assert!(StreamResampler::new(48_000, 0).is_err());
    }
}
