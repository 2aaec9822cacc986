//! Head motion (FLAME neck axis-angle, radians; x = pitch, positive nods down; y = yaw; z = roll)
//! and brow raises, made from the clip's prosody the way talking heads move: nods on the
//! energy/F0 accents, a slow settle at phrase ends with a new posture after them, a slow sway,
//! and random variation. Each axis is scaled to the style's share of the corpus target
//! (std ≈ 0.1 rad).

use facecast_protocol::clock::FPS;

use super::audio::Prosody;
use super::rng::Rng;
use super::styles::Style;

/// Corpus target for the per-axis standard deviation of neck rotation (radians).
pub const TARGET_STD: f64 = 0.1;

pub struct Head {
    /// Per frame: neck axis-angle [x, y, z] in radians.
    pub neck: Vec<[f64; 3]>,
    /// Per frame: brow raise weight in [0, 1].
    pub brow: Vec<f64>,
}

/// A smooth bump that rises from 0 at `tau = 0` to 1 at `tau = scale` and decays after.
fn bump(tau: f64, scale: f64) -> f64 {
    if tau <= 0.0 {
        0.0
    } else {
        let u = tau / scale;
        u * (1.0 - u).exp()
    }
}

fn zscore(x: &[Option<f64>]) -> Vec<f64> {
    let vals: Vec<f64> = x.iter().flatten().cloned().collect();
    if vals.len() < 2 {
        return vec![0.0; x.len()];
    }
    let m = vals.iter().sum::<f64>() / vals.len() as f64;
    let s = (vals.iter().map(|v| (v - m).powi(2)).sum::<f64>() / vals.len() as f64)
        .sqrt()
        .max(1e-9);
    x.iter().map(|v| v.map_or(0.0, |v| (v - m) / s)).collect()
}

fn smooth(x: &[f64], radius: usize) -> Vec<f64> {
    (0..x.len())
        .map(|i| {
            let a = i.saturating_sub(radius);
            let b = (i + radius + 1).min(x.len());
            x[a..b].iter().sum::<f64>() / (b - a) as f64
        })
        .collect()
}

/// Two passes of a one-pole low-pass, forward and backward (zero phase), cutoff ≈ `hz`.
fn lowpass(x: &mut [f64], hz: f64) {
    let a = (-std::f64::consts::TAU * hz / f64::from(FPS)).exp();
    for _ in 0..2 {
        let mut y = x.first().copied().unwrap_or(0.0);
        for v in x.iter_mut() {
            y = a * y + (1.0 - a) * *v;
            *v = y;
        }
        let mut y = x.last().copied().unwrap_or(0.0);
        for v in x.iter_mut().rev() {
            y = a * y + (1.0 - a) * *v;
            *v = y;
        }
    }
}

/// Accent frames: local maxima of prominence (energy and F0 together) during speech, at least
/// 270 ms apart, with their strength.
pub fn accents(p: &Prosody) -> Vec<(usize, f64)> {
    let n = p.energy_db.len();
    if n == 0 {
        return Vec::new();
    }
    let max_db = p.energy_db.iter().cloned().fold(f64::MIN, f64::max);
    let active: Vec<bool> = p.energy_db.iter().map(|&e| e > max_db - 30.0).collect();
    let energy = zscore(
        &p.energy_db
            .iter()
            .zip(&active)
            .map(|(&e, &a)| a.then_some(e))
            .collect::<Vec<_>>(),
    );
    let semitones: Vec<Option<f64>> =
        p.f0.iter()
            .map(|f| f.map(|f| 12.0 * (f / 100.0).log2()))
            .collect();
    let f0 = zscore(&semitones);
    let prom = smooth(
        &energy
            .iter()
            .zip(&f0)
            .zip(&active)
            .map(|((e, f), &a)| if a { e + 0.7 * f } else { -2.0 })
            .collect::<Vec<_>>(),
        1,
    );
    let mut peaks: Vec<(usize, f64)> = Vec::new();
    for i in 0..n {
        let a = i.saturating_sub(5);
        let b = (i + 6).min(n);
        if active[i] && prom[i] > 0.5 && prom[a..b].iter().all(|&v| v <= prom[i]) {
            match peaks.last() {
                Some(&(j, v)) if i - j < 8 => {
                    if prom[i] > v {
                        peaks.pop();
                        peaks.push((i, prom[i]));
                    }
                }
                _ => peaks.push((i, prom[i])),
            }
        }
    }
    peaks
}

