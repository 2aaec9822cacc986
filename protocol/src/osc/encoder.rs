//! Frames → datagrams.

use rosc::OscMessage;

use super::config::{validate_namespace, OscConfig, Packing, ProfileOptions};
use super::names::ResolvedNames;
use super::ntp::NtpTime;
use super::packet::{message_size, packetize, Header};
use super::stream::new_stream_id;
use super::{arkit, flame, vmc};
use crate::error::{Error, Result};
use crate::frame::Frame;

/// Encodes frames into the datagrams of one profile.
#[derive(Clone, Debug)]
pub struct Encoder {
    config: OscConfig,
    names: ResolvedNames,
    header_addr: String,
    /// Sent in every frame header ([`super::stream`]).
    stream: u32,
}

impl Encoder {
    /// An encoder for `config`, sending a new stream id ([`new_stream_id`]). Errors if the
    /// config is invalid (namespace, datagram limit, name map).
    pub fn new(config: OscConfig) -> Result<Encoder> {
        config.validate()?;
        let (names, header_addr) = match &config.profile {
            ProfileOptions::Flame(o) => (
                super::names::ShapeNames::default().resolve()?,
                format!("{}/frame", o.namespace),
            ),
            ProfileOptions::Arkit(o) => {
                let names = o.names.resolve()?;
                if o.mode == super::config::ArkitMode::PerShape {
                    // Per-shape names become address segments.
                    for n in &names.sent {
                        validate_namespace(&format!("/{n}")).map_err(|_| {
                            Error::Config(format!(
                                "shape name `{n}` cannot be part of an OSC address"
                            ))
                        })?;
                    }
                }
                (names, format!("{}/frame", o.namespace))
            }
            ProfileOptions::Vmc(o) => (o.names.resolve()?, vmc::HEADER_ADDR.to_string()),
        };
        Ok(Encoder {
            config,
            names,
            header_addr,
            stream: new_stream_id(),
        })
    }

    /// The stream id its frame headers carry.
    pub fn stream(&self) -> u32 {
        self.stream
    }

    /// Starts another stream (the sender's frame clock starts again): its frames carry `id`,
    /// e.g. from [`new_stream_id`].
    pub fn set_stream(&mut self, id: u32) {
        self.stream = id;
    }

    /// The configuration.
    pub fn config(&self) -> &OscConfig {
        &self.config
    }

    /// The messages of one frame, without frame headers (what a receiver's handlers see).
    pub fn messages(&self, frame: &Frame) -> Result<Vec<OscMessage>> {
        frame.check_finite().map_err(|e| Error::Encode {
            frame: frame.index(),
            message: e.to_string(),
        })?;
        match &self.config.profile {
            ProfileOptions::Flame(o) => {
                flame::encode(frame, &o.namespace, self.message_budget(frame))
            }
            ProfileOptions::Arkit(o) => arkit::encode(frame, &o.namespace, o.mode, &self.names),
            ProfileOptions::Vmc(o) => {
                vmc::encode(frame, &self.names, o.neck_position, o.head_position)
            }
        }
    }

    /// Encode one frame into datagrams, each at most `max_datagram` bytes. `time_tag` goes on
    /// every bundle of the frame (unused when unbundled).
    pub fn encode(&self, frame: &Frame, time_tag: NtpTime) -> Result<Vec<Vec<u8>>> {
        let messages = self.messages(frame)?;
        packetize(
            messages,
            &self.header_addr,
            Header::of_frame(frame.index(), frame.time() as f32, Some(self.stream)),
            time_tag,
            self.config.packing,
            self.config.max_datagram,
        )
    }

    /// Largest single message that fits a datagram beside the frame header.
    fn message_budget(&self, frame: &Frame) -> usize {
        let max = self.config.max_datagram;
        match self.config.packing {
            Packing::Unbundled => max,
            Packing::Bundled => {
                let header = Header::of_frame(frame.index(), 0.0, Some(self.stream))
                    .message(&self.header_addr);
                max.saturating_sub(16 + 4 + message_size(&header) + 4)
            }
        }
    }
}
