//! LayerNorm over rows and per-channel (GroupNorm with one channel per group) statistics
//! over time, on row-major `[T, C]` data.

/// In-place LayerNorm of every row of width `w.len()`: `(x − mean)/sqrt(var + eps)·w + b`,
/// population variance, two passes (as torch).
pub fn layer_norm_rows(x: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
    let c = w.len();
    debug_assert_eq!(b.len(), c);
    if c == 0 {
        return;
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(x: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
            ln_body(x, w, b, eps)
        }
        #[target_feature(enable = "avx2,fma")]
        unsafe fn avx2(x: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
            ln_body(x, w, b, eps)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: detected.
            return unsafe { avx512(x, w, b, eps) };
        }
        if std::arch::is_x86_feature_detected!("avx2") && std::arch::is_x86_feature_detected!("fma")
        {
            // SAFETY: detected.
            return unsafe { avx2(x, w, b, eps) };
        }
    }
    ln_body(x, w, b, eps)
}

/// Sum with 16 independent lanes so the compiler can vectorise without reassociation.
#[inline(always)]
fn lane_sum(row: &[f32], f: impl Fn(f32) -> f32) -> f32 {
    let mut acc = [0f32; 16];
    let chunks = row.chunks_exact(16);
    let rem = chunks.remainder();
    for ch in chunks {
        for i in 0..16 {
            acc[i] += f(ch[i]);
        }
    }
    let mut s = 0f32;
    for v in rem {
        s += f(*v);
    }
    acc.iter().sum::<f32>() + s
}

#[inline(always)]
fn ln_body(x: &mut [f32], w: &[f32], b: &[f32], eps: f32) {
    let c = w.len();
    for row in x.chunks_exact_mut(c) {
        let mean = lane_sum(row, |v| v) / c as f32;
        let var = lane_sum(row, |v| (v - mean) * (v - mean)) / c as f32;
        let r = 1.0 / (var + eps).sqrt();
        for ((v, w), b) in row.iter_mut().zip(w).zip(b) {
            *v = (*v - mean) * r * w + b;
        }
    }
}

/// Per-channel sums over time of `[T, C]` data, in f64 so running statistics over long
/// histories stay exact to f32 precision.
#[derive(Clone, Debug, PartialEq)]
pub struct ChannelStats {
    pub count: usize,
    pub sum: Vec<f64>,
    pub sum_sq: Vec<f64>,
}

impl ChannelStats {
    pub fn zeros(channels: usize) -> Self {
        Self {
            count: 0,
            sum: vec![0.0; channels],
            sum_sq: vec![0.0; channels],
        }
    }

    /// Statistics of the rows of `x` (row-major, `C = self.sum.len()` columns).
    pub fn of_rows(x: &[f32], channels: usize) -> Self {
        let mut s = Self::zeros(channels);
        s.add_rows(x);
        s
    }

    pub fn add_rows(&mut self, x: &[f32]) {
        let c = self.sum.len();
        for row in x.chunks_exact(c) {
            for ((s, q), v) in self.sum.iter_mut().zip(self.sum_sq.iter_mut()).zip(row) {
                let v = *v as f64;
                *s += v;
                *q += v * v;
            }
            self.count += 1;
        }
    }

    pub fn add(&mut self, other: &Self) {
        self.count += other.count;
        for (a, b) in self.sum.iter_mut().zip(&other.sum) {
            *a += b;
        }
        for (a, b) in self.sum_sq.iter_mut().zip(&other.sum_sq) {
            *a += b;
        }
    }

    pub fn sub(&mut self, other: &Self) {
        self.count -= other.count;
        for (a, b) in self.sum.iter_mut().zip(&other.sum) {
            *a -= b;
        }
        for (a, b) in self.sum_sq.iter_mut().zip(&other.sum_sq) {
            *a -= b;
        }
    }

    /// Per-channel `(mean, 1/sqrt(var + eps))`, population variance.
    pub fn mean_rstd(&self, eps: f64) -> (Vec<f32>, Vec<f32>) {
        let n = self.count.max(1) as f64;
        let mut mean = Vec::with_capacity(self.sum.len());
        let mut rstd = Vec::with_capacity(self.sum.len());
        for (s, q) in self.sum.iter().zip(&self.sum_sq) {
            let m = s / n;
            let var = (q / n - m * m).max(0.0);
            mean.push(m as f32);
            rstd.push((1.0 / (var + eps).sqrt()) as f32);
        }
        (mean, rstd)
    }
}

