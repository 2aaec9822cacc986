//! Learns a [`MapFile`] by least squares from paired examples (the same instants in two rigs):
//! `min Σ_t |M x_t + c − y_t|² + ridge·|M|²` per output channel, solved once through the
//! normal equations of the inputs augmented with a constant 1 (the offset is not regularised).

use std::collections::BTreeMap;

use facecast_protocol::Layout;

use super::linalg::{cholesky, cholesky_solve};
use super::retarget::{MapFile, MAP_FORMAT};
use crate::{Error, Result};

/// Paired examples: `sources[t]` (laid out by `source`) belongs with `targets[t]` (by `target`).
pub struct Examples<'a> {
    /// Layout of the input examples.
    pub source: &'a Layout,
    /// Layout of the output examples.
    pub target: &'a Layout,
    /// Input frames, one `source.len()` vector per instant.
    pub sources: &'a [Vec<f32>],
    /// Output frames, one `target.len()` vector per instant.
    pub targets: &'a [Vec<f32>],
}

/// A fitted map and how well it reproduces its examples.
#[derive(Debug, Clone)]
pub struct FittedMap {
    /// The fitted map.
    pub map: MapFile,
    /// RMS error over every example and output channel.
    pub rms: f64,
    /// Largest absolute error.
    pub max_abs: f64,
}

/// Fits the map. `columns` / `rows` select channels by name (all of the layout's when empty).
/// `ridge` is relative to the mean diagonal of `XᵀX`. Errors if there are no examples, a row
/// has the wrong length or a value is not finite.
pub fn fit_map(
    ex: &Examples,
    columns: &[String],
    rows: &[String],
    ridge: f64,
) -> Result<FittedMap> {
    let n = ex.sources.len();
    if n == 0 || ex.targets.len() != n {
        return Err(Error::InvalidInput(format!(
            "retarget fit needs the same positive number of source and target frames (got {} and {})",
            n,
            ex.targets.len()
        )));
    }
    for (t, (s, y)) in ex.sources.iter().zip(ex.targets).enumerate() {
        if s.len() != ex.source.len() || y.len() != ex.target.len() {
            return Err(Error::InvalidInput(format!(
                "example {t} has {} source / {} target values, the layouts need {} / {}",
                s.len(),
                y.len(),
                ex.source.len(),
                ex.target.len()
            )));
        }
        if s.iter().chain(y).any(|v| !v.is_finite()) {
            return Err(Error::InvalidInput(format!(
                "example {t} has a non-finite value"
            )));
        }
    }
    let pick =
        |layout: &Layout, want: &[String], what: &str| -> Result<(Vec<String>, Vec<usize>)> {
            let names = layout.channel_names();
            if want.is_empty() {
                return Ok((names.clone(), (0..names.len()).collect()));
            }
            let idx = want
                .iter()
                .map(|w| {
                    names.iter().position(|n| n == w).ok_or_else(|| {
                        Error::InvalidInput(format!("{what} channel `{w}` is not in its layout"))
                    })
                })
                .collect::<Result<Vec<usize>>>()?;
            Ok((want.to_vec(), idx))
        };
    let (col_names, cols) = pick(ex.source, columns, "source")?;
    let (row_names, rws) = pick(ex.target, rows, "target")?;
    let p = cols.len() + 1;
    let mut xtx = vec![0.0f64; p * p];
    let mut xty = vec![0.0f64; p * rws.len()];
    let mut xa = vec![0.0f64; p];
    for (s, y) in ex.sources.iter().zip(ex.targets) {
        for (j, &c) in cols.iter().enumerate() {
            xa[j] = s[c] as f64;
        }
        xa[p - 1] = 1.0;
        for a in 0..p {
            for b in a..p {
                xtx[a * p + b] += xa[a] * xa[b];
            }
            for (r, &ri) in rws.iter().enumerate() {
                xty[a * rws.len() + r] += xa[a] * y[ri] as f64;
            }
        }
    }
    for a in 0..p {
        for b in 0..a {
            xtx[a * p + b] = xtx[b * p + a];
        }
    }
    let mean = (0..p - 1).map(|i| xtx[i * p + i]).sum::<f64>() / (p - 1).max(1) as f64;
    // A floor keeps constant (all-zero) input channels solvable: their weight goes to 0.
    let eps = ridge.max(1e-12) * mean.max(1e-12);
    for i in 0..p - 1 {
        xtx[i * p + i] += eps;
    }
    let l = cholesky(&xtx, p, "retarget fit")?;
    let nr = rws.len();
    let mut matrix = vec![vec![0.0f32; cols.len()]; nr];
    let mut offset = vec![0.0f32; nr];
    let mut rhs = vec![0.0f64; p];
    for r in 0..nr {
        for a in 0..p {
            rhs[a] = xty[a * nr + r];
        }
        cholesky_solve(&l, p, &mut rhs);
        for j in 0..cols.len() {
            matrix[r][j] = rhs[j] as f32;
        }
        offset[r] = rhs[p - 1] as f32;
    }
    let (mut ss, mut max_abs) = (0.0f64, 0.0f64);
    for (s, y) in ex.sources.iter().zip(ex.targets) {
        for r in 0..nr {
            let mut v = offset[r] as f64;
            for (j, &c) in cols.iter().enumerate() {
                v += matrix[r][j] as f64 * s[c] as f64;
            }
            let e = v - y[rws[r]] as f64;
            ss += e * e;
            max_abs = max_abs.max(e.abs());
        }
    }
    let rms = (ss / (n * nr.max(1)) as f64).sqrt();
    let mut metadata = BTreeMap::new();
    metadata.insert("examples".into(), serde_json::json!(n));
    metadata.insert("ridge".into(), serde_json::json!(ridge));
    metadata.insert("fit_rms".into(), serde_json::json!(rms));
    metadata.insert("fit_max_abs".into(), serde_json::json!(max_abs));
    Ok(FittedMap {
        map: MapFile {
            format: MAP_FORMAT.into(),
            version: 1,
            rows: row_names,
            columns: col_names,
            matrix,
            offset,
            pass: Vec::new(),
            metadata,
        },
        rms,
        max_abs,
    })
}
