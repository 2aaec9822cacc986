//! The sampling loops: the authors' ancestral DDPM loop (x0 prediction, FIXED_SMALL/FIXED_LARGE,
//! optional clamp), run on the full schedule or a respaced subset, and DDIM with `eta`.
//!
//! As in the reference, every per-step coefficient is taken from the f64 tables and cast to f32,
//! and all tensor arithmetic is f32. Face editing replaces x0 under a mask; head SGDiff writes the
//! clean known values with flag 1 into x_t before the first step and after every step.

use candle_core::{DType, Device, Tensor};
use serde::{Deserialize, Serialize};

use super::noise::NoiseSource;
use super::schedule::{ddim_timesteps, section_timesteps, NoiseSchedule, Schedule};
use crate::kernels::tensor::Values;
use crate::{Error, Result};

/// The reverse-step variance (`model_var_type` in `args.yml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "SCREAMING_SNAKE_CASE")]
pub enum VarianceType {
    /// Posterior variance, log clipped at step 0.
    FixedSmall,
    /// `[posterior_variance[1], betas[1..]]`.
    FixedLarge,
}

/// The diffusion parameters of a trained model (from `args.yml` or the manifest).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
pub struct DiffusionConfig {
    /// Beta schedule the model was trained with.
    pub noise_schedule: NoiseSchedule,
    /// T, the steps of the training schedule.
    pub diffusion_steps: usize,
    /// Variance of the reverse steps.
    pub model_var_type: VarianceType,
    /// Clamp x0 to [−`clip_range`, `clip_range`] (the `_noclamp` head variant never clamps).
    pub clip_denoised: bool,
    /// The clamp's bound in the model's (standardised) units: absent, 1, as the authors' models
    /// were trained and sampled. The default model's head sets its own (TRAINING.md): a bound
    /// of 1 cuts its poses at one standard deviation of the data.
    #[serde(default, skip_serializing_if = "Option::is_none")]
    pub clip_range: Option<f32>,
}

impl DiffusionConfig {
    /// The x0 clamp's bound (`None`: no clamp). Errors on a `clip_range` that is not a positive
    /// finite number.
    pub fn clip_bound(&self) -> Result<Option<f32>> {
        if !self.clip_denoised {
            return Ok(None);
        }
        match self.clip_range {
            None => Ok(Some(1.0)),
            Some(r) if r.is_finite() && r > 0.0 => Ok(Some(r)),
            Some(r) => Err(Error::Config(format!(
                "clip_range must be a positive number, got {r}"
            ))),
        }
    }
}

/// How many / which steps to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum Sampling {
    /// All T steps, exactly as the authors.
    Full,
    /// Ancestral sampling on a subset of the original steps (`"50"`, `"ddim25"`, `"10,20"`, …)
    /// or an explicit list.
    Respaced {
        /// The original steps to run.
        steps: StepSubset,
    },
    /// DDIM on a subset of the original steps.
    Ddim {
        /// The original steps to run.
        steps: StepSubset,
        /// DDIM's η, in [0, 1]: 0 is deterministic, 1 the ancestral noise level.
        eta: f64,
    },
}

/// Which of the T original steps to run.
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(rename_all = "snake_case")]
pub enum StepSubset {
    /// N steps spread evenly over the T original ones (the respacing `"N"`).
    Count(usize),
    /// Counts per equal section of the original steps (`"10,15,20"`).
    Sections(Vec<usize>),
    /// N steps at the integer stride that gives exactly N (`"ddimN"`).
    DdimStride(usize),
    /// Explicit original step indices.
    List(Vec<usize>),
}

impl StepSubset {
    fn resolve(&self, t: usize) -> Result<Vec<usize>> {
        match self {
            Self::Count(n) => section_timesteps(t, &[*n]),
            Self::Sections(v) => section_timesteps(t, v),
            Self::DdimStride(n) => ddim_timesteps(t, *n),
            Self::List(v) => Ok(v.clone()),
        }
    }

