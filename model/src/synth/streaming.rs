//! The holistic model as the engine's [`WindowModel`]: the Wav2Vec2 CNN runs incrementally over the
//! audio (each sample once, running GroupNorm/input statistics), the transformer runs on the window
//! plus some left context, and the diffusion models fill the window with the context frames kept.

use std::sync::Arc;
use std::time::Instant;

use candle_core::Tensor;
use facecast_protocol::Layout;

use super::Holistic;
use crate::diffusion::sampler::{Sampling, StepSubset};
use crate::models::wav2vec2::{FrameRate, StatsFloor, StreamConfig, Wav2Vec2Stream};
use crate::{Error, Result};
use facecast_engine::{WindowModel, WindowRequest};

/// Streaming parameters of the audio features.
#[derive(Debug, Clone, PartialEq)]
pub struct FeatureOptions {
    /// Frames of left context the transformer sees before each window (30 fps).
    pub encoder_context: usize,
    /// Span of the running normalisation statistics, seconds.
    pub stats_span_s: f64,
}

impl Default for FeatureOptions {
    fn default() -> Self {
        Self {
            encoder_context: 30,
            stats_span_s: 10.0,
        }
    }
}

/// Seconds spent in each stage of [`StreamingSynth`]'s windows.
#[derive(Debug, Clone, Copy, Default, PartialEq)]
pub struct StageTimes {
    /// Wav2Vec2 CNN on the new audio (incremental).
    pub cnn_s: f64,
    /// Wav2Vec2 transformer over each window and its left context.
    pub encoder_s: f64,
    /// Face and head diffusion sampling.
    pub motion_s: f64,
}

/// The holistic model as a [`WindowModel`]: Wav2Vec2 features computed incrementally as audio
/// arrives, then the face and head diffusion over each window with its context frames kept.
pub struct StreamingSynth {
    synth: Holistic,
    feat_opts: FeatureOptions,
    stream: Wav2Vec2Stream,
    /// Global 16 kHz sample index up to which audio went into the stream.
    pushed: u64,
    /// 30 fps CNN feature rows from global frame `rows_start`.
    rows: Vec<f32>,
    rows_start: u64,
    /// Window frames whose features had to be extrapolated (stream lag at the window end).
    pub padded_feature_frames: u64,
    /// Compute time per stage since the start (for benchmarks and the stats).
    pub times: StageTimes,
    /// Step counts adaptation steps down through (after the configured sampling).
    ladder: Vec<usize>,
}

impl StreamingSynth {
    /// Wraps `synth` for streaming, at frame 0.
    pub fn new(synth: Holistic, feat_opts: FeatureOptions) -> Result<Self> {
        let stream = Self::new_stream(&synth, &feat_opts)?;
        Ok(Self {
            synth,
            feat_opts,
            stream,
            pushed: 0,
            rows: Vec::new(),
            rows_start: 0,
            padded_feature_frames: 0,
            times: StageTimes::default(),
            ladder: vec![50, 25, 10, 5, 2],
        })
    }

    fn new_stream(synth: &Holistic, o: &FeatureOptions) -> Result<Wav2Vec2Stream> {
        Wav2Vec2Stream::new(
            synth.wav2vec2(),
            StreamConfig {
                // The stream's own transformer windows are not used (push_features).
                window: 1,
                hop: 1,
                rate: FrameRate::Video { fps: 30 },
                stats_span_s: Some(o.stats_span_s),
                normalize_input: true,
                floor: Some(StatsFloor::default()),
            },
        )
    }

    /// The wrapped model.
    pub fn synth(&self) -> &Holistic {
        &self.synth
    }

    fn cnn_dim(&self) -> usize {
        self.synth.wav2vec2().cnn_dim()
    }

    /// Denoiser features `(1, frames, ch)` for window frames `[first, first + frames)`.
    fn window_features(&mut self, first: u64, frames: usize) -> Result<Tensor> {
        let c = self.cnn_dim();
        let avail_end = self.rows_start + (self.rows.len() / c) as u64;
        let enc_first = first
            .saturating_sub(self.feat_opts.encoder_context as u64)
            .max(self.rows_start);
        let end = first + frames as u64;
        if avail_end <= enc_first {
            return Err(Error::InvalidInput(format!(
                "no audio features yet for frames {first}..{end}"
            )));
        }
        let lo = ((enc_first - self.rows_start) as usize) * c;
        let hi = ((avail_end.min(end) - self.rows_start) as usize) * c;
        let mut x = self.rows[lo..hi].to_vec();
        // The CNN's receptive field trails the audio by a frame or two: hold the last features.
        let missing = end.saturating_sub(avail_end) as usize;
        if missing > 0 {
            let last = x[x.len() - c..].to_vec();
            for _ in 0..missing {
                x.extend_from_slice(&last);
            }
            self.padded_feature_frames += missing as u64;
        }
        let n = x.len() / c;
        let t = Tensor::from_vec(x, (1, n, c), &candle_core::Device::Cpu)?;
        let h = self
            .synth
            .wav2vec2()
            .encode_cnn_features(&t)?
            .last_hidden_state;
        let h = h.narrow(1, n - frames, frames)?;
        self.synth.map_audio(&h)
    }
}

