//! Sample diversity (Div^L on the lips, Div^H on the head): how far apart K animations of the
//! same audio drawn with different seeds are.
//!
//! For one clip with samples x_1..x_K (T frames each, restricted to a channel set),
//! `D = 1/T · Σ_t [ 2/(K(K−1)) · Σ_{i<j} ‖x_i(t) − x_j(t)‖₂ ]`; the split's figure is the mean of
//! D over clips. Our notes do not hold 3DiFACE's exact formula, so this is the brief's definition.

use anyhow::{bail, Result};
use facecast_protocol::{GroupKind, Layout, ARKIT_NAMES};

/// Row indices of the ARKit lip channels (`mouth*` and `jaw*`: jawOpen, jawForward, jawLeft,
/// jawRight and the 23 mouth shapes).
pub fn lip_channels(layout: &Layout) -> Result<Vec<usize>> {
    let Some(r) = layout.range(GroupKind::Arkit) else {
        bail!("the animation's layout has no arkit group (needed for lip diversity)");
    };
    Ok(ARKIT_NAMES
        .iter()
        .enumerate()
        .filter(|(_, n)| n.starts_with("mouth") || n.starts_with("jaw"))
        .map(|(i, _)| r.start + i)
        .collect())
}

/// Row indices of the FLAME neck axis-angle (3 values).
pub fn neck_channels(layout: &Layout) -> Result<Vec<usize>> {
    let Some(r) = layout.range(GroupKind::Neck) else {
        bail!("the animation's layout has no neck group (needed for head diversity and beats)");
    };
    if r.len() != 3 {
        bail!("the neck group has {} values, expected 3", r.len());
    }
    Ok(r.collect())
}

/// Mean over frames of the mean pairwise L2 distance between the samples on `channels`.
/// Samples of different lengths are compared over the shortest.
pub fn mean_pairwise_distance(samples: &[Vec<Vec<f32>>], channels: &[usize]) -> Result<f64> {
    if samples.len() < 2 {
        bail!("diversity needs at least 2 samples, got {}", samples.len());
    }
    let frames = samples.iter().map(Vec::len).min().unwrap_or(0);
    if frames == 0 {
        bail!("a diversity sample has no frames");
    }
    let width = samples
        .iter()
        .flat_map(|s| s.iter().map(Vec::len))
        .min()
        .unwrap_or(0);
    if let Some(c) = channels.iter().find(|&&c| c >= width) {
        bail!("channel {c} is outside the sample rows ({width} values)");
    }
    let k = samples.len();
    let pairs = (k * (k - 1) / 2) as f64;
    let total: f64 = (0..frames)
        .map(|t| {
            let at: Vec<&[f32]> = samples.iter().map(|s| s[t].as_slice()).collect();
            let mut sum = 0f64;
            for (i, a) in at.iter().enumerate() {
                for b in &at[i + 1..] {
                    let d2: f64 = channels
                        .iter()
                        .map(|&c| ((a[c] - b[c]) as f64).powi(2))
                        .sum();
                    sum += d2.sqrt();
                }
            }
            sum / pairs
        })
        .sum();
    Ok(total / frames as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn rows(v: &[[f32; 2]]) -> Vec<Vec<f32>> {
        v.iter().map(|r| r.to_vec()).collect()
    }

    #[test]
    fn identical_samples_have_no_diversity() {
        let s = rows(&[[0.1, 0.2], [0.3, 0.4]]);
        let d = mean_pairwise_distance(&[s.clone(), s.clone(), s], &[0, 1]).unwrap();
        assert_eq!(d, 0.0);
    }

    #[test]
    fn pairwise_distance_matches_hand_computation() {
        // Frame 0: points (0,0), (3,4), (0,4) → distances 5, 4, 3 → mean 4.
        // Frame 1: all at (1,1) → 0. Mean over frames: 2.
        let a = rows(&[[0.0, 0.0], [1.0, 1.0]]);
        let b = rows(&[[3.0, 4.0], [1.0, 1.0]]);
        let c = rows(&[[0.0, 4.0], [1.0, 1.0]]);
        let d = mean_pairwise_distance(&[a, b, c], &[0, 1]).unwrap();
        assert!((d - 2.0).abs() < 1e-9, "{d}");
    }

    #[test]
    fn only_the_chosen_channels_count_and_the_shortest_sample_bounds_frames() {
        let a = rows(&[[0.0, 100.0], [0.0, 0.0], [9.0, 9.0]]);
        let b = rows(&[[2.0, -100.0], [1.0, 50.0]]);
        let d = mean_pairwise_distance(&[a, b], &[0]).unwrap();
        assert!((d - 1.5).abs() < 1e-9, "{d}");
    }

    #[test]
    fn bad_inputs_are_errors() {
        let a = rows(&[[0.0, 0.0]]);
        assert!(mean_pairwise_distance(std::slice::from_ref(&a), &[0]).is_err());
        assert!(mean_pairwise_distance(&[a.clone(), a.clone()], &[2]).is_err());
        assert!(mean_pairwise_distance(&[a, Vec::new()], &[0]).is_err());
    }

    #[test]
    fn lip_channels_are_the_mouth_and_jaw_shapes() {
        let layout: Layout =
            serde_json::from_str(r#"{"groups":[{"kind":"jaw"},{"kind":"arkit"},{"kind":"neck"}]}"#)
                .unwrap();
        let lips = lip_channels(&layout).unwrap();
        assert_eq!(lips.len(), 27);
        let r = layout.range(GroupKind::Arkit).unwrap();
        let jaw_open = ARKIT_NAMES.iter().position(|n| *n == "jawOpen").unwrap();
        assert!(lips.contains(&(r.start + jaw_open)));
        assert_eq!(neck_channels(&layout).unwrap().len(), 3);
    }
}
