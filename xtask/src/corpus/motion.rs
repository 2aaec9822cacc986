//! Per-frame motion of a clip as a `facecast-protocol` recording: the default model's layout is
//! ARKit-52 + FLAME jaw for the face and FLAME neck for the head (canonical order: neck, jaw,
//! arkit). FLAME jaw rotation is tied to jawOpen: x = JAW_RAD_PER_OPEN · jawOpen, y = z = 0.

use std::sync::Arc;

use anyhow::{anyhow, Result};
use facecast_protocol::{arkit_index, Frame, Group, GroupKind, Layout, Recording, RecordingHeader};

use super::articulation::Mouth;
use facecast_protocol::clock::{FPS, SAMPLE_RATE};

/// FLAME jaw pitch (radians) at jawOpen = 1. About 17°: a wide-open speaking jaw.
pub const JAW_RAD_PER_OPEN: f64 = 0.3;

/// The corpus layout: FLAME neck[3], FLAME jaw[3], ARKit[52].
pub fn layout() -> Result<Layout> {
    Layout::canonical(vec![Group::Arkit, Group::Jaw, Group::Neck]).map_err(|e| anyhow!("{e}"))
}

fn idx(name: &str) -> Result<usize> {
    arkit_index(name).ok_or_else(|| anyhow!("`{name}` is not an ARKit blendshape"))
}

/// Indices of the ARKit channels the corpus drives, resolved once.
struct Channels {
    jaw_open: usize,
    mouth_close: usize,
    funnel: usize,
    pucker: usize,
    smile: [usize; 2],
    frown: [usize; 2],
    stretch: [usize; 2],
    roll_lower: usize,
    roll_upper: usize,
    shrug_upper: usize,
    press: [usize; 2],
    lower_down: [usize; 2],
    upper_up: [usize; 2],
    cheek_squint: [usize; 2],
    tongue_out: usize,
    brow_inner: usize,
    brow_outer: [usize; 2],
}

impl Channels {
    fn new() -> Result<Channels> {
        let lr = |base: &str| -> Result<[usize; 2]> {
            Ok([idx(&format!("{base}Left"))?, idx(&format!("{base}Right"))?])
        };
        Ok(Channels {
            jaw_open: idx("jawOpen")?,
            mouth_close: idx("mouthClose")?,
            funnel: idx("mouthFunnel")?,
            pucker: idx("mouthPucker")?,
            smile: lr("mouthSmile")?,
            frown: lr("mouthFrown")?,
            stretch: lr("mouthStretch")?,
            roll_lower: idx("mouthRollLower")?,
            roll_upper: idx("mouthRollUpper")?,
            shrug_upper: idx("mouthShrugUpper")?,
            press: lr("mouthPress")?,
            lower_down: lr("mouthLowerDown")?,
            upper_up: lr("mouthUpperUp")?,
            cheek_squint: lr("cheekSquint")?,
            tongue_out: idx("tongueOut")?,
            brow_inner: idx("browInnerUp")?,
            brow_outer: lr("browOuterUp")?,
        })
    }
}

/// ARKit-52 weights of one frame.
fn arkit(ch: &Channels, m: &Mouth, brow: f64) -> [f32; 52] {
    let mut a = [0.0f32; 52];
    let mut set = |i: usize, v: f64| a[i] = v.clamp(0.0, 1.0) as f32;
    set(ch.jaw_open, m.jaw_open);
    set(ch.mouth_close, m.mouth_close);
    set(ch.funnel, m.funnel);
    set(ch.pucker, m.pucker);
    set(ch.roll_lower, m.roll_lower);
    set(ch.roll_upper, m.roll_upper);
    set(ch.shrug_upper, m.shrug_upper);
    set(ch.tongue_out, m.tongue_out);
    set(ch.brow_inner, brow);
    for s in 0..2 {
        set(ch.smile[s], m.smile[s]);
        set(ch.frown[s], m.frown[s]);
        set(ch.stretch[s], m.stretch[s]);
        set(ch.press[s], m.press[s]);
        set(ch.lower_down[s], m.lower_down[s]);
        set(ch.upper_up[s], m.upper_up[s]);
        set(ch.cheek_squint[s], m.cheek_squint[s]);
        set(ch.brow_outer[s], 0.7 * brow);
    }
    a
}

