//! Datagrams → frames, reassembling frames that were split over several datagrams
//! ([`Decoder`], facecast's own streams: frame header required). Streams of other senders go
//! through [`super::LenientDecoder`].
//!
//! Reassembly memory is bounded whatever arrives: at most [`MAX_PENDING`] incomplete frames,
//! each of at most [`MAX_FRAME_PARTS`] parts, and at most [`MAX_PENDING_BYTES`] held for them
//! all. Beyond that the incomplete frames that started first are dropped (and counted as
//! incomplete). A part whose frame index matches an incomplete frame but which does not belong
//! to it (other part count, time, time tag or namespace, or a different part in a slot already
//! filled: a restarted stream, or stale parts) replaces that frame instead of being rejected.
//!
//! Streams ([`super::stream`]): per namespace the stream id seen last is current; datagrams of
//! a stream it replaced are dropped (counted as [`DecoderStats::superseded`]), and so are the
//! replaced stream's incomplete frames.

use std::collections::BTreeMap;
use std::sync::Arc;

use rosc::{OscMessage, OscPacket, OscType};

use super::config::{validate_namespace, DecoderConfig, Profile};
use super::names::{NameMatching, ResolvedNames};
use super::ntp::NtpTime;
use super::packet::{decode_packet, Header};
use super::stream::{StreamTracker, StreamVerdict};
use super::{arkit, flame, vmc};
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::Layout;

/// Most frames kept waiting for missing parts; the one that started first is dropped beyond
/// this.
pub const MAX_PENDING: usize = 8;

/// Most parts (datagrams) a frame may announce for reassembly; a frame announcing more is
/// rejected. facecast splits a frame into a few parts except for `flame` vertices: 5023 FLAME
/// vertices with every other group (50 expressions, rotations, eyes, 52 ARKit weights) at the
/// smallest datagram size, 576 bytes, take 170 parts bundled and 147 unbundled under the
/// default namespace `/facecast/default`, and at most 318 under any namespace (bundled, one of
/// 119–121 bytes); at the default 1472 bytes at most 89 (tested below). Memory is bounded by
/// [`MAX_PENDING_BYTES`], not by this.
pub const MAX_FRAME_PARTS: u32 = 320;

/// Most bytes the messages of all incomplete frames may hold together (as decoded: each
/// argument is a `rosc::OscType`, 32 bytes on 64-bit targets). A 5023-vertex frame holds about
/// 0.5 MB, so this keeps eight of them.
pub const MAX_PENDING_BYTES: usize = 4 << 20;

/// Memory held by a decoded message (its struct, address and arguments).
fn message_bytes(m: &OscMessage) -> usize {
    let heap: usize = m
        .args
        .iter()
        .map(|a| match a {
            OscType::String(s) => s.capacity(),
            OscType::Blob(b) => b.capacity(),
            _ => 0,
        })
        .sum();
    std::mem::size_of::<OscMessage>()
        + m.addr.capacity()
        + m.args.capacity() * std::mem::size_of::<OscType>()
        + heap
}

fn messages_bytes(messages: &[OscMessage]) -> usize {
    messages.iter().map(message_bytes).sum()
}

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
    /// The sender's stream id (`None` from senders that send none): frame indices compare
    /// within one stream only.
    pub stream: Option<u32>,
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
    /// Frames dropped because their remaining parts never came (or their stream was replaced
    /// before they did).
    pub incomplete: u64,
    /// Datagrams dropped because their stream had been replaced by a newer one on the same
    /// namespace (the tail of a stopped stream, still in flight).
    pub superseded: u64,
    /// Streams that started (distinct stream ids, each counted when it first became current).
    pub streams: u64,
}

struct Pending {
    header: Header,
    tag: Option<NtpTime>,
    namespace: Option<String>,
    parts: Vec<Option<Vec<OscMessage>>>,
    received: u32,
    /// Memory its messages hold ([`message_bytes`]).
    bytes: usize,
    /// When it started, in frames started by this decoder (the lowest is evicted first).
    seq: u64,
}

/// [`Header::parse`], and at most [`MAX_FRAME_PARTS`] parts.
fn parse_header(m: &OscMessage) -> Result<Header> {
    let h = Header::parse(m)?;
    if h.parts > MAX_FRAME_PARTS {
        return Err(Error::Malformed(format!(
            "{}: frame {} announces {} parts, more than the {MAX_FRAME_PARTS} a frame may have",
            m.addr, h.index, h.parts
        )));
    }
    Ok(h)
}

