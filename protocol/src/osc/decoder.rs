//! Datagrams → frames, reassembling frames that were split over several datagrams
//! ([`Decoder`], facecast's own streams: frame header required). Streams of other senders go
//! through [`super::LenientDecoder`].

use std::collections::BTreeMap;
use std::sync::Arc;

use rosc::{OscMessage, OscPacket};

use super::config::{validate_namespace, DecoderConfig, Profile};
use super::names::{NameMatching, ResolvedNames};
use super::ntp::NtpTime;
use super::packet::{decode_packet, Header};
use super::{arkit, flame, vmc};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::Layout;

/// Most frames kept waiting for missing parts; the oldest is dropped beyond this.
const MAX_PENDING: usize = 8;

/// A decoded frame and what came with it.
#[derive(Clone, Debug, PartialEq)]
pub struct DecodedFrame {
    /// The frame (its layout is inferred from the messages, in the order they were sent).
    pub frame: Frame,
    /// The bundles' time tag (`None` when unbundled).
    pub time_tag: Option<NtpTime>,
    /// The namespace the frame was sent under (`flame`/`arkit`).
    pub namespace: Option<String>,
    /// How many datagrams carried the frame.
    pub parts: u32,
}

/// Counters kept by a [`Decoder`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct DecoderStats {
    /// Datagrams pushed.
    pub datagrams: u64,
    /// Frames completed.
    pub frames: u64,
    /// Datagrams (or completed frames) rejected as malformed.
    pub malformed: u64,
    /// Frames dropped because their remaining parts never came.
    pub incomplete: u64,
}

struct Pending {
    header: Header,
    tag: Option<NtpTime>,
    namespace: Option<String>,
    parts: Vec<Option<Vec<OscMessage>>>,
    received: u32,
}

/// Decodes the datagrams of one profile into frames. Feed it every datagram received;
/// malformed ones return an error (and are counted) without disturbing other frames.
pub struct Decoder {
    pub(super) config: DecoderConfig,
    pub(super) names: ResolvedNames,
    pending: BTreeMap<u64, Pending>,
    unbundled: Option<Pending>,
    last_layout: Option<Arc<Layout>>,
    pub(super) stats: DecoderStats,
}

impl Decoder {
    /// A decoder for `config`. Errors if the namespace or name map is invalid.
    pub fn new(config: DecoderConfig) -> Result<Decoder> {
        Decoder::with_matching(config, NameMatching::Configured)
    }

