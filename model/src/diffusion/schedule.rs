//! Beta schedules and the derived posterior coefficients, in f64 as the authors compute them
//! (guided-diffusion formulas), plus timestep respacing.

use serde::{Deserialize, Serialize};

use crate::{Error, Result};

/// Beta schedule (`noise_schedule` in `args.yml`).
#[derive(Debug, Clone, Copy, PartialEq, Eq, Serialize, Deserialize)]
#[serde(rename_all = "lowercase")]
pub enum NoiseSchedule {
    /// Linear betas from 1e-4 to 0.02, scaled to span the same noise at any step count as at
    /// 1000.
    Linear,
    /// Nichol & Dhariwal's cosine ᾱ, betas capped at 0.999.
    Cosine,
}

impl NoiseSchedule {
    pub(crate) fn parse(name: &str) -> Result<Self> {
        match name {
            "linear" => Ok(Self::Linear),
            "cosine" => Ok(Self::Cosine),
            other => Err(Error::Config(format!(
                "unknown noise_schedule `{other}` (expected linear or cosine)"
            ))),
        }
    }

    /// The betas of a `steps`-step schedule.
    pub fn betas(self, steps: usize) -> Result<Vec<f64>> {
        let range = crate::models::manifest::limits::DIFFUSION_STEPS;
        if steps > *range.end() {
            return Err(Error::Config(format!(
                "`diffusion_steps` is {steps}, outside the accepted {}..={}",
                range.start(),
                range.end()
            )));
        }
        if steps < 2 {
            return Err(Error::Config(format!(
                "a diffusion schedule needs at least 2 steps, got {steps}"
            )));
        }
        Ok(match self {
            Self::Linear => {
                // Scaled so that any step count spans the same noise range as 1000 steps.
                let scale = 1000.0 / steps as f64;
                let (start, end) = (scale * 0.0001, scale * 0.02);
                let step = (end - start) / (steps - 1) as f64;
                let mut b: Vec<f64> = (0..steps).map(|i| i as f64 * step + start).collect();
                b[steps - 1] = end; // numpy.linspace sets the endpoint exactly
                b
            }
            Self::Cosine => {
                let alpha_bar = |t: f64| {
                    ((t + 0.008) / 1.008 * std::f64::consts::PI / 2.0)
                        .cos()
                        .powi(2)
                };
                (0..steps)
                    .map(|i| {
                        let t1 = i as f64 / steps as f64;
                        let t2 = (i + 1) as f64 / steps as f64;
                        (1.0 - alpha_bar(t2) / alpha_bar(t1)).min(0.999)
                    })
                    .collect()
            }
        })
    }
}

/// Every per-step array of the authors' `GaussianDiffusion`, in f64.
#[derive(Debug, Clone, PartialEq)]
pub struct Schedule {
    /// β_t.
    pub betas: Vec<f64>,
    /// ᾱ_t = Π (1 − β).
    pub alphas_cumprod: Vec<f64>,
    /// ᾱ_{t−1} (1 at t = 0).
    pub alphas_cumprod_prev: Vec<f64>,
    /// √ᾱ_t.
    pub sqrt_alphas_cumprod: Vec<f64>,
    /// √(1 − ᾱ_t).
    pub sqrt_one_minus_alphas_cumprod: Vec<f64>,
    /// Variance of q(x_{t−1} | x_t, x0): β_t (1 − ᾱ_{t−1}) / (1 − ᾱ_t).
    pub posterior_variance: Vec<f64>,
    /// Its log, with step 0 taking step 1's value (the variance there is 0).
    pub posterior_log_variance_clipped: Vec<f64>,
    /// Posterior mean coefficient of x0: β_t √ᾱ_{t−1} / (1 − ᾱ_t).
    pub posterior_mean_coef1: Vec<f64>,
    /// Posterior mean coefficient of x_t: (1 − ᾱ_{t−1}) √α_t / (1 − ᾱ_t).
    pub posterior_mean_coef2: Vec<f64>,
    /// FIXED_LARGE variance `[posterior_variance[1], betas[1..]]`.
    pub fixed_large_variance: Vec<f64>,
    /// Log of `fixed_large_variance`.
    pub fixed_large_log_variance: Vec<f64>,
}

impl Schedule {
    /// The `steps`-step schedule of `kind` (at least 2 steps).
    pub fn new(kind: NoiseSchedule, steps: usize) -> Result<Self> {
        Self::from_betas(kind.betas(steps)?)
    }