/// Decodes the datagrams of one profile into frames. Feed it every datagram received;
/// malformed ones return an error (and are counted) without disturbing other frames.
pub struct Decoder {
    pub(super) config: DecoderConfig,
    pub(super) names: ResolvedNames,
    pending: BTreeMap<u64, Pending>,
    unbundled: Option<Pending>,
    /// Messages still to skip of an unbundled frame of a superseded stream (they carry no
    /// header of their own).
    skipping_unbundled: u32,
    streams: StreamTracker,
    /// Bytes held by `pending` and `unbundled` together.
    held: usize,
    /// Frames started so far (the next [`Pending::seq`]).
    started: u64,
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
            skipping_unbundled: 0,
            streams: StreamTracker::default(),
            held: 0,
            started: 0,
            last_layout: None,
            stats: DecoderStats::default(),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> DecoderStats {
        self.stats
    }

    /// Bytes the messages of incomplete frames hold now (at most [`MAX_PENDING_BYTES`]).
    pub fn pending_bytes(&self) -> usize {
        self.held
    }

    /// Incomplete frames waiting for parts now (bundled ones, and the unbundled frame being
    /// collected).
    pub fn pending_frames(&self) -> usize {
        self.pending.len() + usize::from(self.unbundled.is_some())
    }

    fn next_seq(&mut self) -> u64 {
        self.started += 1;
        self.started
    }

    /// Drops the bundled incomplete frame that started first, except `keep`; false if none.
    fn evict_oldest(&mut self, keep: Option<u64>) -> bool {
        let oldest = self
            .pending
            .iter()
            .filter(|(k, _)| Some(**k) != keep)
            .min_by_key(|(_, p)| p.seq)
            .map(|(k, _)| *k);
        match oldest.and_then(|k| self.pending.remove(&k)) {
            Some(p) => {
                self.held -= p.bytes;
                self.stats.incomplete += 1;
                true
            }
            None => false,
        }
    }

    /// Drops the unbundled frame being collected, if any.
    fn drop_unbundled(&mut self) {
        if let Some(p) = self.unbundled.take() {
            self.held -= p.bytes;
            self.stats.incomplete += 1;
        }
    }

