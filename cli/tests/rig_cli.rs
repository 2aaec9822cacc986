//! The rig adapters inside `facecast render` and `facecast stream` on the fixtures' small vertex
//! model (10 vertices + neck): FLAME groups from a converted FLAME file, and ARKit over VMC
//! (VRM0 clip names) from the FLAME fit through a map file.

mod common;
#[path = "../../engine/tests/rig_common/mod.rs"]
mod rig_common;

use std::net::UdpSocket;
use std::sync::Arc;
use std::time::Duration;

use common::{facecast, model_dir};
use facecast_engine::rig::flame_fit::{FitBase, FitConfig, FlameFit};
use facecast_protocol::osc::{Decoder, NameTable, OscConfig, ProfileOptions, ShapeNames};
use facecast_protocol::{arkit_index, GroupKind, Recording};

/// A 10-vertex FLAME-like model matching the fixture face model's output.
fn flame_file(
    dir: &std::path::Path,
) -> (
    std::path::PathBuf,
    Arc<facecast_engine::rig::flame_model::FlameModel>,
) {
    let m = rig_common::synthetic(21, 10, 4, 8, 1e-3).model;
    let p = dir.join("flame10.safetensors");
    rig_common::save_model(&m, &p);
    (p, Arc::new(m))
}

fn s(p: &std::path::Path) -> &str {
    p.to_str().unwrap()
}

#[test]
fn render_with_flame_sends_the_fit_of_the_plain_render() {
    let (bundle, wav) = model_dir("rig-render");
    let dir = bundle.parent().unwrap();
    let (flame, model) = flame_file(dir);
    let (plain, fitted) = (dir.join("plain.json"), dir.join("flame.json"));
    facecast(&[
        "render",
        s(&wav),
        "-o",
        s(&plain),
        "--model",
        s(&bundle),
        "--seed",
        "3",
    ]);
    facecast(&[
        "render",
        s(&wav),
        "-o",
        s(&fitted),
        "--model",
        s(&bundle),
        "--seed",
        "3",
        "--flame",
        s(&flame),
        "--expression",
        "5",
        "--flame-gn",
        "3",
    ]);
    let plain = Recording::load(&plain).unwrap();
    let fitted = Recording::load(&fitted).unwrap();
    assert_eq!(fitted.frames().len(), plain.frames().len());
    let names: Vec<_> = fitted.layout().groups().iter().map(|g| g.kind()).collect();
    assert_eq!(
        names,
        [GroupKind::Expression, GroupKind::Neck, GroupKind::Jaw]
    );
    // The bundle has no face template: its vertices are displacements.
    let mut fit = FlameFit::new(
        model,
        FitBase::Displacement,
        FitConfig {
            expressions: 5,
            gauss_newton: 3,
            ..FitConfig::default()
        },
    )
    .unwrap();
    for (p, f) in plain.frames().iter().zip(fitted.frames()) {
        let r = fit.fit(p.group(GroupKind::Vertices).unwrap()).unwrap();
        assert_eq!(f.group(GroupKind::Expression).unwrap(), &r.expression[..]);
        assert_eq!(f.group(GroupKind::Jaw).unwrap(), &r.jaw[..]);
        assert_eq!(f.group(GroupKind::Neck), p.group(GroupKind::Neck));
    }
    assert!(fitted.header().metadata["rig"]["flame_residual_mm_mean"]
        .as_f64()
        .is_some());
}

fn receive(
    rx: UdpSocket,
    cfg: OscConfig,
) -> std::thread::JoinHandle<Vec<facecast_protocol::Frame>> {
    rx.set_read_timeout(Some(Duration::from_secs(3))).unwrap();
    std::thread::spawn(move || {
        let mut dec = Decoder::new(cfg.decoder()).unwrap();
        let mut buf = vec![0u8; 65_536];
        let mut got = vec![];
        while let Ok(n) = rx.recv(&mut buf) {
            if let Ok(Some(f)) = dec.push(&buf[..n]) {
                got.push(f.frame);
            }
        }
        got
    })
}

