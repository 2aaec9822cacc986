//! facecast-protocol: motion frames and rig layouts, the OSC profiles facecast speaks
//! (FLAME, ARKit-52, VMC), and the recording formats (JSON, CSV). No ML and no audio I/O here.
//!
//! - [`clock`]: the model clock (16 kHz audio, 30 fps motion), defined once.
//! - [`dataset`]: the dataset format (DATASET.md): manifest, clip entries, splits, phoneme
//!   files, file naming and the dataset's frame-count rule.
//! - [`Layout`] / [`Group`]: which channel groups a frame carries (data, serde).
//! - [`Frame`]: one instant of motion, stored flat.
//! - [`recording::Recording`]: header + frames, JSON and CSV, bit-exact round trips.
//! - [`osc`]: the `flame`, `arkit` and `vmc` OSC profiles, encode and decode (wire format in
//!   PROTOCOL.md at the repository root).
//! - [`livelink`]: Live Link Face packets (Unreal's iPhone face-capture UDP format), encode
//!   and decode.

#![warn(missing_docs)]

pub mod arkit;
pub mod clock;
pub mod dataset;
pub mod error;
pub mod frame;
pub mod layout;
pub mod livelink;
pub mod osc;
pub mod recording;

pub use arkit::{
    arkit_index, arkit_pascal_name, LipChannels, ARKIT_COUNT, ARKIT_NAMES, CLOSED_LIP_GAP,
};
pub use clock::{frame_time, FPS, SAMPLE_RATE};
pub use error::{Error, Result};
pub use frame::Frame;
pub use layout::{Group, GroupKind, Layout};
pub use livelink::LiveLinkPacket;
pub use recording::{ModelIdentity, Recording, RecordingHeader};
