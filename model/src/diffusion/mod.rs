//! Diffusion: schedules, the ancestral DDPM loop, respacing, DDIM, guidance and in-painting.

pub mod noise;
pub mod sampler;
pub mod schedule;

pub use noise::{NoiseConfig, NoiseSource, RecordedNoise};
pub use sampler::{
    DiffusionConfig, FaceInpaint, HeadGuide, Sampler, Sampling, StepSubset, VarianceType,
};
pub use schedule::{ddim_timesteps, section_timesteps, space_timesteps, NoiseSchedule, Schedule};
