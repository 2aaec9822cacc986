//! The FLAME head model (Li et al. 2017) as converted by `scripts/flame_convert.py` from the
//! user's licensed `generic_model.pkl` (FLAME 2020 or 2023). facecast never ships FLAME; it reads
//! only the converted safetensors file:
//!
//! | tensor | shape | meaning |
//! |---|---|---|
//! | `v_template` | `[N, 3]` | mean head, metres |
//! | `shapedirs` | `[N, 3, Ks]` | identity basis (FLAME: the first 300 of its 400 directions) |
//! | `exprdirs` | `[N, 3, Ke]` | expression basis (FLAME: the last 100) |
//! | `posedirs` | `[N, 3, 9·(J−1)]` | pose-corrective blendshapes, driven by `R_j − I` of joints 1.. |
//! | `J_regressor` | `[J, N]` | joint locations from the shaped mesh |
//! | `weights` | `[N, J]` | linear-blend-skinning weights |
//! | `parents` | `[J]` (i64) | kinematic tree, −1 for the root |
//!
//! Joints are FLAME's: 0 global, 1 neck, 2 jaw, 3 left eye, 4 right eye.

use std::path::Path;

use safetensors::tensor::{Dtype, TensorView};
use safetensors::SafeTensors;

use super::linalg::{mat_mul, mat_vec, rodrigues, Mat3};
use crate::{Error, Result};

/// FLAME's joint count: global, neck, jaw, left eye, right eye.
pub const FLAME_JOINTS: usize = 5;
/// Index of the jaw joint.
pub const JAW_JOINT: usize = 2;

/// A FLAME-like linear blend-skinned model (row-major, `f32`).
#[derive(Debug, Clone)]
pub struct FlameModel {
    n_vertices: usize,
    n_shape: usize,
    n_expr: usize,
    /// `3N`.
    v_template: Vec<f32>,
    /// `3N × n_shape`, row `3i + c`.
    shapedirs: Vec<f32>,
    /// `3N × n_expr`.
    exprdirs: Vec<f32>,
    /// `3N × 9(J−1)`.
    posedirs: Vec<f32>,
    /// `J × N`.
    j_regressor: Vec<f32>,
    /// `N × J`.
    weights: Vec<f32>,
    parents: Vec<Option<usize>>,
}

/// The parts of a model, in the converted file's layouts (see the module table).
#[derive(Debug, Clone)]
pub struct FlameParts {
    /// Mean head, `N × 3`, metres.
    pub v_template: Vec<f32>,
    /// Identity basis, `N × 3 × n_shape`.
    pub shapedirs: Vec<f32>,
    /// Identity directions (Ks).
    pub n_shape: usize,
    /// Expression basis, `N × 3 × n_expr`.
    pub exprdirs: Vec<f32>,
    /// Expression directions (Ke).
    pub n_expr: usize,
    /// Pose-corrective blendshapes, `N × 3 × 9(J−1)`.
    pub posedirs: Vec<f32>,
    /// Joint regressor, `J × N`.
    pub j_regressor: Vec<f32>,
    /// Skinning weights, `N × J`.
    pub weights: Vec<f32>,
    /// −1 for the root.
    pub parents: Vec<i64>,
}

fn check_len(name: &str, v: &[f32], expected: &[usize]) -> Result<()> {
    let n: usize = expected.iter().product();
    if v.len() != n {
        return Err(Error::TensorShape {
            name: name.into(),
            expected: expected.to_vec(),
            found: vec![v.len()],
        });
    }
    if let Some(i) = v.iter().position(|x| !x.is_finite()) {
        return Err(Error::InvalidInput(format!(
            "FLAME tensor `{name}` has a non-finite value at flat index {i}"
        )));
    }
    Ok(())
}

