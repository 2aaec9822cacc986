//! Plots one corpus clip to PNG: waveform with phoneme labels (p/b/m shaded), mouth channels and
//! lip gap, FLAME jaw, and head (neck) rotation. Reads the files only through the dataset format
//! (DATASET.md), so it also shows what a training loader sees.
//!
//! `cargo run --release -p xtask --example plot_clip -- CORPUS_DIR CLIP_ID OUT.png`

use std::path::PathBuf;

use anyhow::{anyhow, bail, Context, Result};
use facecast_protocol::{GroupKind, Recording, ARKIT_NAMES};
use plotters::prelude::*;

/// A curve: a value from a frame's ARKit, jaw and neck groups.
type Curve = Box<dyn Fn(&[f32], &[f32], &[f32]) -> f64>;
type CurveRef<'a> = &'a dyn Fn(&[f32], &[f32], &[f32]) -> f64;

fn idx(name: &str) -> usize {
    ARKIT_NAMES.iter().position(|x| *x == name).unwrap_or(0)
}

const FONT: &str = "/usr/share/fonts/truetype/dejavu/DejaVuSans.ttf";

fn main() -> Result<()> {
    let args: Vec<String> = std::env::args().collect();
    if args.len() != 4 {
        bail!("usage: plot_clip CORPUS_DIR CLIP_ID OUT.png");
    }
    let dir = PathBuf::from(&args[1]);
    let id = &args[2];
    let out = PathBuf::from(&args[3]);
    let font = std::fs::read(FONT)
        .with_context(|| format!("reading {FONT} (Debian package fonts-dejavu-core)"))?;
    plotters::style::register_font(
        "sans-serif",
        FontStyle::Normal,
        Box::leak(font.into_boxed_slice()),
    )
    .map_err(|_| anyhow!("{FONT} is not a usable font"))?;

    let wav = dir.join("clips").join(format!("{id}.wav"));
    let mut reader =
        hound::WavReader::open(&wav).with_context(|| format!("opening {}", wav.display()))?;
    let sr = f64::from(reader.spec().sample_rate);
    let samples: Vec<f64> = reader
        .samples::<i16>()
        .map(|s| s.map(|v| f64::from(v) / 32768.0))
        .collect::<std::result::Result<_, _>>()?;
    let duration = samples.len() as f64 / sr;
    let phon_path = dir.join("clips").join(format!("{id}.phonemes.json"));
    let phon: serde_json::Value = serde_json::from_str(&std::fs::read_to_string(&phon_path)?)?;
    let segs: Vec<(String, f64, f64)> = phon["phonemes"]
        .as_array()
        .ok_or_else(|| anyhow!("{} has no phonemes", phon_path.display()))?
        .iter()
        .filter_map(|s| {
            Some((
                s["phoneme"].as_str()?.to_string(),
                s["start"].as_f64()?,
                s["end"].as_f64()?,
            ))
        })
        .collect();
    let rec = Recording::load(&dir.join("clips").join(format!("{id}.motion.json")))
        .map_err(|e| anyhow!("{e}"))?;
    let series = |f: CurveRef| -> Vec<(f64, f64)> {
        rec.frames()
            .iter()
            .filter_map(|fr| {
                let a = fr.group(GroupKind::Arkit)?;
                let j = fr.group(GroupKind::Jaw)?;
                let n = fr.group(GroupKind::Neck)?;
                Some((fr.time(), f(a, j, n)))
            })
            .collect()
    };

    let root = BitMapBackend::new(&out, (1600, 1100)).into_drawing_area();
    root.fill(&WHITE)?;
    let title = format!(
        "{id}: \"{}\" ({}, style {})",
        phon["text"].as_str().unwrap_or(""),
        phon["voice"].as_str().unwrap_or(""),
        rec.header()
            .metadata
            .get("style_name")
            .and_then(|v| v.as_str())
            .unwrap_or("?")
    );
    let (top, rest) = root
        .titled(&title, ("sans-serif", 22))?
        .split_vertically(230);
    let panels = rest.split_evenly((3, 1));
    let shade = |chart: &mut ChartContext<
        BitMapBackend,
        Cartesian2d<plotters::coord::types::RangedCoordf64, plotters::coord::types::RangedCoordf64>,
    >,
                 lo: f64,
                 hi: f64|
     -> Result<()> {
        for (p, a, b) in &segs {
            if ["P", "B", "M"].contains(&p.as_str()) {
                chart.draw_series(std::iter::once(Rectangle::new(
                    [(*a, lo), (*b, hi)],
                    RGBColor(255, 220, 220).filled(),
                )))?;
            }
        }
        Ok(())
    };

    // Waveform envelope and phoneme labels.
    let mut c = ChartBuilder::on(&top)
        .margin(10)
        .x_label_area_size(25)
        .y_label_area_size(50)
        .build_cartesian_2d(0.0..duration, -1.0..1.0)?;
    c.configure_mesh().disable_mesh().x_desc("s").draw()?;
    shade(&mut c, -1.0, 1.0)?;
    let hop = (sr / 500.0) as usize;
    c.draw_series(LineSeries::new(
        samples.chunks(hop).enumerate().map(|(i, ch)| {
            let peak = ch.iter().fold(0.0f64, |m, v| m.max(v.abs()));
            (i as f64 * hop as f64 / sr, peak * 3.0f64.min(1.0 / 0.35))
        }),
        &RGBColor(80, 80, 80),
    ))?;
    for (i, (p, a, b)) in segs.iter().enumerate() {
        if p == "SIL" {
            continue;
        }
        let y = if i % 2 == 0 { -0.55 } else { -0.85 };
        c.draw_series(std::iter::once(Text::new(
            p.clone(),
            (0.5 * (a + b) - 0.01, y),
            ("sans-serif", 13),
        )))?;
        c.draw_series(LineSeries::new(
            vec![(*a, -1.0), (*a, -0.4)],
            &RGBColor(200, 200, 200),
        ))?;
    }

    let colors = [
        RED,
        BLUE,
        GREEN,
        MAGENTA,
        CYAN,
        RGBColor(255, 140, 0),
        BLACK,
        RGBColor(120, 60, 0),
    ];
    let mouth: Vec<(&str, Curve)> = vec![
        (
            "jawOpen",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("jawOpen")])),
        ),
        (
            "mouthClose",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("mouthClose")])),
        ),
        (
            "mouthPucker",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("mouthPucker")])),
        ),
        (
            "mouthFunnel",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("mouthFunnel")])),
        ),
        (
            "mouthStretchLeft",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("mouthStretchLeft")])),
        ),
        (
            "mouthSmileLeft",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("mouthSmileLeft")])),
        ),
        (
            "lip gap",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| {
                let g = |n: &str| f64::from(a[idx(n)]);
                (g("jawOpen") - g("mouthClose")).max(0.0)
                    + 0.25 * (g("mouthLowerDownLeft") + g("mouthLowerDownRight"))
                    + 0.25 * (g("mouthUpperUpLeft") + g("mouthUpperUpRight"))
            }),
        ),
        (
            "mouthPressLeft",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| f64::from(a[idx("mouthPressLeft")])),
        ),
    ];
    let rotations: Vec<(&str, Curve)> = vec![
        (
            "jaw x (rad)",
            Box::new(|_: &[f32], j: &[f32], _: &[f32]| f64::from(j[0])),
        ),
        (
            "browInnerUp / 4",
            Box::new(|a: &[f32], _: &[f32], _: &[f32]| 0.25 * f64::from(a[idx("browInnerUp")])),
        ),
    ];
    let head: Vec<(&str, Curve)> = vec![
        (
            "neck x (pitch)",
            Box::new(|_: &[f32], _: &[f32], n: &[f32]| f64::from(n[0])),
        ),
        (
            "neck y (yaw)",
            Box::new(|_: &[f32], _: &[f32], n: &[f32]| f64::from(n[1])),
        ),
        (
            "neck z (roll)",
            Box::new(|_: &[f32], _: &[f32], n: &[f32]| f64::from(n[2])),
        ),
    ];
    for (area, (curves, lo, hi, label)) in panels.iter().zip([
        (&mouth, 0.0, 1.0, "ARKit weight"),
        (&rotations, 0.0, 0.3, "rad"),
        (&head, -0.35, 0.35, "rad"),
    ]) {
        let mut c = ChartBuilder::on(area)
            .margin(10)
            .x_label_area_size(25)
            .y_label_area_size(50)
            .build_cartesian_2d(0.0..duration, lo..hi)?;
        c.configure_mesh().y_desc(label).draw()?;
        shade(&mut c, lo, hi)?;
        for (i, (name, f)) in curves.iter().enumerate() {
            let color = colors[i % colors.len()];
            c.draw_series(LineSeries::new(series(f.as_ref()), color.stroke_width(2)))?
                .label(*name)
                .legend(move |(x, y)| {
                    PathElement::new(vec![(x, y), (x + 20, y)], color.stroke_width(2))
                });
        }
        c.configure_series_labels()
            .background_style(WHITE.mix(0.8))
            .border_style(BLACK)
            .label_font(("sans-serif", 14))
            .position(SeriesLabelPosition::UpperRight)
            .draw()?;
    }
    root.present()?;
    println!("wrote {}", out.display());
    Ok(())
}