    /// Makes room for `bytes` more, evicting incomplete frames that started first (never
    /// `keep`). False if even then they would not fit.
    fn make_room(&mut self, bytes: usize, keep: Option<u64>) -> bool {
        while self.held + bytes > MAX_PENDING_BYTES {
            if !self.evict_oldest(keep) {
                return false;
            }
        }
        true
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
                let header = parse_header(first)?;
                if !self.admit(&header, &namespace) {
                    return Ok(None);
                }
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
                    let header = parse_header(&m)?;
                    if header.part != 0 || header.count != 0 {
                        return Err(Error::Malformed(format!(
                            "{}: a bare header must be part 0 with count 0, found part {} count {}",
                            m.addr, header.part, header.count
                        )));
                    }
                    self.drop_unbundled();
                    self.skipping_unbundled = 0;
                    if !self.admit(&header, &namespace) {
                        self.skipping_unbundled = header.parts - 1;
                        return Ok(None);
                    }
                    let seq = self.next_seq();
                    let mut p = Pending {
                        header,
                        tag: None,
                        namespace,
                        parts: Vec::new(),
                        received: 1,
                        bytes: 0,
                        seq,
                    };
                    if header.parts == 1 {
                        return self.finish(&mut p).map(Some);
                    }
                    p.parts.push(Some(Vec::new()));
                    self.unbundled = Some(p);
                    return Ok(None);
                }
                if self.skipping_unbundled > 0 {
                    self.skipping_unbundled -= 1;
                    self.stats.superseded += 1;
                    return Ok(None);
                }
                let Some(index) = self.unbundled.as_ref().map(|p| p.header.index) else {
                    return Err(Error::Malformed(format!(
                        "{} arrived outside a frame (no frame header before it)",
                        m.addr
                    )));
                };
                let bytes = message_bytes(&m);
                if !self.make_room(bytes, None) {
                    self.drop_unbundled();
                    return Err(Error::Malformed(format!(
                        "frame {index}: its parts would hold more than {MAX_PENDING_BYTES} bytes; \
                         dropped"
                    )));
                }
                let mut p = self.unbundled.take().expect("checked above");
                p.parts.push(Some(vec![m]));
                p.received += 1;
                p.bytes += bytes;
                self.held += bytes;
                if p.received == p.header.parts {
                    self.held -= p.bytes;
                    return self.finish(&mut p).map(Some);
                }
                self.unbundled = Some(p);
                Ok(None)
            }
        }
    }

    /// Whether an unbundled frame is being collected (its header came, parts are missing).
    pub(super) fn collecting_unbundled(&self) -> bool {
        self.unbundled.is_some() || self.skipping_unbundled > 0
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

    /// The stream rule for a header: false (and counted) if its stream was superseded; when it
    /// starts a stream, the incomplete frames of the stream it replaces are dropped.
    fn admit(&mut self, header: &Header, namespace: &Option<String>) -> bool {
        match self.streams.check(namespace.as_deref(), header.stream) {
            StreamVerdict::Current => true,
            StreamVerdict::Superseded => {
                self.stats.superseded += 1;
                false
            }
            StreamVerdict::Started { replaced } => {
                self.stats.streams += 1;
                if let Some(old) = replaced {
                    let stale =
                        |p: &Pending| p.header.stream == Some(old) && p.namespace == *namespace;
                    let keys: Vec<u64> = self
                        .pending
                        .iter()
                        .filter(|(_, p)| stale(p))
                        .map(|(k, _)| *k)
                        .collect();
                    for k in keys {
                        self.replace(k);
                    }
                    if self.unbundled.as_ref().is_some_and(stale) {
                        self.drop_unbundled();
                    }
                }
                true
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
        let bytes = messages_bytes(&messages);
        if let Some(p) = self.pending.get(&header.index) {
            let other_frame = p.header.parts != header.parts
                || p.header.stream != header.stream
                || p.header.time.to_bits() != header.time.to_bits()
                || p.tag != tag
                || p.namespace != namespace;
            match p.parts.get(header.part as usize).and_then(Option::as_ref) {
                Some(earlier) if !other_frame && *earlier == messages => {
                    return Err(Error::Malformed(format!(
                        "frame {}: part {} received twice",
                        header.index, header.part
                    )));
                }
                // A newer frame with this index (a restarted stream) or stale parts of an old
                // one: the incomplete frame is dropped and this part starts the new one.
                Some(_) => self.replace(header.index),
                None if other_frame => self.replace(header.index),
                None => {}
            }
        }
        if !self.pending.contains_key(&header.index) {
            while self.pending.len() >= MAX_PENDING {
                self.evict_oldest(None);
            }
            let seq = self.next_seq();
            self.pending.insert(
                header.index,
                Pending {
                    header,
                    tag,
                    namespace,
                    parts: vec![None; header.parts as usize],
                    received: 0,
                    bytes: 0,
                    seq,
                },
            );
        }
        if !self.make_room(bytes, Some(header.index)) {
            // This frame alone would hold too much: drop it.
            if let Some(p) = self.pending.remove(&header.index) {
                self.held -= p.bytes;
                self.stats.incomplete += 1;
            }
            return Err(Error::Malformed(format!(
                "frame {}: its parts would hold more than {MAX_PENDING_BYTES} bytes; dropped",
                header.index
            )));
        }
        let p = self
            .pending
            .get_mut(&header.index)
            .ok_or_else(|| Error::Malformed("internal: pending frame vanished".into()))?;
        p.parts[header.part as usize] = Some(messages);
        p.received += 1;
        p.bytes += bytes;
        self.held += bytes;
        if p.received < p.header.parts {
            return Ok(None);
        }
        let mut p = self
            .pending
            .remove(&header.index)
            .ok_or_else(|| Error::Malformed("internal: pending frame vanished".into()))?;
        self.held -= p.bytes;
        self.finish(&mut p).map(Some)
    }

    /// Drops the incomplete frame `index` (counted as incomplete).
    fn replace(&mut self, index: u64) {
        if let Some(p) = self.pending.remove(&index) {
            self.held -= p.bytes;
            self.stats.incomplete += 1;
        }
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
            stream: p.header.stream,
        })
    }
}

#[cfg(test)]
mod tests {
    use rosc::{OscBundle, OscTime};

