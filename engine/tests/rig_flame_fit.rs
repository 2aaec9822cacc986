//! FLAME fit on a synthetic FLAME-like model: vertices made by the full FLAME forward pass from
//! known parameters (jaw up to 0.35 rad, pose correctives on) are fitted back.

mod rig_common;

use std::sync::Arc;

use facecast_engine::rig::flame_fit::{FitBase, FitConfig, FlameFit};
use facecast_engine::rig::{AdapterChain, FlameSpec, RigConfig};
use facecast_protocol::{Frame, Group, GroupKind, Layout};
use rand::SeedableRng;
use rand_chacha::ChaCha8Rng;

const N: usize = 5023;

fn pose(jaw: [f32; 3]) -> [f32; 15] {
    let mut p = [0.0f32; 15];
    p[6..9].copy_from_slice(&jaw);
    p
}

struct Errors {
    residual_mm: f32,
    expr_max: f32,
    jaw_max: f32,
}

fn run_fit(k_gen: usize, k_fit: usize, gn: usize, frames: usize, posedirs: f64) -> Errors {
    let syn = rig_common::synthetic(7, N, 20, 100, posedirs);
    let model = Arc::new(syn.model);
    let mut fit = FlameFit::new(
        model.clone(),
        FitBase::FlameTemplate,
        FitConfig {
            expressions: k_fit,
            gauss_newton: gn,
            ..FitConfig::default()
        },
    )
    .unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(11);
    let mut e = Errors {
        residual_mm: 0.0,
        expr_max: 0.0,
        jaw_max: 0.0,
    };
    for f in 0..frames {
        // Cover the whole range: the last frame is at the 0.35 rad limit.
        let (psi, mut jaw) = rig_common::random_params(&mut rng, k_gen, 0.35);
        if f == frames - 1 {
            jaw[0] = 0.35;
        }
        let v = model.forward(&[], &psi, &pose(jaw)).unwrap();
        let r = fit.fit(&v).unwrap();
        e.residual_mm = e.residual_mm.max(r.residual_mm);
        for (a, b) in r.expression.iter().zip(&psi) {
            e.expr_max = e.expr_max.max((a - b).abs());
        }
        for (a, b) in r.jaw.iter().zip(&jaw) {
            e.jaw_max = e.jaw_max.max((a - b).abs());
        }
    }
    e
}

#[test]
fn gauss_newton_recovers_expression_and_jaw_exactly() {
    for k in [50, 100] {
        let e = run_fit(k, k, 5, 8, 3e-3);
        eprintln!(
            "K={k} GN 5: max residual {:.2e} mm, max |Δψ| {:.2e}, max |Δjaw| {:.2e} rad",
            e.residual_mm, e.expr_max, e.jaw_max
        );
        assert!(e.residual_mm < 1e-3, "residual {} mm", e.residual_mm);
        assert!(e.expr_max < 1e-4, "expression error {}", e.expr_max);
        assert!(e.jaw_max < 1e-4, "jaw error {} rad", e.jaw_max);
    }
}

#[test]
fn linear_solve_alone_is_close_and_one_or_two_iterations_refine_it() {
    let lin = run_fit(50, 50, 0, 8, 3e-3);
    eprintln!(
        "K=50 linear: max residual {:.3} mm, max |Δψ| {:.4}, max |Δjaw| {:.4} rad",
        lin.residual_mm, lin.expr_max, lin.jaw_max
    );
    // Linearised at rest, a 0.35 rad jaw is off by second-order terms (~θ²/2 of the lever).
    assert!(lin.jaw_max < 0.03, "linear jaw error {}", lin.jaw_max);
    assert!(
        lin.residual_mm < 5.0,
        "linear residual {} mm",
        lin.residual_mm
    );
    let gn1 = run_fit(50, 50, 1, 8, 3e-3);
    eprintln!(
        "K=50 GN 1: max residual {:.2e} mm, max |Δψ| {:.2e}, max |Δjaw| {:.2e} rad",
        gn1.residual_mm, gn1.expr_max, gn1.jaw_max
    );
    assert!(gn1.residual_mm < lin.residual_mm / 10.0);
    let gn2 = run_fit(50, 50, 2, 8, 3e-3);
    eprintln!(
        "K=50 GN 2: max residual {:.2e} mm, max |Δψ| {:.2e}, max |Δjaw| {:.2e} rad",
        gn2.residual_mm, gn2.expr_max, gn2.jaw_max
    );
    assert!(gn2.jaw_max < 1e-3 && gn2.residual_mm < 0.05);
    assert!(gn2.residual_mm < lin.residual_mm / 10.0);
}

