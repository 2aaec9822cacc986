//! FLAME expression and jaw parameters from vertices (the official 3DiFACE face model predicts
//! FLAME-topology vertices, receivers want parameters).
//!
//! With global, neck and eye rotations at rest (3DiFACE's vertices carry no head rotation; the
//! head model's output is the neck group), FLAME's forward pass reduces to
//!
//! ```text
//! p_i = b_i + E_i ψ + Q_i r(R)             (blendshapes + jaw pose correctives, r = vec(R − I))
//! v_i = p_i + w_i (R − I)(p_i − j(ψ))       (skinning: only the jaw joint rotates)
//! j(ψ) = j₀ + Ĵ ψ                           (jaw joint regressed from the shaped mesh)
//! ```
//!
//! where `b` is the subject's FLAME-shaped mesh, `E` the first `K` expression directions, `Q` the
//! jaw block of the pose correctives and `w` the jaw skinning weights. Linearised at `R = I`
//! (`R − I ≈ [ω]×`) it is linear in `x = [ψ; ω]`: `v − b ≈ [E | D] x`, so the per-frame solve is
//! one mat-vec with a pseudo-inverse computed once. Gauss-Newton then refines with the exact
//! Rodrigues rotation, its exact derivative and the pose correctives; the `K×K` block of `JᵀJ`
//! is assembled from 18 precomputed `K×K` moments, so an iteration costs a few `3N×K` passes.

use std::sync::Arc;

use super::flame_model::{FlameModel, JAW_JOINT};
use super::linalg::{
    cholesky, cholesky_solve, inverse_spd, mat_mul, mat_vec, rodrigues, rodrigues_derivatives,
    transpose, Mat3, IDENTITY3,
};
use crate::{Error, Result};

/// What the vertices handed to [`FlameFit::fit`] are relative to.
#[derive(Debug, Clone)]
pub enum FitBase {
    /// Absolute positions of a face whose neutral is FLAME's own template.
    FlameTemplate,
    /// Absolute positions of a subject whose neutral mesh is this (3N values); its FLAME shape
    /// is fitted once and only the motion (vertices − neutral) drives the per-frame fit.
    Subject(Vec<f32>),
    /// Displacements from the subject's neutral (a vertex model without a template).
    Displacement,
}

/// How to fit.
#[derive(Debug, Clone)]
pub struct FitConfig {
    /// Expression coefficients to solve for (the first `K` of the model's directions).
    pub expressions: usize,
    /// Gauss-Newton iterations after the linear solve (0 = linear only).
    pub gauss_newton: usize,
    /// Tikhonov regularisation relative to the normal matrix' mean diagonal.
    pub ridge: f64,
    /// Identity coefficients used for [`FitBase::Subject`] (at most the model's).
    pub shape_count: usize,
}

impl Default for FitConfig {
    fn default() -> Self {
        Self {
            expressions: 50,
            gauss_newton: 1,
            ridge: 1e-9,
            shape_count: 300,
        }
    }
}

/// One frame's parameters.
#[derive(Debug, Clone, PartialEq)]
pub struct FitResult {
    /// FLAME expression coefficients, [`FitConfig::expressions`] of them.
    pub expression: Vec<f32>,
    /// Jaw axis-angle, radians.
    pub jaw: [f32; 3],
    /// Root-mean-square vertex distance between the fitted model and the target, millimetres
    /// (assuming the mesh is in metres, as FLAME and VOCA are).
    pub residual_mm: f32,
    /// Gauss-Newton iterations run.
    pub iterations: usize,
}

