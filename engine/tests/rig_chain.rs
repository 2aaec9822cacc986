//! The adapter chain's eye and smoothing layers on the layouts the models produce: blinks and
//! gaze into ARKit and FLAME groups (deterministic per seed), One Euro on chosen groups only.

use std::sync::Arc;

use facecast_engine::rig::blinks::{BlinkConfig, GazeConfig};
use facecast_engine::rig::retarget::builtin_map;
use facecast_engine::rig::smoothing::{one_euro_signal, OneEuro, SmoothingConfig};
use facecast_engine::rig::{AdapterChain, RigConfig};
use facecast_protocol::{arkit_index, Frame, Group, GroupKind, Layout};

/// The default model's layout: jaw + ARKit-52 + neck; a speech-like jawOpen.
fn default_model_frames(n: usize) -> (Arc<Layout>, Vec<Frame>) {
    let layout = Arc::new(Layout::new(vec![Group::Jaw, Group::Arkit, Group::Neck]).unwrap());
    let jo = 3 + arkit_index("jawOpen").unwrap();
    let frames = (0..n)
        .map(|k| {
            let t = k as f64 / 30.0;
            let mut v = vec![0.0f32; layout.len()];
            // 2 s phrases with 1 s pauses.
            let speaking = t % 3.0 < 2.0;
            v[jo] = if speaking {
                (0.3 + 0.25 * (t * 9.0).sin()) as f32
            } else {
                0.0
            };
            v[0] = v[jo] * 0.3;
            v[55] = 0.05 * (t * 0.5).sin() as f32;
            Frame::new(layout.clone(), k as u64, t, v).unwrap()
        })
        .collect();
    (layout, frames)
}

fn run(cfg: RigConfig, layout: &Arc<Layout>, frames: &[Frame]) -> (AdapterChain, Vec<Frame>) {
    let mut c = AdapterChain::new(layout.clone(), cfg).unwrap();
    let out = frames.iter().map(|f| c.apply(f.clone()).unwrap()).collect();
    (c, out)
}

#[test]
fn blinks_and_gaze_drive_arkit_eye_channels_deterministically() {
    let (layout, frames) = default_model_frames(30 * 120);
    let cfg = |seed| RigConfig {
        blinks: Some(BlinkConfig {
            seed,
            ..BlinkConfig::default()
        }),
        gaze: Some(GazeConfig {
            seed,
            ..GazeConfig::default()
        }),
        ..RigConfig::default()
    };
    let (c, out) = run(cfg(9), &layout, &frames);
    // The layout has a FLAME jaw, so a FLAME eyes group is added for the gaze too.
    assert!(c.output_layout().contains(GroupKind::Eyes));
    let st = c.stats();
    let per_min = st.blinks as f64 / 2.0;
    eprintln!(
        "2 min of speech: {} blinks ({} at phrase ends), {} fixations, {} micro-saccades",
        st.blinks, st.phrase_end_blinks, st.gaze_fixations, st.microsaccades
    );
    assert!((15.0..=35.0).contains(&per_min), "{per_min}/min");
    assert!(st.phrase_end_blinks > 5);
    let bl = arkit_index("eyeBlinkLeft").unwrap();
    let br = arkit_index("eyeBlinkRight").unwrap();
    let closed = out
        .iter()
        .filter(|f| f.group(GroupKind::Arkit).unwrap()[bl] > 0.9)
        .count();
    assert!(closed > 20);
    for f in &out {
        let a = f.group(GroupKind::Arkit).unwrap();
        assert_eq!(a[bl], a[br]);
        assert!(a.iter().all(|v| (0.0..=1.0).contains(v)));
        let e = f.group(GroupKind::Eyes).unwrap();
        assert_eq!(&e[..3], &e[3..]);
    }
    // The model's own channels are untouched.
    let jo = arkit_index("jawOpen").unwrap();
    for (a, b) in out.iter().zip(&frames) {
        assert_eq!(
            a.group(GroupKind::Arkit).unwrap()[jo],
            b.group(GroupKind::Arkit).unwrap()[jo]
        );
        assert_eq!(a.group(GroupKind::Neck), b.group(GroupKind::Neck));
    }
    let (_, again) = run(cfg(9), &layout, &frames);
    assert_eq!(out, again);
    let (_, other) = run(cfg(10), &layout, &frames);
    assert_ne!(out, other);
}

