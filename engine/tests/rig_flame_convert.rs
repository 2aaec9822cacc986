//! scripts/flame_convert.py for real: a synthetic FLAME-2020-like pickle (chumpy `Ch` arrays, a
//! scipy CSC joint regressor, numpy arrays; scripts/flame_synthetic_pkl.py) is converted and
//! facecast's loader must read back exactly the generator's closed-form values.
//!
//! Needs python3 with numpy (CI installs it via scripts/install-deps.sh); set FACECAST_PYTHON to
//! use another interpreter.

use std::path::{Path, PathBuf};
use std::process::Command;

use facecast_engine::rig::flame_model::FlameModel;

const N: usize = 60;

fn python() -> Option<String> {
    let py = std::env::var("FACECAST_PYTHON").unwrap_or_else(|_| "python3".into());
    let ok = Command::new(&py)
        .args(["-c", "import numpy"])
        .output()
        .is_ok_and(|o| o.status.success());
    ok.then_some(py)
}

fn repo() -> PathBuf {
    Path::new(env!("CARGO_MANIFEST_DIR")).join("..")
}

fn tmp(name: &str) -> PathBuf {
    let d = std::env::temp_dir().join(format!("facecast-rig-convert-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

fn run(py: &str, script: &str, args: &[&str]) -> std::process::Output {
    Command::new(py)
        .arg(repo().join("scripts").join(script))
        .args(args)
        .output()
        .unwrap()
}

fn close(a: f32, b: f64, what: &str) {
    assert!(
        (a as f64 - b).abs() <= 1e-7 * b.abs().max(1e-3),
        "{what}: {a} vs {b}"
    );
}

#[test]
fn converter_output_loads_with_the_generators_values() {
    let Some(py) = python() else {
        eprintln!("SKIPPED converter_output_loads_with_the_generators_values: python3 with numpy not found (pip install numpy)");
        return;
    };
    let pkl = tmp("synthetic.pkl");
    let out = tmp("synthetic.safetensors");
    let g = run(
        &py,
        "flame_synthetic_pkl.py",
        &[pkl.to_str().unwrap(), "--vertices", &N.to_string()],
    );
    assert!(g.status.success(), "{}", String::from_utf8_lossy(&g.stderr));
    let c = run(
        &py,
        "flame_convert.py",
        &[pkl.to_str().unwrap(), out.to_str().unwrap()],
    );
    assert!(c.status.success(), "{}", String::from_utf8_lossy(&c.stderr));
    let m = FlameModel::load(&out).unwrap();
    assert_eq!((m.n_vertices(), m.n_shape(), m.n_expr()), (N, 300, 100));
    assert_eq!(m.parents(), &[None, Some(0), Some(1), Some(1), Some(1)]);
    for i in 0..N {
        for c in 0..3 {
            let (fi, fc) = (i as f64, c as f64);
            close(
                m.v_template()[3 * i + c],
                0.1 * (0.37 * fi + 1.3 * fc).sin(),
                "v_template",
            );
            for k in 0..400 {
                let want = 0.001 * (0.11 * fi + 0.7 * fc + 0.05 * k as f64).cos();
                let got = if k < 300 {
                    m.shapedirs()[(3 * i + c) * 300 + k]
                } else {
                    m.exprdirs()[(3 * i + c) * 100 + k - 300]
                };
                close(got, want, "shapedirs/exprdirs");
            }
            for p in 0..36 {
                let want = 0.002 * (0.05 * fi + 0.3 * fc + 0.17 * p as f64).sin();
                close(m.posedirs()[(3 * i + c) * 36 + p], want, "posedirs");
            }
        }
        let denom: f64 = (0..5).map(|b| ((i + b) % 5) as f64 + 1.0).sum();
        for j in 0..5 {
            close(
                m.weights()[i * 5 + j],
                (((i + j) % 5) as f64 + 1.0) / denom,
                "weights",
            );
        }
    }
    for j in 0..5 {
        for i in 0..N {
            let hits = (0..4).filter(|mm| (7 * j + mm) % N == i).count();
            close(
                m.j_regressor()[j * N + i],
                0.25 * hits as f64,
                "J_regressor",
            );
        }
    }
    // The loaded model runs.
    let mut pose = [0.0f32; 15];
    pose[6] = 0.2;
    let v = m.forward(&[0.5], &[1.0], &pose).unwrap();
    assert!(v.iter().all(|x| x.is_finite()));
}

#[test]
fn converter_rejects_incomplete_and_foreign_pickles() {
    let Some(py) = python() else {
        eprintln!("SKIPPED converter_rejects_incomplete_and_foreign_pickles: python3 with numpy not found");
        return;
    };
    let pkl = tmp("incomplete.pkl");
    let g = run(
        &py,
        "flame_synthetic_pkl.py",
        &[pkl.to_str().unwrap(), "--drop", "shapedirs"],
    );
    assert!(g.status.success());
    let c = run(
        &py,
        "flame_convert.py",
        &[
            pkl.to_str().unwrap(),
            tmp("x.safetensors").to_str().unwrap(),
        ],
    );
    assert_eq!(c.status.code(), Some(1));
    let err = String::from_utf8_lossy(&c.stderr);
    assert!(err.contains("`shapedirs`"), "{err}");
    // A pickle that references a global outside numpy/chumpy/scipy is refused, not loaded.
    let evil = tmp("evil.pkl");
    let w = Command::new(&py)
        .args([
            "-c",
            &format!(
                "import pickle, os; pickle.dump({{'v_template': os.getcwd}}, open({:?}, 'wb'))",
                evil.to_str().unwrap()
            ),
        ])
        .status()
        .unwrap();
    assert!(w.success());
    let c = run(
        &py,
        "flame_convert.py",
        &[
            evil.to_str().unwrap(),
            tmp("y.safetensors").to_str().unwrap(),
        ],
    );
    assert_eq!(c.status.code(), Some(1));
    let err = String::from_utf8_lossy(&c.stderr);
    assert!(err.contains("refusing"), "{err}");
}

#[test]
fn loader_rejects_files_that_are_not_flame_models() {
    let p = tmp("garbage.safetensors");
    std::fs::write(&p, b"not a safetensors file").unwrap();
    let e = FlameModel::load(&p).unwrap_err().to_string();
    assert!(e.contains("garbage.safetensors"), "{e}");
}