/// A prepared fitter for one FLAME model and one subject.
pub struct FlameFit {
    model: Arc<FlameModel>,
    cfg: FitConfig,
    n: usize,
    k: usize,
    /// Subject's FLAME-shaped neutral `b` (3N).
    base: Vec<f64>,
    /// Subject neutral subtracted from incoming vertices (None: see `FitBase`).
    offset: Option<Vec<f32>>,
    /// Jaw joint of `b`.
    j0: [f64; 3],
    /// `Ĵ` (3 × K): how the jaw joint moves with expression.
    jhat: Vec<f64>,
    /// First K expression directions, `3N × K` contiguous.
    e: Vec<f32>,
    /// Jaw pose correctives, `3N × 9`.
    q: Vec<f32>,
    /// Jaw skinning weight per vertex.
    w: Vec<f32>,
    /// `(K+3) × 3N` pseudo-inverse of the linearised system.
    pinv: Vec<f32>,
    /// Moments for `JᵀJ`: `G0 = Σ E_iᵀE_i`, `G1[a][b] = Σ w E_{i,a}ᵀE_{i,b}`, `G2` with `w²`.
    g0: Vec<f64>,
    g1: Vec<Vec<f64>>,
    g2: Vec<Vec<f64>>,
    h1: [Vec<f64>; 3],
    h2: [Vec<f64>; 3],
    s2: f64,
    shape: Vec<f32>,
    shape_residual_mm: Option<f32>,
    // Scratch.
    d: Vec<f64>,
    rres: Vec<f64>,
    cmat: Vec<f64>,
}

fn dot_f32(a: &[f32], b: &[f32]) -> f32 {
    // Eight accumulators so the compiler vectorises without reassociating one sum.
    let mut acc = [0.0f32; 8];
    let ca = a.chunks_exact(8);
    let cb = b.chunks_exact(8);
    let (ra, rb) = (ca.remainder(), cb.remainder());
    for (x, y) in ca.zip(cb) {
        for l in 0..8 {
            acc[l] += x[l] * y[l];
        }
    }
    let mut s: f32 = acc.iter().sum();
    for (x, y) in ra.iter().zip(rb) {
        s += x * y;
    }
    s
}

/// `vec([ω]×)` row-major as a 9×3 map: entry (row, col) of `M` with `vec(skew(ω)) = M ω`.
const SKEW_MAP: [[f64; 3]; 9] = [
    [0.0, 0.0, 0.0],
    [0.0, 0.0, -1.0],
    [0.0, 1.0, 0.0],
    [0.0, 0.0, 1.0],
    [0.0, 0.0, 0.0],
    [-1.0, 0.0, 0.0],
    [0.0, -1.0, 0.0],
    [1.0, 0.0, 0.0],
    [0.0, 0.0, 0.0],
];

