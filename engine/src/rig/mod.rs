//! Rig adapters: committed frames of a model's layout → frames of the layout a receiver wants
//! (docs/ARCHITECTURE.md §1, data flow: committed frames → rig adapters → sinks). One adapter per
//! file:
//!
//! - [`flame_model`]: the user's converted FLAME file; [`flame_fit`]: FLAME expression + jaw from
//!   vertices (the official 3DiFACE face model's output);
//! - [`retarget`]: linear maps between layouts (JSON/CSV);
//!   [`retarget_fit`]: such maps learned from paired examples;
//! - [`blinks`]: procedural blinks and gaze; [`smoothing`]: One Euro and minimum hold.
//!
//! An [`AdapterChain`] applies them in that order, configured per stream by [`RigConfig`].

pub mod blinks;
pub mod flame_fit;
pub mod flame_model;
pub(crate) mod linalg;
pub mod retarget;
pub mod retarget_fit;
pub mod smoothing;

use std::sync::Arc;

use facecast_protocol::{Frame, Group, GroupKind, Layout};
use serde::Serialize;

use self::blinks::{BlinkConfig, Blinks, Gaze, GazeConfig};
use self::flame_fit::{FitBase, FitConfig, FlameFit};
use self::flame_model::FlameModel;
use self::retarget::{LinearMap, MapFile};
use self::smoothing::{Smoother, SmoothingConfig};
use crate::{Error, Result};

/// What to do between the models and the sinks. `Default` = nothing (frames pass unchanged).
#[derive(Clone, Default)]
pub struct RigConfig {
    /// Fit FLAME expression + jaw to the vertices group (and drop the vertices).
    pub flame: Option<FlameSpec>,
    /// Then map to another layout.
    pub map: Option<MapFile>,
    /// Then procedural blinks (ARKit eyeBlink channels, FLAME eyes).
    pub blinks: Option<BlinkConfig>,
    /// Then procedural gaze (ARKit eyeLook channels, FLAME eye rotations).
    pub gaze: Option<GazeConfig>,
    /// Last, output smoothing per channel group.
    pub smoothing: SmoothingConfig,
}

/// A FLAME fit: model, what the vertices are relative to, fit options.
#[derive(Clone)]
pub struct FlameSpec {
    /// The user's converted FLAME model.
    pub model: Arc<FlameModel>,
    /// What the model's vertices are relative to.
    pub base: FitBase,
    /// Fit options.
    pub fit: FitConfig,
    /// Keep the vertices group in the output too.
    pub keep_vertices: bool,
}

impl RigConfig {
    /// Whether no adapter is configured (the chain would pass frames through).
    pub fn is_empty(&self) -> bool {
        self.flame.is_none()
            && self.map.is_none()
            && self.blinks.is_none()
            && self.gaze.is_none()
            && self.smoothing.is_off()
    }

    /// Turns on procedural blinks (at `blink_rate` per minute at rest, when given) and gaze,
    /// both seeded from `seed` (gaze from `seed + 1`, so the two never share a stream).
    pub fn set_eyes(&mut self, blink_rate: Option<f64>, gaze: bool, seed: u64) {
        self.blinks = blink_rate.map(|rate_per_min| BlinkConfig {
            seed,
            rate_per_min,
            ..BlinkConfig::default()
        });
        self.gaze = gaze.then(|| GazeConfig {
            seed: seed.wrapping_add(1),
            ..GazeConfig::default()
        });
    }
}

/// Per-stream figures of the adapters (written into `--stats`).
#[derive(Debug, Clone, Default, Serialize)]
pub struct RigStats {
    /// Stages in order.
    pub stages: Vec<String>,
    /// Frames run through the chain.
    pub frames: u64,
    /// FLAME fit residual per frame, mm (RMS vertex distance).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub flame_residual_mm: Vec<f32>,
    /// Mean of `flame_residual_mm` (absent without a FLAME fit).
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flame_residual_mm_mean: Option<f32>,
    /// 95th percentile of `flame_residual_mm`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flame_residual_mm_p95: Option<f32>,
    /// Largest of `flame_residual_mm`.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flame_residual_mm_max: Option<f32>,
    /// Subject neutral vs its FLAME-shape fit, mm.
    #[serde(skip_serializing_if = "Option::is_none")]
    pub flame_shape_residual_mm: Option<f32>,
    /// The subject's FLAME shape coefficients (send once to a FLAME receiver).
    #[serde(skip_serializing_if = "Vec::is_empty")]
    pub flame_shape: Vec<f32>,
    /// Blinks started.
    pub blinks: u64,
    /// Of which at phrase ends.
    pub phrase_end_blinks: u64,
    /// Gaze fixations (shifts of the gaze target).
    pub gaze_fixations: u64,
    /// Micro-saccades within fixations.
    pub microsaccades: u64,
}

struct FlameStage {
    fit: FlameFit,
    vertices: std::ops::Range<usize>,
    input: Arc<Layout>,
    output: Arc<Layout>,
}