impl FlameModel {
    /// Validates the parts: sizes agree, values are finite, the tree has one root (joint 0) and
    /// every parent precedes its child, and there are FLAME's 5 joints.
    pub fn from_parts(p: FlameParts) -> Result<FlameModel> {
        if p.v_template.is_empty() || !p.v_template.len().is_multiple_of(3) {
            return Err(Error::InvalidInput(format!(
                "FLAME v_template has {} values, not a positive multiple of 3",
                p.v_template.len()
            )));
        }
        let n = p.v_template.len() / 3;
        let j = p.parents.len();
        if j != FLAME_JOINTS {
            return Err(Error::InvalidInput(format!(
                "FLAME model has {j} joints; facecast needs FLAME's {FLAME_JOINTS} (global, neck, jaw, eyes)"
            )));
        }
        if p.n_expr == 0 {
            return Err(Error::InvalidInput(
                "FLAME model has no expression directions".into(),
            ));
        }
        check_len("v_template", &p.v_template, &[n, 3])?;
        check_len("shapedirs", &p.shapedirs, &[n, 3, p.n_shape])?;
        check_len("exprdirs", &p.exprdirs, &[n, 3, p.n_expr])?;
        check_len("posedirs", &p.posedirs, &[n, 3, 9 * (j - 1)])?;
        check_len("J_regressor", &p.j_regressor, &[j, n])?;
        check_len("weights", &p.weights, &[n, j])?;
        let mut parents = Vec::with_capacity(j);
        for (i, &par) in p.parents.iter().enumerate() {
            match (i, par) {
                (0, -1) => parents.push(None),
                (0, _) => {
                    return Err(Error::InvalidInput(format!(
                        "FLAME joint 0 must be the root (parent −1), found parent {par}"
                    )))
                }
                (_, q) if q >= 0 && (q as usize) < i => parents.push(Some(q as usize)),
                _ => {
                    return Err(Error::InvalidInput(format!(
                        "FLAME joint {i} has parent {par}; parents must precede their children"
                    )))
                }
            }
        }
        Ok(FlameModel {
            n_vertices: n,
            n_shape: p.n_shape,
            n_expr: p.n_expr,
            v_template: p.v_template,
            shapedirs: p.shapedirs,
            exprdirs: p.exprdirs,
            posedirs: p.posedirs,
            j_regressor: p.j_regressor,
            weights: p.weights,
            parents,
        })
    }