impl FlameFit {
    /// Prepares the fit: the subject's shape (once), the linearised system's pseudo-inverse and
    /// the Gauss-Newton moments. Costs `O(3N·K²)`; done once per stream.
    pub fn new(model: Arc<FlameModel>, base: FitBase, cfg: FitConfig) -> Result<FlameFit> {
        let n = model.n_vertices();
        let k = cfg.expressions;
        if k == 0 || k > model.n_expr() {
            return Err(Error::Config(format!(
                "FLAME fit: {k} expression coefficients requested, the model has {}",
                model.n_expr()
            )));
        }
        if !(cfg.ridge >= 0.0 && cfg.ridge.is_finite()) {
            return Err(Error::Config(format!(
                "FLAME fit: ridge {} must be ≥ 0",
                cfg.ridge
            )));
        }
        let rows = 3 * n;
        let (shape, shape_residual_mm, offset) = match &base {
            FitBase::FlameTemplate => (Vec::new(), None, Some(model.v_template().to_vec())),
            FitBase::Displacement => (Vec::new(), None, None),
            FitBase::Subject(t) => {
                if t.len() != rows {
                    return Err(Error::InvalidInput(format!(
                        "subject template has {} values, the FLAME model needs {rows} ({n} vertices × 3)",
                        t.len()
                    )));
                }
                let (beta, res) =
                    fit_shape(&model, t, cfg.shape_count.min(model.n_shape()), cfg.ridge)?;
                (beta, Some(res), Some(t.clone()))
            }
        };
        let b = model.shaped(&shape, &[])?;
        let j0 = model.joints(&b)[JAW_JOINT];
        let nj = model.parents().len();
        let ne = model.n_expr();
        let mut e = vec![0.0f32; rows * k];
        for r in 0..rows {
            e[r * k..(r + 1) * k].copy_from_slice(&model.exprdirs()[r * ne..r * ne + k]);
        }
        let np = 9 * (nj - 1);
        // Jaw is joint 2: its corrective block is the second (joints 1.. drive posedirs).
        let qoff = 9 * (JAW_JOINT - 1);
        let mut q = vec![0.0f32; rows * 9];
        for r in 0..rows {
            q[r * 9..(r + 1) * 9]
                .copy_from_slice(&model.posedirs()[r * np + qoff..r * np + qoff + 9]);
        }
        let w: Vec<f32> = (0..n)
            .map(|i| model.weights()[i * nj + JAW_JOINT])
            .collect();
        let jreg = &model.j_regressor()[JAW_JOINT * n..(JAW_JOINT + 1) * n];
        let mut jhat = vec![0.0f64; 3 * k];
        for (i, &jr) in jreg.iter().enumerate() {
            if jr == 0.0 {
                continue;
            }
            for c in 0..3 {
                let row = &e[(3 * i + c) * k..(3 * i + c + 1) * k];
                for (m, &v) in row.iter().enumerate() {
                    jhat[c * k + m] += jr as f64 * v as f64;
                }
            }
        }
        // Linearised jaw columns: dv_i/dω = Q_i·SKEW_MAP − w_i [b_i − j₀]×.
        let mut dcol = vec![0.0f64; rows * 3];
        for i in 0..n {
            let u = [b[3 * i] - j0[0], b[3 * i + 1] - j0[1], b[3 * i + 2] - j0[2]];
            let ux = super::linalg::skew(u);
            for c in 0..3 {
                for kk in 0..3 {
                    let mut s = 0.0;
                    for m in 0..9 {
                        s += q[(3 * i + c) * 9 + m] as f64 * SKEW_MAP[m][kk];
                    }
                    dcol[(3 * i + c) * 3 + kk] = s - w[i] as f64 * ux[c][kk];
                }
            }
        }
        let p = k + 3;
        // AᵀA of A = [E | D].
        let mut g0 = vec![0.0f64; k * k];
        let mut ata = vec![0.0f64; p * p];
        for r in 0..rows {
            let er = &e[r * k..(r + 1) * k];
            let dr = &dcol[r * 3..r * 3 + 3];
            for a in 0..k {
                let ea = er[a] as f64;
                if ea == 0.0 {
                    continue;
                }
                let g = &mut g0[a * k..(a + 1) * k];
                for (bb, gv) in g.iter_mut().enumerate().skip(a) {
                    *gv += ea * er[bb] as f64;
                }
                for (c, dv) in dr.iter().enumerate() {
                    ata[a * p + k + c] += ea * dv;
                }
            }
            for a in 0..3 {
                for c in a..3 {
                    ata[(k + a) * p + k + c] += dr[a] * dr[c];
                }
            }
        }
        for a in 0..k {
            for bb in a..k {
                g0[bb * k + a] = g0[a * k + bb];
            }
        }
        for a in 0..k {
            ata[a * p..a * p + k].copy_from_slice(&g0[a * k..(a + 1) * k]);
        }
        for a in 0..p {
            for c in 0..a {
                ata[a * p + c] = ata[c * p + a];
            }
        }
        let inv = inverse_spd(&ata, p, cfg.ridge, "FLAME fit")?;
        // pinv = (AᵀA)⁻¹ Aᵀ.
        let mut pinv = vec![0.0f32; p * rows];
        let mut arow = vec![0.0f64; p];
        for r in 0..rows {
            for a in 0..k {
                arow[a] = e[r * k + a] as f64;
            }
            arow[k..].copy_from_slice(&dcol[r * 3..r * 3 + 3]);
            for a in 0..p {
                let iv = &inv[a * p..(a + 1) * p];
                let s: f64 = iv.iter().zip(&arow).map(|(x, y)| x * y).sum();
                pinv[a * rows + r] = s as f32;
            }
        }
        // Gauss-Newton moments over the jaw-weighted vertices.
        let mut g1 = vec![vec![0.0f64; k * k]; 9];
        let mut g2 = vec![vec![0.0f64; k * k]; 9];
        let mut h1 = [vec![0.0f64; k], vec![0.0f64; k], vec![0.0f64; k]];
        let mut h2 = [vec![0.0f64; k], vec![0.0f64; k], vec![0.0f64; k]];
        let mut s2 = 0.0f64;
        for i in 0..n {
            let wi = w[i] as f64;
            if wi == 0.0 {
                continue;
            }
            s2 += wi * wi;
            for a in 0..3 {
                let ea = &e[(3 * i + a) * k..(3 * i + a + 1) * k];
                for m in 0..k {
                    h1[a][m] += wi * ea[m] as f64;
                    h2[a][m] += wi * wi * ea[m] as f64;
                }
                for bb in a..3 {
                    let eb = &e[(3 * i + bb) * k..(3 * i + bb + 1) * k];
                    let (ga, gb) = (&mut g1[a * 3 + bb], &mut g2[a * 3 + bb]);
                    for m in 0..k {
                        let x = ea[m] as f64;
                        if x == 0.0 {
                            continue;
                        }
                        for l in 0..k {
                            let y = x * eb[l] as f64;
                            ga[m * k + l] += wi * y;
                            gb[m * k + l] += wi * wi * y;
                        }
                    }
                }
            }
        }
        for a in 0..3 {
            for bb in 0..a {
                let (t1, t2) = (g1[bb * 3 + a].clone(), g2[bb * 3 + a].clone());
                for m in 0..k {
                    for l in 0..k {
                        g1[a * 3 + bb][m * k + l] = t1[l * k + m];
                        g2[a * 3 + bb][m * k + l] = t2[l * k + m];
                    }
                }
            }
        }
        Ok(FlameFit {
            model,
            cfg,
            n,
            k,
            base: b,
            offset,
            j0,
            jhat,
            e,
            q,
            w,
            pinv,
            g0,
            g1,
            g2,
            h1,
            h2,
            s2,
            shape,
            shape_residual_mm,
            d: vec![0.0; rows],
            rres: vec![0.0; rows],
            cmat: vec![0.0; rows * 3],
        })
    }