/// Exact per-channel `(mean, rstd)` over the rows of `[T, C]` (two passes in f64), the
/// statistic of `GroupNorm(C, C)` on `[C, T]`.
pub fn channel_mean_rstd(x: &[f32], channels: usize, eps: f64) -> (Vec<f32>, Vec<f32>) {
    let t = (x.len() / channels.max(1)).max(1) as f64;
    let mut mean = vec![0f64; channels];
    for row in x.chunks_exact(channels) {
        for (m, v) in mean.iter_mut().zip(row) {
            *m += *v as f64;
        }
    }
    mean.iter_mut().for_each(|m| *m /= t);
    let mut var = vec![0f64; channels];
    for row in x.chunks_exact(channels) {
        for ((s, m), v) in var.iter_mut().zip(&mean).zip(row) {
            let d = *v as f64 - m;
            *s += d * d;
        }
    }
    let rstd = var
        .iter()
        .map(|v| (1.0 / (v / t + eps).sqrt()) as f32)
        .collect();
    (mean.iter().map(|m| *m as f32).collect(), rstd)
}

/// In place, per column `c` of `[T, C]`: `(x − mean[c])·rstd[c]·w[c] + b[c]`.
pub fn normalize_columns(x: &mut [f32], mean: &[f32], rstd: &[f32], w: &[f32], b: &[f32]) {
    // Fold the affine into one scale and shift per channel.
    let scale: Vec<f32> = rstd.iter().zip(w).map(|(r, w)| r * w).collect();
    let shift: Vec<f32> = mean
        .iter()
        .zip(&scale)
        .zip(b)
        .map(|((m, s), b)| b - m * s)
        .collect();
    scale_shift_columns(x, &scale, &shift);
}

fn scale_shift_columns(x: &mut [f32], scale: &[f32], shift: &[f32]) {
    #[inline(always)]
    fn body(x: &mut [f32], scale: &[f32], shift: &[f32]) {
        for row in x.chunks_exact_mut(scale.len()) {
            for ((v, s), h) in row.iter_mut().zip(scale).zip(shift) {
                *v = *v * s + h;
            }
        }
    }
    #[cfg(target_arch = "x86_64")]
    {
        #[target_feature(enable = "avx512f")]
        unsafe fn avx512(x: &mut [f32], s: &[f32], h: &[f32]) {
            body(x, s, h)
        }
        if std::arch::is_x86_feature_detected!("avx512f") {
            // SAFETY: detected.
            return unsafe { avx512(x, scale, shift) };
        }
    }
    body(x, scale, shift)
}

/// Adds `bias` to every row of `[T, C]`.
pub fn add_bias_rows(x: &mut [f32], bias: &[f32]) {
    for row in x.chunks_exact_mut(bias.len()) {
        for (v, b) in row.iter_mut().zip(bias) {
            *v += b;
        }
    }
}

/// `x += y`, element-wise.
pub fn add_assign(x: &mut [f32], y: &[f32]) {
    for (a, b) in x.iter_mut().zip(y) {
        *a += b;
    }
}

/// In-place numerically-stable softmax of every row of width `w`.
pub fn softmax_rows(x: &mut [f32], w: usize) {
    for row in x.chunks_exact_mut(w) {
        let m = row.iter().fold(f32::NEG_INFINITY, |a, b| a.max(*b));
        let mut s = 0f32;
        for v in row.iter_mut() {
            *v = (*v - m).exp();
            s += *v;
        }
        let r = 1.0 / s;
        for v in row.iter_mut() {
            *v *= r;
        }
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn layer_norm_rows_matches_definition() {
        let mut x: Vec<f32> = (0..3 * 37)
            .map(|i| ((i * 13 % 29) as f32) * 0.3 - 2.0)
            .collect();
        let orig = x.clone();
        let w: Vec<f32> = (0..37).map(|i| 1.0 + i as f32 * 0.01).collect();
        let b: Vec<f32> = (0..37).map(|i| i as f32 * -0.02).collect();
        layer_norm_rows(&mut x, &w, &b, 1e-5);
        for r in 0..3 {
            let row = &orig[r * 37..(r + 1) * 37];
            let m = row.iter().map(|v| *v as f64).sum::<f64>() / 37.0;
            let v = row.iter().map(|x| (*x as f64 - m).powi(2)).sum::<f64>() / 37.0;
            for c in 0..37 {
                let want = (row[c] as f64 - m) / (v + 1e-5).sqrt() * w[c] as f64 + b[c] as f64;
                assert!((x[r * 37 + c] as f64 - want).abs() < 1e-5);
            }
        }
    }

    #[test]
    fn running_stats_equal_two_pass_stats() {
        let x: Vec<f32> = (0..400 * 8)
            .map(|i| ((i * 7919 % 1000) as f32) / 300.0 - 1.0)
            .collect();
        let (m2, r2) = channel_mean_rstd(&x, 8, 1e-5);
        let mut s = ChannelStats::of_rows(&x[..100 * 8], 8);
        s.add(&ChannelStats::of_rows(&x[100 * 8..], 8));
        let (m1, r1) = s.mean_rstd(1e-5);
        for i in 0..8 {
            assert!((m1[i] - m2[i]).abs() < 1e-6 && (r1[i] / r2[i] - 1.0).abs() < 1e-6);
        }
    }
}