    /// Reads a file written by `scripts/flame_convert.py`.
    pub fn load(path: &Path) -> Result<FlameModel> {
        let file_err = |m: String| Error::File {
            path: path.to_path_buf(),
            message: m,
        };
        let bytes = std::fs::read(path).map_err(|e| Error::Io {
            path: path.to_path_buf(),
            source: e,
        })?;
        let tensors = SafeTensors::deserialize(&bytes)
            .map_err(|e| file_err(format!("not a readable safetensors file: {e}")))?;
        let get = |name: &str| -> Result<TensorView<'_>> {
            tensors.tensor(name).map_err(|_| Error::MissingTensor {
                name: format!("{name} (in {})", path.display()),
            })
        };
        let dims = |name: &str, rank: usize| -> Result<Vec<usize>> {
            let d = get(name)?.shape().to_vec();
            if d.len() != rank {
                return Err(file_err(format!(
                    "tensor `{name}` has shape {d:?}, expected rank {rank}"
                )));
            }
            Ok(d)
        };
        let f32s = |name: &str| -> Result<Vec<f32>> {
            let t = get(name)?;
            numbers(&t)
                .map(|v| v.into_iter().map(|x| x as f32).collect())
                .map_err(|m| file_err(format!("tensor `{name}`: {m}")))
        };
        let sd = dims("shapedirs", 3)?;
        let ed = dims("exprdirs", 3)?;
        dims("v_template", 2)?;
        dims("posedirs", 3)?;
        dims("J_regressor", 2)?;
        dims("weights", 2)?;
        let parents = numbers(&get("parents")?)
            .map_err(|m| file_err(format!("tensor `parents`: {m}")))?
            .into_iter()
            .map(|x| x as i64)
            .collect();
        FlameModel::from_parts(FlameParts {
            v_template: f32s("v_template")?,
            shapedirs: f32s("shapedirs")?,
            n_shape: sd[2],
            exprdirs: f32s("exprdirs")?,
            n_expr: ed[2],
            posedirs: f32s("posedirs")?,
            j_regressor: f32s("J_regressor")?,
            weights: f32s("weights")?,
            parents,
        })
        .map_err(|e| file_err(e.to_string()))
    }

    /// Vertices, N.
    pub fn n_vertices(&self) -> usize {
        self.n_vertices
    }
    /// Identity directions.
    pub fn n_shape(&self) -> usize {
        self.n_shape
    }
    /// Expression directions.
    pub fn n_expr(&self) -> usize {
        self.n_expr
    }
    /// Mean head, `3N` values (xyz per vertex), metres.
    pub fn v_template(&self) -> &[f32] {
        &self.v_template
    }
    /// `3N × n_shape`, row-major.
    pub fn shapedirs(&self) -> &[f32] {
        &self.shapedirs
    }
    /// `3N × n_expr`, row-major.
    pub fn exprdirs(&self) -> &[f32] {
        &self.exprdirs
    }
    /// `3N × 9(J−1)`, row-major.
    pub fn posedirs(&self) -> &[f32] {
        &self.posedirs
    }
    /// `J × N`.
    pub fn j_regressor(&self) -> &[f32] {
        &self.j_regressor
    }
    /// `N × J`.
    pub fn weights(&self) -> &[f32] {
        &self.weights
    }
    /// Each joint's parent (`None` for the root, joint 0).
    pub fn parents(&self) -> &[Option<usize>] {
        &self.parents
    }

    /// `v_template + shapedirs·shape + exprdirs·expr` (shorter coefficient slices mean zeros
    /// for the rest). Errors if a slice is longer than its basis.
    pub fn shaped(&self, shape: &[f32], expr: &[f32]) -> Result<Vec<f64>> {
        if shape.len() > self.n_shape || expr.len() > self.n_expr {
            return Err(Error::InvalidInput(format!(
                "{} shape / {} expression coefficients for a model with {} / {}",
                shape.len(),
                expr.len(),
                self.n_shape,
                self.n_expr
            )));
        }
        let mut v: Vec<f64> = self.v_template.iter().map(|&x| x as f64).collect();
        for (r, out) in v.iter_mut().enumerate() {
            let s = &self.shapedirs[r * self.n_shape..r * self.n_shape + shape.len()];
            let e = &self.exprdirs[r * self.n_expr..r * self.n_expr + expr.len()];
            *out += s
                .iter()
                .zip(shape)
                .map(|(a, b)| (*a as f64) * (*b as f64))
                .sum::<f64>()
                + e.iter()
                    .zip(expr)
                    .map(|(a, b)| (*a as f64) * (*b as f64))
                    .sum::<f64>();
        }
        Ok(v)
    }

    /// Joint locations `J_regressor · v` of a mesh `v` (3N).
    pub fn joints(&self, v: &[f64]) -> Vec<[f64; 3]> {
        let n = self.n_vertices;
        (0..self.parents.len())
            .map(|j| {
                let row = &self.j_regressor[j * n..(j + 1) * n];
                let mut p = [0.0f64; 3];
                for (i, &w) in row.iter().enumerate() {
                    if w != 0.0 {
                        for c in 0..3 {
                            p[c] += w as f64 * v[3 * i + c];
                        }
                    }
                }
                p
            })
            .collect()
    }

    /// The full FLAME forward pass (as in FLAME's and smplx's `lbs`): blendshapes, joints from
    /// the shaped mesh, pose correctives, forward kinematics, linear blend skinning. `pose` is
    /// 15 axis-angle values (global, neck, jaw, left eye, right eye). Returns `3N` positions.
    pub fn forward(&self, shape: &[f32], expr: &[f32], pose: &[f32]) -> Result<Vec<f32>> {
        let nj = self.parents.len();
        if pose.len() != 3 * nj {
            return Err(Error::InvalidInput(format!(
                "FLAME pose has {} values, expected {}",
                pose.len(),
                3 * nj
            )));
        }
        let v_shaped = self.shaped(shape, expr)?;
        let joints = self.joints(&v_shaped);
        let rots: Vec<Mat3> = (0..nj)
            .map(|j| {
                rodrigues([
                    pose[3 * j] as f64,
                    pose[3 * j + 1] as f64,
                    pose[3 * j + 2] as f64,
                ])
            })
            .collect();
        let mut feature = Vec::with_capacity(9 * (nj - 1));
        for r in &rots[1..] {
            for (a, row) in r.iter().enumerate() {
                for (b, x) in row.iter().enumerate() {
                    feature.push(x - if a == b { 1.0 } else { 0.0 });
                }
            }
        }
        let np = feature.len();
        let mut v_posed = v_shaped;
        for (r, out) in v_posed.iter_mut().enumerate() {
            let row = &self.posedirs[r * np..(r + 1) * np];
            *out += row
                .iter()
                .zip(&feature)
                .map(|(a, b)| *a as f64 * b)
                .sum::<f64>();
        }
        // World transforms of the joints, then relative to each joint's rest location.
        let mut g_rot: Vec<Mat3> = Vec::with_capacity(nj);
        let mut g_t: Vec<[f64; 3]> = Vec::with_capacity(nj);
        for j in 0..nj {
            match self.parents[j] {
                None => {
                    g_rot.push(rots[j]);
                    g_t.push(joints[j]);
                }
                Some(p) => {
                    let rel = [
                        joints[j][0] - joints[p][0],
                        joints[j][1] - joints[p][1],
                        joints[j][2] - joints[p][2],
                    ];
                    let t = mat_vec(&g_rot[p], rel);
                    g_rot.push(mat_mul(&g_rot[p], &rots[j]));
                    g_t.push([t[0] + g_t[p][0], t[1] + g_t[p][1], t[2] + g_t[p][2]]);
                }
            }
        }
        let a_t: Vec<[f64; 3]> = (0..nj)
            .map(|j| {
                let rj = mat_vec(&g_rot[j], joints[j]);
                [g_t[j][0] - rj[0], g_t[j][1] - rj[1], g_t[j][2] - rj[2]]
            })
            .collect();
        let mut out = vec![0.0f32; 3 * self.n_vertices];
        for i in 0..self.n_vertices {
            let p = [v_posed[3 * i], v_posed[3 * i + 1], v_posed[3 * i + 2]];
            let mut acc = [0.0f64; 3];
            for j in 0..nj {
                let w = self.weights[i * nj + j] as f64;
                if w == 0.0 {
                    continue;
                }
                let q = mat_vec(&g_rot[j], p);
                for c in 0..3 {
                    acc[c] += w * (q[c] + a_t[j][c]);
                }
            }
            for c in 0..3 {
                out[3 * i + c] = acc[c] as f32;
            }
        }
        Ok(out)
    }
}