    /// The FLAME model it fits.
    pub fn model(&self) -> &Arc<FlameModel> {
        &self.model
    }
    pub(crate) fn config(&self) -> &FitConfig {
        &self.cfg
    }
    /// The subject's FLAME shape coefficients (empty unless [`FitBase::Subject`]).
    pub fn shape(&self) -> &[f32] {
        &self.shape
    }
    /// RMS distance (mm) between the subject's neutral and its FLAME-shape fit.
    pub fn shape_residual_mm(&self) -> Option<f32> {
        self.shape_residual_mm
    }
    /// Sets the Gauss-Newton iteration count (0 = linear solve only).
    pub fn set_gauss_newton(&mut self, iterations: usize) {
        self.cfg.gauss_newton = iterations;
    }

    /// Fits one frame of `3N` vertex values (see [`FitBase`] for what they are relative to).
    pub fn fit(&mut self, vertices: &[f32]) -> Result<FitResult> {
        let rows = 3 * self.n;
        if vertices.len() != rows {
            return Err(Error::InvalidInput(format!(
                "FLAME fit: frame has {} vertex values, the FLAME model needs {rows}",
                vertices.len()
            )));
        }
        if let Some(i) = vertices.iter().position(|v| !v.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "FLAME fit: vertex value {i} is not finite"
            )));
        }
        let mut d32 = vec![0.0f32; rows];
        match &self.offset {
            Some(o) => {
                for ((x, v), t) in d32.iter_mut().zip(vertices).zip(o) {
                    *x = v - t;
                }
            }
            None => d32.copy_from_slice(vertices),
        }
        for (x, y) in self.d.iter_mut().zip(&d32) {
            *x = *y as f64;
        }
        let p = self.k + 3;
        let mut x = vec![0.0f64; p];
        for (a, xa) in x.iter_mut().enumerate() {
            *xa = dot_f32(&self.pinv[a * rows..(a + 1) * rows], &d32) as f64;
        }
        let mut iterations = 0;
        for _ in 0..self.cfg.gauss_newton {
            iterations += 1;
            let step = self.gauss_newton_step(&x)?;
            let norm: f64 = step.iter().map(|s| s * s).sum::<f64>().sqrt();
            for (xa, s) in x.iter_mut().zip(&step) {
                *xa += s;
            }
            if norm < 1e-9 {
                break;
            }
        }
        let residual = self.residual_rms(&x);
        let k = self.k;
        Ok(FitResult {
            expression: x[..k].iter().map(|&v| v as f32).collect(),
            jaw: [x[k] as f32, x[k + 1] as f32, x[k + 2] as f32],
            residual_mm: (residual * 1e3) as f32,
            iterations,
        })
    }

    /// `E ψ` (3N) for the current coefficients.
    fn expr_offsets(&self, psi: &[f64]) -> Vec<f64> {
        let k = self.k;
        let p32: Vec<f32> = psi.iter().map(|&v| v as f32).collect();
        (0..3 * self.n)
            .map(|r| dot_f32(&self.e[r * k..(r + 1) * k], &p32) as f64)
            .collect()
    }

    fn jaw_joint(&self, psi: &[f64]) -> [f64; 3] {
        let k = self.k;
        let mut j = self.j0;
        for (c, jc) in j.iter_mut().enumerate() {
            *jc += self.jhat[c * k..(c + 1) * k]
                .iter()
                .zip(psi)
                .map(|(a, b)| a * b)
                .sum::<f64>();
        }
        j
    }

    /// Model minus target at `x`, per vertex, via `f` (vertex, p_i − j, residual).
    fn for_each_residual(&self, x: &[f64], mut f: impl FnMut(usize, [f64; 3], [f64; 3])) {
        let k = self.k;
        let psi = &x[..k];
        let r = rodrigues([x[k], x[k + 1], x[k + 2]]);
        let delta = sub_identity(&r);
        let r9 = flat9(&delta);
        let ep = self.expr_offsets(psi);
        let jj = self.jaw_joint(psi);
        for i in 0..self.n {
            let mut pc = [0.0f64; 3];
            let mut corr = [0.0f64; 3];
            for c in 0..3 {
                let qr = &self.q[(3 * i + c) * 9..(3 * i + c + 1) * 9];
                corr[c] = qr.iter().zip(&r9).map(|(a, b)| *a as f64 * b).sum::<f64>();
                pc[c] = self.base[3 * i + c] + ep[3 * i + c] + corr[c] - jj[c];
            }
            let wi = self.w[i] as f64;
            let rot = mat_vec(&delta, pc);
            let mut res = [0.0f64; 3];
            for c in 0..3 {
                res[c] = ep[3 * i + c] + corr[c] + wi * rot[c] - self.d[3 * i + c];
            }
            f(i, pc, res);
        }
    }

    fn residual_rms(&self, x: &[f64]) -> f64 {
        let mut s = 0.0;
        self.for_each_residual(x, |_, _, r| s += r[0] * r[0] + r[1] * r[1] + r[2] * r[2]);
        (s / self.n as f64).sqrt()
    }

    /// One Gauss-Newton step `δ = −(JᵀJ + λI)⁻¹ (Jᵀr + λx)` at `x`.
    fn gauss_newton_step(&mut self, x: &[f64]) -> Result<Vec<f64>> {
        let k = self.k;
        let p = k + 3;
        let w3 = [x[k], x[k + 1], x[k + 2]];
        let r = rodrigues(w3);
        let delta = sub_identity(&r);
        let dr = rodrigues_derivatives(w3);
        let dr9: [[f64; 9]; 3] = [flat9(&dr[0]), flat9(&dr[1]), flat9(&dr[2])];
        let mut h_ww = [[0.0f64; 3]; 3];
        let mut g_w = [0.0f64; 3];
        let mut sum_wres = [0.0f64; 3];
        let mut sum_wjw = [[0.0f64; 3]; 3];
        let mut rres = std::mem::take(&mut self.rres);
        let mut cmat = std::mem::take(&mut self.cmat);
        self.for_each_residual(x, |i, pc, res| {
            let wi = self.w[i] as f64;
            // (I + wΔ) and its transpose.
            let mut a = IDENTITY3;
            for ii in 0..3 {
                for jj in 0..3 {
                    a[ii][jj] += wi * delta[ii][jj];
                }
            }
            let at = transpose(&a);
            // J_ω,i column kk = (I + wΔ) Q_i dr_kk + w dR_kk (p − j).
            let mut jw = [[0.0f64; 3]; 3];
            for (kk, d9) in dr9.iter().enumerate() {
                let mut qd = [0.0f64; 3];
                for (c, q) in qd.iter_mut().enumerate() {
                    let qr = &self.q[(3 * i + c) * 9..(3 * i + c + 1) * 9];
                    *q = qr.iter().zip(d9).map(|(a, b)| *a as f64 * b).sum::<f64>();
                }
                let t1 = mat_vec(&a, qd);
                let t2 = mat_vec(&dr[kk], pc);
                for c in 0..3 {
                    jw[c][kk] = t1[c] + wi * t2[c];
                }
            }
            let rr = mat_vec(&at, res);
            let c3 = mat_mul(&at, &jw);
            for c in 0..3 {
                rres[3 * i + c] = rr[c];
                for kk in 0..3 {
                    cmat[(3 * i + c) * 3 + kk] = c3[c][kk];
                    sum_wjw[c][kk] += wi * jw[c][kk];
                }
                sum_wres[c] += wi * res[c];
            }
            for a1 in 0..3 {
                g_w[a1] += (0..3).map(|c| jw[c][a1] * res[c]).sum::<f64>();
                for a2 in 0..3 {
                    h_ww[a1][a2] += (0..3).map(|c| jw[c][a1] * jw[c][a2]).sum::<f64>();
                }
            }
        });
        // One pass over E: Eᵀ r' (gradient) and Eᵀ C (cross block), as four f32 axpys per row
        // (contiguous, so they vectorise; f32 sums over 3N rows are accurate to ~1e-6 relative,
        // far below what a Gauss-Newton step needs).
        let mut acc = vec![0.0f32; 4 * k];
        {
            let (a0, rest) = acc.split_at_mut(k);
            let (a1, rest) = rest.split_at_mut(k);
            let (a2, a3) = rest.split_at_mut(k);
            for rrow in 0..3 * self.n {
                let er = &self.e[rrow * k..(rrow + 1) * k];
                let (rv, c0, c1, c2) = (
                    rres[rrow] as f32,
                    cmat[rrow * 3] as f32,
                    cmat[rrow * 3 + 1] as f32,
                    cmat[rrow * 3 + 2] as f32,
                );
                for m in 0..k {
                    let ev = er[m];
                    a0[m] += ev * rv;
                    a1[m] += ev * c0;
                    a2[m] += ev * c1;
                    a3[m] += ev * c2;
                }
            }
        }
        let mut g_psi: Vec<f64> = acc[..k].iter().map(|&v| v as f64).collect();
        let mut h_pw = vec![0.0f64; k * 3];
        for m in 0..k {
            for kk in 0..3 {
                h_pw[m * 3 + kk] = acc[(kk + 1) * k + m] as f64;
            }
        }
        self.rres = rres;
        self.cmat = cmat;
        // Subtract the jaw-joint terms: Ĵᵀ Δᵀ Σ w r and Ĵᵀ Δᵀ Σ w J_ω.
        let dt = transpose(&delta);
        let dtr = mat_vec(&dt, sum_wres);
        let dtj = mat_mul(&dt, &sum_wjw);
        for m in 0..k {
            for c in 0..3 {
                let jh = self.jhat[c * k + m];
                g_psi[m] -= jh * dtr[c];
                for kk in 0..3 {
                    h_pw[m * 3 + kk] -= jh * dtj[c][kk];
                }
            }
        }
        // K×K block from the moments.
        let s = {
            let mut s = [[0.0; 3]; 3];
            for a in 0..3 {
                for b in 0..3 {
                    s[a][b] = delta[a][b] + delta[b][a];
                }
            }
            s
        };
        let dtd = mat_mul(&dt, &delta);
        let mut h = vec![0.0f64; p * p];
        for m in 0..k {
            for l in 0..k {
                let mut v = self.g0[m * k + l];
                for a in 0..3 {
                    for b in 0..3 {
                        let idx = m * k + l;
                        v +=
                            s[a][b] * self.g1[a * 3 + b][idx] + dtd[a][b] * self.g2[a * 3 + b][idx];
                    }
                }
                h[m * p + l] = v;
            }
        }
        // X = Σ_a h1[a] ⊗ (ΔĴ)[a] + Σ_a h2[a] ⊗ (ΔᵀΔĴ)[a]; H −= X + Xᵀ; H += s2 (ΔĴ)ᵀ(ΔĴ).
        let mut dj = vec![0.0f64; 3 * k];
        let mut dtdj = vec![0.0f64; 3 * k];
        for a in 0..3 {
            for m in 0..k {
                dj[a * k + m] = (0..3).map(|c| delta[a][c] * self.jhat[c * k + m]).sum();
            }
        }
        for a in 0..3 {
            for m in 0..k {
                dtdj[a * k + m] = (0..3).map(|c| dt[a][c] * dj[c * k + m]).sum();
            }
        }
        for m in 0..k {
            for l in 0..k {
                let mut xv = 0.0;
                let mut xt = 0.0;
                let mut jj = 0.0;
                for a in 0..3 {
                    xv += self.h1[a][m] * dj[a * k + l] + self.h2[a][m] * dtdj[a * k + l];
                    xt += self.h1[a][l] * dj[a * k + m] + self.h2[a][l] * dtdj[a * k + m];
                    jj += dj[a * k + m] * dj[a * k + l];
                }
                h[m * p + l] += self.s2 * jj - xv - xt;
            }
        }
        for m in 0..k {
            for kk in 0..3 {
                h[m * p + k + kk] = h_pw[m * 3 + kk];
                h[(k + kk) * p + m] = h_pw[m * 3 + kk];
            }
        }
        for a in 0..3 {
            for b in 0..3 {
                h[(k + a) * p + k + b] = h_ww[a][b];
            }
        }
        let mut g = g_psi;
        g.extend_from_slice(&g_w);
        // Same regularisation as the linear solve (scale-free ridge on the diagonal).
        let mean = (0..p).map(|i| h[i * p + i].abs()).sum::<f64>() / p as f64;
        let lam = self.cfg.ridge * mean.max(f64::MIN_POSITIVE);
        for i in 0..p {
            h[i * p + i] += lam;
            g[i] += lam * x[i];
        }
        let l = cholesky(&h, p, "FLAME Gauss-Newton")?;
        cholesky_solve(&l, p, &mut g);
        Ok(g.into_iter().map(|v| -v).collect())
    }
}