    /// The tables for explicit betas (at least 2, each in (0, 1]).
    pub fn from_betas(betas: Vec<f64>) -> Result<Self> {
        let n = betas.len();
        if n < 2 {
            return Err(Error::Config(format!(
                "a diffusion schedule needs at least 2 steps, got {n}"
            )));
        }
        if betas.iter().any(|b| !(*b > 0.0 && *b <= 1.0)) {
            return Err(Error::Config("betas must lie in (0, 1]".into()));
        }
        let alphas: Vec<f64> = betas.iter().map(|b| 1.0 - b).collect();
        let mut ac = Vec::with_capacity(n);
        let mut acc = 1.0;
        for a in &alphas {
            acc *= a;
            ac.push(acc);
        }
        let mut ac_prev = vec![1.0];
        ac_prev.extend_from_slice(&ac[..n - 1]);
        let pv: Vec<f64> = (0..n)
            .map(|i| betas[i] * (1.0 - ac_prev[i]) / (1.0 - ac[i]))
            .collect();
        let mut pv_clip = pv.clone();
        pv_clip[0] = pv[1];
        let mut fl = betas.clone();
        fl[0] = pv[1];
        Ok(Self {
            sqrt_alphas_cumprod: ac.iter().map(|v| v.sqrt()).collect(),
            sqrt_one_minus_alphas_cumprod: ac.iter().map(|v| (1.0 - v).sqrt()).collect(),
            posterior_log_variance_clipped: pv_clip.iter().map(|v| v.ln()).collect(),
            posterior_mean_coef1: (0..n)
                .map(|i| betas[i] * ac_prev[i].sqrt() / (1.0 - ac[i]))
                .collect(),
            posterior_mean_coef2: (0..n)
                .map(|i| (1.0 - ac_prev[i]) * alphas[i].sqrt() / (1.0 - ac[i]))
                .collect(),
            fixed_large_log_variance: fl.iter().map(|v| v.ln()).collect(),
            fixed_large_variance: fl,
            posterior_variance: pv,
            alphas_cumprod: ac,
            alphas_cumprod_prev: ac_prev,
            betas,
        })
    }

    /// Steps.
    pub fn len(&self) -> usize {
        self.betas.len()
    }

    /// Whether it has no step (never, for a validated schedule).
    pub fn is_empty(&self) -> bool {
        self.betas.is_empty()
    }

    /// The schedule restricted to `use_timesteps` (sorted, distinct indices of this schedule):
    /// new betas `1 − ᾱ_i / ᾱ_prev_used`, so the kept steps keep their ᾱ. The network still sees the
    /// original indices, which are returned as the timestep map.
    pub fn respace(&self, use_timesteps: &[usize]) -> Result<(Schedule, Vec<usize>)> {
        let mut ts = use_timesteps.to_vec();
        ts.sort_unstable();
        ts.dedup();
        if ts.len() != use_timesteps.len() {
            return Err(Error::Config(
                "respaced timesteps contain duplicates".into(),
            ));
        }
        if let Some(bad) = ts.iter().find(|&&t| t >= self.len()) {
            return Err(Error::Config(format!(
                "respaced timestep {bad} is outside the {}-step schedule",
                self.len()
            )));
        }
        let mut last = 1.0;
        let mut betas = Vec::with_capacity(ts.len());
        for &t in &ts {
            let a = self.alphas_cumprod[t];
            betas.push(1.0 - a / last);
            last = a;
        }
        Ok((Schedule::from_betas(betas)?, ts))
    }
}

/// Which original steps to keep, as in guided-diffusion's `space_timesteps`: `"ddimN"` (a stride
/// that gives exactly N steps starting at 0, [`ddim_timesteps`]) or comma-separated counts per
/// equal section (`"50"`, `"10,15,20"`, [`section_timesteps`]).
pub fn space_timesteps(num_timesteps: usize, spec: &str) -> Result<Vec<usize>> {
    let spec = spec.trim();
    if let Some(n) = spec.strip_prefix("ddim") {
        let desired: usize = n
            .parse()
            .map_err(|_| Error::Config(format!("bad respacing `{spec}`: ddim needs a count")))?;
        return ddim_timesteps(num_timesteps, desired);
    }
    let counts: Vec<usize> = spec
        .split(',')
        .map(|s| {
            s.trim()
                .parse::<usize>()
                .map_err(|_| Error::Config(format!("bad respacing `{spec}`")))
        })
        .collect::<Result<_>>()?;
    section_timesteps(num_timesteps, &counts)
}

/// The `desired` steps at the integer stride that gives exactly that many, from step 0
/// (guided-diffusion's `"ddimN"`).
pub fn ddim_timesteps(num_timesteps: usize, desired: usize) -> Result<Vec<usize>> {
    for stride in 1..num_timesteps {
        let set: Vec<usize> = (0..num_timesteps).step_by(stride).collect();
        if set.len() == desired {
            return Ok(set);
        }
    }
    if desired == num_timesteps {
        return Ok((0..num_timesteps).collect());
    }
    Err(Error::Config(format!(
        "cannot create exactly {desired} steps with an integer stride from {num_timesteps}"
    )))
}

/// `counts[i]` steps spread evenly over the i-th of `counts.len()` equal sections of the
/// original steps (guided-diffusion's `"10,15,20"`; one count respaces the whole range).
pub fn section_timesteps(num_timesteps: usize, counts: &[usize]) -> Result<Vec<usize>> {
    if counts.is_empty() {
        return Err(Error::Config("respacing with no step counts".into()));
    }
    let sections = counts.len();
    let size_per = num_timesteps / sections;
    let extra = num_timesteps % sections;
    let mut start = 0;
    let mut all = Vec::new();
    for (i, &count) in counts.iter().enumerate() {
        let size = size_per + usize::from(i < extra);
        if size < count || count == 0 {
            return Err(Error::Config(format!(
                "cannot divide a section of {size} steps into {count}"
            )));
        }
        let frac_stride = if count <= 1 {
            1.0
        } else {
            (size - 1) as f64 / (count - 1) as f64
        };
        let mut cur = 0.0f64;
        for _ in 0..count {
            all.push(start + cur.round_ties_even() as usize); // Python's round()
            cur += frac_stride;
        }
        start += size;
    }
    all.sort_unstable();
    all.dedup();
    Ok(all)
}