/// Builds the recording: frame k at k/30 s.
pub fn recording(
    mouth: &[Mouth],
    neck: &[[f64; 3]],
    brow: &[f64],
    metadata: serde_json::Map<String, serde_json::Value>,
) -> Result<Recording> {
    if mouth.len() != neck.len() || mouth.len() != brow.len() {
        return Err(anyhow!(
            "motion streams disagree: {} mouth, {} neck, {} brow frames",
            mouth.len(),
            neck.len(),
            brow.len()
        ));
    }
    let layout = Arc::new(layout()?);
    let mut header = RecordingHeader::new((*layout).clone(), f64::from(FPS));
    header.sample_rate = Some(SAMPLE_RATE);
    header.metadata = metadata;
    let mut rec = Recording::new(header).map_err(|e| anyhow!("{e}"))?;
    let ch = Channels::new()?;
    let layout = rec.layout().clone();
    for (k, ((m, n), &b)) in mouth.iter().zip(neck).zip(brow).enumerate() {
        let mut f = Frame::zeros(layout.clone(), k as u64, k as f64 / f64::from(FPS))
            .map_err(|e| anyhow!("{e}"))?;
        f.set_group(GroupKind::Arkit, &arkit(&ch, m, b))
            .map_err(|e| anyhow!("{e}"))?;
        let jaw = [(JAW_RAD_PER_OPEN * m.jaw_open) as f32, 0.0, 0.0];
        f.set_group(GroupKind::Jaw, &jaw)
            .map_err(|e| anyhow!("{e}"))?;
        let neck = [n[0] as f32, n[1] as f32, n[2] as f32];
        f.set_group(GroupKind::Neck, &neck)
            .map_err(|e| anyhow!("{e}"))?;
        rec.push(f).map_err(|e| anyhow!("{e}"))?;
    }
    Ok(rec)
}

/// Reads back a frame's mouth channels the lip-closure check needs.
pub fn mouth_of(frame: &Frame) -> Result<Mouth> {
    let a = frame
        .group(GroupKind::Arkit)
        .ok_or_else(|| anyhow!("frame {} has no arkit group", frame.index()))?;
    let ch = Channels::new()?;
    let g = |i: usize| f64::from(a[i]);
    let lr = |i: [usize; 2]| [g(i[0]), g(i[1])];
    Ok(Mouth {
        jaw_open: g(ch.jaw_open),
        mouth_close: g(ch.mouth_close),
        funnel: g(ch.funnel),
        pucker: g(ch.pucker),
        smile: lr(ch.smile),
        frown: lr(ch.frown),
        stretch: lr(ch.stretch),
        roll_lower: g(ch.roll_lower),
        roll_upper: g(ch.roll_upper),
        shrug_upper: g(ch.shrug_upper),
        press: lr(ch.press),
        lower_down: lr(ch.lower_down),
        upper_up: lr(ch.upper_up),
        cheek_squint: lr(ch.cheek_squint),
        tongue_out: g(ch.tongue_out),
    })
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn recording_round_trips_and_ties_jaw_to_jaw_open() {
        let mouth: Vec<Mouth> = (0..5)
            .map(|k| Mouth {
                jaw_open: 0.1 * k as f64,
                smile: [0.2, 0.1],
                ..Mouth::default()
            })
            .collect();
        let neck = vec![[0.05, -0.02, 0.01]; 5];
        let brow = vec![0.3; 5];
        let mut meta = serde_json::Map::new();
        meta.insert("clip".into(), "c0".into());
        let rec = recording(&mouth, &neck, &brow, meta).unwrap();
        let text = rec.to_json_string().unwrap();
        let back = Recording::from_json_str(&text).unwrap();
        assert_eq!(back.frames().len(), 5);
        assert_eq!(back.header().sample_rate, Some(16000));
        let names = back.layout().channel_names();
        assert_eq!(names.len(), 3 + 3 + 52);
        for (k, f) in back.frames().iter().enumerate() {
            assert!((f.time() - k as f64 / 30.0).abs() < 1e-12);
            let m = mouth_of(f).unwrap();
            let jaw = f.group(GroupKind::Jaw).unwrap();
            assert!((f64::from(jaw[0]) - JAW_RAD_PER_OPEN * m.jaw_open).abs() < 1e-6);
            assert_eq!(&jaw[1..], &[0.0, 0.0]);
            assert!((m.smile[0] - 0.2).abs() < 1e-6);
            assert_eq!(f.group(GroupKind::Neck).unwrap(), &[0.05f32, -0.02, 0.01]);
        }
        assert!(recording(&mouth, &neck[..4], &brow, serde_json::Map::new()).is_err());
    }
}
