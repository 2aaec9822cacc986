//! Offline rendering and editing of whole clips. A clip that fits one window is rendered the
//! authors' way (features over the whole clip, one diffusion pass); longer clips go through
//! overlapping windows whose overlap is in-painted, so length is unbounded and memory is not.

use super::Holistic;
use crate::models::wav2vec2::normalize_audio;
use crate::{Error, Result};
use facecast_protocol::clock::{frames_for_samples, sample_of_frame};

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
    /// The chosen frames of the face (the head is kept whole).
    Face,
    /// The chosen frames of the head (the face is kept whole).
    Head,
    /// The chosen frames of both.
    Both,
}

/// Which frames of an existing animation to keep, per part.
#[derive(Debug, Clone)]
pub struct Keep {
    /// Per frame, whether the face keeps its existing values (in-painted, not re-sampled).
    pub face: Vec<bool>,
    /// Per frame, whether the head keeps its existing pose.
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
    // A clip shorter than the models' shortest window (a word, a click) is rendered padded with
    // silence to that window, as the streaming engine does, and cut back to its own frames.
    let shortest = synth.min_window();
    if total < shortest {
        let mut audio = audio16k.to_vec();
        audio.resize(sample_of_frame(shortest as u64) as usize, 0.0);
        let padded_edit = edit.map(|(values, keep)| {
            let mut v = values.to_vec();
            v.resize(shortest * ch, 0.0);
            let pad = |k: &[bool]| {
                let mut k = k.to_vec();
                k.resize(shortest, false);
                k
            };
            let keep = Keep {
                face: pad(&keep.face),
                head: pad(&keep.head),
            };
            (v, keep)
        });
        let edit = padded_edit.as_ref().map(|(v, k)| (v.as_slice(), k));
        let mut out = render(synth, &audio, edit, opts, progress)?;
        out.truncate(total * ch);
        return Ok(out);
    }
    // Normalise over the whole clip once (the authors' processor), then cut windows from it.
    let x = normalize_audio(audio16k)?;
    let (w, overlap, starts) = window_starts(total, m, opts);
    let windows = starts.len();

    let mut out = vec![0f32; total * ch];
    for (k, &start) in starts.iter().enumerate() {
        let a = sample_of_frame(start as u64) as usize;
        let b = sample_of_frame((start + w) as u64) as usize;
        let mut seg = x[a.min(x.len())..b.min(x.len())].to_vec();
        seg.resize(b - a, 0.0);
        let feat = synth.clip_features_normalised(&seg, w)?;
        let mut reference = vec![0f32; w * ch];
        let mut face_known = vec![false; w];
        let mut head_known = vec![false; w];
        let mut head_context = vec![false; w];
        for j in 0..w {
            let f = start + j;
            if f < total {
                if let Some((values, keep)) = edit {
                    reference[j * ch..(j + 1) * ch].copy_from_slice(&values[f * ch..(f + 1) * ch]);
                    face_known[j] = keep.face[f];
                    head_known[j] = keep.head[f];
                }
            }
            if j < overlap && k > 0 {
                // The overlap with the previous window: keep what was already rendered.
                reference[j * ch..(j + 1) * ch].copy_from_slice(&out[f * ch..(f + 1) * ch]);
                face_known[j] = true;
                head_known[j] = true;
                head_context[j] = true;
            }
        }
        let seed = synth
            .options()
            .seed
            .wrapping_add((k as u64).wrapping_mul(0x9E37_79B9_7F4A_7C15));
        let v = synth.sample_window(
            &feat,
            &reference,
            &face_known,
            &head_known,
            &head_context,
            seed,
            None,
        )?;
        let upto = (start + w).min(total);
        out[start * ch..upto * ch].copy_from_slice(&v[..(upto - start) * ch]);
        if let Some(p) = progress.as_deref_mut() {
            p(k + 1, windows);
        }
    }
    Ok(out)
}

/// The window geometry [`render`] uses for `total` frames: (window length, overlap, first frame of
/// every window). New frames of window k > 0 start at `starts[k] + overlap` (the chunk boundary).
pub fn window_starts(
    total: usize,
    multiple: usize,
    opts: RenderOptions,
) -> (usize, usize, Vec<usize>) {
    let m = multiple.max(1);
    let window = (opts.max_window / m).max(1) * m;
    let padded_total = total.div_ceil(m) * m;
    if padded_total <= window {
        return (padded_total, 0, vec![0]);
    }
    let overlap = opts.overlap.min(window / 2);
    let hop = window - overlap;
    let mut starts = vec![0];
    while starts.last().copied().unwrap_or(0) + window < total {
        let next = starts.last().copied().unwrap_or(0) + hop;
        starts.push(next);
    }
    (window, overlap, starts)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn windows_cover_the_clip() {
        let o = RenderOptions {
            max_window: 32,
            overlap: 8,
        };
        assert_eq!(window_starts(20, 4, o), (20, 0, vec![0]));
        assert_eq!(window_starts(21, 4, o), (24, 0, vec![0]));
        let (w, ov, s) = window_starts(66, 8, o);
        assert_eq!((w, ov), (32, 8));
        assert_eq!(s, vec![0, 24, 48]);
        for total in [33usize, 100, 1000] {
            let (w, _, s) = window_starts(total, 8, o);
            assert!(s.last().unwrap() + w >= total);
        }
    }
}