struct EyesStage {
    blinks: Option<Blinks>,
    gaze: Option<Gaze>,
    output: Arc<Layout>,
    add_eyes: bool,
}

enum Stage {
    Flame(Box<FlameStage>),
    Map(LinearMap),
    Eyes(Box<EyesStage>),
    Smooth(Smoother),
}

/// The adapters of one stream.
pub struct AdapterChain {
    input: Arc<Layout>,
    output: Arc<Layout>,
    stages: Vec<Stage>,
    stats: RigStats,
}

/// `frame` re-expressed in `layout` (shared groups copied, new ones zero).
fn reproject(frame: &Frame, layout: &Arc<Layout>) -> Result<Frame> {
    frame
        .project(layout.clone())
        .map_err(|e| Error::InvalidInput(e.to_string()))
}

impl AdapterChain {
    /// Builds the chain for frames of `input`. Errors say which option does not fit the layout
    /// (e.g. a FLAME fit without a vertices group, blinks without an ARKit group).
    pub fn new(input: Arc<Layout>, cfg: RigConfig) -> Result<AdapterChain> {
        let mut stages = Vec::new();
        let mut names = Vec::new();
        let mut layout = input.clone();
        if let Some(spec) = cfg.flame {
            let (g, vr) = layout.find(GroupKind::Vertices).ok_or_else(|| {
                Error::Config(
                    "--flame needs a model that outputs vertices (the official 3DiFACE face model); \
                     this model's layout has no vertices group"
                        .into(),
                )
            })?;
            let n = spec.model.n_vertices();
            if g != (Group::Vertices { count: n }) {
                return Err(Error::Config(format!(
                    "the model outputs {} vertices, the FLAME file has {n}",
                    g.len() / 3
                )));
            }
            if let Some((Group::Expression { count }, _)) = layout.find(GroupKind::Expression) {
                if count != spec.fit.expressions {
                    return Err(Error::Config(format!(
                        "the layout already has {count} expression coefficients; --expression {} differs",
                        spec.fit.expressions
                    )));
                }
            }
            let mut groups: Vec<Group> = layout
                .groups()
                .iter()
                .copied()
                .filter(|g| {
                    (spec.keep_vertices || g.kind() != GroupKind::Vertices)
                        && !matches!(g.kind(), GroupKind::Expression | GroupKind::Jaw)
                })
                .collect();
            groups.push(Group::Expression {
                count: spec.fit.expressions,
            });
            groups.push(Group::Jaw);
            let output =
                Arc::new(Layout::canonical(groups).map_err(|e| Error::Config(e.to_string()))?);
            let fit = FlameFit::new(spec.model, spec.base, spec.fit)?;
            names.push(format!(
                "flame-fit ({} expressions, {} Gauss-Newton iterations)",
                fit.config().expressions,
                fit.config().gauss_newton
            ));
            stages.push(Stage::Flame(Box::new(FlameStage {
                fit,
                vertices: vr,
                input: layout.clone(),
                output: output.clone(),
            })));
            layout = output;
        }
        if let Some(map) = cfg.map {
            let m = LinearMap::new(&map, layout.clone())?;
            layout = m.output_layout().clone();
            names.push(format!("retarget ({} rows)", map.rows.len()));
            stages.push(Stage::Map(m));
        }
        if cfg.blinks.is_some() || cfg.gaze.is_some() {
            let has_arkit = layout.contains(GroupKind::Arkit);
            if cfg.blinks.is_some() && !has_arkit {
                return Err(Error::Config(
                    "--blinks needs an ARKit group (FLAME has no eyelid parameter); map to ARKit \
                     with --map first, or leave --blinks off"
                        .into(),
                ));
            }
            // Gaze goes to FLAME's eyes group; add it when the layout is FLAME-like and lacks it.
            let flame_like = [
                GroupKind::Expression,
                GroupKind::Jaw,
                GroupKind::Neck,
                GroupKind::Global,
            ]
            .iter()
            .any(|k| layout.contains(*k));
            let add_eyes = cfg.gaze.is_some()
                && !layout.contains(GroupKind::Eyes)
                && (flame_like || !has_arkit);
            let output = if add_eyes {
                let mut g = layout.groups().to_vec();
                g.push(Group::Eyes);
                Arc::new(Layout::canonical(g).map_err(|e| Error::Config(e.to_string()))?)
            } else {
                layout.clone()
            };
            if cfg.blinks.is_some() {
                names.push("blinks".into());
            }
            if cfg.gaze.is_some() {
                names.push("gaze".into());
            }
            stages.push(Stage::Eyes(Box::new(EyesStage {
                blinks: cfg.blinks.map(Blinks::new).transpose()?,
                gaze: cfg.gaze.map(Gaze::new).transpose()?,
                output: output.clone(),
                add_eyes,
            })));
            layout = output;
        }
        if !cfg.smoothing.is_off() {
            names.push("smoothing".into());
            stages.push(Stage::Smooth(Smoother::new(&layout, &cfg.smoothing)));
        }
        let mut stats = RigStats {
            stages: names,
            ..RigStats::default()
        };
        for s in &stages {
            if let Stage::Flame(f) = s {
                stats.flame_shape_residual_mm = f.fit.shape_residual_mm();
                stats.flame_shape = f.fit.shape().to_vec();
            }
        }
        Ok(AdapterChain {
            input,
            output: layout,
            stages,
            stats,
        })
    }