/// A tensor's values, whatever its number type (the converter writes f32 and i64; f64, f16 and
/// other integer types are read too), as f64 in file order (little-endian).
fn numbers(t: &TensorView<'_>) -> std::result::Result<Vec<f64>, String> {
    let d = t.data();
    let le = |n: usize| d.chunks_exact(n);
    Ok(match t.dtype() {
        Dtype::F64 => le(8)
            .map(|b| f64::from_le_bytes(b.try_into().unwrap_or([0; 8])))
            .collect(),
        Dtype::F32 => le(4)
            .map(|b| f32::from_le_bytes(b.try_into().unwrap_or([0; 4])) as f64)
            .collect(),
        Dtype::F16 => le(2)
            .map(|b| half_to_f32(u16::from_le_bytes([b[0], b[1]])) as f64)
            .collect(),
        Dtype::I64 => le(8)
            .map(|b| i64::from_le_bytes(b.try_into().unwrap_or([0; 8])) as f64)
            .collect(),
        Dtype::I32 => le(4)
            .map(|b| i32::from_le_bytes(b.try_into().unwrap_or([0; 4])) as f64)
            .collect(),
        Dtype::U8 => d.iter().map(|&b| b as f64).collect(),
        other => return Err(format!("unsupported number type {other:?}")),
    })
}

/// IEEE half precision to single (exact).
fn half_to_f32(h: u16) -> f32 {
    let sign = if h & 0x8000 != 0 { -1.0 } else { 1.0 };
    let exp = ((h >> 10) & 0x1f) as i32;
    let frac = (h & 0x3ff) as f32;
    sign * match exp {
        0 => frac * (-24f32).exp2(),
        31 if frac == 0.0 => f32::INFINITY,
        31 => f32::NAN,
        e => (1.0 + frac / 1024.0) * ((e - 15) as f32).exp2(),
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    fn tiny() -> FlameParts {
        // 4 vertices, 1 shape, 1 expression direction; vertex 3 fully on the jaw.
        let n = 4;
        let mut weights = vec![0.0f32; n * 5];
        for i in 0..3 {
            weights[i * 5 + 1] = 1.0;
        }
        weights[3 * 5 + 2] = 1.0;
        let mut j_regressor = vec![0.0f32; 5 * n];
        for j in 0..5 {
            j_regressor[j * n + (j % n)] = 1.0;
        }
        FlameParts {
            v_template: vec![0., 0., 0., 0., 1., 0., 0., 0., 1., 0., -1., 0.5],
            shapedirs: vec![0.1; 3 * n],
            n_shape: 1,
            exprdirs: vec![0.2; 3 * n],
            n_expr: 1,
            posedirs: vec![0.0; 3 * n * 36],
            j_regressor,
            weights,
            parents: vec![-1, 0, 1, 1, 1],
        }
    }

    #[test]
    fn rejects_inconsistent_parts() {
        assert!(FlameModel::from_parts(tiny()).is_ok());
        let mut p = tiny();
        p.parents = vec![-1, 0, 3, 1, 1];
        assert!(FlameModel::from_parts(p).is_err());
        let mut p = tiny();
        p.weights.pop();
        assert!(FlameModel::from_parts(p).is_err());
        let mut p = tiny();
        p.exprdirs[0] = f32::NAN;
        let e = FlameModel::from_parts(p).unwrap_err().to_string();
        assert!(e.contains("exprdirs"), "{e}");
    }

    #[test]
    fn jaw_rotates_its_vertices_about_the_jaw_joint() {
        let m = FlameModel::from_parts(tiny()).unwrap();
        let mut pose = [0.0f32; 15];
        pose[6] = std::f32::consts::FRAC_PI_2; // jaw about x by 90°
        let v = m.forward(&[], &[], &pose).unwrap();
        // Jaw joint = vertex 2 (0, 0, 1); vertex 3 at (0, −1, 0.5) relative (0, −1, −0.5)
        // rotates to (0, 0.5, −1) → (0, 0.5, 0).
        assert!((v[9] - 0.0).abs() < 1e-6 && (v[10] - 0.5).abs() < 1e-6 && v[11].abs() < 1e-6);
        // Neck-skinned vertices do not move.
        assert_eq!(&v[..9], &m.v_template()[..9]);
    }
}