/// Phrase ends: frames where speech stops for at least 200 ms.
pub fn phrase_ends(p: &Prosody) -> Vec<usize> {
    let max_db = p.energy_db.iter().cloned().fold(f64::MIN, f64::max);
    let active: Vec<bool> = p.energy_db.iter().map(|&e| e > max_db - 30.0).collect();
    let mut out = Vec::new();
    let mut spoke = false;
    let mut i = 0;
    while i < active.len() {
        if active[i] {
            spoke = true;
            i += 1;
            continue;
        }
        let start = i;
        while i < active.len() && !active[i] {
            i += 1;
        }
        if spoke && (i - start >= 6 || i == active.len()) {
            out.push(start);
        }
    }
    out
}

/// Head motion for one clip.
pub fn animate(p: &Prosody, style: &Style, rng: &mut Rng) -> Head {
    let n = p.energy_db.len();
    let acc = accents(p);
    let ends = phrase_ends(p);
    let mut axes = [vec![0.0f64; n], vec![0.0f64; n], vec![0.0f64; n]];
    let mut brow = vec![0.0f64; n];
    let t = |k: usize| k as f64 / f64::from(FPS);

    // Nods lead the accent slightly (head motion anticipates stress by ~50–100 ms), with a
    // small turn and tilt that go with them.
    for &(k, strength) in &acc {
        let amp = strength.clamp(0.5, 2.5) * rng.range(0.7, 1.3);
        let onset = t(k) - rng.range(0.05, 0.12);
        let turn = rng.range(-0.4, 0.4);
        let tilt = rng.range(-0.3, 0.3);
        let scale = rng.range(0.12, 0.2);
        let braise = if strength > 1.0 {
            rng.range(0.6, 1.0)
        } else {
            0.0
        };
        for i in 0..n {
            let b = bump(t(i) - onset, scale);
            axes[0][i] += amp * b;
            axes[1][i] += amp * turn * b;
            axes[2][i] += amp * tilt * b;
            brow[i] += braise * strength.min(2.0) * 0.35 * bump(t(i) - onset + 0.03, scale);
        }
    }
    // Phrase ends: the head settles down slowly and comes back to a new posture.
    let mut posture = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
    let mut changes: Vec<(f64, [f64; 2])> = vec![(0.0, posture)];
    for &k in &ends {
        let amp = rng.range(0.8, 1.6);
        for (i, v) in axes[0].iter_mut().enumerate() {
            *v += amp * bump(t(i) - t(k), 0.35);
        }
        posture = [rng.range(-1.0, 1.0), rng.range(-1.0, 1.0)];
        changes.push((t(k) + 0.2, posture));
    }
    #[allow(clippy::needless_range_loop)] // two axes written per frame
    for i in 0..n {
        let ti = t(i);
        // Postures blend in over ~0.4 s.
        let mut cur = changes[0].1;
        for &(tc, pc) in &changes[1..] {
            let w = ((ti - tc) / 0.4).clamp(0.0, 1.0);
            let w = w * w * (3.0 - 2.0 * w);
            cur = [cur[0] + w * (pc[0] - cur[0]), cur[1] + w * (pc[1] - cur[1])];
        }
        axes[1][i] += 0.8 * cur[0];
        axes[2][i] += 0.6 * cur[1];
    }
    // The head rises a little with pitch (F0 z-score, voiced frames).
    let semitones: Vec<Option<f64>> =
        p.f0.iter()
            .map(|f| f.map(|f| 12.0 * (f / 100.0).log2()))
            .collect();
    let mut f0 = zscore(&semitones);
    lowpass(&mut f0, 1.5);
    for i in 0..n {
        axes[0][i] -= 0.4 * f0[i];
        axes[2][i] += 0.15 * f0[i];
    }
    // Slow sway and random variation: mostly yaw and roll, so that pitch stays dominated by the
    // nods (the part of head motion that speech predicts).
    for (axis, (sway, noise)) in axes
        .iter_mut()
        .zip([(0.15, 0.05), (0.45, 0.1), (0.35, 0.08)])
    {
        let waves: Vec<(f64, f64, f64)> = (0..3)
            .map(|_| {
                (
                    rng.range(0.08, 0.45),
                    rng.range(0.0, std::f64::consts::TAU),
                    sway * rng.range(0.5, 1.5),
                )
            })
            .collect();
        let mut ou = 0.0;
        for (i, v) in axis.iter_mut().enumerate() {
            for &(f, ph, a) in &waves {
                *v += a * (std::f64::consts::TAU * f * t(i) + ph).sin();
            }
            ou += -ou / (0.6 * f64::from(FPS)) + noise * rng.normal();
            *v += ou;
        }
        lowpass(axis, 4.0);
    }
    // Scale each axis to the style's target std around a small random resting offset.
    let mut neck = vec![[0.0f64; 3]; n];
    for (a, axis) in axes.iter().enumerate() {
        let m = axis.iter().sum::<f64>() / n.max(1) as f64;
        let s = (axis.iter().map(|v| (v - m).powi(2)).sum::<f64>() / n.max(1) as f64).sqrt();
        let target = TARGET_STD * style.head_gain * rng.range(0.85, 1.15);
        let offset = 0.02 * rng.normal();
        for (i, v) in axis.iter().enumerate() {
            neck[i][a] = if s > 1e-9 { (v - m) / s * target } else { 0.0 } + offset;
        }
    }
    let brow = brow
        .into_iter()
        .map(|b| (b * style.brow_gain).clamp(0.0, 1.0))
        .collect();
    Head { neck, brow }
}

