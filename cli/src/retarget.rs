//! Rig-adapter options shared by `stream`, `live` and `render` ([`RigArgs`]), and
//! `facecast retarget fit` / `facecast retarget apply`.

use std::io::Write;
use std::path::{Path, PathBuf};
use std::sync::Arc;

use anyhow::{bail, Context, Result};
use clap::{Args, Subcommand};
use facecast_engine::rig::flame_fit::{FitBase, FitConfig};
use facecast_engine::rig::flame_model::FlameModel;
use facecast_engine::rig::retarget::map_from_spec;
use facecast_engine::rig::retarget_fit::{fit_map, Examples};
use facecast_engine::rig::smoothing::SmoothingConfig;
use facecast_engine::rig::{apply_to_recording, AdapterChain, FlameSpec, RigConfig};
use facecast_model::synth::Bundle;
use facecast_protocol::osc::NameTable;
use facecast_protocol::{Layout, Recording};

use crate::output;

/// Rig adapters between the models and the sinks (all off by default).
#[derive(Args, Debug, Clone, Default)]
pub struct RigArgs {
    /// Converted FLAME model (scripts/flame_convert.py): fit FLAME expression + jaw to the
    /// model's vertices and send those instead.
    #[arg(long, value_name = "FILE")]
    pub flame: Option<PathBuf>,
    /// FLAME expression coefficients to fit (with --flame).
    #[arg(long, default_value_t = 50)]
    pub expression: usize,
    /// Gauss-Newton iterations after the linear FLAME solve (0 = linear only; on the synthetic
    /// test one takes the worst residual, at a 0.35 rad jaw, from 0.6 mm to 0.001 mm).
    #[arg(long, default_value_t = 1)]
    pub flame_gn: usize,
    /// Subject's neutral mesh (`template` tensor, safetensors) the vertices move around.
    /// Default for render/stream/live: the model bundle's face template (without one the model
    /// outputs displacements); for `retarget apply`: FLAME's own template.
    #[arg(long, value_name = "FILE")]
    pub flame_template: Option<PathBuf>,
    /// Keep the vertices group next to the fitted FLAME groups.
    #[arg(long)]
    pub keep_vertices: bool,
    /// Linear retarget map (JSON or CSV, see `facecast retarget fit`) or `builtin:arkit-vrm0`,
    /// `builtin:arkit-flame-jaw`.
    #[arg(long, value_name = "FILE")]
    pub map: Option<String>,
    /// Procedural blinks on the ARKit eyeBlink channels.
    #[arg(long)]
    pub blinks: bool,
    /// Blinks per minute at rest (with --blinks), above 0 and at most 120.
    #[arg(long, value_parser = parse_blink_rate,
          default_value_t = facecast_engine::rig::blinks::BlinkConfig::default().rate_per_min)]
    pub blink_rate: f64,
    /// Procedural gaze (fixations, micro-saccades) on FLAME eyes and ARKit eyeLook channels.
    #[arg(long)]
    pub gaze: bool,
    /// Seed of blinks and gaze (default: the model seed).
    #[arg(long)]
    pub rig_seed: Option<u64>,
    /// Output smoothing `[GROUP=]one-euro[:MIN_CUTOFF,BETA]` or `[GROUP=]none`; repeatable.
    #[arg(long, value_name = "SPEC")]
    pub smooth: Vec<String>,
    /// Minimum hold between direction reversals `[GROUP=]MS` or `[GROUP=]none`; repeatable.
    #[arg(long, value_name = "SPEC")]
    pub min_hold: Vec<String>,
    /// Blendshape names sent to vmc (and per-shape arkit) receivers: arkit, perfect-sync, vrm0.
    #[arg(long)]
    pub names: Option<String>,
}

/// A `template` tensor of a safetensors file as 3N values.
fn read_template(path: &Path) -> Result<Vec<f32>> {
    let t = facecast_model::models::manifest::read_tensors(path)
        .with_context(|| format!("reading {}", path.display()))?;
    let t = t
        .get("template")
        .with_context(|| format!("{} has no `template` tensor", path.display()))?;
    Ok(t.flatten_all()?.to_vec1::<f32>()?)
}