#[test]
fn stream_with_flame_and_gaze_sends_flame_groups() {
    let (bundle, wav) = model_dir("rig-stream-flame");
    let dir = bundle.parent().unwrap();
    let (flame, _) = flame_file(dir);
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = rx.local_addr().unwrap().port();
    let receiver = receive(rx, OscConfig::flame());
    let (rec, stats) = (dir.join("r.json"), dir.join("s.json"));
    facecast(&[
        "stream",
        s(&wav),
        "--fast",
        "--quiet",
        "--to",
        &format!("flame@127.0.0.1:{port}"),
        "--model",
        s(&bundle),
        "--flame",
        s(&flame),
        "--expression",
        "5",
        "--gaze",
        "--smooth",
        "jaw=one-euro",
        "--record",
        s(&rec),
        "--stats",
        s(&stats),
    ]);
    let got = receiver.join().unwrap();
    let recorded = Recording::load(&rec).unwrap();
    let kinds: Vec<_> = recorded
        .layout()
        .groups()
        .iter()
        .map(|g| g.kind())
        .collect();
    assert_eq!(
        kinds,
        [
            GroupKind::Expression,
            GroupKind::Neck,
            GroupKind::Jaw,
            GroupKind::Eyes
        ]
    );
    assert_eq!(recorded.frames().len(), 66);
    assert_eq!(got.len(), 66);
    for (a, b) in got.iter().zip(recorded.frames()) {
        assert_eq!(a.values(), b.values());
    }
    assert!(recorded.frames().iter().any(|f| f
        .group(GroupKind::Eyes)
        .unwrap()
        .iter()
        .any(|v| *v != 0.0)));
    let st: serde_json::Value =
        serde_json::from_str(&std::fs::read_to_string(&stats).unwrap()).unwrap();
    assert_eq!(st["frames"], 66);
    assert_eq!(st["rig"]["flame_residual_mm"].as_array().unwrap().len(), 66);
    assert!(st["rig"]["stages"].as_array().unwrap().len() >= 3);
}

#[test]
fn stream_maps_flame_to_arkit_over_vmc_with_vrm0_names() {
    let (bundle, wav) = model_dir("rig-stream-vmc");
    let dir = bundle.parent().unwrap();
    let (flame, _) = flame_file(dir);
    // FLAME jaw pitch and two expression coefficients to ARKit; the neck passes (JSON only).
    let map = dir.join("flame-arkit.json");
    std::fs::write(
        &map,
        r#"{"format": "facecast-map", "version": 1,
            "rows": ["arkit.jawOpen", "arkit.mouthFunnel", "arkit.mouthPucker"],
            "columns": ["jaw.x", "expression.0", "expression.1"],
            "matrix": [[3.0, 0.0, 0.0], [0.0, 50.0, 0.0], [0.0, 0.0, 50.0]],
            "offset": [0.2, 0.3, 0.3],
            "pass": ["neck"]}"#,
    )
    .unwrap();
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    let port = rx.local_addr().unwrap().port();
    let mut cfg = OscConfig::vmc();
    if let ProfileOptions::Vmc(v) = &mut cfg.profile {
        v.names = ShapeNames {
            case: facecast_protocol::osc::NameCase::Camel,
            overrides: NameTable::Vrm0.overrides(),
        };
    }
    let receiver = receive(rx, cfg);
    let rec = dir.join("r.json");
    facecast(&[
        "stream",
        s(&wav),
        "--fast",
        "--quiet",
        "--to",
        &format!("vmc@127.0.0.1:{port}"),
        "--model",
        s(&bundle),
        "--flame",
        s(&flame),
        "--expression",
        "5",
        "--map",
        s(&map),
        "--blinks",
        "--rig-seed",
        "2",
        "--names",
        "vrm0",
        "--record",
        s(&rec),
    ]);
    let got = receiver.join().unwrap();
    let recorded = Recording::load(&rec).unwrap();
    let kinds: Vec<_> = recorded
        .layout()
        .groups()
        .iter()
        .map(|g| g.kind())
        .collect();
    assert_eq!(kinds, [GroupKind::Neck, GroupKind::Arkit]);
    assert_eq!(got.len(), 66);
    let jo = arkit_index("jawOpen").unwrap();
    let mut varied = false;
    for (a, b) in got.iter().zip(recorded.frames()) {
        let (x, y) = (
            a.group(GroupKind::Arkit).unwrap(),
            b.group(GroupKind::Arkit).unwrap(),
        );
        // Sent as "A", decoded back into the jawOpen slot.
        assert_eq!(x, y);
        varied |= y[jo] != recorded.frames()[0].group(GroupKind::Arkit).unwrap()[jo];
        assert!(y.iter().all(|v| (0.0..=1.0).contains(v)));
    }
    assert!(varied, "jawOpen should follow the fitted jaw");
}