#[test]
fn fitting_fewer_expressions_than_generated_leaves_the_rest_as_residual() {
    // Data from 100 coefficients fitted with 50: the orthonormal basis makes the best fit the
    // first 50 coefficients, and the residual the norm of the other 50.
    let e = run_fit(100, 50, 5, 4, 3e-3);
    eprintln!(
        "gen 100 / fit 50, GN 5: max residual {:.3} mm, max |Δψ| {:.2e}, max |Δjaw| {:.2e}",
        e.residual_mm, e.expr_max, e.jaw_max
    );
    // The 50 omitted coefficients (σ 0.05, unit-norm directions) are √(50·0.05²/N) m RMS per
    // vertex ≈ 5.0 mm.
    assert!(
        e.residual_mm > 4.0 && e.residual_mm < 6.0,
        "{}",
        e.residual_mm
    );
    assert!(e.jaw_max < 0.02, "{}", e.jaw_max);
}

#[test]
fn ignoring_pose_correctives_costs_residual() {
    // The same fit on a model without correctives is exact; the residual the correctives would
    // leave if ignored is measured by fitting the corrective-laden data with a corrective-free
    // copy of the model.
    let syn = rig_common::synthetic(7, N, 20, 100, 3e-3);
    let with = Arc::new(syn.model);
    let mut parts_free = rig_common::synthetic(7, N, 20, 100, 0.0).model;
    std::mem::swap(
        &mut parts_free,
        &mut rig_common::synthetic(7, N, 20, 100, 0.0).model,
    );
    let without = Arc::new(parts_free);
    let cfg = FitConfig {
        expressions: 50,
        gauss_newton: 5,
        ..FitConfig::default()
    };
    let mut fit_without = FlameFit::new(without, FitBase::FlameTemplate, cfg.clone()).unwrap();
    let mut fit_with = FlameFit::new(with.clone(), FitBase::FlameTemplate, cfg).unwrap();
    let mut rng = ChaCha8Rng::seed_from_u64(3);
    let (psi, _) = rig_common::random_params(&mut rng, 50, 0.35);
    let jaw = [0.35, 0.0, 0.0];
    let v = with.forward(&[], &psi, &pose(jaw)).unwrap();
    let a = fit_with.fit(&v).unwrap();
    let b = fit_without.fit(&v).unwrap();
    eprintln!(
        "jaw 0.35 rad: residual with correctives {:.2e} mm, ignoring them {:.3} mm (jaw error {:.4} rad)",
        a.residual_mm,
        b.residual_mm,
        (b.jaw[0] - 0.35).abs()
    );
    assert!(a.residual_mm < 1e-3);
    assert!(b.residual_mm > 100.0 * a.residual_mm);
}

#[test]
fn subject_shape_is_fitted_once_and_motion_fitted_on_top() {
    let syn = rig_common::synthetic(9, N, 20, 100, 3e-3);
    let model = Arc::new(syn.model);
    let beta: Vec<f32> = (0..20).map(|i| ((i as f32) * 0.37).sin()).collect();
    let neutral = model.forward(&beta, &[], &[0.0; 15]).unwrap();
    let mut fit = FlameFit::new(
        model.clone(),
        FitBase::Subject(neutral),
        FitConfig {
            expressions: 50,
            gauss_newton: 5,
            shape_count: 20,
            ..FitConfig::default()
        },
    )
    .unwrap();
    let shape_err = fit
        .shape()
        .iter()
        .zip(&beta)
        .map(|(a, b)| (a - b).abs())
        .fold(0.0f32, f32::max);
    eprintln!(
        "subject shape: max |Δβ| {shape_err:.2e}, shape residual {:.2e} mm",
        fit.shape_residual_mm().unwrap()
    );
    assert!(shape_err < 1e-3 && fit.shape_residual_mm().unwrap() < 1e-3);
    let mut rng = ChaCha8Rng::seed_from_u64(5);
    let (psi, jaw) = rig_common::random_params(&mut rng, 50, 0.35);
    let v = model.forward(&beta, &psi, &pose(jaw)).unwrap();
    let r = fit.fit(&v).unwrap();
    let jerr = (0..3)
        .map(|c| (r.jaw[c] - jaw[c]).abs())
        .fold(0.0f32, f32::max);
    eprintln!(
        "subject motion: residual {:.2e} mm, max |Δjaw| {jerr:.2e}",
        r.residual_mm
    );
    assert!(r.residual_mm < 1e-3 && jerr < 1e-4);
}