    use super::*;
    use crate::layout::Group;
    use crate::osc::{Encoder, OscConfig, Packing};

    const NS: &str = "/facecast/default";

    /// A bundled part of frame `index` as a hostile or stale sender makes it: the header, then
    /// one `<ns>/arkit` message of `floats` floats.
    fn part(index: u32, part: u32, parts: u32, floats: usize) -> Vec<u8> {
        let header = OscMessage {
            addr: format!("{NS}/frame"),
            args: vec![
                OscType::Int(index as i32),
                OscType::Float(index as f32 / 30.0),
                OscType::Int(part as i32),
                OscType::Int(parts as i32),
                OscType::Int(1),
            ],
        };
        let body = OscMessage {
            addr: format!("{NS}/arkit"),
            args: vec![OscType::Float(0.5); floats],
        };
        rosc::encoder::encode(&OscPacket::Bundle(OscBundle {
            timetag: OscTime::from((0, 1)),
            content: vec![OscPacket::Message(header), OscPacket::Message(body)],
        }))
        .unwrap()
    }

    fn arkit_frame(layout: &Arc<Layout>, index: u64, v: f32) -> Frame {
        Frame::new(layout.clone(), index, index as f64 / 30.0, vec![v; 52]).unwrap()
    }

    /// Frames 0–7 of a good stream, decoded: each must come out.
    fn good_frames_decode(dec: &mut Decoder) {
        let enc = Encoder::new(OscConfig::arkit()).unwrap();
        let layout = Arc::new(Layout::new(vec![Group::Arkit]).unwrap());
        let mut got = vec![];
        for k in 0..8 {
            for d in enc
                .encode(&arkit_frame(&layout, k, 0.25), NtpTime::IMMEDIATELY)
                .unwrap()
            {
                if let Some(f) = dec.push(&d).unwrap() {
                    got.push(f.frame.index());
                }
            }
        }
        assert_eq!(got, (0..8).collect::<Vec<_>>());
    }

    #[test]
    fn frames_announcing_too_many_parts_are_refused_and_hold_nothing() {
        // The measured attack: 8 frames × 4095 of 4096 parts.
        let mut dec = Decoder::new(OscConfig::arkit().decoder()).unwrap();
        for index in 0..8 {
            let template = part(index, 0, 4096, 1);
            let at = find_part_offset(&template);
            for p in 0..4095i32 {
                let mut d = template.clone();
                // The header's `part` argument: patch the bytes rather than re-encode.
                d[at..at + 4].copy_from_slice(&p.to_be_bytes());
                let e = dec.push(&d).unwrap_err().to_string();
                assert!(e.contains("4096 parts") && e.contains("320"), "{e}");
            }
        }
        assert_eq!(dec.pending_bytes(), 0);
        assert_eq!(dec.pending_frames(), 0);
        good_frames_decode(&mut dec);
    }

    /// Offset of the header's `part` argument in a datagram made by [`part`].
    fn find_part_offset(d: &[u8]) -> usize {
        let a = part(0, 0x1234_5678, 0x7fff_ffff, 1);
        assert_eq!(a.len(), d.len());
        a.windows(4)
            .position(|w| w == 0x1234_5678i32.to_be_bytes())
            .unwrap()
    }

    #[test]
    fn stale_parts_are_bounded_in_bytes_and_newer_frames_replace_them() {
        // 8 frames × 319 of 320 parts of 16 kB each would hold about 330 MB decoded.
        let mut dec = Decoder::new(OscConfig::arkit().decoder()).unwrap();
        let mut most = 0;
        for index in 0..8 {
            for p in 0..319 {
                // A frame that alone would pass the bound is dropped (and may start again).
                match dec.push(&part(index, p, 320, 4000)) {
                    Ok(f) => assert!(f.is_none()),
                    Err(e) => assert!(e.to_string().contains("would hold more than"), "{e}"),
                }
                most = most.max(dec.pending_bytes());
            }
        }
        assert!(most <= MAX_PENDING_BYTES, "{most} bytes held");
        assert!(dec.pending_bytes() > MAX_PENDING_BYTES / 2);
        // The stale frames 0–7 (320 parts) do not reject the good frames 0–7 (1 part).
        good_frames_decode(&mut dec);
        assert!(dec.pending_bytes() <= MAX_PENDING_BYTES);
    }

