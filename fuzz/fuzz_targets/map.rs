//! Arbitrary text as a retarget map file, JSON and CSV (`MapFile::read`), bound to the layouts
//! facecast produces (`LinearMap::new`, what `--map` does) and applied to a frame. Any panic is a
//! bug; a read error must name the file; a bound map's output fits its layout and keeps
//! ARKit in [0, 1]; a bound map without pass groups writes as CSV and reads back equal.
#![no_main]

use std::sync::Arc;

use facecast_engine::rig::retarget::{LinearMap, MapFile};
use facecast_fuzz::{assert_names, Scratch};
use facecast_protocol::{Frame, Group, GroupKind, Layout};
use libfuzzer_sys::fuzz_target;

fn layouts() -> Vec<Arc<Layout>> {
    vec![
        Arc::new(Layout::flame(50).unwrap()),
        Arc::new(Layout::arkit()),
        Arc::new(Layout::new(vec![Group::Arkit, Group::Jaw, Group::Neck, Group::Eyes]).unwrap()),
        Arc::new(Layout::new(vec![Group::Vertices { count: 4 }, Group::Neck]).unwrap()),
    ]
}

fuzz_target!(|data: &[u8]| {
    for ext in ["json", "csv"] {
        let file = Scratch::new("map", ext, data);
        let map = match MapFile::read(file.path()) {
            Ok(m) => m,
            Err(e) => {
                assert_names(&e, file.path());
                continue;
            }
        };
        for input in layouts() {
            let Ok(lm) = LinearMap::new(&map, input.clone()) else {
                continue;
            };
            let values: Vec<f32> = (0..input.len())
                .map(|i| (i % 7) as f32 * 0.25 - 0.5)
                .collect();
            let frame = Frame::new(input.clone(), 3, 0.1, values).unwrap();
            let out = lm.apply(&frame).expect("a bound map applies to its layout");
            assert_eq!(out.values().len(), lm.output_layout().len());
            if let Some(r) = lm.output_layout().range(GroupKind::Arkit) {
                assert!(out.values()[r].iter().all(|v| (0.0..=1.0).contains(v)));
            }
            if !map.pass.is_empty() {
                continue; // pass groups are JSON-only
            }
            let csv = map.to_csv();
            let back = MapFile::from_csv(&csv).expect("a bound map's CSV reads back");
            assert_eq!(back.rows, map.rows);
            assert_eq!(back.columns, map.columns);
            assert_eq!(back.matrix, map.matrix);
        }
    }
});