    /// How many steps run.
    pub fn len(&self) -> usize {
        match self {
            Self::Count(n) | Self::DdimStride(n) => *n,
            Self::Sections(v) => v.iter().sum(),
            Self::List(v) => v.len(),
        }
    }

    /// Whether no step runs (never for a subset [`Sampling::parse`] made).
    pub fn is_empty(&self) -> bool {
        self.len() == 0
    }
}

impl Sampling {
    /// Ancestral sampling on `steps` steps spread evenly over the original ones.
    pub fn respaced(steps: usize) -> Self {
        Self::Respaced {
            steps: StepSubset::Count(steps),
        }
    }

    /// `full`, `50` (respaced), `ddim25`, or a list of original steps `10,20,30`; `eta` is DDIM's.
    pub fn parse(spec: &str, eta: f64) -> Result<Self> {
        let s = spec.trim();
        if s.eq_ignore_ascii_case("full") {
            return Ok(Self::Full);
        }
        if let Some(n) = s.strip_prefix("ddim") {
            if n.parse::<usize>().map_or(true, |n| n == 0) {
                return Err(Error::InvalidInput(format!(
                    "steps `{spec}`: expected ddimN with N ≥ 1"
                )));
            }
            let n = n.parse::<usize>().unwrap_or(0);
            return Ok(Self::Ddim {
                steps: StepSubset::DdimStride(n),
                eta,
            });
        }
        let counts: Option<Vec<usize>> = s
            .split(',')
            .map(|p| p.trim().parse::<usize>().ok().filter(|&n| n > 0))
            .collect();
        match counts.as_deref() {
            Some([n]) => return Ok(Self::respaced(*n)),
            Some(v) if !v.is_empty() => {
                return Ok(Self::Respaced {
                    steps: StepSubset::Sections(v.to_vec()),
                })
            }
            _ => {}
        }
        Err(Error::InvalidInput(format!(
            "steps `{spec}`: expected `full`, a step count such as `50`, or `ddim25`"
        )))
    }
}

#[derive(Debug, Clone, Copy, PartialEq)]
enum Method {
    Ancestral,
    Ddim { eta: f64 },
}

/// Per-step scalars, already cast to f32 like the reference's `_extract_into_tensor`.
#[derive(Debug, Clone, Copy, PartialEq)]
pub struct StepCoefs {
    /// The index the network sees (an original step index).
    pub model_t: usize,
    pub(crate) coef1: f32,
    pub(crate) coef2: f32,
    pub(crate) log_variance: f32,
}

/// Face in-painting: x0 is replaced by `motion` where `mask` is 1 (after CFG, before the clamp).
pub struct FaceInpaint {
    mask: Tensor,
    motion: Tensor,
}

impl FaceInpaint {
    /// `mask`: `(B, T, C)` with 0/1 values (any dtype), `motion`: `(B, T, C)` displacements.
    pub fn new(mask: &Tensor, motion: &Tensor) -> Result<Self> {
        if mask.dims() != motion.dims() {
            return Err(Error::InvalidInput(format!(
                "in-painting mask {:?} and motion {:?} must have the same shape",
                mask.dims(),
                motion.dims()
            )));
        }
        Ok(Self {
            mask: mask.ne(0f64)?.to_dtype(DType::U8)?,
            motion: motion.to_dtype(DType::F32)?,
        })
    }

    /// Known frames (all channels) from a per-frame flag list; `motion`: `(1, T, C)`.
    pub fn frames(known: &[bool], motion: &Tensor) -> Result<Self> {
        let (b, t, c) = motion.dims3()?;
        if known.len() != t {
            return Err(Error::InvalidInput(format!(
                "{} frame flags given for {t} frames",
                known.len()
            )));
        }
        let m: Vec<u8> = known.iter().map(|&k| u8::from(k)).collect();
        let m = Tensor::from_vec(m, (1, t, 1), motion.device())?.broadcast_as((b, t, c))?;
        Self::new(&m.contiguous()?, motion)
    }

