//! Linear retarget maps: JSON and CSV files, clamping, pass-through groups, errors that name the
//! culprit; least-squares fitting from paired examples; `facecast retarget fit` / `apply`.

#[path = "../../engine/tests/rig_common/mod.rs"]
mod rig_common;

use std::process::Command;
use std::sync::Arc;

use facecast_engine::rig::retarget::{builtin_map, LinearMap, MapFile};
use facecast_engine::rig::retarget_fit::{fit_map, Examples};
use facecast_protocol::{Frame, Group, GroupKind, Layout, Recording, RecordingHeader};
use rand::{Rng, SeedableRng};
use rand_chacha::ChaCha8Rng;

fn flame_layout(k: usize) -> Arc<Layout> {
    Arc::new(
        Layout::new(vec![
            Group::Expression { count: k },
            Group::Neck,
            Group::Jaw,
        ])
        .unwrap(),
    )
}

fn tmp(name: &str) -> std::path::PathBuf {
    let d = std::env::temp_dir().join(format!("facecast-rig-retarget-{}", std::process::id()));
    std::fs::create_dir_all(&d).unwrap();
    d.join(name)
}

const JSON_MAP: &str = r#"{"format": "facecast-map", "version": 1,
 "rows": ["arkit.jawOpen", "arkit.mouthFunnel", "arkit.MouthPucker"],
 "columns": ["jaw.x", "expression.0", "expression.1"],
 "matrix": [[2.0, 0.0, 0.0], [0.0, 1.0, -1.0], [1.0, 0.0, 0.5]],
 "offset": [0.0, 0.1, 0.0],
 "pass": ["neck", "global"]}"#;

#[test]
fn json_and_csv_maps_apply_with_clamping_and_pass_through() {
    let m: MapFile = serde_json::from_str(JSON_MAP).unwrap();
    let input = flame_layout(3);
    let map = LinearMap::new(&m, input.clone()).unwrap();
    // ARKit plus the passed neck (global is absent from the input, so absent from the output).
    assert_eq!(map.output_layout().groups(), &[Group::Neck, Group::Arkit]);
    let f = Frame::new(
        input.clone(),
        7,
        0.25,
        vec![-0.3, 0.2, 0.9, 0.01, 0.02, 0.03, 0.6, 0.0, 0.0],
    )
    .unwrap();
    let out = map.apply(&f).unwrap();
    assert_eq!((out.index(), out.time()), (7, 0.25));
    assert_eq!(out.group(GroupKind::Neck).unwrap(), &[0.01, 0.02, 0.03]);
    let a = out.group(GroupKind::Arkit).unwrap();
    let idx = |n: &str| facecast_protocol::arkit_index(n).unwrap();
    // 2 × 0.6 > 1 and 0.1 − 0.3 − 0.2 < 0 are clamped to ARKit's [0, 1].
    assert_eq!(a[idx("jawOpen")], 1.0);
    assert_eq!(a[idx("mouthFunnel")], 0.0);
    assert!((a[idx("mouthPucker")] - 0.7).abs() < 1e-6);
    assert_eq!(a[idx("eyeBlinkLeft")], 0.0);
    // The same map as CSV (pass groups are JSON-only) gives the same ARKit values.
    let csv = MapFile::from_csv(&m.to_csv()).unwrap();
    let out2 = LinearMap::new(&csv, input).unwrap().apply(&f).unwrap();
    assert_eq!(out2.group(GroupKind::Arkit).unwrap(), a);
    // And from files.
    let (pj, pc) = (tmp("m.json"), tmp("m.csv"));
    m.write(&pj).unwrap();
    m.write(&pc).unwrap();
    assert_eq!(MapFile::read(&pj).unwrap(), m);
    assert_eq!(MapFile::read(&pc).unwrap().matrix, m.matrix);
}