#[test]
fn blinks_need_arkit_and_gaze_adds_flame_eyes() {
    let flame = Arc::new(Layout::flame(50).unwrap());
    let e = AdapterChain::new(
        flame.clone(),
        RigConfig {
            blinks: Some(BlinkConfig::default()),
            ..RigConfig::default()
        },
    )
    .err()
    .unwrap()
    .to_string();
    assert!(e.contains("ARKit"), "{e}");
    let no_eyes = Arc::new(Layout::new(vec![Group::Expression { count: 50 }, Group::Jaw]).unwrap());
    let c = AdapterChain::new(
        no_eyes,
        RigConfig {
            gaze: Some(GazeConfig::default()),
            ..RigConfig::default()
        },
    )
    .unwrap();
    assert_eq!(c.output_layout().groups().last(), Some(&Group::Eyes));
    // A FLAME stream mapped to VRM0 through the built-in map gets blinks on Blink_L/R slots.
    let arkit = Arc::new(Layout::new(vec![Group::Neck, Group::Arkit]).unwrap());
    let c = AdapterChain::new(
        arkit,
        RigConfig {
            map: builtin_map("arkit-vrm0"),
            blinks: Some(BlinkConfig::default()),
            ..RigConfig::default()
        },
    )
    .unwrap();
    assert!(c.output_layout().contains(GroupKind::Arkit));
}

#[test]
fn smoothing_applies_per_group() {
    let (layout, frames) = default_model_frames(300);
    // Jitter on every channel.
    let noisy: Vec<Frame> = frames
        .iter()
        .map(|f| {
            let mut g = f.clone();
            let k = f.index() as f32;
            for (i, v) in g.values_mut().iter_mut().enumerate() {
                *v += 0.02 * ((k * 1.7 + i as f32).sin());
                if (3..55).contains(&i) {
                    *v = v.clamp(0.0, 1.0);
                }
            }
            g
        })
        .collect();
    let mut sm = SmoothingConfig::default();
    sm.add_smooth("arkit=one-euro:1.0,0.0").unwrap();
    let (_, out) = run(
        RigConfig {
            smoothing: sm,
            ..RigConfig::default()
        },
        &layout,
        &noisy,
    );
    let rough = |fs: &[Frame], r: std::ops::Range<usize>| -> f32 {
        fs.windows(2)
            .map(|w| {
                r.clone()
                    .map(|i| (w[1].values()[i] - w[0].values()[i]).abs())
                    .sum::<f32>()
            })
            .sum()
    };
    // ARKit is smoother, jaw and neck pass unchanged.
    assert!(rough(&out, 3..55) < 0.5 * rough(&noisy, 3..55));
    for (a, b) in out.iter().zip(&noisy) {
        assert_eq!(&a.values()[..3], &b.values()[..3]);
        assert_eq!(&a.values()[55..], &b.values()[55..]);
    }
    // The library's One Euro matches the filter's definition on a step: first sample passes,
    // then the output approaches the step with α = 1 / (1 + τ/dt) at β = 0.
    let f = OneEuro {
        min_cutoff: 1.0,
        beta: 0.0,
        d_cutoff: 1.0,
    };
    let y = one_euro_signal(f, &[0.0, 1.0, 1.0], 1.0 / 30.0);
    let tau = 1.0 / (2.0 * std::f64::consts::PI);
    let alpha = 1.0 / (1.0 + tau * 30.0);
    assert_eq!(y[0], 0.0);
    assert!((y[1] as f64 - alpha).abs() < 1e-6);
    assert!((y[2] as f64 - (alpha + alpha * (1.0 - alpha))).abs() < 1e-6);
}