    fn apply(&self, x0: &Tensor) -> Result<Tensor> {
        check_same("in-painting motion", &self.motion, x0)?;
        Ok(self.mask.where_cond(&self.motion, x0)?)
    }
}

/// Head SGDiff guidance: known values (standardised pose) at known positions.
pub struct HeadGuide {
    mask: Tensor,
    clean: Tensor,
    /// Mask for x_t with the flag channel (copy of the mask's first channel).
    mask_in: Tensor,
    /// `[clean, 1]`.
    clean_in: Tensor,
}

impl HeadGuide {
    /// `mask`: `(B, T, P)` 0/1 (1 = known), `clean`: `(B, T, P)`.
    pub fn new(mask: &Tensor, clean: &Tensor) -> Result<Self> {
        if mask.dims() != clean.dims() || mask.rank() != 3 {
            return Err(Error::InvalidInput(format!(
                "keyframe mask {:?} and values {:?} must both be (batch, frames, pose)",
                mask.dims(),
                clean.dims()
            )));
        }
        let mask = mask.ne(0f64)?.to_dtype(DType::U8)?;
        let clean = clean.to_dtype(DType::F32)?;
        let p = mask.dim(2)?;
        let mask_in = Tensor::cat(&[&mask, &mask.narrow(2, 0, 1)?], 2)?;
        let clean_in = Tensor::cat(&[&clean, &clean.narrow(2, p - 1, 1)?.ones_like()?], 2)?;
        Ok(Self {
            mask,
            clean,
            mask_in,
            clean_in,
        })
    }

    /// Known frames (all pose channels) from per-frame flags; `clean`: `(1, T, P)`.
    pub fn frames(known: &[bool], clean: &Tensor) -> Result<Self> {
        let (b, t, p) = clean.dims3()?;
        if known.len() != t {
            return Err(Error::InvalidInput(format!(
                "{} frame flags given for {t} frames",
                known.len()
            )));
        }
        let m: Vec<u8> = known.iter().map(|&k| u8::from(k)).collect();
        let m = Tensor::from_vec(m, (1, t, 1), clean.device())?.broadcast_as((b, t, p))?;
        Self::new(&m.contiguous()?, clean)
    }

    /// `x`: pose `(B, T, P)` → model input `(B, T, P+1)`: flag 0, then known frames overwritten
    /// with their clean values and flag 1.
    pub fn with_flag(&self, x: &Tensor) -> Result<Tensor> {
        check_same("keyframe values", &self.clean, x)?;
        let x = append_flag(x)?;
        Ok(self.mask_in.where_cond(&self.clean_in, &x)?)
    }

    fn overwrite_x0(&self, x0: &Tensor) -> Result<Tensor> {
        check_same("keyframe values", &self.clean, x0)?;
        Ok(self.mask.where_cond(&self.clean, x0)?)
    }
}

fn append_flag(x: &Tensor) -> Result<Tensor> {
    let (b, t, _) = x.dims3()?;
    let z = Tensor::zeros((b, t, 1), DType::F32, x.device())?;
    Ok(Tensor::cat(&[x, &z], 2)?)
}

fn flat(t: &Tensor) -> Result<Vec<f32>> {
    Ok(t.flatten_all()?.to_dtype(DType::F32)?.to_vec1::<f32>()?)
}

fn check_same(what: &str, a: &Tensor, b: &Tensor) -> Result<()> {
    if a.dims() != b.dims() {
        return Err(Error::InvalidInput(format!(
            "{what} have shape {:?}, the motion has {:?}",
            a.dims(),
            b.dims()
        )));
    }
    Ok(())
}

/// Everything one face step computes (names as in the trace fixtures).
#[derive(Debug)]
pub struct FaceStep {
    /// x0 after in-painting and the clamp.
    pub pred_xstart: Tensor,
    /// Posterior mean of x_{t−1}.
    pub mean: Tensor,
    /// Log variance of the step's noise.
    pub log_variance: f32,
    /// x_{t−1}: the mean plus the scaled noise (no noise at the last step).
    pub sample: Tensor,
}

