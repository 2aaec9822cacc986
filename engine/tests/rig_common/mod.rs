//! A synthetic FLAME-like model for the rig tests and benchmark: random head-sized template,
//! orthonormal expression basis, FLAME's 5-joint tree with a jaw that skins the lower face,
//! joints regressed from a few vertices each, random pose correctives. Deterministic per seed.

#![allow(dead_code)]

use facecast_engine::rig::flame_model::{FlameModel, FlameParts};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;
use rand_distr::{Distribution, Normal};

pub struct Synthetic {
    pub model: FlameModel,
}

fn gram_schmidt(cols: usize, rows: usize, rng: &mut ChaCha8Rng) -> Vec<f64> {
    // Column-major `rows × cols`, orthonormal columns.
    let normal = Normal::new(0.0, 1.0).unwrap();
    let mut q = vec![0.0f64; rows * cols];
    for c in 0..cols {
        let mut v: Vec<f64> = (0..rows).map(|_| normal.sample(rng)).collect();
        for p in 0..c {
            let qp = &q[p * rows..(p + 1) * rows];
            let d: f64 = qp.iter().zip(&v).map(|(a, b)| a * b).sum();
            for (x, y) in v.iter_mut().zip(qp) {
                *x -= d * y;
            }
        }
        let n = v.iter().map(|x| x * x).sum::<f64>().sqrt();
        for (i, x) in v.iter().enumerate() {
            q[c * rows + i] = x / n;
        }
    }
    q
}

/// `n` vertices, `n_shape` identity and `n_expr` expression directions.
pub fn synthetic(
    seed: u64,
    n: usize,
    n_shape: usize,
    n_expr: usize,
    posedir_scale: f64,
) -> Synthetic {
    let mut rng = ChaCha8Rng::seed_from_u64(seed);
    let rows = 3 * n;
    // Template: a head-sized half ellipsoid (metres), face towards +Z.
    let mut v_template = Vec::with_capacity(rows);
    for _ in 0..n {
        let x: f64 = rng.random_range(-0.08..0.08);
        let y: f64 = rng.random_range(-0.11..0.1);
        let r = 1.0 - (x / 0.085).powi(2) - (y / 0.12).powi(2);
        let z = 0.1 * r.max(0.0).sqrt() + rng.random_range(-0.002..0.002);
        v_template.extend([x as f32, y as f32, z as f32]);
    }
    let ortho = gram_schmidt(n_expr, rows, &mut rng);
    let mut exprdirs = vec![0.0f32; rows * n_expr];
    for c in 0..n_expr {
        for r in 0..rows {
            exprdirs[r * n_expr + c] = ortho[c * rows + r] as f32;
        }
    }
    let normal = Normal::new(0.0, 1.0).unwrap();
    let shapedirs: Vec<f32> = (0..rows * n_shape)
        .map(|_| (0.01 * normal.sample(&mut rng) / (rows as f64).sqrt() * 30.0) as f32)
        .collect();
    let posedirs: Vec<f32> = (0..rows * 36)
        .map(|_| (posedir_scale * normal.sample(&mut rng)) as f32)
        .collect();
    // Skinning: jaw (joint 2) on the lower face with a smooth boundary, neck elsewhere, a few
    // eye vertices.
    let mut weights = vec![0.0f32; n * 5];
    for i in 0..n {
        let y = v_template[3 * i + 1] as f64;
        let u = ((-y + 0.0) / 0.04).clamp(0.0, 1.0);
        let w = u * u * (3.0 - 2.0 * u);
        weights[i * 5 + 2] = w as f32;
        weights[i * 5 + 1] = (1.0 - w) as f32;
    }
    for (k, i) in (0..20).map(|k| (k, k * 7 % n)) {
        let eye = if k % 2 == 0 { 3 } else { 4 };
        if weights[i * 5 + 2] == 0.0 {
            weights[i * 5 + 1] = 0.0;
            weights[i * 5 + eye] = 1.0;
        }
    }
    // Joints: mean of 8 vertices near a chosen point each.
    let centres = [
        [0.0, -0.1, 0.0],
        [0.0, -0.06, 0.02],
        [0.0, -0.02, 0.03],
        [0.03, 0.03, 0.08],
        [-0.03, 0.03, 0.08],
    ];
    let mut j_regressor = vec![0.0f32; 5 * n];
    for (j, c) in centres.iter().enumerate() {
        let mut d: Vec<(f64, usize)> = (0..n)
            .map(|i| {
                let p = &v_template[3 * i..3 * i + 3];
                let e: f64 = (0..3).map(|k| (p[k] as f64 - c[k]).powi(2)).sum();
                (e, i)
            })
            .collect();
        d.sort_by(|a, b| a.0.total_cmp(&b.0));
        for (_, i) in d.iter().take(8) {
            j_regressor[j * n + i] = 1.0 / 8.0;
        }
    }
    let model = FlameModel::from_parts(FlameParts {
        v_template,
        shapedirs,
        n_shape,
        exprdirs,
        n_expr,
        posedirs,
        j_regressor,
        weights,
        parents: vec![-1, 0, 1, 1, 1],
    })
    .unwrap();
    Synthetic { model }
}

/// Random expression coefficients (σ = 0.05 per coefficient on an orthonormal basis: 50 of them
/// move a vertex by ≈ 5 mm RMS, FLAME's order of magnitude for speech) and a jaw rotation with pitch up to `max_jaw` rad plus small yaw/roll.
pub fn random_params(rng: &mut ChaCha8Rng, n_expr: usize, max_jaw: f64) -> (Vec<f32>, [f32; 3]) {
    let normal = Normal::new(0.0, 0.05).unwrap();
    let psi = (0..n_expr).map(|_| normal.sample(rng) as f32).collect();
    let jaw = [
        rng.random_range(0.0..max_jaw) as f32,
        rng.random_range(-0.05..0.05) as f32,
        rng.random_range(-0.05..0.05) as f32,
    ];
    (psi, jaw)
}

/// Writes `model` as the converter would (same tensor names, shapes and number types).
pub fn save_model(model: &FlameModel, path: &std::path::Path) {
    use safetensors::tensor::{Dtype, TensorView};
    let n = model.n_vertices();
    let le = |v: &[f32]| v.iter().flat_map(|x| x.to_le_bytes()).collect::<Vec<u8>>();
    let parents: Vec<u8> = model
        .parents()
        .iter()
        .flat_map(|p| p.map_or(-1, |q| q as i64).to_le_bytes())
        .collect();
    let tensors: Vec<(&str, Dtype, Vec<usize>, Vec<u8>)> = vec![
        ("v_template", Dtype::F32, vec![n, 3], le(model.v_template())),
        (
            "shapedirs",
            Dtype::F32,
            vec![n, 3, model.n_shape()],
            le(model.shapedirs()),
        ),
        (
            "exprdirs",
            Dtype::F32,
            vec![n, 3, model.n_expr()],
            le(model.exprdirs()),
        ),
        ("posedirs", Dtype::F32, vec![n, 3, 36], le(model.posedirs())),
        (
            "J_regressor",
            Dtype::F32,
            vec![5, n],
            le(model.j_regressor()),
        ),
        ("weights", Dtype::F32, vec![n, 5], le(model.weights())),
        ("parents", Dtype::I64, vec![5], parents),
    ];
    let views: Vec<(&str, TensorView<'_>)> = tensors
        .iter()
        .map(|(name, dtype, shape, bytes)| {
            (
                *name,
                TensorView::new(*dtype, shape.clone(), bytes).unwrap(),
            )
        })
        .collect();
    safetensors::serialize_to_file(views, None, path).unwrap();
}