impl StreamingSynth {
    /// One window of the stream (the engine's [`WindowModel::generate`]).
    fn generate_window(&mut self, req: &WindowRequest<'_>, out: &mut [f32]) -> Result<()> {
        let end = req.audio_start + req.audio.len() as u64;
        if req.audio_start > self.pushed {
            return Err(Error::InvalidInput(format!(
                "audio from sample {} was never seen (got {}..{end})",
                self.pushed, req.audio_start
            )));
        }
        let t0 = Instant::now();
        if end > self.pushed {
            let from = (self.pushed - req.audio_start) as usize;
            let step = self
                .stream
                .push_features(self.synth.wav2vec2(), &req.audio[from..])?;
            self.pushed = end;
            self.rows.extend_from_slice(&step.frames);
        }
        let t1 = Instant::now();
        let feat = self.window_features(req.first_frame, req.frames)?;
        let t2 = Instant::now();
        let ch = self.synth.layout().len();
        let mut reference = req.context.to_vec();
        reference.resize(req.frames * ch, 0.0);
        let known: Vec<bool> = (0..req.frames).map(|j| j < req.context_frames).collect();
        let seed = self
            .synth
            .options()
            .seed
            .wrapping_add(req.window_index.wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let v = self
            .synth
            .sample_window(&feat, &reference, &known, &known, &known, seed, None)?;
        out.copy_from_slice(&v);
        self.times.cnn_s += (t1 - t0).as_secs_f64();
        self.times.encoder_s += (t2 - t1).as_secs_f64();
        self.times.motion_s += t2.elapsed().as_secs_f64();

        // Keep only the rows later windows can read.
        let c = self.cnn_dim();
        // Later windows start at or after this one.
        let keep_from = req
            .first_frame
            .saturating_sub(self.feat_opts.encoder_context as u64);
        if keep_from > self.rows_start {
            let drop = ((keep_from - self.rows_start) as usize).min(self.rows.len() / c);
            self.rows.drain(..drop * c);
            self.rows_start += drop as u64;
        }
        Ok(())
    }
}

impl WindowModel for StreamingSynth {
    fn layout(&self) -> Arc<Layout> {
        self.synth.layout()
    }

    fn frame_multiple(&self) -> usize {
        self.synth.frame_multiple()
    }

    fn min_window(&self) -> usize {
        self.synth.min_window()
    }

    fn stream_window(&self) -> usize {
        self.synth.stream_window()
    }

    fn audio_context_samples(&self) -> u64 {
        // The stream keeps its own history; the engine need not resend old audio.
        0
    }

    fn generate(
        &mut self,
        req: &WindowRequest<'_>,
        out: &mut [f32],
    ) -> facecast_engine::Result<()> {
        self.generate_window(req, out).map_err(Into::into)
    }

    fn reset(&mut self) {
        if let Ok(s) = Self::new_stream(&self.synth, &self.feat_opts) {
            self.stream = s;
        }
        self.pushed = 0;
        self.rows.clear();
        self.rows_start = 0;
        self.padded_feature_frames = 0;
        self.times = StageTimes::default();
    }

    fn reduce_cost(&mut self) -> Option<String> {
        let current = match &self.synth.options().sampling {
            Sampling::Full => usize::MAX,
            Sampling::Respaced { steps } | Sampling::Ddim { steps, .. } => steps.len(),
        };
        let next = *self.ladder.iter().find(|&&n| n < current)?;
        let sampling = match &self.synth.options().sampling {
            Sampling::Ddim { eta, .. } => Sampling::Ddim {
                steps: StepSubset::DdimStride(next),
                eta: *eta,
            },
            _ => Sampling::respaced(next),
        };
        self.synth.set_sampling(sampling).ok()?;
        Some(format!("diffusion steps → {next}"))
    }
}
