//! Property tests: recording → JSON → recording and recording → CSV → recording are
//! bit-exact for any finite f32 values (subnormals, −0.0, extremes) and any header.

use std::sync::Arc;

use facecast_protocol::{Frame, Group, Layout, ModelIdentity, Recording, RecordingHeader};
use proptest::prelude::*;

fn finite_f32() -> impl Strategy<Value = f32> {
    prop_oneof![
        any::<f32>().prop_filter("finite", |v| v.is_finite()),
        Just(-0.0f32),
        Just(f32::MIN_POSITIVE),
        Just(1.0e-45f32),
        Just(f32::MAX),
        Just(f32::MIN),
        -1f32..1f32,
    ]
}

fn layout_strategy() -> impl Strategy<Value = Layout> {
    (
        proptest::option::of(1usize..40),
        any::<[bool; 5]>(),
        proptest::option::of(1usize..10),
    )
        .prop_map(|(expr, flags, verts)| {
            let mut g = Vec::new();
            for (on, grp) in flags.iter().zip([
                Group::Arkit,
                Group::Jaw,
                Group::Neck,
                Group::Global,
                Group::Eyes,
            ]) {
                if *on {
                    g.push(grp);
                }
            }
            if let Some(n) = expr {
                g.push(Group::Expression { count: n });
            }
            if let Some(n) = verts {
                g.push(Group::Vertices { count: n });
            }
            if g.is_empty() {
                g.push(Group::Jaw);
            }
            Layout::new(g).unwrap()
        })
}

fn recording_strategy() -> impl Strategy<Value = Recording> {
    (
        layout_strategy(),
        prop_oneof![Just(30.0f64), 1.0f64..240.0],
        proptest::option::of(8000u32..192_000),
        proptest::option::of(any::<u64>()),
        proptest::option::of("[a-zA-Z0-9 _-]{1,12}"),
        proptest::collection::vec(finite_f32(), 1..400),
        proptest::collection::vec((1u64..5, -1e6f64..1e6), 0..12),
    )
        .prop_map(|(layout, fps, sr, seed, model, pool, steps)| {
            let mut h = RecordingHeader::new(layout, fps);
            h.sample_rate = sr;
            h.seed = seed;
            h.model = model.map(|name| ModelIdentity {
                name,
                version: Some("v1".into()),
                sha256: None,
            });
            if seed.is_some() {
                h.metadata
                    .insert("clip".into(), serde_json::json!({"id": 3, "tags": ["a"]}));
            }
            let mut r = Recording::new(h).unwrap();
            let l: Arc<Layout> = r.layout().clone();
            let mut index = 0;
            for (k, (step, time)) in steps.into_iter().enumerate() {
                index += step;
                let values = (0..l.len())
                    .map(|i| pool[(i * 7 + k) % pool.len()])
                    .collect();
                r.push(Frame::new(l.clone(), index, time, values).unwrap())
                    .unwrap();
            }
            r
        })
}

fn bit_equal(a: &Recording, b: &Recording) -> bool {
    a == b
        && a.frames().iter().zip(b.frames()).all(|(x, y)| {
            x.time().to_bits() == y.time().to_bits()
                && x.values()
                    .iter()
                    .zip(y.values())
                    .all(|(p, q)| p.to_bits() == q.to_bits())
        })
}

proptest! {
    #![proptest_config(ProptestConfig { cases: 200, ..ProptestConfig::default() })]

    #[test]
    fn json_round_trip_is_bit_exact(r in recording_strategy()) {
        let s = r.to_json_string().unwrap();
        let back = Recording::from_json_str(&s).unwrap();
        prop_assert!(bit_equal(&r, &back));
    }

    #[test]
    fn csv_round_trip_is_bit_exact(r in recording_strategy()) {
        let s = r.to_csv_string().unwrap();
        let back = Recording::from_csv_str(&s).unwrap();
        prop_assert!(bit_equal(&r, &back));
    }
}

#[test]
fn save_and_load_by_extension() {
    let dir = std::env::temp_dir().join(format!("facecast-protocol-rec-{}", std::process::id()));
    std::fs::create_dir_all(&dir).unwrap();
    let mut r = Recording::new(RecordingHeader::new(Layout::arkit(), 30.0)).unwrap();
    let l = r.layout().clone();
    r.push(Frame::zeros(l, 0, 0.0).unwrap()).unwrap();
    for name in ["a.json", "a.csv"] {
        let p = dir.join(name);
        r.save(&p).unwrap();
        assert_eq!(Recording::load(&p).unwrap(), r);
    }
    std::fs::write(dir.join("bad.csv"), "frame,time,jaw.x\n").unwrap();
    let e = Recording::load(&dir.join("bad.csv"))
        .unwrap_err()
        .to_string();
    assert!(e.contains("bad.csv") && e.contains("line 1"), "{e}");
    std::fs::remove_dir_all(&dir).unwrap();
}