#[test]
fn bad_maps_name_what_is_wrong() {
    let input = flame_layout(2);
    let base: MapFile = serde_json::from_str(JSON_MAP).unwrap();
    let check = |m: MapFile, want: &str| {
        let e = LinearMap::new(&m, input.clone()).unwrap_err().to_string();
        assert!(e.contains(want), "`{e}` should mention `{want}`");
    };
    // expression.1 exists only with 2+ coefficients; make a column past the group's end.
    let mut m = base.clone();
    m.columns[2] = "expression.5".into();
    check(m, "expression.5");
    let mut m = base.clone();
    m.columns[0] = "eyes.left_x".into();
    check(m, "eyes");
    let mut m = base.clone();
    m.columns[0] = "jaw.w".into();
    check(m, "jaw.w");
    let mut m = base.clone();
    m.matrix[1].pop();
    check(m, "row 1");
    let mut m = base.clone();
    m.rows[2] = "arkit.jawOpen".into();
    check(m, "twice");
    let mut m = base.clone();
    m.offset[0] = f32::NAN;
    check(m, "non-finite");
    assert!(MapFile::from_csv("target,offset,jaw.x\narkit.jawOpen,0,abc\n").is_err());
    assert!(MapFile::from_csv("jaw,x\n").is_err());
    let p = tmp("bad.json");
    std::fs::write(
        &p,
        r#"{"format":"other","version":1,"rows":[],"columns":[],"matrix":[]}"#,
    )
    .unwrap();
    assert!(MapFile::read(&p)
        .unwrap_err()
        .to_string()
        .contains("facecast-map"));
    // Built-in maps bind to the layouts they are for.
    let arkit = Arc::new(Layout::new(vec![Group::Neck, Group::Arkit]).unwrap());
    for name in ["arkit-vrm0", "arkit-flame-jaw"] {
        LinearMap::new(&builtin_map(name).unwrap(), arkit.clone()).unwrap();
    }
    assert!(builtin_map("nope").is_none());
}

/// Random ground-truth map FLAME(6 expr + jaw) → 5 unbounded expression-like targets.
#[test]
fn an_arkit_to_flame_103_by_51_matrix_makes_a_flame_layout() {
    // The shape of the ARKit → FLAME matrices users exchange (PantoMatrix #130): 100 expression
    // coefficients + 3 jaw axis-angle values from 51 ARKit shapes (all but tongueOut).
    let columns: Vec<String> = facecast_protocol::ARKIT_NAMES[..51]
        .iter()
        .map(|n| format!("arkit.{n}"))
        .collect();
    let mut rows: Vec<String> = (0..100).map(|i| format!("expression.{i}")).collect();
    rows.extend(["jaw.x", "jaw.y", "jaw.z"].map(String::from));
    let matrix: Vec<Vec<f32>> = (0..103)
        .map(|r| (0..51).map(|c| if r == c { 3.0 } else { 0.0 }).collect())
        .collect();
    let m = MapFile {
        format: "facecast-map".into(),
        version: 1,
        rows,
        columns,
        matrix,
        offset: vec![],
        pass: vec!["neck".into()],
        metadata: Default::default(),
    };
    let input = Arc::new(Layout::new(vec![Group::Jaw, Group::Arkit, Group::Neck]).unwrap());
    let map = LinearMap::new(&m, input.clone()).unwrap();
    assert_eq!(
        map.output_layout().groups(),
        &[Group::Expression { count: 100 }, Group::Neck, Group::Jaw]
    );
    let mut v = vec![0.0f32; input.len()];
    v[3 + 7] = 0.8; // eyeBlinkRight → expression.7
    let out = map.apply(&Frame::new(input, 0, 0.0, v).unwrap()).unwrap();
    // 3 × 0.8: expression coefficients are not clamped to ARKit's [0, 1].
    assert!((out.group(GroupKind::Expression).unwrap()[7] - 2.4).abs() < 1e-6);
    assert!(out.group(GroupKind::Jaw).unwrap().iter().all(|x| *x == 0.0));
}

/// Source layout, target layout, source rows, target rows, true matrix then offset.
type Paired = (
    Arc<Layout>,
    Arc<Layout>,
    Vec<Vec<f32>>,
    Vec<Vec<f32>>,
    Vec<f32>,
);

