//! `facecast plot`: an animation's channels over time as a PNG, chunk boundaries marked, and the
//! seam figure printed.

use std::path::PathBuf;

use anyhow::{bail, Context, Result};
use clap::Args;
use facecast_engine::metrics::seam_ratio;
use facecast_protocol::{GroupKind, Recording};
use image::codecs::png::PngEncoder;
use image::{ColorType, ImageEncoder};
use plotters::prelude::*;

use crate::output;

#[derive(Args, Debug)]
pub struct PlotArgs {
    /// Animation (facecast recording JSON or CSV).
    pub animation: PathBuf,
    /// Output PNG.
    #[arg(long, short)]
    pub out: PathBuf,
    /// Channels to draw, by CSV name (`arkit.jawOpen`, `jaw.x`, `neck.y`, `vertices.12.z`);
    /// default: the mouth, jaw and head channels that exist.
    #[arg(long, value_delimiter = ',')]
    pub channels: Vec<String>,
    /// Image width and height in pixels.
    #[arg(long, default_value = "1600x900")]
    pub size: String,
}

const FONT: &[u8] = include_bytes!("../assets/fonts/DejaVuSansMono.ttf");
const DEFAULT: [&str; 9] = [
    "arkit.jawOpen",
    "arkit.mouthClose",
    "arkit.mouthFunnel",
    "arkit.mouthPucker",
    "arkit.mouthSmileLeft",
    "jaw.x",
    "neck.x",
    "neck.y",
    "neck.z",
];

pub fn run(a: PlotArgs) -> Result<()> {
    // The PNG's temporary file is created before any work (an unwritable -o fails at once).
    let out = output::create_all(&[("-o", &a.out)], &[("the animation", &a.animation)])?
        .pop()
        .context("the output file")?;
    let rec = Recording::load(&a.animation)
        .with_context(|| format!("reading {}", a.animation.display()))?;
    let names = rec.layout().channel_names();
    let ch = names.len();
    let frames = rec.frames().len();
    if frames < 2 {
        bail!(
            "{} has {frames} frame(s); nothing to plot",
            a.animation.display()
        );
    }
    let wanted: Vec<String> = if a.channels.is_empty() {
        let mut d: Vec<String> = DEFAULT
            .iter()
            .map(|s| s.to_string())
            .filter(|n| names.contains(n))
            .collect();
        if d.is_empty() && rec.layout().contains(GroupKind::Vertices) {
            d = (0..3).map(|i| names[i].clone()).collect();
        }
        d
    } else {
        a.channels.clone()
    };
    let mut idx = Vec::new();
    for w in &wanted {
        let i = names.iter().position(|n| n == w).with_context(|| {
            format!(
                "channel `{w}` is not in the animation (it has e.g. {})",
                names[..ch.min(5)].join(", ")
            )
        })?;
        idx.push(i);
    }
    if idx.is_empty() {
        bail!("no channels to draw: name some with --channels");
    }
    let (w, h) = a
        .size
        .split_once('x')
        .and_then(|(w, h)| Some((w.parse::<u32>().ok()?, h.parse::<u32>().ok()?)))
        .filter(|&(w, h)| (200..=8000).contains(&w) && (200..=8000).contains(&h))
        .with_context(|| format!("--size {}: expected WxH, 200–8000 each", a.size))?;
    let chunk_starts: Vec<usize> = rec
        .header()
        .metadata
        .get("chunk_starts")
        .and_then(|v| v.as_array())
        .map(|v| {
            v.iter()
                .filter_map(|x| x.as_u64())
                .map(|x| x as usize)
                .collect()
        })
        .unwrap_or_default();
    let values: Vec<f32> = rec
        .frames()
        .iter()
        .flat_map(|f| f.values().iter().copied())
        .collect();
    let times: Vec<f64> = rec.frames().iter().map(|f| f.time()).collect();

    plotters::style::register_font("sans-serif", FontStyle::Normal, FONT)
        .map_err(|_| anyhow::anyhow!("the embedded font does not load"))?;
    // Drawn in memory, then encoded into the output file (renamed onto -o when complete).
    let mut pixels = vec![0u8; w as usize * h as usize * 3];
    {
        let root = BitMapBackend::with_buffer(&mut pixels, (w, h)).into_drawing_area();
        root.fill(&WHITE)?;
        let panels = root.split_evenly((idx.len(), 1));
        for (p, &c) in panels.iter().zip(&idx) {
            let ys: Vec<f32> = (0..frames).map(|f| values[f * ch + c]).collect();
            let (lo, hi) = ys
                .iter()
                .fold((f32::INFINITY, f32::NEG_INFINITY), |(l, h), &v| {
                    (l.min(v), h.max(v))
                });
            let pad = ((hi - lo) * 0.1).max(1e-3);
            let mut chart = ChartBuilder::on(p)
                .margin(4)
                .x_label_area_size(18)
                .y_label_area_size(60)
                .caption(&names[c], ("sans-serif", 14))
                .build_cartesian_2d(times[0]..times[frames - 1], (lo - pad)..(hi + pad))?;
            chart
                .configure_mesh()
                .light_line_style(WHITE)
                .label_style(("sans-serif", 11))
                .draw()?;
            for &s in chunk_starts.iter().filter(|&&s| s > 0 && s < frames) {
                let t = times[s];
                chart.draw_series(LineSeries::new(
                    [(t, lo - pad), (t, hi + pad)],
                    RGBColor(230, 150, 150).stroke_width(1),
                ))?;
            }
            chart.draw_series(LineSeries::new(
                times.iter().copied().zip(ys.iter().copied()),
                BLUE.stroke_width(2),
            ))?;
        }
        root.present()?;
    }
    output::write_with(out, |f| {
        PngEncoder::new(f).write_image(&pixels, w, h, ColorType::Rgb8)?;
        Ok(())
    })?;
    println!(
        "wrote {} ({} channels, {frames} frames, {} chunks)",
        a.out.display(),
        idx.len(),
        chunk_starts.len()
    );
    match seam_ratio(&values, ch, &chunk_starts) {
        Some(r) => {
            println!("seam ratio (mean |acceleration| at chunk boundaries / elsewhere): {r:.2}")
        }
        None => println!("seam ratio: n/a (no chunk boundaries recorded)"),
    }
    Ok(())
}