/// Everything one head step computes.
#[derive(Debug)]
pub struct HeadStep {
    /// x0 with the known frames overwritten, after the clamp.
    pub pred_xstart: Tensor,
    /// Posterior mean of x_{t−1} (pose channels).
    pub mean: Tensor,
    /// Log variance of the step's noise.
    pub log_variance: f32,
    /// x_{t−1} before the known frames are written back (pose channels, no flag).
    pub sample_no_ip: Tensor,
    /// Next model input: sample with flag 0, known frames overwritten with flag 1.
    pub x_t_next: Tensor,
}

/// DDIM's per-step coefficients (f32 as the tensor arithmetic uses them; sigma in f64).
struct DdimCoefs {
    sigma: f64,
    recip: f32,
    recipm1: f32,
    c_x0: f32,
    c_eps: f32,
}

/// A ready-to-run sampler over a (possibly respaced) schedule.
pub struct Sampler {
    schedule: Schedule,
    timestep_map: Vec<usize>,
    variance: VarianceType,
    /// The x0 clamp's bound; `None`: no clamp.
    clip: Option<f32>,
    method: Method,
}

impl Sampler {
    /// The sampler for a model trained with `cfg`, running the steps `sampling` picks. Errors on
    /// an invalid schedule, step subset or DDIM `eta` outside [0, 1].
    pub fn new(cfg: &DiffusionConfig, sampling: &Sampling) -> Result<Self> {
        let full = Schedule::new(cfg.noise_schedule, cfg.diffusion_steps)?;
        let (schedule, timestep_map, method) = match sampling {
            Sampling::Full => (full, (0..cfg.diffusion_steps).collect(), Method::Ancestral),
            Sampling::Respaced { steps } => {
                let (s, map) = full.respace(&steps.resolve(cfg.diffusion_steps)?)?;
                (s, map, Method::Ancestral)
            }
            Sampling::Ddim { steps, eta } => {
                if !(0.0..=1.0).contains(eta) {
                    return Err(Error::Config(format!(
                        "DDIM eta must be in [0, 1], got {eta}"
                    )));
                }
                let (s, map) = full.respace(&steps.resolve(cfg.diffusion_steps)?)?;
                (s, map, Method::Ddim { eta: *eta })
            }
        };
        Ok(Self {
            schedule,
            timestep_map,
            variance: cfg.model_var_type,
            clip: cfg.clip_bound()?,
            method,
        })
    }

    /// The schedule it runs: respaced to the chosen steps (indexed by loop index).
    pub fn schedule(&self) -> &Schedule {
        &self.schedule
    }

    /// Number of network evaluations per sample.
    pub fn num_steps(&self) -> usize {
        self.schedule.len()
    }

    /// Original step indices, in loop order (last first).
    pub fn model_timesteps(&self) -> Vec<usize> {
        self.timestep_map.iter().rev().copied().collect()
    }

    /// Coefficients of loop index `i` (0-based index into the sampler's own schedule).
    pub fn coefs(&self, i: usize) -> Result<StepCoefs> {
        if i >= self.num_steps() {
            return Err(Error::InvalidInput(format!(
                "step {i} is outside the {}-step sampler",
                self.num_steps()
            )));
        }
        let s = &self.schedule;
        let lv = match self.variance {
            VarianceType::FixedSmall => s.posterior_log_variance_clipped[i],
            VarianceType::FixedLarge => s.fixed_large_log_variance[i],
        };
        Ok(StepCoefs {
            model_t: self.timestep_map[i],
            coef1: s.posterior_mean_coef1[i] as f32,
            coef2: s.posterior_mean_coef2[i] as f32,
            log_variance: lv as f32,
        })
    }

    fn clamp(&self, x0: Tensor) -> Result<Tensor> {
        match self.clip {
            Some(r) => Ok(x0.clamp(-r, r)?),
            None => Ok(x0),
        }
    }

