//! Small dense linear algebra for the rig adapters (f64, row-major): Cholesky solves of the
//! normal equations and 3×3 rotation helpers. The systems are at most a few hundred unknowns,
//! so plain loops beat pulling in a LAPACK binding.

use crate::{Error, Result};

/// Cholesky factor `L` (lower, row-major `n×n`) of a symmetric positive definite `a`.
/// Errors name `what` when the matrix is not positive definite (rank-deficient data).
pub fn cholesky(a: &[f64], n: usize, what: &str) -> Result<Vec<f64>> {
    let mut l = vec![0.0f64; n * n];
    for i in 0..n {
        for j in 0..=i {
            let mut s = a[i * n + j];
            for k in 0..j {
                s -= l[i * n + k] * l[j * n + k];
            }
            if i == j {
                if !(s > 0.0 && s.is_finite()) {
                    return Err(Error::InvalidInput(format!(
                        "{what}: the normal matrix is not positive definite at row {i} \
                         (the basis or the examples are rank-deficient; add ridge regularisation)"
                    )));
                }
                l[i * n + i] = s.sqrt();
            } else {
                l[i * n + j] = s / l[j * n + j];
            }
        }
    }
    Ok(l)
}

/// Solves `L Lᵀ x = b` in place for one right-hand side.
pub fn cholesky_solve(l: &[f64], n: usize, b: &mut [f64]) {
    for i in 0..n {
        let mut s = b[i];
        for k in 0..i {
            s -= l[i * n + k] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
    for i in (0..n).rev() {
        let mut s = b[i];
        for k in i + 1..n {
            s -= l[k * n + i] * b[k];
        }
        b[i] = s / l[i * n + i];
    }
}

/// `(A + ridge·mean(diag A)·I)⁻¹` for a symmetric positive (semi)definite `A` (`n×n`).
pub fn inverse_spd(a: &[f64], n: usize, ridge: f64, what: &str) -> Result<Vec<f64>> {
    let mut m = a.to_vec();
    add_ridge(&mut m, n, ridge);
    let l = cholesky(&m, n, what)?;
    let mut inv = vec![0.0f64; n * n];
    let mut col = vec![0.0f64; n];
    for j in 0..n {
        col.iter_mut().for_each(|v| *v = 0.0);
        col[j] = 1.0;
        cholesky_solve(&l, n, &mut col);
        for i in 0..n {
            inv[i * n + j] = col[i];
        }
    }
    Ok(inv)
}

/// Adds `ridge × mean(diagonal)` to the diagonal (scale-free Tikhonov regularisation).
pub fn add_ridge(a: &mut [f64], n: usize, ridge: f64) {
    if ridge <= 0.0 || n == 0 {
        return;
    }
    let mean = (0..n).map(|i| a[i * n + i].abs()).sum::<f64>() / n as f64;
    let eps = ridge * mean.max(f64::MIN_POSITIVE);
    for i in 0..n {
        a[i * n + i] += eps;
    }
}

pub type Mat3 = [[f64; 3]; 3];

pub const IDENTITY3: Mat3 = [[1.0, 0.0, 0.0], [0.0, 1.0, 0.0], [0.0, 0.0, 1.0]];

/// The cross-product matrix `[w]×` (so `[w]× v = w × v`).
pub fn skew(w: [f64; 3]) -> Mat3 {
    [[0.0, -w[2], w[1]], [w[2], 0.0, -w[0]], [-w[1], w[0], 0.0]]
}

pub fn mat_mul(a: &Mat3, b: &Mat3) -> Mat3 {
    let mut c = [[0.0; 3]; 3];
    for i in 0..3 {
        for j in 0..3 {
            c[i][j] = a[i][0] * b[0][j] + a[i][1] * b[1][j] + a[i][2] * b[2][j];
        }
    }
    c
}

pub fn mat_vec(a: &Mat3, v: [f64; 3]) -> [f64; 3] {
    [
        a[0][0] * v[0] + a[0][1] * v[1] + a[0][2] * v[2],
        a[1][0] * v[0] + a[1][1] * v[1] + a[1][2] * v[2],
        a[2][0] * v[0] + a[2][1] * v[1] + a[2][2] * v[2],
    ]
}

pub fn transpose(a: &Mat3) -> Mat3 {
    [
        [a[0][0], a[1][0], a[2][0]],
        [a[0][1], a[1][1], a[2][1]],
        [a[0][2], a[1][2], a[2][2]],
    ]
}

fn cross(a: [f64; 3], b: [f64; 3]) -> [f64; 3] {
    [
        a[1] * b[2] - a[2] * b[1],
        a[2] * b[0] - a[0] * b[2],
        a[0] * b[1] - a[1] * b[0],
    ]
}

/// Rodrigues' formula: the rotation matrix of axis-angle `w` (radians).
pub fn rodrigues(w: [f64; 3]) -> Mat3 {
    let t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    let k = skew(w);
    let k2 = mat_mul(&k, &k);
    // Series for small angles keeps the result smooth through 0.
    let (a, b) = if t2 < 1e-12 {
        (1.0 - t2 / 6.0, 0.5 - t2 / 24.0)
    } else {
        let t = t2.sqrt();
        (t.sin() / t, (1.0 - t.cos()) / t2)
    };
    let mut r = IDENTITY3;
    for i in 0..3 {
        for j in 0..3 {
            r[i][j] += a * k[i][j] + b * k2[i][j];
        }
    }
    r
}

/// `∂R/∂w_k` of the Rodrigues rotation, exactly (Gallego & Yezzi 2015, eq. 9):
/// `(w_k [w]× + [w × (I − R) e_k]×) R / |w|²`, and `[e_k]×` at `w = 0`.
pub fn rodrigues_derivatives(w: [f64; 3]) -> [Mat3; 3] {
    let t2 = w[0] * w[0] + w[1] * w[1] + w[2] * w[2];
    let mut out = [[[0.0; 3]; 3]; 3];
    if t2 < 1e-16 {
        for (k, o) in out.iter_mut().enumerate() {
            let mut e = [0.0; 3];
            e[k] = 1.0;
            *o = skew(e);
        }
        return out;
    }
    let r = rodrigues(w);
    let wx = skew(w);
    for (k, o) in out.iter_mut().enumerate() {
        // (I − R) e_k is column k of I − R.
        let col = [
            (if k == 0 { 1.0 } else { 0.0 }) - r[0][k],
            (if k == 1 { 1.0 } else { 0.0 }) - r[1][k],
            (if k == 2 { 1.0 } else { 0.0 }) - r[2][k],
        ];
        let c = skew(cross(w, col));
        let mut m = [[0.0; 3]; 3];
        for i in 0..3 {
            for j in 0..3 {
                m[i][j] = (w[k] * wx[i][j] + c[i][j]) / t2;
            }
        }
        *o = mat_mul(&m, &r);
    }
    out
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn cholesky_solves_and_rejects_singular() {
        let a = [4.0, 2.0, 0.6, 2.0, 5.0, 1.0, 0.6, 1.0, 3.0];
        let l = cholesky(&a, 3, "test").unwrap();
        let mut b = [1.0, 2.0, 3.0];
        cholesky_solve(&l, 3, &mut b);
        for i in 0..3 {
            let r: f64 = (0..3).map(|j| a[i * 3 + j] * b[j]).sum();
            assert!((r - [1.0, 2.0, 3.0][i]).abs() < 1e-12);
        }
        let singular = [1.0, 1.0, 1.0, 1.0];
        assert!(cholesky(&singular, 2, "singular").is_err());
        let inv = inverse_spd(&a, 3, 0.0, "inv").unwrap();
        for i in 0..3 {
            for j in 0..3 {
                let e: f64 = (0..3).map(|k| a[i * 3 + k] * inv[k * 3 + j]).sum();
                assert!((e - if i == j { 1.0 } else { 0.0 }).abs() < 1e-12);
            }
        }
    }

    #[test]
    fn rodrigues_is_a_rotation_and_its_derivative_matches_differences() {
        for w in [
            [0.3, -0.2, 0.1],
            [0.0, 0.0, 0.0],
            [1e-5, 0.0, 2e-5],
            [0.0, 2.5, 0.4],
        ] {
            let r = rodrigues(w);
            let rtr = mat_mul(&transpose(&r), &r);
            for (i, row) in rtr.iter().enumerate() {
                for (j, v) in row.iter().enumerate() {
                    let e = if i == j { 1.0 } else { 0.0 };
                    assert!((v - e).abs() < 1e-12);
                }
            }
            let d = rodrigues_derivatives(w);
            let h = 1e-6;
            for k in 0..3 {
                let (mut wp, mut wm) = (w, w);
                wp[k] += h;
                wm[k] -= h;
                let (rp, rm) = (rodrigues(wp), rodrigues(wm));
                for i in 0..3 {
                    for j in 0..3 {
                        let fd = (rp[i][j] - rm[i][j]) / (2.0 * h);
                        assert!((fd - d[k][i][j]).abs() < 1e-6, "w {w:?} k {k}");
                    }
                }
            }
        }
    }
}
