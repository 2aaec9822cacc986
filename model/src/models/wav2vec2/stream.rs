//! Streaming Wav2Vec2: the CNN runs once per audio sample, the transformer on a window.
//!
//! * CNN: new frames `[t0, t1)` need samples `[stride·t0, stride·t1 + rf − stride)` (320 and
//!   80 extra for base); chunk starts lie on the stride grid, so every frame equals the
//!   offline frame apart from the first GroupNorm's statistics.
//! * GroupNorm (group-norm models): per-channel statistics are running sums over the
//!   first-conv frames of the last `stats_span_s` seconds (or all history) plus the chunk's
//!   provisional tail. With the span covering the whole history a chunk's frames equal the
//!   offline frames of the audio received so far (tested).
//! * Floors ([`StatsFloor`]): a stream cannot see the speech still to come, so statistics made
//!   of a noise floor alone would scale that floor up to speech level (a live microphone before
//!   the first sentence, or ten seconds after the last). So quiet audio, more than
//!   [`StatsFloor::gate_db`] under the level in use, does not move the statistics: the input
//!   variance, and each first-GroupNorm channel's, are the span's while the audio is active and
//!   stay where they were while it is quiet. Before any active audio they are priors: a typical
//!   speech level for the input, what pink noise at the normalised level gives each channel; the
//!   input's never falls below an absolute floor.
//! * Output rate: the CNN rate, or 30 fps at the fixed global CNN positions k·5/3 (base),
//!   so streamed frames line up with each other whatever the clip length (offline
//!   `align_corners` positions depend on the length; they differ by ≤ ⅓ CNN frame).
//! * Every `hop` output frames the projection + encoder run on the last `window` frames.

use std::collections::VecDeque;

use candle_core::{Device, Tensor};

use super::{check_finite, lerp_row, FeatExtractNorm, Wav2Vec2Model};
use crate::kernels::norm::ChannelStats;
use crate::{Error, Result};

/// Sample rate the model expects.
pub const SAMPLE_RATE: usize = 16_000;

/// Frame rate of the stream's output frames.
#[derive(Clone, Copy, Debug, PartialEq, Eq)]
pub enum FrameRate {
    /// The CNN rate (50 Hz for base).
    Cnn,
    /// Video frames at `fps` (3DiFACE: 30), linearly interpolated from the CNN frames at the
    /// fixed positions `k · (SAMPLE_RATE / stride) / fps`.
    Video {
        /// Output frames per second.
        fps: usize,
    },
}

/// How a [`Wav2Vec2Stream`] windows and paces its output.
#[derive(Clone, Debug)]
pub struct StreamConfig {
    /// Transformer window length in output frames.
    pub window: usize,
    /// Output frames between two windows.
    pub hop: usize,
    /// Rate of the output frames.
    pub rate: FrameRate,
    /// Span of the running statistics (first GroupNorm and input normalisation), in
    /// seconds; `None` = all audio so far.
    pub stats_span_s: Option<f64>,
    /// Apply the processor normalisation with running mean/variance (needed for layer-norm
    /// models fed raw audio); `false` when the caller feeds `input_values` already.
    pub normalize_input: bool,
    /// Lower bounds on the running variances; `None` = the statistics as they are (a stream
    /// whose span covers all history then equals offline, see the module docs).
    pub floor: Option<StatsFloor>,
}

impl StreamConfig {
    /// 3DiFACE defaults: 30 fps output, 2 s window, 0.5 s hop, 10 s statistics span, floors on.
    pub fn video30(window_s: f64, hop_s: f64) -> Self {
        Self {
            window: (window_s * 30.0).round() as usize,
            hop: (hop_s * 30.0).round() as usize,
            rate: FrameRate::Video { fps: 30 },
            stats_span_s: Some(10.0),
            normalize_input: true,
            floor: Some(StatsFloor::default()),
        }
    }
}

/// Lower bounds on a stream's running variances, so that noise between (or before) sentences
/// is not normalised up to the level of speech.
#[derive(Clone, Copy, Debug, PartialEq)]
pub struct StatsFloor {
    /// Level the input normalisation assumes before any active audio, dBFS RMS (a typical speech
    /// level into a microphone; the training corpus is at −23).
    pub prior_dbfs: f64,
    /// New audio more than this far under the level in use is quiet, dB: a pause or the noise
    /// floor between sentences, which leaves the statistics as they were.
    pub gate_db: f64,
    /// The input level in use never falls below this, dBFS RMS.
    pub floor_dbfs: f64,
    /// Each first-GroupNorm channel's variance before any active audio, relative to what pink
    /// noise at the normalised level gives it (speech on the default encoder: a median 1.04 of
    /// pink's per channel).
    pub group_norm_prior: f64,
}

