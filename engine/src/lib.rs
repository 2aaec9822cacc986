//! facecast-engine: the real-time side of facecast, with no ML framework in it.
//!
//! Audio comes in from a [`source`] (a file, a capture device behind the `live` feature, or the
//! plugin's ring), is resampled to the models' clock ([`facecast_protocol::clock`]), and the
//! [`scheduler`] cuts it into overlapping windows that a [`WindowModel`] (implemented by
//! `facecast-model`) fills in; committed frames go through the [`rig`] adapters to the [`sink`]s.
//! [`run`] is the one loop every front door (the `facecast` command and the plugin) drives.
//! `docs/ARCHITECTURE.md` draws the whole data flow and the crate map.

#![warn(missing_docs)]

pub mod audio;
mod error;
pub mod metrics;
pub mod plan;
pub mod rig;
pub mod run;
pub mod scheduler;
pub mod sink;
pub mod source;

pub use error::{Error, Result};
pub use plan::{Preset, WindowPlan};
pub use scheduler::{Scheduler, WindowModel, WindowRequest, CROSSFADE_FRAMES};
