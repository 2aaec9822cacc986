//! The OSC profiles facecast speaks, encode and decode (see PROTOCOL.md for the wire format).
//!
//! - `flame`: every group of the frame's layout under a namespace (default
//!   `/facecast/<character>`), one bundle per frame (split if needed).
//! - `arkit`: the 52 ARKit weights, as one 52-float message or one message per shape.
//! - `vmc`: the VMC protocol (Performer/Assistant side): blendshape values + Apply, and the
//!   `Neck`/`Head` bones in Unity's left-handed frame.
//!
//! Every datagram of a frame starts with a frame header message carrying the frame index, its
//! stream time, which part of how many this datagram is, and the sender's stream id, so a
//! receiver can reassemble a frame that was split to keep datagrams under
//! [`OscConfig::max_datagram`] and tell a restarted stream from the one before. All split
//! bundles of one frame carry the same time tag. Only `i`, `f` and `s` arguments are sent (float32 only).
//!
//! ```
//! use std::sync::Arc;
//! use facecast_protocol::{Frame, Layout};
//! use facecast_protocol::osc::{Decoder, Encoder, NtpTime, OscConfig};
//!
//! let frame = Frame::zeros(Arc::new(Layout::arkit()), 0, 0.0).unwrap();
//! let config = OscConfig::vmc();
//! let datagrams = Encoder::new(config.clone()).unwrap()
//!     .encode(&frame, NtpTime::IMMEDIATELY).unwrap();
//! let mut decoder = Decoder::new(config.decoder()).unwrap();
//! let mut out = None;
//! for d in &datagrams {
//!     out = decoder.push(d).unwrap().or(out);
//! }
//! assert_eq!(out.unwrap().frame, frame);
//! ```

mod arkit;
mod config;
mod decoder;
mod encoder;
mod flame;
mod lenient;
mod names;
mod ntp;
mod packet;
mod stream;
pub mod vmc;

pub use config::{
    namespace_for, ArkitMode, ArkitOptions, DecoderConfig, FlameOptions, OscConfig, Packing,
    Profile, ProfileOptions, VmcOptions, DEFAULT_CHARACTER, DEFAULT_MAX_DATAGRAM,
    MAX_DATAGRAM_LIMIT, MIN_DATAGRAM, OSCJACK_MAX_DATAGRAM,
};
pub use decoder::{DecodedFrame, Decoder, DecoderStats, MAX_FRAME_PARTS, MAX_PENDING_BYTES};
pub use encoder::Encoder;
pub use lenient::{
    LenientDecoder, LenientStats, Problem, ProblemKind, Received, ReceivedFrame, MAX_NAME_BYTES,
    MAX_PROBLEMS_PER_DATAGRAM, MAX_UNMAPPED_NAMES,
};
pub use names::{
    shape_index_any, NameCase, NameMatching, NameTable, ShapeNames, VRM0_BLINKS,
    VRM0_PRESETS_WITHOUT_SLOT, VRM0_VOWELS,
};
pub use ntp::NtpTime;
pub use packet::{decode_packet, MAX_BUNDLE_DEPTH};
pub use stream::{new_stream_id, StreamTracker, StreamVerdict, MAX_NAMESPACES, MAX_SUPERSEDED};