impl Default for StatsFloor {
    fn default() -> Self {
        Self {
            prior_dbfs: -26.0,
            gate_db: 20.0,
            floor_dbfs: -50.0,
            group_norm_prior: 1.0,
        }
    }
}

impl StatsFloor {
    /// The variance in use after new audio of variance `new`, the span's being `span` and the
    /// one in use `held`: the span's while the new audio is active, else unchanged.
    fn update(&self, held: f64, span: f64, new: f64) -> f64 {
        if new >= held * db_to_power(-self.gate_db) {
            span
        } else {
            held
        }
    }
}

/// One transformer window.
#[derive(Debug, Clone)]
pub struct StreamWindow {
    /// Global output-frame index of the first row.
    pub start_frame: usize,
    /// Global output-frame index of every row (`start_frame..start_frame + n`).
    pub frame_indices: Vec<usize>,
    /// `[n, hidden]` last hidden state of the window.
    pub last_hidden_state: Tensor,
}

/// What one [`Wav2Vec2Stream::push`] produced.
#[derive(Debug, Clone, Default)]
pub struct StreamStep {
    /// Global index of the first new CNN frame, and the new frames `[n, conv_dim[-1]]`.
    pub cnn_first: usize,
    /// The new CNN frames, `[n, conv_dim[-1]]` row-major.
    pub cnn: Vec<f32>,
    /// Global index of the first new output-rate frame, and those frames.
    pub frames_first: usize,
    /// The new output-rate frames (CNN features at the stream's rate), row-major.
    pub frames: Vec<f32>,
    /// Transformer windows completed by this push, in order.
    pub windows: Vec<StreamWindow>,
}

/// Incremental state; the model is passed to every call so it can live anywhere.
pub struct Wav2Vec2Stream {
    cfg: StreamConfig,
    stride: usize,
    extra: usize,
    s0: usize,
    group_norm: bool,
    c: usize,
    /// Normalised samples from global index `audio_start`.
    audio: Vec<f32>,
    audio_start: usize,
    samples_in: usize,
    in_hist: VecDeque<(usize, f64, f64)>,
    in_total: (usize, f64, f64),
    gn_hist: VecDeque<ChannelStats>,
    gn_total: ChannelStats,
    /// The input variance and the first-GroupNorm variances per channel in use (with
    /// `cfg.floor`; the latter for group-norm models only).
    in_hold: f64,
    gn_hold: Vec<f64>,
    /// CNN frames from global index `cnn_start`; `cnn_end` frames computed so far.
    cnn: Vec<f32>,
    cnn_start: usize,
    cnn_end: usize,
    /// Output-rate frames from `out_start`; `out_end` produced so far.
    out: Vec<f32>,
    out_start: usize,
    out_end: usize,
    next_emit: usize,
}

