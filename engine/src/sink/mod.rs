//! Where committed frames go: OSC destinations (each on the sender thread, non-blocking UDP) and the
//! recorder. Every sink receives the same frames.

pub mod osc;
pub mod recorder;

pub use osc::{OscDestination, OscSender, SendReport};
pub use recorder::Recorder;
