//! Head-motion beats and beat alignment (BA), as Bailando scores dance against music beats and
//! 3DiFACE scores head motion: here the target head's beats play the music's part.
//!
//! - Angular speed of the neck: the geodesic angle between consecutive frames' rotations
//!   (|angle of R_t⁻¹·R_{t+1}|, rad/frame); Bailando uses the Euclidean joint speed, which this
//!   equals for small steps but without the axis-angle wrap-around.
//! - Speed smoothed with a Gaussian (σ = 5 frames, reflected edges, radius 4σ: scipy's
//!   `gaussian_filter` defaults, as in Bailando), motion beats = strict local minima
//!   (`argrelextrema(…, np.less)`: the first and last samples are never beats).
//! - `BA = 1/|B_t| · Σ_{b ∈ B_t} exp(−d(b)² / (2σ²))`, d(b) = frames from target beat b to the
//!   nearest predicted beat, σ = 3 frames (Bailando's `/ 2 / 9`).

/// Rotation angle (rad) between consecutive axis-angle rotations: one value per frame pair.
pub fn angular_speed(rot: &[[f64; 3]]) -> Vec<f64> {
    let q: Vec<[f64; 4]> = rot.iter().map(quat).collect();
    q.windows(2)
        .map(|w| {
            // Relative rotation conj(q0)·q1; its angle is 2·atan2(|vec|, |w|).
            let [a0, a1, a2, a3] = w[0];
            let [b0, b1, b2, b3] = w[1];
            let rw = a0 * b0 + a1 * b1 + a2 * b2 + a3 * b3;
            let rx = a0 * b1 - a1 * b0 - a2 * b3 + a3 * b2;
            let ry = a0 * b2 + a1 * b3 - a2 * b0 - a3 * b1;
            let rz = a0 * b3 - a1 * b2 + a2 * b1 - a3 * b0;
            2.0 * (rx * rx + ry * ry + rz * rz).sqrt().atan2(rw.abs())
        })
        .collect()
}

fn quat(r: &[f64; 3]) -> [f64; 4] {
    let angle = (r[0] * r[0] + r[1] * r[1] + r[2] * r[2]).sqrt();
    if angle < 1e-12 {
        return [1.0, 0.0, 0.0, 0.0];
    }
    let s = (angle / 2.0).sin() / angle;
    [(angle / 2.0).cos(), r[0] * s, r[1] * s, r[2] * s]
}

/// Gaussian smoothing with scipy's `gaussian_filter` defaults (mode `reflect`, truncate 4).
pub fn gaussian_smooth(x: &[f64], sigma: f64) -> Vec<f64> {
    let n = x.len();
    if n == 0 || sigma <= 0.0 {
        return x.to_vec();
    }
    let radius = (4.0 * sigma + 0.5) as isize;
    let w: Vec<f64> = (-radius..=radius)
        .map(|i| (-(i * i) as f64 / (2.0 * sigma * sigma)).exp())
        .collect();
    let norm: f64 = w.iter().sum();
    // `reflect` (d c b a | a b c d | d c b a) is periodic with period 2n.
    let at = |i: isize| -> f64 {
        let p = 2 * n as isize;
        let m = i.rem_euclid(p);
        let k = if m < n as isize { m } else { p - 1 - m };
        x[k as usize]
    };
    (0..n as isize)
        .map(|t| {
            (-radius..=radius)
                .zip(&w)
                .map(|(i, wi)| wi * at(t + i))
                .sum::<f64>()
                / norm
        })
        .collect()
}

/// Indices of strict local minima (both neighbours larger); never the first or last sample.
pub fn local_minima(x: &[f64]) -> Vec<usize> {
    (1..x.len().saturating_sub(1))
        .filter(|&i| x[i] < x[i - 1] && x[i] < x[i + 1])
        .collect()
}

/// Motion beats of a neck rotation track: local minima of the smoothed angular speed.
pub fn motion_beats(rot: &[[f64; 3]], smooth_sigma: f64) -> Vec<usize> {
    local_minima(&gaussian_smooth(&angular_speed(rot), smooth_sigma))
}