fn sub_identity(r: &Mat3) -> Mat3 {
    let mut d = *r;
    for (i, row) in d.iter_mut().enumerate() {
        row[i] -= 1.0;
    }
    d
}

fn flat9(m: &Mat3) -> [f64; 9] {
    [
        m[0][0], m[0][1], m[0][2], m[1][0], m[1][1], m[1][2], m[2][0], m[2][1], m[2][2],
    ]
}

/// Least-squares FLAME shape of a neutral mesh: `β = argmin |T + Sβ − t|² + ridge`. Returns β and
/// the RMS vertex distance in mm.
pub fn fit_shape(
    model: &FlameModel,
    t: &[f32],
    count: usize,
    ridge: f64,
) -> Result<(Vec<f32>, f32)> {
    let rows = 3 * model.n_vertices();
    let ns = model.n_shape();
    let mut y = vec![0.0f64; rows];
    for (r, yv) in y.iter_mut().enumerate() {
        *yv = t[r] as f64 - model.v_template()[r] as f64;
    }
    if count == 0 {
        let rms = (y.iter().map(|v| v * v).sum::<f64>() / model.n_vertices() as f64).sqrt();
        return Ok((Vec::new(), (rms * 1e3) as f32));
    }
    let s = model.shapedirs();
    let mut ata = vec![0.0f64; count * count];
    let mut aty = vec![0.0f64; count];
    for r in 0..rows {
        let sr = &s[r * ns..r * ns + count];
        for a in 0..count {
            let sa = sr[a] as f64;
            aty[a] += sa * y[r];
            for b in a..count {
                ata[a * count + b] += sa * sr[b] as f64;
            }
        }
    }
    for a in 0..count {
        for b in 0..a {
            ata[a * count + b] = ata[b * count + a];
        }
    }
    super::linalg::add_ridge(&mut ata, count, ridge);
    let l = cholesky(&ata, count, "FLAME shape fit")?;
    cholesky_solve(&l, count, &mut aty);
    let beta: Vec<f32> = aty.iter().map(|&v| v as f32).collect();
    let shaped = model.shaped(&beta, &[])?;
    let mut ss = 0.0;
    for r in 0..rows {
        let e = shaped[r] - t[r] as f64;
        ss += e * e;
    }
    Ok((beta, ((ss / model.n_vertices() as f64).sqrt() * 1e3) as f32))
}