    /// A decoder for `config` that recognises shape names as `matching` says
    /// ([`NameMatching::AnySet`]: also the names of every [`super::NameTable`], so a stream sent
    /// with `vrm0` names decodes without knowing that). Otherwise the same as [`Decoder::new`].
    pub fn with_matching(config: DecoderConfig, matching: NameMatching) -> Result<Decoder> {
        if let Some(ns) = &config.namespace {
            validate_namespace(ns)?;
        }
        let names = config.names.resolve()?.with_matching(matching);
        Ok(Decoder {
            config,
            names,
            pending: BTreeMap::new(),
            unbundled: None,
            last_layout: None,
            stats: DecoderStats::default(),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Decode one datagram. Returns the frame it completes, if any.
    pub fn push(&mut self, datagram: &[u8]) -> Result<Option<DecodedFrame>> {
        self.stats.datagrams += 1;
        let r = decode_packet(datagram).and_then(|p| self.push_inner(p));
        self.count(r)
    }

    /// [`Decoder::push`] of a datagram already decoded by [`decode_packet`].
    pub(super) fn push_parsed(&mut self, packet: OscPacket) -> Result<Option<DecodedFrame>> {
        self.stats.datagrams += 1;
        let r = self.push_inner(packet);
        self.count(r)
    }

    fn count(&mut self, r: Result<Option<DecodedFrame>>) -> Result<Option<DecodedFrame>> {
        match r {
            Ok(Some(f)) => {
                self.stats.frames += 1;
                Ok(Some(f))
            }
            Ok(None) => Ok(None),
            Err(e) => {
                self.stats.malformed += 1;
                Err(e)
            }
        }
    }

    fn push_inner(&mut self, packet: OscPacket) -> Result<Option<DecodedFrame>> {
        match packet {
            OscPacket::Bundle(b) => {
                let mut messages = Vec::with_capacity(b.content.len());
                for p in b.content {
                    match p {
                        OscPacket::Message(m) => messages.push(m),
                        OscPacket::Bundle(_) => {
                            return Err(Error::Malformed(
                                "nested bundles are not part of the facecast profiles".into(),
                            ))
                        }
                    }
                }
                if messages.is_empty() {
                    return Err(Error::Malformed("empty bundle".into()));
                }
                let rest = messages.split_off(1);
                let first = &messages[0];
                let namespace = self.header_namespace(&first.addr)?.ok_or_else(|| {
                    Error::Malformed(format!(
                        "a bundle must start with the frame header, found {}",
                        first.addr
                    ))
                })?;
                let header = Header::parse(first)?;
                if header.count as usize != rest.len() {
                    return Err(Error::Malformed(format!(
                        "frame {} part {}: header announces {} messages, the bundle has {}",
                        header.index,
                        header.part,
                        header.count,
                        rest.len()
                    )));
                }
                self.check_no_header(&rest)?;
                self.add_part(header, Some(b.timetag.into()), namespace, rest)
            }
            OscPacket::Message(m) => {
                if let Some(namespace) = self.header_namespace(&m.addr)? {
                    let header = Header::parse(&m)?;
                    if header.part != 0 || header.count != 0 {
                        return Err(Error::Malformed(format!(
                            "{}: a bare header must be part 0 with count 0, found part {} count {}",
                            m.addr, header.part, header.count
                        )));
                    }
                    if self.unbundled.take().is_some() {
                        self.stats.incomplete += 1;
                    }
                    let mut p = Pending {
                        header,
                        tag: None,
                        namespace,
                        parts: Vec::new(),
                        received: 1,
                    };
                    if header.parts == 1 {
                        return self.finish(&mut p).map(Some);
                    }
                    p.parts.push(Some(Vec::new()));
                    self.unbundled = Some(p);
                    return Ok(None);
                }
                let mut p = self.unbundled.take().ok_or_else(|| {
                    Error::Malformed(format!(
                        "{} arrived outside a frame (no frame header before it)",
                        m.addr
                    ))
                })?;
                p.parts.push(Some(vec![m]));
                p.received += 1;
                if p.received == p.header.parts {
                    return self.finish(&mut p).map(Some);
                }
                self.unbundled = Some(p);
                Ok(None)
            }
        }
    }

    /// Whether an unbundled frame is being collected (its header came, parts are missing).
    pub(super) fn collecting_unbundled(&self) -> bool {
        self.unbundled.is_some()
    }

    /// `Ok(Some(ns))` if `addr` is a frame header address (`ns` is the flame/arkit namespace).
    pub(super) fn header_namespace(&self, addr: &str) -> Result<Option<Option<String>>> {
        match self.config.profile {
            Profile::Vmc => Ok((addr == vmc::HEADER_ADDR).then_some(None)),
            Profile::Flame | Profile::Arkit => {
                let Some(ns) = addr.strip_suffix("/frame") else {
                    return Ok(None);
                };
                if let Some(want) = &self.config.namespace {
                    if ns != want {
                        return Err(Error::Malformed(format!(
                            "frame header {addr} is not in the namespace {want}"
                        )));
                    }
                }
                validate_namespace(ns).map_err(|e| Error::Malformed(e.to_string()))?;
                Ok(Some(Some(ns.to_string())))
            }
        }
    }

    fn check_no_header(&self, rest: &[OscMessage]) -> Result<()> {
        for m in rest {
            if self.header_namespace(&m.addr).ok().flatten().is_some() {
                return Err(Error::Malformed(format!(
                    "{}: a second frame header in one bundle",
                    m.addr
                )));
            }
        }
        Ok(())
    }

    fn add_part(
        &mut self,
        header: Header,
        tag: Option<NtpTime>,
        namespace: Option<String>,
        messages: Vec<OscMessage>,
    ) -> Result<Option<DecodedFrame>> {
        if !self.pending.contains_key(&header.index) {
            if self.pending.len() >= MAX_PENDING {
                self.pending.pop_first();
                self.stats.incomplete += 1;
            }
            self.pending.insert(
                header.index,
                Pending {
                    header,
                    tag,
                    namespace: namespace.clone(),
                    parts: vec![None; header.parts as usize],
                    received: 0,
                },
            );
        }
        let p = self
            .pending
            .get_mut(&header.index)
            .ok_or_else(|| Error::Malformed("internal: pending frame vanished".into()))?;
        if p.header.parts != header.parts
            || p.header.time.to_bits() != header.time.to_bits()
            || p.tag != tag
            || p.namespace != namespace
        {
            return Err(Error::Malformed(format!(
                "frame {}: part {} disagrees with earlier parts (parts, time, time tag or namespace)",
                header.index, header.part
            )));
        }
        let slot = &mut p.parts[header.part as usize];
        if slot.is_some() {
            return Err(Error::Malformed(format!(
                "frame {}: part {} received twice",
                header.index, header.part
            )));
        }
        *slot = Some(messages);
        p.received += 1;
        if p.received < p.header.parts {
            return Ok(None);
        }
        let mut p = self
            .pending
            .remove(&header.index)
            .ok_or_else(|| Error::Malformed("internal: pending frame vanished".into()))?;
        self.finish(&mut p).map(Some)
    }

    fn finish(&mut self, p: &mut Pending) -> Result<DecodedFrame> {
        let messages: Vec<OscMessage> = p.parts.drain(..).flatten().flatten().collect();
        let ns = p.namespace.as_deref().unwrap_or_default();
        let (groups, values) = match self.config.profile {
            Profile::Flame => flame::decode(ns, &messages)?,
            Profile::Arkit => arkit::decode(ns, &self.names, &messages)?,
            Profile::Vmc => vmc::decode(&self.names, &messages)?,
        };
        if groups.is_empty() {
            return Err(Error::Malformed(format!(
                "frame {} carries no channel groups",
                p.header.index
            )));
        }
        let layout = Layout::new(groups).map_err(|e| Error::Malformed(e.to_string()))?;
        let layout = match &self.last_layout {
            Some(l) if **l == layout => l.clone(),
            _ => {
                let l = Arc::new(layout);
                self.last_layout = Some(l.clone());
                l
            }
        };
        let frame = Frame::new(layout, p.header.index, p.header.time as f64, values)
            .map_err(|e| Error::Malformed(e.to_string()))?;
        Ok(DecodedFrame {
            frame,
            time_tag: p.tag,
            namespace: p.namespace.clone(),
            parts: p.header.parts,
        })
    }
}
