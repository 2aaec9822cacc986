//! Noise sources of the sampler. The authors never call `randn` directly: x_T and every step's
//! noise come from the sampler named in `args.yml` (`noise_cfg`), so each is reproduced here,
//! seeded, behind one trait so tests can inject recorded noise.

use std::collections::VecDeque;
use std::path::Path;

use candle_core::{Device, Tensor};
use rand::{Rng, RngCore, SeedableRng};
use rand_chacha::ChaCha8Rng;
use serde::{Deserialize, Serialize};

use crate::kernels::normal::fill_normal;
use crate::{Error, Result};

/// Supplies noise tensors in call order (x_T first, then one per step).
pub trait NoiseSource {
    /// The next noise tensor, of `shape`, on `dev`.
    fn sample(&mut self, shape: &[usize], dev: &Device) -> Result<Tensor>;
}

fn tensor(data: Vec<f32>, shape: &[usize], dev: &Device) -> Result<Tensor> {
    Ok(Tensor::from_vec(data, shape, dev)?)
}

/// Standard normal scaled by `std` (the usual DDPM noise).
pub struct GaussianNoise {
    rng: ChaCha8Rng,
    std: f32,
}

impl GaussianNoise {
    /// Seeded noise with standard deviation `std`.
    pub fn new(seed: u64, std: f32) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            std,
        }
    }
}

impl NoiseSource for GaussianNoise {
    /// Each call takes one key from the source's seeded stream and fills the tensor with the
    /// counter-based sampler of [`fill_normal`] (the official-size face draws 16 × 15069 normals
    /// per step; one by one through a ziggurat they cost a seventh of a streaming window).
    fn sample(&mut self, shape: &[usize], dev: &Device) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let mut v = vec![0f32; n];
        fill_normal(&mut v, self.rng.next_u64(), self.std);
        tensor(v, shape, dev)
    }
}

/// `random_Noise(std_scale)`: uniform on `[0, std_scale)` (not zero-mean; as trained).
pub struct UniformNoise {
    rng: ChaCha8Rng,
    scale: f32,
}

impl UniformNoise {
    /// Seeded noise on `[0, std_scale)`.
    pub fn new(seed: u64, std_scale: f32) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            scale: std_scale,
        }
    }
}

impl NoiseSource for UniformNoise {
    fn sample(&mut self, shape: &[usize], dev: &Device) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let v = (0..n)
            .map(|_| self.rng.random::<f32>() * self.scale)
            .collect();
        tensor(v, shape, dev)
    }
}

/// `random_Noise_neg_one_2_pos_one(std_scale)`: uniform on `[−std_scale, std_scale)`.
pub struct SymmetricUniformNoise {
    rng: ChaCha8Rng,
    scale: f32,
}

impl SymmetricUniformNoise {
    /// Seeded noise on `[−std_scale, std_scale)`.
    pub fn new(seed: u64, std_scale: f32) -> Self {
        Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            scale: std_scale,
        }
    }
}

impl NoiseSource for SymmetricUniformNoise {
    fn sample(&mut self, shape: &[usize], dev: &Device) -> Result<Tensor> {
        let n: usize = shape.iter().product();
        let v = (0..n)
            .map(|_| (self.rng.random::<f32>() * 2.0 - 1.0) * self.scale)
            .collect();
        tensor(v, shape, dev)
    }
}

/// `Disp_Noise`: per frame a normal with mean `disp_mean` and diagonal covariance
/// `std_scale·(disp_std + 1e-8)` (the authors use the std file as a variance).
pub struct DispNoise {
    rng: ChaCha8Rng,
    mean: Vec<f32>,
    sigma: Vec<f32>,
}

impl DispNoise {
    /// Seeded noise from per-channel `mean` and `std` (`V` values each; `std` is used as a
    /// variance, as by the authors). Errors when the lengths differ or are 0, or a variance is
    /// negative.
    pub fn new(seed: u64, mean: Vec<f32>, std: Vec<f32>, std_scale: f32) -> Result<Self> {
        if mean.len() != std.len() || mean.is_empty() {
            return Err(Error::Config(format!(
                "Disp_Noise mean ({}) and std ({}) must have the same non-zero length",
                mean.len(),
                std.len()
            )));
        }
        let sigma = std
            .iter()
            .map(|s| {
                let var = std_scale * (s + 1e-8);
                if var < 0.0 {
                    Err(Error::Config(
                        "Disp_Noise variance must be non-negative".into(),
                    ))
                } else {
                    Ok(var.sqrt())
                }
            })
            .collect::<Result<_>>()?;
        Ok(Self {
            rng: ChaCha8Rng::seed_from_u64(seed),
            mean,
            sigma,
        })
    }

    /// Reads `disp_mean.npy` / `disp_std.npy` (any shape with `V` values, f32 or f64).
    pub fn from_files(seed: u64, mean: &Path, std: &Path, std_scale: f32) -> Result<Self> {
        Self::new(seed, read_npy_f32(mean)?, read_npy_f32(std)?, std_scale)
    }
}