fn paired(n: usize, noise: f32) -> Paired {
    let src = flame_layout(6);
    let tgt = Arc::new(Layout::new(vec![Group::Expression { count: 5 }]).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(1);
    let m: Vec<f32> = (0..5 * 12).map(|_| rng.random_range(-1.0..1.0)).collect();
    let c: Vec<f32> = (0..5).map(|_| rng.random_range(-0.2..0.2)).collect();
    let mut xs = Vec::new();
    let mut ys = Vec::new();
    for _ in 0..n {
        let x: Vec<f32> = (0..12).map(|_| rng.random_range(-1.0..1.0)).collect();
        let y: Vec<f32> = (0..5)
            .map(|r| {
                c[r] + (0..12).map(|j| m[r * 12 + j] * x[j]).sum::<f32>()
                    + noise * rng.random_range(-1.0f32..1.0)
            })
            .collect();
        xs.push(x);
        ys.push(y);
    }
    let mut truth = m;
    truth.extend(c);
    (src, tgt, xs, ys, truth)
}

#[test]
fn least_squares_recovers_a_known_map() {
    let (src, tgt, xs, ys, truth) = paired(200, 0.0);
    let f = fit_map(
        &Examples {
            source: &src,
            target: &tgt,
            sources: &xs,
            targets: &ys,
        },
        &[],
        &[],
        1e-9,
    )
    .unwrap();
    let mut err = 0.0f32;
    for r in 0..5 {
        for j in 0..12 {
            err = err.max((f.map.matrix[r][j] - truth[r * 12 + j]).abs());
        }
        err = err.max((f.map.offset[r] - truth[60 + r]).abs());
    }
    eprintln!(
        "retarget fit: max coefficient error {err:.2e}, fit RMS {:.2e}",
        f.rms
    );
    assert!(err < 1e-4 && f.rms < 1e-5, "{err} {}", f.rms);
    // Channel selection: only the jaw and the first coefficient, for one row.
    let f2 = fit_map(
        &Examples {
            source: &src,
            target: &tgt,
            sources: &xs,
            targets: &ys,
        },
        &["jaw.x".into(), "expression.0".into()],
        &["expression.3".into()],
        1e-6,
    )
    .unwrap();
    assert_eq!(f2.map.matrix.len(), 1);
    assert_eq!(f2.map.columns, ["jaw.x", "expression.0"]);
    // With the other inputs missing the fit cannot be exact.
    assert!(f2.rms > 0.1);
    // Errors: mismatched counts, unknown channel.
    assert!(fit_map(
        &Examples {
            source: &src,
            target: &tgt,
            sources: &xs[..3],
            targets: &ys[..2]
        },
        &[],
        &[],
        1e-6
    )
    .is_err());
    let e = fit_map(
        &Examples {
            source: &src,
            target: &tgt,
            sources: &xs,
            targets: &ys,
        },
        &["jaw.q".into()],
        &[],
        1e-6,
    )
    .unwrap_err()
    .to_string();
    assert!(e.contains("jaw.q"), "{e}");
}

fn recording(layout: &Arc<Layout>, rows: &[Vec<f32>]) -> Recording {
    let mut r = Recording::new(RecordingHeader::new((**layout).clone(), 30.0)).unwrap();
    for (i, v) in rows.iter().enumerate() {
        r.push(Frame::new(layout.clone(), i as u64, i as f64 / 30.0, v.clone()).unwrap())
            .unwrap();
    }
    r
}

fn facecast(args: &[&str]) -> std::process::Output {
    let out = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args(args)
        .output()
        .unwrap();
    assert!(
        out.status.success(),
        "facecast {args:?}: {}",
        String::from_utf8_lossy(&out.stderr)
    );
    out
}

#[test]
fn cli_retarget_fit_then_apply_reproduces_the_targets() {
    let (src, tgt, xs, ys, _) = paired(120, 0.0);
    let (ps, pt, pm, po) = (
        tmp("src.json"),
        tmp("tgt.csv"),
        tmp("fit.json"),
        tmp("applied.json"),
    );
    recording(&src, &xs).save(&ps).unwrap();
    recording(&tgt, &ys).save(&pt).unwrap();
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    facecast(&[
        "retarget",
        "fit",
        "--source",
        &s(&ps),
        "--target",
        &s(&pt),
        "-o",
        &s(&pm),
        "--pass",
        "neck",
    ]);
    let m = MapFile::read(&pm).unwrap();
    assert_eq!(m.pass, ["neck"]);
    facecast(&[
        "retarget",
        "apply",
        &s(&ps),
        "--map",
        &s(&pm),
        "-o",
        &s(&po),
    ]);
    let out = Recording::load(&po).unwrap();
    assert_eq!(
        out.layout().groups(),
        &[Group::Expression { count: 5 }, Group::Neck]
    );
    for (f, y) in out.frames().iter().zip(&ys) {
        let e = f.group(GroupKind::Expression).unwrap();
        for (a, b) in e.iter().zip(y) {
            assert!((a - b).abs() < 1e-4, "{a} vs {b}");
        }
    }
    assert!(out.header().metadata.contains_key("rig"));
    // Unpaired recordings are refused with a reason.
    let short = tmp("short.json");
    recording(&tgt, &ys[..10]).save(&short).unwrap();
    let bad = Command::new(env!("CARGO_BIN_EXE_facecast"))
        .args([
            "retarget",
            "fit",
            "--source",
            &s(&ps),
            "--target",
            &s(&short),
            "-o",
            &s(&tmp("x.json")),
        ])
        .output()
        .unwrap();
    assert!(!bad.status.success());
    assert!(String::from_utf8_lossy(&bad.stderr).contains("paired"));
}

#[test]
fn cli_retarget_apply_fits_flame_to_a_vertex_recording() {
    let syn = rig_common::synthetic(4, 400, 8, 20, 2e-3);
    let model = syn.model;
    let pf = tmp("flame.safetensors");
    rig_common::save_model(&model, &pf);
    let layout = Arc::new(Layout::new(vec![Group::Vertices { count: 400 }]).unwrap());
    let mut rng = ChaCha8Rng::seed_from_u64(8);
    let mut truth = Vec::new();
    let rows: Vec<Vec<f32>> = (0..12)
        .map(|_| {
            let (psi, jaw) = rig_common::random_params(&mut rng, 10, 0.35);
            let mut pose = [0.0f32; 15];
            pose[6..9].copy_from_slice(&jaw);
            truth.push((psi.clone(), jaw));
            model.forward(&[], &psi, &pose).unwrap()
        })
        .collect();
    let (pv, po, pst) = (tmp("verts.json"), tmp("flame.csv"), tmp("stats.json"));
    recording(&layout, &rows).save(&pv).unwrap();
    let s = |p: &std::path::Path| p.to_str().unwrap().to_string();
    facecast(&[
        "retarget",
        "apply",
        &s(&pv),
        "--flame",
        &s(&pf),
        "--expression",
        "10",
        "--flame-gn",
        "4",
        "-o",
        &s(&po),
        "--stats",
        &s(&pst),
    ]);
    let out = Recording::load(&po).unwrap();
    assert_eq!(
        out.layout().groups(),
        &[Group::Expression { count: 10 }, Group::Jaw]
    );
    for (f, (psi, jaw)) in out.frames().iter().zip(&truth) {
        for (a, b) in f.group(GroupKind::Expression).unwrap().iter().zip(psi) {
            assert!((a - b).abs() < 1e-4);
        }
        for (a, b) in f.group(GroupKind::Jaw).unwrap().iter().zip(jaw) {
            assert!((a - b).abs() < 1e-4);
        }
    }
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&pst).unwrap()).unwrap();
    assert_eq!(st["flame_residual_mm"].as_array().unwrap().len(), 12);
    assert!(st["flame_residual_mm_max"].as_f64().unwrap() < 1e-3);
}