    fn ddim_coefs(&self, i: usize, eta: f64) -> DdimCoefs {
        let s = &self.schedule;
        let (ac, ac_prev) = (s.alphas_cumprod[i], s.alphas_cumprod_prev[i]);
        let sigma = eta * ((1.0 - ac_prev) / (1.0 - ac)).sqrt() * (1.0 - ac / ac_prev).sqrt();
        DdimCoefs {
            sigma,
            recip: (1.0 / ac).sqrt() as f32,
            recipm1: (1.0 / ac - 1.0).sqrt() as f32,
            c_x0: ac_prev.sqrt() as f32,
            c_eps: (1.0 - ac_prev - sigma * sigma).max(0.0).sqrt() as f32,
        }
    }

    /// Posterior mean and next sample from the final x0 of step `i`.
    fn posterior(
        &self,
        i: usize,
        x_t: &Tensor,
        x0: &Tensor,
        noise: &Tensor,
    ) -> Result<(Tensor, Tensor, f32)> {
        check_same("noise", noise, x_t)?;
        match self.method {
            Method::Ancestral => {
                let c = self.coefs(i)?;
                let std = if i == 0 {
                    0f32
                } else {
                    (0.5f32 * c.log_variance).exp()
                };
                // One pass in f32, in the reference's operation order:
                // mean = c1·x0 + c2·x_t, sample = mean + std·noise.
                let (x0v, xtv, zv) = (flat(x0)?, flat(x_t)?, flat(noise)?);
                let mut mean = Vec::with_capacity(xtv.len());
                let mut sample = Vec::with_capacity(xtv.len());
                for ((&a, &b), &z) in x0v.iter().zip(&xtv).zip(&zv) {
                    let m = c.coef1 * a + c.coef2 * b;
                    mean.push(m);
                    sample.push(m + std * z);
                }
                let shape = x_t.dims();
                let dev = x_t.device();
                Ok((
                    Tensor::from_vec(mean, shape, dev)?,
                    Tensor::from_vec(sample, shape, dev)?,
                    c.log_variance,
                ))
            }
            Method::Ddim { eta } => {
                let DdimCoefs {
                    sigma,
                    recip,
                    recipm1,
                    c_x0,
                    c_eps,
                } = self.ddim_coefs(i, eta);
                // eps implied by the x0 prediction.
                let eps =
                    (x_t.affine(recip as f64, 0.0)? - x0)?.affine(1.0 / recipm1 as f64, 0.0)?;
                let mean = (x0.affine(c_x0 as f64, 0.0)? + eps.affine(c_eps as f64, 0.0)?)?;
                let std = if i == 0 { 0f32 } else { sigma as f32 };
                let sample = (&mean + noise.affine(std as f64, 0.0)?)?;
                let lv = if sigma > 0.0 {
                    (2.0 * sigma.ln()) as f32
                } else {
                    f32::NEG_INFINITY
                };
                Ok((mean, sample, lv))
            }
        }
    }

    /// One face step from `x_t` and the network's (guided) x0.
    pub fn face_step(
        &self,
        i: usize,
        x_t: &Tensor,
        model_x0: &Tensor,
        inpaint: Option<&FaceInpaint>,
        noise: &Tensor,
    ) -> Result<FaceStep> {
        check_same("model output", model_x0, x_t)?;
        let x0 = match inpaint {
            Some(ip) => ip.apply(model_x0)?,
            None => model_x0.clone(),
        };
        let pred_xstart = self.clamp(x0)?;
        let (mean, sample, log_variance) = self.posterior(i, x_t, &pred_xstart, noise)?;
        Ok(FaceStep {
            pred_xstart,
            mean,
            log_variance,
            sample,
        })
    }