    #[test]
    fn a_restarted_stream_replaces_a_stale_frame_with_the_same_index() {
        let layout =
            Arc::new(Layout::new(vec![Group::Arkit, Group::Vertices { count: 400 }]).unwrap());
        let frame = |v: f32| {
            let mut values = vec![v; 52];
            values.extend(std::iter::repeat_n(v, 1200));
            Frame::new(layout.clone(), 3, 0.1, values).unwrap()
        };
        let enc = Encoder::new(OscConfig::flame()).unwrap();
        let old = enc.encode(&frame(0.25), NtpTime::IMMEDIATELY).unwrap();
        let new = enc.encode(&frame(0.75), NtpTime::IMMEDIATELY).unwrap();
        assert!(old.len() > 2 && old.len() == new.len());
        let mut dec = Decoder::new(OscConfig::flame().decoder()).unwrap();
        // The old frame 3 lost its last part; the restarted stream's frame 3 comes whole.
        for d in &old[..old.len() - 1] {
            assert!(dec.push(d).unwrap().is_none());
        }
        let mut out = None;
        for d in &new {
            if let Some(f) = dec.push(d).unwrap() {
                out = Some(f);
            }
        }
        let f = out.expect("the new frame 3 decodes");
        assert!(f.frame.values().iter().all(|v| *v == 0.75));
        assert_eq!(dec.stats().incomplete, 1);
        assert_eq!(dec.pending_bytes(), 0);
        // An identical duplicate part is still an error.
        dec.push(&new[0]).unwrap();
        let e = dec.push(&new[0]).unwrap_err().to_string();
        assert!(e.contains("received twice"), "{e}");
    }

    /// Frames 0..n of one stream of `enc`, as datagrams (`v` in every weight).
    fn stream_datagrams(enc: &Encoder, n: u64, v: f32) -> Vec<Vec<Vec<u8>>> {
        let layout = Arc::new(Layout::new(vec![Group::Arkit]).unwrap());
        (0..n)
            .map(|k| {
                enc.encode(&arkit_frame(&layout, k, v), NtpTime::IMMEDIATELY)
                    .unwrap()
            })
            .collect()
    }

    #[test]
    fn a_restarted_stream_is_told_apart_and_the_old_tail_is_dropped() {
        for packing in [Packing::Bundled, Packing::Unbundled] {
            let mut cfg = OscConfig::arkit();
            cfg.packing = packing;
            let mut enc = Encoder::new(cfg.clone()).unwrap();
            let old = stream_datagrams(&enc, 6, 0.25);
            enc.set_stream(enc.stream().wrapping_add(1));
            let new = stream_datagrams(&enc, 3, 0.75);
            let mut dec = Decoder::new(cfg.decoder()).unwrap();
            let mut got = vec![];
            let mut push = |d: &[u8], dec: &mut Decoder| {
                if let Some(f) = dec.push(d).unwrap() {
                    got.push((f.stream, f.frame.index(), f.frame.values()[0]));
                }
            };
            // The old stream's frames 0–3; its 4 and 5 were still being paced out when the
            // new stream (frames 0–2 again) started, and arrive interleaved with it.
            for f in &old[..4] {
                f.iter().for_each(|d| push(d, &mut dec));
            }
            for (a, b) in new.iter().zip(&old[4..]) {
                a.iter().for_each(|d| push(d, &mut dec));
                b.iter().for_each(|d| push(d, &mut dec));
            }
            new[2].iter().for_each(|d| push(d, &mut dec));
            let (s_old, s_new) = (Some(enc.stream() - 1), Some(enc.stream()));
            let want: Vec<_> = (0..4)
                .map(|k| (s_old, k, 0.25))
                .chain((0..3).map(|k| (s_new, k, 0.75)))
                .collect();
            assert_eq!(got, want, "{packing:?}");
            let st = dec.stats();
            assert_eq!(st.streams, 2);
            let per_frame = old[4].len() as u64;
            assert_eq!(st.superseded, 2 * per_frame, "{packing:?}");
            assert_eq!((st.malformed, st.incomplete), (0, 0));
        }
    }