impl NoiseSource for DispNoise {
    fn sample(&mut self, shape: &[usize], dev: &Device) -> Result<Tensor> {
        let v = *shape.last().unwrap_or(&0);
        if v != self.mean.len() {
            return Err(Error::InvalidInput(format!(
                "Disp_Noise has {} channels, the motion has {v}",
                self.mean.len()
            )));
        }
        let n: usize = shape.iter().product();
        let mut data = vec![0f32; n];
        fill_normal(&mut data, self.rng.next_u64(), 1.0);
        for frame in data.chunks_mut(v) {
            for ((z, m), s) in frame.iter_mut().zip(&self.mean).zip(&self.sigma) {
                *z = m + s * *z;
            }
        }
        tensor(data, shape, dev)
    }
}

/// Replays recorded tensors in order (parity tests, reproducing a saved run).
pub struct RecordedNoise {
    queue: VecDeque<Tensor>,
}

impl RecordedNoise {
    /// Replays `tensors` in order; each must have the shape the sampler asks for.
    pub fn new(tensors: Vec<Tensor>) -> Self {
        Self {
            queue: tensors.into(),
        }
    }

    /// Tensors not yet replayed (0 once a run used exactly what was recorded).
    pub fn remaining(&self) -> usize {
        self.queue.len()
    }
}

impl NoiseSource for RecordedNoise {
    fn sample(&mut self, shape: &[usize], dev: &Device) -> Result<Tensor> {
        let t = self.queue.pop_front().ok_or_else(|| {
            Error::InvalidInput("recorded noise exhausted: the run needs more noise tensors".into())
        })?;
        if t.dims() != shape {
            return Err(Error::InvalidInput(format!(
                "recorded noise has shape {:?}, the sampler asked for {shape:?}",
                t.dims()
            )));
        }
        Ok(t.to_device(dev)?)
    }
}

/// Serializable choice of noise sampler (`noise_cfg` in the authors' config).
#[derive(Debug, Clone, PartialEq, Serialize, Deserialize)]
#[serde(tag = "kind", rename_all = "snake_case")]
pub enum NoiseConfig {
    /// [`GaussianNoise`]: standard normal scaled by `std`.
    Gaussian {
        /// Standard deviation.
        std: f32,
    },
    /// `random_Noise`
    Uniform {
        /// Upper bound of the range.
        std_scale: f32,
    },
    /// `random_Noise_neg_one_2_pos_one`
    SymmetricUniform {
        /// Half-width of the range.
        std_scale: f32,
    },
    /// `Disp_Noise`
    Disp {
        /// `disp_mean.npy`: per-channel mean (`V` values).
        mean_path: std::path::PathBuf,
        /// `disp_std.npy`: per-channel value used as a variance.
        std_path: std::path::PathBuf,
        /// Scale of the variance.
        std_scale: f32,
    },
}

impl NoiseConfig {
    /// The noise source this names, seeded with `seed` (reads the `Disp` files).
    pub fn build(&self, seed: u64) -> Result<Box<dyn NoiseSource>> {
        Ok(match self {
            Self::Gaussian { std } => Box::new(GaussianNoise::new(seed, *std)),
            Self::Uniform { std_scale } => Box::new(UniformNoise::new(seed, *std_scale)),
            Self::SymmetricUniform { std_scale } => {
                Box::new(SymmetricUniformNoise::new(seed, *std_scale))
            }
            Self::Disp {
                mean_path,
                std_path,
                std_scale,
            } => Box::new(DispNoise::from_files(
                seed, mean_path, std_path, *std_scale,
            )?),
        })
    }
}

/// Minimal `.npy` reader (version 1–3, little-endian `<f4`/`<f8`, C order).
pub fn read_npy_f32(path: &Path) -> Result<Vec<f32>> {
    let bytes = std::fs::read(path).map_err(|e| Error::Io {
        path: path.to_path_buf(),
        source: e,
    })?;
    let bad = |m: &str| Error::File {
        path: path.to_path_buf(),
        message: m.to_string(),
    };
    if bytes.len() < 10 || &bytes[..6] != b"\x93NUMPY" {
        return Err(bad("not a .npy file"));
    }
    let (hlen, start) = match bytes[6] {
        1 => (u16::from_le_bytes([bytes[8], bytes[9]]) as usize, 10),
        2 | 3 => {
            if bytes.len() < 12 {
                return Err(bad("truncated .npy header"));
            }
            (
                u32::from_le_bytes([bytes[8], bytes[9], bytes[10], bytes[11]]) as usize,
                12,
            )
        }
        _ => return Err(bad("unsupported .npy version")),
    };
    let header = bytes
        .get(start..start + hlen)
        .and_then(|h| std::str::from_utf8(h).ok())
        .ok_or_else(|| bad("unreadable .npy header"))?;
    if header.contains("'fortran_order': True") {
        return Err(bad("Fortran-ordered .npy is not supported"));
    }
    let data = &bytes[start + hlen..];
    if header.contains("'<f4'") {
        Ok(data
            .chunks_exact(4)
            .map(|c| f32::from_le_bytes([c[0], c[1], c[2], c[3]]))
            .collect())
    } else if header.contains("'<f8'") {
        Ok(data
            .chunks_exact(8)
            .map(|c| f64::from_le_bytes([c[0], c[1], c[2], c[3], c[4], c[5], c[6], c[7]]) as f32)
            .collect())
    } else {
        Err(bad(
            "only little-endian float32/float64 .npy files are supported",
        ))
    }
}
