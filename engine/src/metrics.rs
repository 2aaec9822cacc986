//! Figures of merit of a motion stream.

/// Mean |second difference| of the frames right at chunk boundaries divided by the mean over all
/// other frames, averaged over channels that move. About 1 means the seams cannot be seen in the
/// motion's acceleration; well above 1 means jumps at the boundaries.
///
/// `values` is frames × `channels`; `chunk_starts` are the first frames of each chunk (the first
/// chunk's start, 0, is not a seam). Returns `None` when there is nothing to compare.
pub fn seam_ratio(values: &[f32], channels: usize, chunk_starts: &[usize]) -> Option<f64> {
    if channels == 0 {
        return None;
    }
    let frames = values.len() / channels;
    if frames < 4 {
        return None;
    }
    let acc = |f: usize, c: usize| -> f64 {
        let v = |k: usize| values[k * channels + c] as f64;
        (v(f + 1) - 2.0 * v(f) + v(f - 1)).abs()
    };
    // The acceleration centred on frames s−1 and s straddles the seam between s−1 and s.
    let mut at_seam = vec![false; frames];
    for &s in chunk_starts.iter().filter(|&&s| s > 1 && s + 1 < frames) {
        at_seam[s - 1] = true;
        at_seam[s] = true;
    }
    let (mut num, mut n) = (0.0, 0usize);
    for c in 0..channels {
        let (mut seam, mut ns, mut rest, mut nr) = (0.0, 0usize, 0.0, 0usize);
        for (f, &seam_here) in at_seam.iter().enumerate().take(frames - 1).skip(1) {
            let a = acc(f, c);
            if seam_here {
                seam += a;
                ns += 1;
            } else {
                rest += a;
                nr += 1;
            }
        }
        if ns == 0 || nr == 0 || rest <= 1e-12 {
            continue;
        }
        num += (seam / ns as f64) / (rest / nr as f64);
        n += 1;
    }
    (n > 0).then(|| num / n as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn smooth_motion_has_no_seams_and_jumps_are_seen() {
        let frames = 300;
        let smooth: Vec<f32> = (0..frames).map(|f| (f as f32 * 0.1).sin()).collect();
        let starts: Vec<usize> = (0..frames).step_by(30).collect();
        let r = seam_ratio(&smooth, 1, &starts).unwrap();
        assert!((r - 1.0).abs() < 0.2, "{r}");
        let mut jumpy = smooth.clone();
        for (f, v) in jumpy.iter_mut().enumerate() {
            *v += 0.3 * (f / 30) as f32 % 2.0;
        }
        assert!(seam_ratio(&jumpy, 1, &starts).unwrap() > 5.0);
        assert!(seam_ratio(&smooth, 1, &[]).is_none());
        assert!(seam_ratio(&[0.0; 10], 1, &[5]).is_none(), "still channel");
    }
}