/// `--blink-rate`, checked when the arguments are read (before any work).
fn parse_blink_rate(s: &str) -> std::result::Result<f64, String> {
    let v: f64 = s.trim().parse().map_err(|e| format!("`{s}`: {e}"))?;
    facecast_engine::rig::blinks::check_rate(v).map_err(|e| e.to_string())?;
    Ok(v)
}

impl RigArgs {
    /// The blendshape name table for OSC destinations, if one was chosen.
    pub fn name_table(&self) -> Result<Option<NameTable>> {
        self.names
            .as_deref()
            .map(str::parse)
            .transpose()
            .map_err(Into::into)
    }

    /// The adapter configuration. `bundle` is the model bundle (for its face template).
    pub fn config(&self, bundle: Option<&Path>, seed: u64) -> Result<RigConfig> {
        let mut cfg = RigConfig::default();
        if let Some(p) = &self.flame {
            let model = Arc::new(
                FlameModel::load(p)
                    .with_context(|| format!("loading FLAME model {}", p.display()))?,
            );
            let base = match (&self.flame_template, bundle) {
                (Some(t), _) => FitBase::Subject(read_template(t)?),
                (None, Some(b)) => match Bundle::read(b)?.face_template {
                    Some(t) => FitBase::Subject(read_template(&Bundle::resolve(b, &t))?),
                    None => FitBase::Displacement,
                },
                (None, None) => FitBase::FlameTemplate,
            };
            cfg.flame = Some(FlameSpec {
                model,
                base,
                fit: FitConfig {
                    expressions: self.expression,
                    gauss_newton: self.flame_gn,
                    ..FitConfig::default()
                },
                keep_vertices: self.keep_vertices,
            });
        }
        if let Some(m) = &self.map {
            cfg.map = Some(map_from_spec(m).context("--map")?);
        }
        cfg.set_eyes(
            self.blinks.then_some(self.blink_rate),
            self.gaze,
            self.rig_seed.unwrap_or(seed),
        );
        let mut sm = SmoothingConfig::default();
        for s in &self.smooth {
            sm.add_smooth(s)?;
        }
        for s in &self.min_hold {
            sm.add_hold(s)?;
        }
        cfg.smoothing = sm;
        Ok(cfg)
    }

    /// The adapter chain for frames of `layout`.
    pub fn chain(
        &self,
        layout: Arc<Layout>,
        bundle: Option<&Path>,
        seed: u64,
    ) -> Result<AdapterChain> {
        let cfg = self.config(bundle, seed)?;
        if cfg.is_empty() {
            return Ok(AdapterChain::identity(layout));
        }
        Ok(AdapterChain::new(layout, cfg)?)
    }
}

#[derive(Args, Debug)]
pub struct RetargetArgs {
    #[command(subcommand)]
    pub command: RetargetCommand,
}

#[derive(Subcommand, Debug)]
pub enum RetargetCommand {
    /// Learn a linear map (least squares) from paired recordings of the same motion in two rigs.
    Fit(FitArgs),
    /// Run a recording through rig adapters (FLAME fit, map, blinks, smoothing).
    Apply(ApplyArgs),
}

#[derive(Args, Debug)]
pub struct FitArgs {
    /// Recording in the source rig (JSON or CSV).
    #[arg(long)]
    pub source: PathBuf,
    /// Recording of the same frames in the target rig.
    #[arg(long)]
    pub target: PathBuf,
    /// Output map (`.json` or `.csv`).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Source channels to use (comma list of channel names; default all).
    #[arg(long, default_value = "")]
    pub columns: String,
    /// Target channels to produce (default all).
    #[arg(long, default_value = "")]
    pub rows: String,
    /// Ridge regularisation relative to the inputs' mean energy.
    #[arg(long, default_value_t = 1e-6)]
    pub ridge: f64,
    /// Groups to pass from source to output unchanged (comma list, e.g. `neck`).
    #[arg(long, default_value = "")]
    pub pass: String,
}

#[derive(Args, Debug)]
pub struct ApplyArgs {
    /// Input recording (JSON or CSV).
    pub recording: PathBuf,
    /// Output recording (JSON, or CSV by extension).
    #[arg(long, short)]
    pub out: PathBuf,
    /// Also write the adapters' figures (FLAME residuals, blinks) as JSON.
    #[arg(long)]
    pub stats: Option<PathBuf>,
    #[command(flatten)]
    pub rig: RigArgs,
}