/// Beat alignment of `predicted` beats to `target` beats (σ in frames). `None` when the target
/// has no beats (nothing to align to); 0 for a target beat when nothing was predicted.
pub fn beat_alignment(target: &[usize], predicted: &[usize], sigma: f64) -> Option<f64> {
    if target.is_empty() {
        return None;
    }
    let s: f64 = target
        .iter()
        .map(|&b| {
            predicted
                .iter()
                .map(|&p| {
                    let d = p as f64 - b as f64;
                    (-d * d / (2.0 * sigma * sigma)).exp()
                })
                .fold(0.0, f64::max)
        })
        .sum();
    Some(s / target.len() as f64)
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn angular_speed_of_a_constant_rotation_rate() {
        // 0.01 rad/frame about a fixed axis, starting away from the identity.
        let axis = [0.6, 0.0, 0.8];
        let rot: Vec<[f64; 3]> = (0..10)
            .map(|t| {
                let a = 0.3 + 0.01 * t as f64;
                [axis[0] * a, axis[1] * a, axis[2] * a]
            })
            .collect();
        let s = angular_speed(&rot);
        assert_eq!(s.len(), 9);
        for v in s {
            assert!((v - 0.01).abs() < 1e-9, "{v}");
        }
        // Through the ±π wrap the axis-angle jumps but the rotation barely moves.
        let pi = std::f64::consts::PI;
        let s = angular_speed(&[[0.0, 0.0, pi - 0.005], [0.0, 0.0, -(pi - 0.005)]]);
        assert!((s[0] - 0.01).abs() < 1e-9, "{}", s[0]);
    }

    #[test]
    fn smoothing_keeps_constants_and_mass() {
        let c = gaussian_smooth(&[2.0; 7], 5.0);
        assert!(c.iter().all(|v| (v - 2.0).abs() < 1e-12));
        // An impulse in the middle of a long signal spreads but keeps its sum.
        let mut x = vec![0.0; 101];
        x[50] = 1.0;
        let y = gaussian_smooth(&x, 2.0);
        assert!((y.iter().sum::<f64>() - 1.0).abs() < 1e-9);
        assert!(y[50] > y[49] && y[49] > y[48] && (y[49] - y[51]).abs() < 1e-12);
    }

    #[test]
    fn smoothing_reflects_at_the_edges() {
        // `reflect` mirrors about the edge (x[-1] = x[0], x[-2] = x[1]), so for an impulse at
        // sample 0 the output at t gathers the weights at offsets −t and −t−1:
        // y[t] = (w_t + w_{t+1}) / Σw, w_j = exp(−j²/2) for |j| ≤ 4 (radius 4σ), else 0.
        // Ten samples keep the right edge's reflection out of reach.
        let mut x = [0.0; 10];
        x[0] = 1.0;
        let y = gaussian_smooth(&x, 1.0);
        let w = |j: i32| {
            if j > 4 {
                0.0
            } else {
                (-(j * j) as f64 / 2.0).exp()
            }
        };
        let norm: f64 = (-4..=4).map(w).sum();
        for (t, v) in y.iter().enumerate() {
            let want = (w(t as i32) + w(t as i32 + 1)) / norm;
            assert!((v - want).abs() < 1e-12, "{t}: {y:?}");
        }
        assert!((y[0] - 0.640915).abs() < 1e-6, "{y:?}");
    }

    #[test]
    fn beats_are_the_slow_moments_of_a_nodding_head() {
        // A nod: pitch = 0.1·sin(2π t / 20) → speed minima at the turning points t = 5, 15, 25, ...
        let rot: Vec<[f64; 3]> = (0..61)
            .map(|t| {
                [
                    0.1 * (2.0 * std::f64::consts::PI * t as f64 / 20.0).sin(),
                    0.0,
                    0.0,
                ]
            })
            .collect();
        let b = motion_beats(&rot, 1.0);
        // Speed sample k is between frames k and k+1, so a turning point at frame 5 is at 4.5:
        // the minimum lands on 4 or 5.
        assert_eq!(b.len(), 6, "{b:?}");
        for (i, &k) in b.iter().enumerate() {
            let want = 4.5 + 10.0 * i as f64;
            assert!((k as f64 - want).abs() <= 0.5, "{b:?}");
        }
        assert_eq!(local_minima(&[1.0, 0.0, 1.0, 1.0, 2.0, 0.5]), vec![1]);
        assert!(local_minima(&[0.0, 1.0]).is_empty());
    }

    #[test]
    fn beat_alignment_scores() {
        assert_eq!(beat_alignment(&[10, 20], &[10, 20], 3.0), Some(1.0));
        // One beat exact, one 3 frames off (= σ): (1 + e^{-1/2}) / 2.
        let ba = beat_alignment(&[10, 20], &[10, 23, 90], 3.0).unwrap();
        assert!((ba - (1.0 + (-0.5f64).exp()) / 2.0).abs() < 1e-12, "{ba}");
        assert_eq!(beat_alignment(&[10], &[], 3.0), Some(0.0));
        assert_eq!(beat_alignment(&[], &[4], 3.0), None);
        // Far-off beats score about nothing.
        assert!(beat_alignment(&[10], &[40], 3.0).unwrap() < 1e-10);
    }
}