impl Wav2Vec2Stream {
    /// A stream for `model` at frame 0. Errors on a zero window, hop or fps, or a non-positive
    /// statistics span.
    pub fn new(model: &Wav2Vec2Model, cfg: StreamConfig) -> Result<Self> {
        if cfg.window == 0 || cfg.hop == 0 {
            return Err(Error::InvalidInput(format!(
                "stream window ({}) and hop ({}) must be positive",
                cfg.window, cfg.hop
            )));
        }
        if let FrameRate::Video { fps } = cfg.rate {
            if fps == 0 {
                return Err(Error::InvalidInput("stream fps must be positive".into()));
            }
        }
        if cfg.stats_span_s.is_some_and(|s| s.is_nan() || s <= 0.0) {
            return Err(Error::InvalidInput("stats_span_s must be positive".into()));
        }
        if let Some(f) = cfg.floor {
            if !(f.prior_dbfs.is_finite()
                && f.floor_dbfs.is_finite()
                && f.gate_db.is_finite()
                && f.gate_db >= 0.0
                && f.group_norm_prior.is_finite()
                && f.group_norm_prior >= 0.0)
            {
                return Err(Error::InvalidInput(format!(
                    "stream statistics floor must be finite and non-negative: {f:?}"
                )));
            }
        }
        let mc = model.config();
        let c0 = mc.conv_dim[0];
        let group_norm = mc.norm()? == FeatExtractNorm::Group;
        let gn_hold: Vec<f64> = match cfg.floor {
            Some(f) if group_norm => pink_channel_variance(model, c0)
                .into_iter()
                .map(|v| v * f.group_norm_prior)
                .collect(),
            _ => Vec::new(),
        };
        let in_hold = cfg.floor.map_or(0.0, |f| db_to_power(f.prior_dbfs));
        Ok(Self {
            stride: mc.total_stride(),
            extra: mc.receptive_field() - mc.total_stride().min(mc.receptive_field()),
            s0: mc.conv_stride[0],
            group_norm,
            c: model.cnn_dim(),
            next_emit: cfg.hop,
            cfg,
            audio: Vec::new(),
            audio_start: 0,
            samples_in: 0,
            in_hist: VecDeque::new(),
            in_total: (0, 0.0, 0.0),
            gn_hist: VecDeque::new(),
            gn_total: ChannelStats::zeros(c0),
            in_hold,
            gn_hold,
            cnn: Vec::new(),
            cnn_start: 0,
            cnn_end: 0,
            out: Vec::new(),
            out_start: 0,
            out_end: 0,
        })
    }

    /// CNN frames computed so far.
    pub fn cnn_frames(&self) -> usize {
        self.cnn_end
    }

    /// Output-rate frames produced so far.
    pub fn output_frames(&self) -> usize {
        self.out_end
    }

    /// Feeds 16 kHz mono samples; runs the CNN on every complete frame and the transformer
    /// for every window that became due.
    pub fn push(&mut self, model: &Wav2Vec2Model, samples: &[f32]) -> Result<StreamStep> {
        self.push_impl(model, samples, true)
    }

    /// As [`Self::push`], but only the incremental CNN (and video-rate resampling) runs: for
    /// callers that run the transformer on windows of their own choosing
    /// ([`Wav2Vec2Model::encode_cnn_features`]). `step.windows` stays empty.
    pub fn push_features(&mut self, model: &Wav2Vec2Model, samples: &[f32]) -> Result<StreamStep> {
        self.push_impl(model, samples, false)
    }

    fn push_impl(
        &mut self,
        model: &Wav2Vec2Model,
        samples: &[f32],
        windows: bool,
    ) -> Result<StreamStep> {
        check_finite(samples, "audio")?;
        let mut samples = samples.to_vec();
        if self.cfg.normalize_input && !samples.is_empty() {
            self.normalize_new(&mut samples);
        }
        self.samples_in += samples.len();
        self.audio.extend_from_slice(&samples);

        let mut step = StreamStep {
            cnn_first: self.cnn_end,
            frames_first: self.out_end,
            ..Default::default()
        };
        let total = model.config().num_frames(self.samples_in);
        if total > self.cnn_end {
            let (t0, t1) = (self.cnn_end, total);
            let a0 = self.stride * t0 - self.audio_start;
            let a1 = self.stride * t1 + self.extra - self.audio_start;
            let new = self.run_cnn(model, a0, a1, t1 - t0);
            self.cnn.extend_from_slice(&new);
            self.cnn_end = t1;
            step.cnn = new;
            // The next chunk starts at stride·t1; older samples are never read again.
            let keep_from = self.stride * t1;
            self.audio.drain(..keep_from - self.audio_start);
            self.audio_start = keep_from;
        }
        step.frames = self.produce_frames();
        if !windows {
            // Nothing of the window machinery applies; keep only what interpolation still reads.
            self.next_emit = self.out_end;
        }
        while windows && self.out_end >= self.next_emit {
            let end = self.next_emit;
            let start = end.saturating_sub(self.cfg.window);
            step.windows.push(self.window(model, start, end)?);
            self.next_emit += self.cfg.hop;
        }
        self.trim();
        Ok(step)
    }