    /// The next sample of [`face_step`](Self::face_step) alone (equal to its `sample`):
    /// in-painting, clamp and the ancestral or DDIM update are one pass over the inputs'
    /// storage, without the copies and the intermediate tensors the step's other outputs need.
    pub fn face_next(
        &self,
        i: usize,
        x_t: &Tensor,
        model_x0: &Tensor,
        inpaint: Option<&FaceInpaint>,
        noise: &Tensor,
    ) -> Result<Tensor> {
        check_same("model output", model_x0, x_t)?;
        check_same("noise", noise, x_t)?;
        if let Some(ip) = inpaint {
            check_same("in-painting motion", &ip.motion, x_t)?;
        }
        // Per element: next = p·x0 + q·x_t + r·z, with each method's own operation order.
        enum Step {
            Ancestral {
                c1: f32,
                c2: f32,
                std: f32,
            },
            Ddim {
                recip: f32,
                inv_recipm1: f32,
                c_x0: f32,
                c_eps: f32,
                std: f32,
            },
        }
        let step = match self.method {
            Method::Ancestral => {
                let c = self.coefs(i)?;
                let std = if i == 0 {
                    0f32
                } else {
                    (0.5f32 * c.log_variance).exp()
                };
                Step::Ancestral {
                    c1: c.coef1,
                    c2: c.coef2,
                    std,
                }
            }
            Method::Ddim { eta } => {
                let d = self.ddim_coefs(i, eta);
                Step::Ddim {
                    recip: d.recip,
                    inv_recipm1: (1.0 / d.recipm1 as f64) as f32,
                    c_x0: d.c_x0,
                    c_eps: d.c_eps,
                    std: if i == 0 { 0f32 } else { d.sigma as f32 },
                }
            }
        };
        let clip = self.clip;
        let (x0, xt, z) = (
            Values::<f32>::of(model_x0)?,
            Values::<f32>::of(x_t)?,
            Values::<f32>::of(noise)?,
        );
        let (x0, xt, z) = (x0.as_slice()?, xt.as_slice()?, z.as_slice()?);
        let known = match inpaint {
            Some(ip) => Some((Values::<u8>::of(&ip.mask)?, Values::<f32>::of(&ip.motion)?)),
            None => None,
        };
        let known = match &known {
            Some((m, v)) => Some((m.as_slice()?, v.as_slice()?)),
            None => None,
        };
        // x0 with the known values written in and the clamp applied, then the step as one
        // branch-free loop per method (they vectorise; a match per element did not).
        let mut a: Vec<f32> = match known {
            Some((m, v)) => x0
                .iter()
                .zip(m)
                .zip(v)
                .map(|((&a, &m), &v)| if m != 0 { v } else { a })
                .collect(),
            None => x0.to_vec(),
        };
        if let Some(r) = clip {
            for v in &mut a {
                *v = v.clamp(-r, r);
            }
        }
        let out: Vec<f32> = match step {
            Step::Ancestral { c1, c2, std } => a
                .iter()
                .zip(xt)
                .zip(z)
                .map(|((&a, &b), &z)| c1 * a + c2 * b + std * z)
                .collect(),
            Step::Ddim {
                recip,
                inv_recipm1,
                c_x0,
                c_eps,
                std,
            } => a
                .iter()
                .zip(xt)
                .zip(z)
                .map(|((&a, &b), &z)| {
                    let eps = (b * recip - a) * inv_recipm1;
                    (a * c_x0 + eps * c_eps) + z * std
                })
                .collect(),
        };
        Ok(Tensor::from_vec(out, x_t.dims(), x_t.device())?)
    }

    /// The whole face loop. `denoise(x_t, model_t)` returns the (CFG) x0 prediction.
    /// Returns the final sample (displacements; add the template for vertices).
    pub fn sample_face<F>(
        &self,
        mut denoise: F,
        shape: &[usize],
        inpaint: Option<&FaceInpaint>,
        noise: &mut dyn NoiseSource,
        dev: &Device,
        mut progress: Option<&mut dyn FnMut(usize, usize)>,
    ) -> Result<Tensor>
    where
        F: FnMut(&Tensor, usize) -> Result<Tensor>,
    {
        let mut x = noise.sample(shape, dev)?;
        let n = self.num_steps();
        for (k, i) in (0..n).rev().enumerate() {
            let model_t = self.timestep_map[i];
            let x0 = denoise(&x, model_t)?;
            let z = noise.sample(shape, dev)?;
            x = self.face_next(i, &x, &x0, inpaint, &z)?;
            if let Some(p) = progress.as_deref_mut() {
                p(k + 1, n);
            }
        }
        Ok(x)
    }

