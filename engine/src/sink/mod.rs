//! Where committed frames go: OSC destinations (each on the sender thread, non-blocking UDP) and the
//! recorder. Every sink receives the same frames; the OSC sender times them ([`pacing`]).

pub mod atomic;
pub mod osc;
pub mod pacing;
pub mod recorder;

pub use atomic::AtomicFile;
pub use osc::{OscDestination, OscSender, PacingReport, SendCounters, SendReport, Timing};
pub use pacing::SendMode;
pub use recorder::{Finished, Recorder};