    fn normalize_new(&mut self, x: &mut [f32]) {
        let (mut n, mut s, mut q) = (0usize, 0f64, 0f64);
        for v in x.iter() {
            n += 1;
            s += *v as f64;
            q += (*v as f64) * (*v as f64);
        }
        self.in_hist.push_back((n, s, q));
        self.in_total = (
            self.in_total.0 + n,
            self.in_total.1 + s,
            self.in_total.2 + q,
        );
        if let Some(span) = self.cfg.stats_span_s {
            let span = (span * SAMPLE_RATE as f64) as usize;
            while self.in_hist.len() > 1 && self.in_total.0 - self.in_hist[0].0 >= span {
                let (a, b, c) = self.in_hist.pop_front().unwrap_or_default();
                self.in_total = (
                    self.in_total.0 - a,
                    self.in_total.1 - b,
                    self.in_total.2 - c,
                );
            }
        }
        let cnt = self.in_total.0.max(1) as f64;
        let mean = self.in_total.1 / cnt;
        let mut var = (self.in_total.2 / cnt - mean * mean).max(0.0);
        if let Some(f) = self.cfg.floor {
            let new = (q - s * s / n as f64) / n.max(1) as f64;
            self.in_hold = f
                .update(self.in_hold, var, new.max(0.0))
                .max(db_to_power(f.floor_dbfs));
            var = self.in_hold;
        }
        let r = 1.0 / (var + 1e-7).sqrt();
        for v in x.iter_mut() {
            *v = ((*v as f64 - mean) * r) as f32;
        }
    }

    /// CNN on the buffered samples `[a0, a1)`, producing `n` new frames.
    fn run_cnn(&mut self, model: &Wav2Vec2Model, a0: usize, a1: usize, n: usize) -> Vec<f32> {
        let cnn = &model.cnn;
        let c0 = cnn.conv0_raw(&self.audio[a0..a1]);
        if !self.group_norm {
            return cnn.finish(c0, None);
        }
        let ch = cnn.layers[0].cout;
        // First-conv frames starting before the next chunk are final; the rest is the
        // tail the next chunk recomputes.
        let committed_rows = (n * self.stride / self.s0).min(c0.len() / ch);
        let committed = ChannelStats::of_rows(&c0[..committed_rows * ch], ch);
        let tail = ChannelStats::of_rows(&c0[committed_rows * ch..], ch);
        // The new frames' own variances decide whether the statistics move.
        let (_, chunk_rstd) = committed.mean_rstd(0.0);
        self.gn_total.add(&committed);
        self.gn_hist.push_back(committed);
        if let Some(span) = self.cfg.stats_span_s {
            let span = (span * SAMPLE_RATE as f64 / self.s0 as f64) as usize;
            while self.gn_hist.len() > 1 && self.gn_total.count - self.gn_hist[0].count >= span {
                if let Some(old) = self.gn_hist.pop_front() {
                    self.gn_total.sub(&old);
                }
            }
        }
        let mut stats = self.gn_total.clone();
        stats.add(&tail);
        let (m, mut r) = stats.mean_rstd(cnn.eps as f64);
        if let Some(f) = self.cfg.floor {
            let eps = cnn.eps as f64;
            for (c, r) in r.iter_mut().enumerate() {
                let chunk_var = if committed_rows == 0 {
                    0.0
                } else {
                    1.0 / (chunk_rstd[c] as f64).powi(2)
                };
                let var = 1.0 / (*r as f64).powi(2) - eps;
                self.gn_hold[c] = f.update(self.gn_hold[c], var, chunk_var);
                *r = (1.0 / (self.gn_hold[c] + eps).sqrt()) as f32;
            }
        }
        cnn.finish(c0, Some((&m, &r)))
    }

    /// Output-rate frames that became computable.
    fn produce_frames(&mut self) -> Vec<f32> {
        let c = self.c;
        let mut new = Vec::new();
        match self.cfg.rate {
            FrameRate::Cnn => {
                let from = self.out_end;
                new.extend_from_slice(
                    &self.cnn[(from - self.cnn_start) * c..(self.cnn_end - self.cnn_start) * c],
                );
                self.out_end = self.cnn_end;
            }
            FrameRate::Video { fps } => {
                let (num, den) = (SAMPLE_RATE, fps * self.stride);
                loop {
                    let k = self.out_end;
                    let i0 = k * num / den;
                    let rem = k * num % den;
                    if !(i0 + 1 < self.cnn_end || (rem == 0 && i0 < self.cnn_end)) {
                        break;
                    }
                    let lam = rem as f32 / den as f32;
                    let r0 = (i0 - self.cnn_start) * c;
                    let r1 = if rem == 0 { r0 } else { r0 + c };
                    let mut row = vec![0f32; c];
                    lerp_row(&mut row, &self.cnn[r0..r0 + c], &self.cnn[r1..r1 + c], lam);
                    new.extend_from_slice(&row);
                    self.out_end += 1;
                }
            }
        }
        self.out.extend_from_slice(&new);
        new
    }

