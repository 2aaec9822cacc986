//! Offline rendering and editing of whole clips. A clip that fits one window is rendered the
//! authors' way (features over the whole clip, one diffusion pass); longer clips go through
//! overlapping windows whose overlap is in-painted, so length is unbounded and memory is not.

use super::Holistic;
use crate::engine::plan::{frames_for_samples, sample_of_frame};
use crate::models::wav2vec2::normalize_audio;
use crate::{Error, Result};

/// Window geometry for long clips.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub struct RenderOptions {
    /// Longest window, frames (rounded down to the model's multiple). 20 s by default.
    pub max_window: usize,
    /// Frames each window shares with the previous one (in-painted).
    pub overlap: usize,
}

impl Default for RenderOptions {
    fn default() -> Self {
        Self {
            max_window: 600,
            overlap: 60,
        }
    }
}

/// What to keep when editing.
#[derive(Debug, Clone, Copy, PartialEq, Eq)]
pub enum Part {
    Face,
    Head,
    Both,
}

/// Which frames of an existing animation to keep, per part.
#[derive(Debug, Clone)]
pub struct Keep {
    pub face: Vec<bool>,
    pub head: Vec<bool>,
}

/// Renders (or, with `edit`, re-renders around kept frames) a clip of 16 kHz audio.
/// Returns `frames × layout.len()` values for `frames_for_samples(audio.len())` frames.
pub fn render(
    synth: &Holistic,
    audio16k: &[f32],
    edit: Option<(&[f32], &Keep)>,
    opts: RenderOptions,
    mut progress: Option<&mut dyn FnMut(usize, usize)>,
) -> Result<Vec<f32>> {
    let total = frames_for_samples(audio16k.len() as u64) as usize;
    if total == 0 {
        return Err(Error::InvalidInput("the audio is empty".into()));
    }
    let ch = synth.layout().len();
    let m = synth.frame_multiple();
    if let Some((values, keep)) = edit {
        if values.len() != total * ch || keep.face.len() != total || keep.head.len() != total {
            return Err(Error::InvalidInput(format!(
                "the animation has {} frames of {} channels, the audio needs {total} frames of {ch}",
                values.len() / ch.max(1),
                ch
            )));
        }
    }
    // Normalise over the whole clip once (the authors' processor), then cut windows from it.
    let x = normalize_audio(audio16k)?;
    let window = (opts.max_window / m).max(1) * m;
    let padded_total = total.div_ceil(m) * m;
    let single = padded_total <= window;
    let (w, overlap) = if single {
        (padded_total, 0)
    } else {
        let ov = opts.overlap.min(window / 2);
        (window, ov)
    };
    let hop = w - overlap;
    let windows = if single {
        1
    } else {
        (total - overlap).div_ceil(hop)
    };

    let mut out = vec![0f32; total * ch];
    let mut done_windows = 0;
    let mut start = 0usize;
    loop {
        let a = sample_of_frame(start as u64) as usize;
        let b = sample_of_frame((start + w) as u64) as usize;
        let mut seg = x[a.min(x.len())..b.min(x.len())].to_vec();
        seg.resize(b - a, 0.0);
        let feat = synth.clip_features_normalised(&seg, w)?;
        let mut reference = vec![0f32; w * ch];
        let mut face_known = vec![false; w];
        let mut head_known = vec![false; w];
        for j in 0..w {
            let f = start + j;
            if f < total {
                if let Some((values, keep)) = edit {
                    reference[j * ch..(j + 1) * ch].copy_from_slice(&values[f * ch..(f + 1) * ch]);
                    face_known[j] = keep.face[f];
                    head_known[j] = keep.head[f];
                }
            }
            if j < overlap && start > 0 {
                // The overlap with the previous window: keep what was already rendered.
                reference[j * ch..(j + 1) * ch].copy_from_slice(&out[f * ch..(f + 1) * ch]);
                face_known[j] = true;
                head_known[j] = true;
            }
        }
        let seed = synth
            .options()
            .seed
            .wrapping_add((done_windows as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let v = synth.sample_window(&feat, &reference, &face_known, &head_known, seed, None)?;
        let upto = (start + w).min(total);
        out[start * ch..upto * ch].copy_from_slice(&v[..(upto - start) * ch]);
        done_windows += 1;
        if let Some(p) = progress.as_deref_mut() {
            p(done_windows, windows);
        }
        if upto >= total {
            break;
        }
        start += hop;
    }
    Ok(out)
}
