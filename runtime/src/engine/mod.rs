//! The streaming engine: chunk scheduling over sliding windows with the context in-painted.

pub mod metrics;
pub mod plan;
pub mod scheduler;
pub mod stream;

pub use plan::{Preset, WindowPlan};
pub use scheduler::{Committed, Scheduler, WindowModel, WindowRequest, CROSSFADE_FRAMES};