#[cfg(test)]
mod tests {
    use super::*;
    use crate::corpus::styles;

    /// Two "syllables" of speech with a loud, high-pitched one in the middle, then a pause.
    fn prosody() -> Prosody {
        let n = 90;
        let mut energy_db = vec![-80.0; n];
        let mut f0 = vec![None; n];
        for (i, (e, f)) in energy_db
            .iter_mut()
            .zip(f0.iter_mut())
            .enumerate()
            .take(60)
            .skip(6)
        {
            let accent = (-(((i as f64) - 30.0) / 4.0).powi(2)).exp();
            *e = -30.0 + 12.0 * accent + 2.0 * ((i as f64) * 0.9).sin();
            *f = Some(110.0 + 40.0 * accent);
        }
        Prosody { energy_db, f0 }
    }

    #[test]
    fn accent_and_phrase_end_are_found() {
        let p = prosody();
        let acc = accents(&p);
        assert!(acc.iter().any(|&(k, _)| (28..=32).contains(&k)), "{acc:?}");
        assert_eq!(phrase_ends(&p), vec![60]);
    }

    #[test]
    fn head_std_matches_target_and_nods_follow_accents() {
        let p = prosody();
        let style = &styles::all()[0];
        let mut rng = Rng::new(9);
        let h = animate(&p, style, &mut rng);
        assert_eq!(h.neck.len(), 90);
        for a in 0..3 {
            let v: Vec<f64> = h.neck.iter().map(|x| x[a]).collect();
            let m = v.iter().sum::<f64>() / v.len() as f64;
            let s = (v.iter().map(|x| (x - m).powi(2)).sum::<f64>() / v.len() as f64).sqrt();
            assert!(s > 0.08 && s < 0.12, "axis {a} std {s}");
            let jump = v
                .windows(2)
                .map(|w| (w[1] - w[0]).abs())
                .fold(0.0, f64::max);
            assert!(jump < 0.08, "axis {a} jumps {jump} rad in a frame");
        }
        // The brow rises on the strong accent and rests elsewhere.
        let peak = (0..90)
            .max_by(|&a, &b| h.brow[a].total_cmp(&h.brow[b]))
            .unwrap();
        assert!((24..=36).contains(&peak), "brow peak at {peak}");
        assert!(h.brow[80] < 0.05);
    }

    #[test]
    fn same_seed_same_motion() {
        let p = prosody();
        let style = &styles::all()[3];
        let a = animate(&p, style, &mut Rng::new(4)).neck;
        let b = animate(&p, style, &mut Rng::new(4)).neck;
        let c = animate(&p, style, &mut Rng::new(5)).neck;
        assert_eq!(a, b);
        assert_ne!(a, c);
    }
}
