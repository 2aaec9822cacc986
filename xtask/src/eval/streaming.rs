//! Streaming vs offline: the same clips through `facecast stream --fast --record`, which records
//! exactly the frames the real-time engine sends (windows with in-painted context, lookahead
//! thrown away, the preset's step count), scored with the offline metrics.

use std::path::Path;

use anyhow::Result;

use super::{EvalArgs, Target};

/// Streams the clip's audio through the engine and records what it sends to `out` (a `.json` recording).
pub(super) fn record(a: &EvalArgs, t: &Target, out: &Path) -> Result<()> {
    let mut cmd = super::facecast_on(a, "stream", t, a.guidance);
    cmd.arg("--fast")
        .arg("--quiet")
        .arg("--preset")
        .arg(&a.stream_preset)
        .arg("--record")
        .arg(out);
    if let Some(n) = a.stream_crossfade() {
        cmd.arg("--crossfade-frames").arg(n.to_string());
    }
    if let Some(l) = a.stream_lookahead {
        cmd.arg("--lookahead").arg(l.to_string());
    }
    if let Some(c) = a.stream_encoder_context {
        cmd.arg("--encoder-context").arg(c.to_string());
    }
    if let Some(s) = &a.stream_steps {
        cmd.arg("--steps").arg(s);
    }
    super::run_facecast(a, cmd, "stream", &t.id)
}

/// `(streaming − offline) / |offline|`; `None` when either is not finite or offline is 0.
pub fn relative_difference(streaming: f64, offline: f64) -> Option<f64> {
    if !streaming.is_finite() || !offline.is_finite() || offline == 0.0 {
        return None;
    }
    Some((streaming - offline) / offline.abs())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn relative_difference_is_signed_and_guards_zero() {
        assert!((relative_difference(0.45, 0.5).unwrap() + 0.1).abs() < 1e-12);
        assert!((relative_difference(0.55, 0.5).unwrap() - 0.1).abs() < 1e-12);
        assert_eq!(relative_difference(0.3, 0.0), None);
        assert_eq!(relative_difference(f64::NAN, 0.5), None);
    }
}