    /// A chain that changes nothing.
    pub fn identity(layout: Arc<Layout>) -> AdapterChain {
        AdapterChain {
            input: layout.clone(),
            output: layout,
            stages: Vec::new(),
            stats: RigStats::default(),
        }
    }

    /// Whether the chain has no stage (frames pass unchanged).
    pub fn is_identity(&self) -> bool {
        self.stages.is_empty()
    }
    /// The layout the chain reads (the model's).
    pub fn input_layout(&self) -> &Arc<Layout> {
        &self.input
    }
    /// The layout the chain writes (what the sinks receive).
    pub fn output_layout(&self) -> &Arc<Layout> {
        &self.output
    }

    /// Runs one committed frame through every stage (frames in time order).
    pub fn apply(&mut self, frame: Frame) -> Result<Frame> {
        if self.stages.is_empty() {
            return Ok(frame);
        }
        if frame.layout().as_ref() != self.input.as_ref() {
            return Err(Error::InvalidInput(format!(
                "rig adapters built for {} channels got frame {} with {}",
                self.input.len(),
                frame.index(),
                frame.layout().len()
            )));
        }
        let mut f = frame;
        for s in &mut self.stages {
            f = match s {
                Stage::Flame(st) => {
                    debug_assert_eq!(f.layout().as_ref(), st.input.as_ref());
                    let r = st.fit.fit(&f.values()[st.vertices.clone()])?;
                    self.stats.flame_residual_mm.push(r.residual_mm);
                    let mut out = reproject(&f, &st.output)?;
                    out.set_group(GroupKind::Expression, &r.expression)
                        .and_then(|_| out.set_group(GroupKind::Jaw, &r.jaw))
                        .map_err(|e| Error::InvalidInput(e.to_string()))?;
                    out
                }
                Stage::Map(m) => m.apply(&f)?,
                Stage::Eyes(e) => {
                    let mut out = if e.add_eyes {
                        reproject(&f, &e.output)?
                    } else {
                        f
                    };
                    let t = out.time();
                    let activity = blinks::mouth_activity(&out);
                    let blink = e.blinks.as_mut().map(|b| b.step(t, activity));
                    let gaze = e.gaze.as_mut().map(|g| g.step(t));
                    blinks::write_eyes(&mut out, blink, gaze);
                    if let Some(b) = &e.blinks {
                        self.stats.blinks = b.count;
                        self.stats.phrase_end_blinks = b.phrase_end_count;
                    }
                    if let Some(g) = &e.gaze {
                        self.stats.gaze_fixations = g.fixations;
                        self.stats.microsaccades = g.microsaccades;
                    }
                    out
                }
                Stage::Smooth(sm) => {
                    let mut out = f;
                    sm.apply(&mut out)?;
                    out
                }
            };
        }
        self.stats.frames += 1;
        Ok(f)
    }

    /// Figures so far (residual summary computed here).
    pub fn stats(&self) -> RigStats {
        let mut s = self.stats.clone();
        let r = &s.flame_residual_mm;
        if !r.is_empty() {
            let mut sorted = r.clone();
            sorted.sort_by(f32::total_cmp);
            s.flame_residual_mm_mean = Some(r.iter().sum::<f32>() / r.len() as f32);
            s.flame_residual_mm_p95 =
                Some(sorted[((sorted.len() - 1) as f64 * 0.95).round() as usize]);
            s.flame_residual_mm_max = sorted.last().copied();
        }
        s
    }
}

/// Runs every frame of `rec` through `chain` into a new recording of the chain's output layout
/// (header fields kept, the stages and their figures added to the metadata).
pub fn apply_to_recording(
    chain: &mut AdapterChain,
    rec: &facecast_protocol::Recording,
) -> Result<facecast_protocol::Recording> {
    let mut header = rec.header().clone();
    header.layout = (**chain.output_layout()).clone();
    let mut out = facecast_protocol::Recording::new(header)
        .map_err(|e| Error::InvalidInput(e.to_string()))?;
    for f in rec.frames() {
        let g = chain.apply(f.clone())?;
        out.push(g)
            .map_err(|e| Error::InvalidInput(e.to_string()))?;
    }
    if !chain.is_identity() {
        let mut st = chain.stats();
        // The per-frame residuals belong in --stats, not in every recording.
        st.flame_residual_mm.clear();
        let v = serde_json::to_value(&st).map_err(|e| Error::InvalidInput(e.to_string()))?;
        out.metadata_mut().insert("rig".into(), v);
    }
    Ok(out)
}