fn list(s: &str) -> Vec<String> {
    s.split(',')
        .map(str::trim)
        .filter(|x| !x.is_empty())
        .map(String::from)
        .collect()
}

pub fn run(a: RetargetArgs) -> Result<()> {
    match a.command {
        RetargetCommand::Fit(f) => run_fit(f),
        RetargetCommand::Apply(x) => run_apply(x),
    }
}

fn run_fit(a: FitArgs) -> Result<()> {
    let file = output::create_all(
        &[("-o", &a.out)],
        &[("--source", &a.source), ("--target", &a.target)],
    )?
    .pop()
    .context("the output file")?;
    let src =
        Recording::load(&a.source).with_context(|| format!("reading {}", a.source.display()))?;
    let tgt =
        Recording::load(&a.target).with_context(|| format!("reading {}", a.target.display()))?;
    if src.frames().len() != tgt.frames().len() {
        bail!(
            "{} has {} frames, {} has {}: the examples must be paired frame by frame",
            a.source.display(),
            src.frames().len(),
            a.target.display(),
            tgt.frames().len()
        );
    }
    let xs: Vec<Vec<f32>> = src.frames().iter().map(|f| f.values().to_vec()).collect();
    let ys: Vec<Vec<f32>> = tgt.frames().iter().map(|f| f.values().to_vec()).collect();
    let fitted = fit_map(
        &Examples {
            source: src.layout(),
            target: tgt.layout(),
            sources: &xs,
            targets: &ys,
        },
        &list(&a.columns),
        &list(&a.rows),
        a.ridge,
    )?;
    let mut map = fitted.map;
    map.pass = list(&a.pass);
    // Check the map binds to the source layout before writing it.
    facecast_engine::rig::retarget::LinearMap::new(&map, src.layout().clone())?;
    if output::is_csv(&a.out) {
        let text = map.to_csv();
        output::write_with(file, |f| Ok(f.write_all(text.as_bytes())?))?;
    } else {
        output::write_json(file, &map)?;
    }
    eprintln!(
        "wrote {} ({} × {} from {} frames): fit RMS {:.3e}, max |error| {:.3e}",
        a.out.display(),
        map.rows.len(),
        map.columns.len(),
        xs.len(),
        fitted.rms,
        fitted.max_abs
    );
    Ok(())
}

fn run_apply(a: ApplyArgs) -> Result<()> {
    let mut outputs = vec![("-o", a.out.as_path())];
    outputs.extend(a.stats.as_deref().map(|s| ("--stats", s)));
    let mut files = output::create_all(&outputs, &[])?.into_iter();
    let (out_file, stats_file) = (files.next().context("the output file")?, files.next());
    let rec = Recording::load(&a.recording)
        .with_context(|| format!("reading {}", a.recording.display()))?;
    let mut chain = a
        .rig
        .chain(rec.layout().clone(), None, rec.header().seed.unwrap_or(0))?;
    if chain.is_identity() {
        bail!("no adapter chosen: give --flame, --map, --blinks, --gaze, --smooth or --min-hold");
    }
    let out = apply_to_recording(&mut chain, &rec)?;
    output::write_recording(out_file, &out, false)?;
    let st = chain.stats();
    if let Some(f) = stats_file {
        output::write_json(f, &st)?;
    }
    eprintln!(
        "wrote {} ({} frames, {} channels; {}){}",
        a.out.display(),
        out.frames().len(),
        out.layout().len(),
        st.stages.join(", "),
        match st.flame_residual_mm_mean {
            Some(m) => format!(", FLAME residual mean {m:.3} mm"),
            None => String::new(),
        }
    );
    Ok(())
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn blink_rates_outside_the_range_are_refused_when_parsed() {
        for ok in ["17", "0.5", "120"] {
            assert!(parse_blink_rate(ok).is_ok(), "{ok}");
        }
        for bad in ["0", "-5", "120.5", "1e30", "nan", "inf", "fast"] {
            let e = parse_blink_rate(bad).unwrap_err();
            assert!(e.contains("blink rate") || e.contains(bad), "{bad}: {e}");
        }
    }
}