    /// One head SGDiff step. `x_in`: model input with the flag `(B, T, P+1)`, `model_out`: `(B, T, P)`.
    pub fn head_step(
        &self,
        i: usize,
        x_in: &Tensor,
        model_out: &Tensor,
        guide: Option<&HeadGuide>,
        noise: &Tensor,
    ) -> Result<HeadStep> {
        let (b, t, p1) = x_in.dims3()?;
        if model_out.dims() != [b, t, p1 - 1] {
            return Err(Error::InvalidInput(format!(
                "head model output {:?} does not match the input {:?} (pose + flag)",
                model_out.dims(),
                x_in.dims()
            )));
        }
        let x_t = x_in.narrow(2, 0, p1 - 1)?;
        let x0 = match guide {
            Some(g) => g.overwrite_x0(model_out)?,
            None => model_out.clone(),
        };
        let pred_xstart = self.clamp(x0)?;
        let (mean, sample_no_ip, log_variance) = self.posterior(i, &x_t, &pred_xstart, noise)?;
        let x_t_next = match guide {
            Some(g) => g.with_flag(&sample_no_ip)?,
            None => append_flag(&sample_no_ip)?,
        };
        Ok(HeadStep {
            pred_xstart,
            mean,
            log_variance,
            sample_no_ip,
            x_t_next,
        })
    }

    /// The model input for the first step: x_T with flag 0, known frames written with flag 1.
    pub fn head_initial(&self, x_t: &Tensor, guide: Option<&HeadGuide>) -> Result<Tensor> {
        match guide {
            Some(g) => g.with_flag(x_t),
            None => append_flag(x_t),
        }
    }

    /// The whole head loop. `denoise(x_in, model_t)` returns the raw x0 `(B, T, P)`.
    /// `shape` is the pose shape `(B, T, P)`; returns the final pose sample.
    pub fn sample_head<F>(
        &self,
        mut denoise: F,
        shape: &[usize],
        guide: Option<&HeadGuide>,
        noise: &mut dyn NoiseSource,
        dev: &Device,
        mut progress: Option<&mut dyn FnMut(usize, usize)>,
    ) -> Result<Tensor>
    where
        F: FnMut(&Tensor, usize) -> Result<Tensor>,
    {
        if shape.len() != 3 {
            return Err(Error::InvalidInput(format!(
                "head motion shape must be (batch, frames, pose), got {shape:?}"
            )));
        }
        let x_t = noise.sample(shape, dev)?;
        let mut x_in = self.head_initial(&x_t, guide)?;
        let n = self.num_steps();
        for (k, i) in (0..n).rev().enumerate() {
            let out = denoise(&x_in, self.timestep_map[i])?;
            let z = noise.sample(shape, dev)?;
            x_in = self.head_step(i, &x_in, &out, guide, &z)?.x_t_next;
            if let Some(p) = progress.as_deref_mut() {
                p(k + 1, n);
            }
        }
        Ok(x_in.narrow(2, 0, shape[2])?)
    }
}

#[cfg(test)]
mod tests {
    use super::*;

    #[test]
    fn steps_parse() {
        assert_eq!(Sampling::parse("full", 0.0).unwrap(), Sampling::Full);
        assert_eq!(
            Sampling::parse(" 50 ", 0.0).unwrap(),
            Sampling::Respaced {
                steps: StepSubset::Count(50)
            }
        );
        assert!(
            matches!(Sampling::parse("ddim25", 0.5).unwrap(), Sampling::Ddim { eta, .. } if eta == 0.5)
        );
        for bad in ["", "fast", "ddim", "ddim0", "0", "1,x"] {
            let e = Sampling::parse(bad, 0.0).unwrap_err().to_string();
            assert!(e.contains(&format!("`{bad}`")), "{bad}: {e}");
        }
    }
}