#[test]
fn bad_input_is_an_error() {
    let syn = rig_common::synthetic(1, 300, 4, 10, 1e-3);
    let model = Arc::new(syn.model);
    assert!(FlameFit::new(
        model.clone(),
        FitBase::FlameTemplate,
        FitConfig {
            expressions: 11,
            ..FitConfig::default()
        }
    )
    .is_err());
    assert!(FlameFit::new(
        model.clone(),
        FitBase::Subject(vec![0.0; 5]),
        FitConfig {
            expressions: 5,
            ..FitConfig::default()
        }
    )
    .is_err());
    let mut fit = FlameFit::new(
        model.clone(),
        FitBase::FlameTemplate,
        FitConfig {
            expressions: 5,
            ..FitConfig::default()
        },
    )
    .unwrap();
    assert!(fit.fit(&[0.0; 10]).is_err());
    let mut v = model.v_template().to_vec();
    v[4] = f32::NAN;
    let e = fit.fit(&v).unwrap_err().to_string();
    assert!(e.contains("not finite"), "{e}");
}

#[test]
fn adapter_chain_turns_vertices_into_flame_groups_and_keeps_the_neck() {
    let syn = rig_common::synthetic(7, N, 20, 100, 3e-3);
    let model = Arc::new(syn.model);
    let input = Arc::new(Layout::new(vec![Group::Vertices { count: N }, Group::Neck]).unwrap());
    let mut chain = AdapterChain::new(
        input.clone(),
        RigConfig {
            flame: Some(FlameSpec {
                model: model.clone(),
                base: FitBase::FlameTemplate,
                fit: FitConfig {
                    expressions: 50,
                    gauss_newton: 3,
                    ..FitConfig::default()
                },
                keep_vertices: false,
            }),
            ..RigConfig::default()
        },
    )
    .unwrap();
    assert_eq!(
        chain.output_layout().groups(),
        &[Group::Expression { count: 50 }, Group::Neck, Group::Jaw]
    );
    let mut rng = ChaCha8Rng::seed_from_u64(2);
    let (psi, jaw) = rig_common::random_params(&mut rng, 50, 0.3);
    let mut values = model.forward(&[], &psi, &pose(jaw)).unwrap();
    values.extend([0.1f32, -0.2, 0.05]);
    let out = chain
        .apply(Frame::new(input.clone(), 4, 4.0 / 30.0, values).unwrap())
        .unwrap();
    assert_eq!(out.index(), 4);
    assert_eq!(out.group(GroupKind::Neck).unwrap(), &[0.1, -0.2, 0.05]);
    let j = out.group(GroupKind::Jaw).unwrap();
    assert!((j[0] - jaw[0]).abs() < 1e-3, "{j:?} vs {jaw:?}");
    let st = chain.stats();
    assert_eq!(st.frames, 1);
    assert!(st.flame_residual_mm_max.unwrap() < 0.01);
    // A layout without vertices cannot take a FLAME fit.
    let e = AdapterChain::new(
        Arc::new(Layout::arkit()),
        RigConfig {
            flame: Some(FlameSpec {
                model,
                base: FitBase::FlameTemplate,
                fit: FitConfig::default(),
                keep_vertices: false,
            }),
            ..RigConfig::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("vertices"), "{e}");
}