    fn window(&self, model: &Wav2Vec2Model, start: usize, end: usize) -> Result<StreamWindow> {
        let c = self.c;
        let frames = &self.out[(start - self.out_start) * c..(end - self.out_start) * c];
        let e = model.enc.forward(frames, end - start);
        let h = model.config().hidden_size;
        Ok(StreamWindow {
            start_frame: start,
            frame_indices: (start..end).collect(),
            last_hidden_state: Tensor::from_vec(
                e.last_hidden_state,
                (end - start, h),
                &Device::Cpu,
            )?,
        })
    }

    /// Drops frames no future window or interpolation can read.
    fn trim(&mut self) {
        let c = self.c;
        let keep_out = self
            .next_emit
            .saturating_sub(self.cfg.window)
            .min(self.out_end);
        if keep_out > self.out_start + 256 {
            self.out.drain(..(keep_out - self.out_start) * c);
            self.out_start = keep_out;
        }
        let keep_cnn = match self.cfg.rate {
            FrameRate::Cnn => self.cnn_end,
            FrameRate::Video { fps } => {
                (self.out_end * SAMPLE_RATE / (fps * self.stride)).min(self.cnn_end)
            }
        };
        if keep_cnn > self.cnn_start + 256 {
            self.cnn.drain(..(keep_cnn - self.cnn_start) * c);
            self.cnn_start = keep_cnn;
        }
    }
}

fn db_to_power(db: f64) -> f64 {
    10f64.powf(db / 10.0)
}

/// Per-channel variance of the first conv's output for unit-RMS pink noise (2 s, a fixed seed):
/// a speech-shaped level for the first GroupNorm before any speech has been heard.
fn pink_channel_variance(model: &Wav2Vec2Model, channels: usize) -> Vec<f64> {
    let x = facecast_engine::audio::pink_noise(2 * SAMPLE_RATE, 0);
    let stats = ChannelStats::of_rows(&model.cnn.conv0_raw(&x), channels);
    let (_, r) = stats.mean_rstd(0.0);
    r.iter().map(|r| 1.0 / (*r as f64).powi(2)).collect()
}

/// Offline counterpart of the stream's video-rate frames: CNN frames `[l, c]` resampled to
/// `fps` at the fixed positions `k · (SAMPLE_RATE/stride)/fps`, every k whose neighbours exist.
pub fn resample_fixed_positions(
    cnn: &[f32],
    l: usize,
    c: usize,
    stride: usize,
    fps: usize,
) -> Vec<f32> {
    let (num, den) = (SAMPLE_RATE, fps * stride);
    let mut out = Vec::new();
    let mut k = 0;
    loop {
        let i0 = k * num / den;
        let rem = k * num % den;
        if !(i0 + 1 < l || (rem == 0 && i0 < l)) {
            break;
        }
        let i1 = if rem == 0 { i0 } else { i0 + 1 };
        let mut row = vec![0f32; c];
        lerp_row(
            &mut row,
            &cnn[i0 * c..(i0 + 1) * c],
            &cnn[i1 * c..(i1 + 1) * c],
            rem as f32 / den as f32,
        );
        out.extend_from_slice(&row);
        k += 1;
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn quiet_audio_leaves_the_statistics_where_they_were() {
        let f = StatsFloor::default();
        // Active audio (within 20 dB of the level in use): the span's statistics, up or down.
        assert_eq!(f.update(1e-4, 1e-2, 1e-3), 1e-2);
        assert_eq!(f.update(1e-2, 1e-3, 1e-3), 1e-3);
        assert_eq!(f.update(1e-2, 2e-3, 1.01e-4), 2e-3);
        // Quiet audio (a pause, a noise floor 30 dB under it, digital silence): unchanged,
        // however low the span has fallen.
        assert_eq!(f.update(1e-2, 1e-5, 1e-5), 1e-2);
        assert_eq!(f.update(1e-2, 0.0, 0.0), 1e-2);
    }
}