    #[test]
    fn a_replaced_streams_incomplete_frames_are_dropped() {
        let layout =
            Arc::new(Layout::new(vec![Group::Arkit, Group::Vertices { count: 400 }]).unwrap());
        let frame =
            |k: u64| Frame::new(layout.clone(), k, k as f64 / 30.0, vec![0.5; 52 + 1200]).unwrap();
        let mut enc = Encoder::new(OscConfig::flame()).unwrap();
        let old = enc.encode(&frame(9), NtpTime::IMMEDIATELY).unwrap();
        enc.set_stream(enc.stream().wrapping_add(1));
        let new = enc.encode(&frame(0), NtpTime::IMMEDIATELY).unwrap();
        let mut dec = Decoder::new(OscConfig::flame().decoder()).unwrap();
        assert!(dec.push(&old[0]).unwrap().is_none());
        assert!(dec.pending_bytes() > 0);
        assert!(dec.push(&new[0]).unwrap().is_none());
        // Frame 9 of the old stream will never complete: it was dropped when the new one began.
        assert_eq!(dec.stats().incomplete, 1);
        for d in &old[1..] {
            assert!(dec.push(d).unwrap().is_none());
        }
        let f = new[1..].iter().find_map(|d| dec.push(d).unwrap()).unwrap();
        assert_eq!(f.frame.index(), 0);
        assert_eq!(dec.pending_bytes(), 0);
        assert_eq!(dec.stats().superseded, old.len() as u64 - 1);
    }

    #[test]
    fn headers_without_a_stream_id_still_decode() {
        // A sender of before the stream id: five header arguments.
        let mut dec = Decoder::new(OscConfig::arkit().decoder()).unwrap();
        let f = dec.push(&part(4, 0, 1, 52)).unwrap().unwrap();
        assert_eq!((f.frame.index(), f.stream), (4, None));
        assert_eq!(dec.stats().streams, 0);
    }

    /// The largest frame facecast sends: 5023 vertices and every other group.
    fn largest_frame() -> Frame {
        let layout = Arc::new(
            Layout::new(vec![
                Group::Expression { count: 50 },
                Group::Global,
                Group::Neck,
                Group::Jaw,
                Group::Eyes,
                Group::Arkit,
                Group::Vertices { count: 5023 },
            ])
            .unwrap(),
        );
        let n = layout.len();
        Frame::new(layout, 7, 0.25, (0..n).map(|i| i as f32 * 1e-3).collect()).unwrap()
    }

    fn parts_for(namespace_len: usize, max_datagram: usize, packing: Packing) -> Option<usize> {
        let character = "c".repeat(namespace_len - "/facecast/".len());
        let mut cfg = OscConfig::flame().with_character(&character);
        cfg.max_datagram = max_datagram;
        cfg.packing = packing;
        let enc = Encoder::new(cfg).ok()?;
        enc.encode(&largest_frame(), NtpTime::IMMEDIATELY)
            .ok()
            .map(|d| d.len())
    }

    #[test]
    fn the_part_cap_is_above_what_facecast_sends() {
        // The documented figures of MAX_FRAME_PARTS.
        let most = |m| {
            (NS.len()..=256)
                .flat_map(|l| [Packing::Bundled, Packing::Unbundled].map(|p| parts_for(l, m, p)))
                .flatten()
                .max()
        };
        assert_eq!(parts_for(NS.len(), 576, Packing::Bundled), Some(170));
        assert_eq!(parts_for(NS.len(), 576, Packing::Unbundled), Some(147));
        // Over every namespace length (1472 bytes: 89 at 254–256 bytes; 576: 318 at 119–121).
        assert_eq!(most(1472), Some(89));
        assert_eq!(most(576), Some(318));
        assert!(most(576).unwrap() < MAX_FRAME_PARTS as usize);
        // And such a frame decodes, both ways.
        for packing in [Packing::Bundled, Packing::Unbundled] {
            let mut cfg = OscConfig::flame();
            cfg.max_datagram = 576;
            cfg.packing = packing;
            let enc = Encoder::new(cfg.clone()).unwrap();
            let mut dec = Decoder::new(cfg.decoder()).unwrap();
            let frame = largest_frame();
            let out: Vec<DecodedFrame> = enc
                .encode(&frame, NtpTime::IMMEDIATELY)
                .unwrap()
                .iter()
                .filter_map(|d| dec.push(d).unwrap())
                .collect();
            assert_eq!(out.len(), 1);
            assert_eq!(out[0].frame.values(), frame.values());
        }
    }
}
