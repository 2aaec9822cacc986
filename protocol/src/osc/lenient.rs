//! Header-optional decoding ([`LenientDecoder`]), for streams of other senders (VMC Performers,
//! ARKit apps) mixed with facecast's own, which are decoded strictly by [`super::Decoder`].

use std::sync::Arc;

use rosc::{OscMessage, OscPacket, OscType};

use super::config::{DecoderConfig, Profile};
use super::decoder::{DecodedFrame, Decoder};
use super::names::{NameMatching, ShapeMatch};
use super::ntp::NtpTime;
use super::packet::{decode_packet, type_tags, Header};
use super::vmc;
use crate::arkit::ARKIT_COUNT;
use crate::error::{Error, Result};
use crate::frame::Frame;
use crate::layout::{Group, GroupKind, Layout};

/// Most problems described per datagram by [`LenientDecoder::push`]; further ones are only
/// counted (in [`Received::more_problems`] and [`LenientStats`]).
pub const MAX_PROBLEMS_PER_DATAGRAM: usize = 8;
/// Most distinct unmapped shape names a [`LenientDecoder`] remembers; occurrences of further
/// names are only counted.
pub const MAX_UNMAPPED_NAMES: usize = 64;
/// Longest unmapped shape name remembered, in bytes (longer names are cut).
pub const MAX_NAME_BYTES: usize = 64;
/// Longest problem description, in bytes (sender-chosen addresses and names are cut).
const MAX_DETAIL_BYTES: usize = 240;

/// Why part of a datagram could not be read by a [`LenientDecoder`].
#[derive(Clone, Copy, Debug, PartialEq, Eq, Hash, PartialOrd, Ord)]
pub enum ProblemKind {
    /// Not an OSC packet: length, truncation, bundle framing, nesting, bad type tags.
    NotOsc,
    /// A datagram with facecast's frame header that the strict [`Decoder`] rejected (header,
    /// parts, unknown or missing shapes, …); such frames are decoded exactly as by [`Decoder`].
    FacecastFrame,
    /// A message without facecast's frame header in the `flame` profile (facecast's own, which
    /// always has one).
    MissingHeader,
    /// An address the profile does not know (`vmc`: outside `/VMC/`; `arkit`: neither
    /// `<ns>/arkit` nor `<ns>/arkit/<name>`), or outside the namespace asked for.
    UnknownAddress,
    /// Wrong argument types or count.
    BadArguments,
    /// A NaN or infinite value.
    NonFinite,
    /// A `Neck` or `Head` bone rotation that is not a unit quaternion.
    BadRotation,
    /// A frame closed with nothing to show: `/VMC/Ext/Blend/Apply` after no blendshape value and
    /// no `Neck`/`Head` bone, or a bundle of per-shape ARKit messages of which no name has an
    /// ARKit slot.
    EmptyFrame,
}

impl ProblemKind {
    /// Every kind, in the order of [`LenientStats::problems`].
    pub const ALL: [ProblemKind; 8] = [
        ProblemKind::NotOsc,
        ProblemKind::FacecastFrame,
        ProblemKind::MissingHeader,
        ProblemKind::UnknownAddress,
        ProblemKind::BadArguments,
        ProblemKind::NonFinite,
        ProblemKind::BadRotation,
        ProblemKind::EmptyFrame,
    ];

    /// Short name: `not-osc`, `facecast-frame`, `missing-header`, `unknown-address`,
    /// `bad-arguments`, `non-finite`, `bad-rotation`, `empty-frame`.
    pub fn name(self) -> &'static str {
        match self {
            ProblemKind::NotOsc => "not-osc",
            ProblemKind::FacecastFrame => "facecast-frame",
            ProblemKind::MissingHeader => "missing-header",
            ProblemKind::UnknownAddress => "unknown-address",
            ProblemKind::BadArguments => "bad-arguments",
            ProblemKind::NonFinite => "non-finite",
            ProblemKind::BadRotation => "bad-rotation",
            ProblemKind::EmptyFrame => "empty-frame",
        }
    }
}

impl std::fmt::Display for ProblemKind {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        f.write_str(self.name())
    }
}

/// Something a [`LenientDecoder`] could not read, with a short reason naming the address,
/// argument or shape.
#[derive(Clone, Debug, PartialEq, Eq)]
pub struct Problem {
    /// What kind of problem.
    pub kind: ProblemKind,
    /// What exactly (at most a few hundred bytes).
    pub detail: String,
}

impl std::fmt::Display for Problem {
    fn fmt(&self, f: &mut std::fmt::Formatter<'_>) -> std::fmt::Result {
        write!(f, "{}: {}", self.kind, self.detail)
    }
}

/// A frame decoded by a [`LenientDecoder`] and how it came.
#[derive(Clone, Debug, PartialEq)]
pub struct ReceivedFrame {
    /// The frame. With facecast's header, exactly what [`Decoder`] returns. Without it, the
    /// frame index is the decoder's running count of frames (0, 1, 2, … over every frame it
    /// returned), not a number from the sender; the time is the sender's `/VMC/Ext/T` if it
    /// sent one, else 0; the layout is `global` + `neck` (from the `Neck`/`Head` bones, a missing
    /// one as identity) and/or `arkit` (shapes that did not arrive are 0).
    pub decoded: DecodedFrame,
    /// Whether the frame came with facecast's frame header.
    pub with_header: bool,
    /// The sender's stream time: the header's, or `/VMC/Ext/T`; `None` when the sender gave
    /// none.
    pub sender_time: Option<f64>,
    /// ARKit shapes the frame carried values for (52 for facecast's frames with an `arkit`
    /// group, 0 without one).
    pub shapes: usize,
    /// Blendshape values in the frame whose names have no ARKit slot (see
    /// [`LenientDecoder::unmapped_names`]).
    pub unmapped: usize,
    /// Messages accepted and ignored while collecting the frame (`/VMC/Ext/Root/Pos`, `OK`, `T`,
    /// other bones, other `/VMC/...` addresses).
    pub ignored: usize,
}

/// What one datagram gave a [`LenientDecoder`].
#[derive(Clone, Debug, Default, PartialEq)]
pub struct Received {
    /// Frames the datagram completed (usually none or one).
    pub frames: Vec<ReceivedFrame>,
    /// What could not be read (at most [`MAX_PROBLEMS_PER_DATAGRAM`]).
    pub problems: Vec<Problem>,
    /// Problems beyond [`MAX_PROBLEMS_PER_DATAGRAM`], counted only.
    pub more_problems: usize,
}

/// Counters kept by a [`LenientDecoder`].
#[derive(Clone, Copy, Debug, Default, PartialEq, Eq)]
pub struct LenientStats {
    /// Datagrams pushed.
    pub datagrams: u64,
    /// Frames returned.
    pub frames: u64,
    /// Frames that came with facecast's frame header.
    pub with_header: u64,
    /// Frames that came without it (indices are the receiver's count).
    pub without_header: u64,
    /// Datagrams of which something could not be read.
    pub unreadable: u64,
    /// Messages accepted and ignored.
    pub ignored: u64,
    /// Blendshape values whose names have no ARKit slot.
    pub unmapped: u64,
    /// facecast frames dropped because their remaining parts never came.
    pub incomplete: u64,
    /// facecast datagrams dropped because their stream had been replaced
    /// ([`super::DecoderStats::superseded`]).
    pub superseded: u64,
    /// facecast streams that started ([`super::DecoderStats::streams`]).
    pub streams: u64,
    /// What could not be read, per [`ProblemKind`] in the order of [`ProblemKind::ALL`].
    pub problems: [u64; ProblemKind::ALL.len()],
}

impl LenientStats {
    /// How many problems of `kind` were seen.
    pub fn problem_count(&self, kind: ProblemKind) -> u64 {
        self.problems[kind as usize]
    }
}

/// Rank of how a shape's value was named: a shape's own name wins over a VRM0 alias.
const RANK_ALIAS: u8 = 1;
const RANK_NAME: u8 = 2;

/// A frame being collected without facecast's header (fixed size, whatever arrives).
struct Partial {
    values: [f32; ARKIT_COUNT],
    rank: [u8; ARKIT_COUNT],
    /// Blendshape messages (mapped or not).
    blend: usize,
    unmapped: usize,
    ignored: usize,
    neck: Option<[f32; 3]>,
    head: Option<[f32; 3]>,
    time: Option<f32>,
    tag: Option<NtpTime>,
    namespace: Option<String>,
    datagrams: u32,
    last_datagram: u64,
}

impl Partial {
    fn new() -> Partial {
        Partial {
            values: [0.0; ARKIT_COUNT],
            rank: [0; ARKIT_COUNT],
            blend: 0,
            unmapped: 0,
            ignored: 0,
            neck: None,
            head: None,
            time: None,
            tag: None,
            namespace: None,
            datagrams: 0,
            last_datagram: u64::MAX,
        }
    }

    fn shapes(&self) -> usize {
        self.rank.iter().filter(|r| **r > 0).count()
    }

    fn has_bones(&self) -> bool {
        self.neck.is_some() || self.head.is_some()
    }

    /// Note that datagram `n` (with time tag `tag`) contributed to the frame.
    fn touch(&mut self, n: u64, tag: Option<NtpTime>) {
        if self.last_datagram != n {
            self.last_datagram = n;
            self.datagrams += 1;
        }
        if self.tag.is_none() {
            self.tag = tag;
        }
    }

    /// Set shape `i` unless a better-named value for it is already there.
    fn set(&mut self, i: usize, value: f32, rank: u8) {
        if rank >= self.rank[i] {
            self.values[i] = value;
            self.rank[i] = rank;
        }
    }
}

/// Decodes facecast's own streams exactly as [`Decoder`] does (datagrams holding its frame
/// header, i.e. the profile's header address with `(i f i i i)` or `(i f i i i i)` arguments, and bare messages
/// continuing an unbundled facecast frame; multi-part reassembly) and, in the same stream,
/// frames of senders that send no facecast header:
///
/// - `vmc`: messages are collected until `/VMC/Ext/Blend/Apply` (or, for a frame with bones but
///   no blendshape values, the end of the bundle, or a bare bone message repeating a bone) and
///   make one frame. `/VMC/Ext/Blend/Val (s name)(f value)` names are matched as the decoder's
///   [`NameMatching`] says; names without an ARKit slot are counted as unmapped, not errors.
///   The `Neck` and `Head` bones give FLAME `global` and `neck` as in [`Decoder`]; other bones,
///   `/VMC/Ext/Root/Pos`, `OK`, `T` (whose time is kept), and every other `/VMC/...` address are
///   accepted and ignored.
/// - `arkit`: `<ns>/arkit` with 52 floats is one frame; per-shape `<ns>/arkit/<name> (f)`
///   messages are collected until the bundle ends, or (bare messages) until all 52 arrived or a
///   shape repeats.
/// - `flame`: facecast's own profile; messages without its header are reported.
///
/// Doubles are accepted where floats are expected. Whatever could not be read is reported per
/// datagram ([`Received::problems`]) and the rest of the datagram is still read; nothing stops
/// the decoder and nothing panics. Memory is bounded whatever arrives: a frame being collected
/// has a fixed size, and at most [`MAX_UNMAPPED_NAMES`] names of at most [`MAX_NAME_BYTES`]
/// bytes are remembered.
pub struct LenientDecoder {
    strict: Decoder,
    partial: Partial,
    last_layout: Option<Arc<Layout>>,
    unmapped_names: Vec<(String, u64)>,
    unmapped_forgotten: u64,
    stats: LenientStats,
}

/// The message of a protocol error without its "malformed OSC packet" prefix.
fn message_of(e: Error) -> String {
    match e {
        Error::Malformed(m) => m,
        other => other.to_string(),
    }
}

/// `s` cut to at most `max` bytes (at a character boundary), marked with `…` when cut.
fn clip(s: &str, max: usize) -> String {
    if s.len() <= max {
        return s.to_string();
    }
    let mut end = max;
    while !s.is_char_boundary(end) {
        end -= 1;
    }
    format!("{}…", &s[..end])
}

/// Every message of a packet, depth first (bundles nest at most [`super::MAX_BUNDLE_DEPTH`]
/// deep after [`decode_packet`]).
fn flatten(p: OscPacket, out: &mut Vec<OscMessage>) {
    match p {
        OscPacket::Message(m) => out.push(m),
        OscPacket::Bundle(b) => b.content.into_iter().for_each(|p| flatten(p, out)),
    }
}

fn any_message(p: &OscPacket, f: &dyn Fn(&OscMessage) -> bool) -> bool {
    match p {
        OscPacket::Message(m) => f(m),
        OscPacket::Bundle(b) => b.content.iter().any(|p| any_message(p, f)),
    }
}

/// Argument `i` of `m` as a finite f32 (a float, or a double that fits).
fn float_arg(m: &OscMessage, i: usize) -> std::result::Result<f32, (ProblemKind, String)> {
    let v = match m.args.get(i) {
        Some(OscType::Float(v)) => *v,
        Some(OscType::Double(v)) => *v as f32,
        _ => {
            return Err((
                ProblemKind::BadArguments,
                format!(
                    "{}: argument {i} is not a float (type tags {})",
                    clip(&m.addr, 80),
                    clip(&type_tags(m), 40)
                ),
            ))
        }
    };
    if v.is_finite() {
        Ok(v)
    } else {
        Err((
            ProblemKind::NonFinite,
            format!("{}: argument {i} is {v}", clip(&m.addr, 80)),
        ))
    }
}

enum Bone {
    Neck,
    Head,
}

impl LenientDecoder {
    /// A decoder for `config` (profile, namespace filter, configured names) matching shape
    /// names as `matching` says. Errors if the namespace or name map is invalid.
    pub fn new(config: DecoderConfig, matching: NameMatching) -> Result<LenientDecoder> {
        Ok(LenientDecoder {
            strict: Decoder::with_matching(config, matching)?,
            partial: Partial::new(),
            last_layout: None,
            unmapped_names: Vec::new(),
            unmapped_forgotten: 0,
            stats: LenientStats::default(),
        })
    }

    /// Counters so far.
    pub fn stats(&self) -> LenientStats {
        LenientStats {
            incomplete: self.strict.stats.incomplete,
            superseded: self.strict.stats.superseded,
            streams: self.strict.stats.streams,
            ..self.stats
        }
    }

    /// Shape names without an ARKit slot seen so far, with how often, in the order first seen
    /// (at most [`MAX_UNMAPPED_NAMES`], longer ones cut to [`MAX_NAME_BYTES`] and marked `…`).
    pub fn unmapped_names(&self) -> &[(String, u64)] {
        &self.unmapped_names
    }

    /// Occurrences of unmapped names not remembered because [`MAX_UNMAPPED_NAMES`] were.
    pub fn unmapped_forgotten(&self) -> u64 {
        self.unmapped_forgotten
    }

    /// Decode one datagram: the frames it completes and what of it could not be read.
    pub fn push(&mut self, datagram: &[u8]) -> Received {
        self.stats.datagrams += 1;
        let mut out = Received::default();
        match decode_packet(datagram) {
            Err(e) => self.problem(&mut out, ProblemKind::NotOsc, message_of(e)),
            Ok(packet) if self.is_facecast(&packet) => match self.strict.push_parsed(packet) {
                Ok(Some(d)) => {
                    let shapes = if d.frame.layout().contains(GroupKind::Arkit) {
                        ARKIT_COUNT
                    } else {
                        0
                    };
                    let sender_time = Some(d.frame.time());
                    self.emit(
                        &mut out,
                        ReceivedFrame {
                            decoded: d,
                            with_header: true,
                            sender_time,
                            shapes,
                            unmapped: 0,
                            ignored: 0,
                        },
                    );
                }
                Ok(None) => {}
                Err(e) => self.problem(&mut out, ProblemKind::FacecastFrame, message_of(e)),
            },
            Ok(packet) => self.headerless(packet, &mut out),
        }
        if !out.problems.is_empty() {
            self.stats.unreadable += 1;
        }
        out
    }

    /// Whether the strict decoder reads this packet: it holds a frame header (the profile's
    /// header address with the header's arguments) anywhere, or it is a bare
    /// message continuing an unbundled facecast frame.
    fn is_facecast(&self, packet: &OscPacket) -> bool {
        let is_header = |m: &OscMessage| {
            Header::has_header_arguments(m)
                && !matches!(self.strict.header_namespace(&m.addr), Ok(None))
        };
        match packet {
            OscPacket::Message(m) => is_header(m) || self.strict.collecting_unbundled(),
            OscPacket::Bundle(_) => any_message(packet, &is_header),
        }
    }

    fn problem(&mut self, out: &mut Received, kind: ProblemKind, detail: String) {
        self.stats.problems[kind as usize] += 1;
        if out.problems.len() < MAX_PROBLEMS_PER_DATAGRAM {
            out.problems.push(Problem {
                kind,
                detail: clip(&detail, MAX_DETAIL_BYTES),
            });
        } else {
            out.more_problems += 1;
        }
    }

    fn emit(&mut self, out: &mut Received, f: ReceivedFrame) {
        self.stats.frames += 1;
        if f.with_header {
            self.stats.with_header += 1;
        } else {
            self.stats.without_header += 1;
        }
        out.frames.push(f);
    }

    fn headerless(&mut self, packet: OscPacket, out: &mut Received) {
        let (bundled, tag) = match &packet {
            OscPacket::Bundle(b) => (true, Some(NtpTime::from(b.timetag))),
            OscPacket::Message(_) => (false, None),
        };
        let mut messages = Vec::new();
        flatten(packet, &mut messages);
        match self.strict.config.profile {
            Profile::Vmc => {
                for m in &messages {
                    self.vmc_message(m, tag, bundled, out);
                }
                if bundled && self.partial.has_bones() && self.partial.blend == 0 {
                    self.finish_partial(out);
                }
            }
            Profile::Arkit => {
                for m in &messages {
                    self.arkit_message(m, tag, bundled, out);
                }
                if bundled && self.partial.blend > 0 {
                    self.finish_partial(out);
                }
            }
            Profile::Flame => {
                for m in &messages {
                    self.problem(
                        out,
                        ProblemKind::MissingHeader,
                        format!(
                            "{}: the flame profile's frames start with facecast's frame header",
                            clip(&m.addr, 80)
                        ),
                    );
                }
            }
        }
    }

    /// The ARKit slot and rank of a received shape name; `None` (and noted) if it has none.
    fn slot_of(&mut self, name: &str) -> Option<(usize, u8)> {
        match self.strict.names.classify(name) {
            ShapeMatch::Name(i) => Some((i, RANK_NAME)),
            ShapeMatch::Alias(i) => Some((i, RANK_ALIAS)),
            ShapeMatch::Unmapped => {
                self.note_unmapped(name);
                None
            }
        }
    }

    /// Add a blendshape value (VMC `Blend/Val` or ARKit per-shape) to the frame being collected.
    fn add_value(&mut self, slot: Option<(usize, u8)>, value: f32) {
        match slot {
            Some((i, rank)) => self.partial.set(i, value, rank),
            None => self.partial.unmapped += 1,
        }
        self.partial.blend += 1;
    }

    fn note_unmapped(&mut self, name: &str) {
        self.stats.unmapped += 1;
        let name = clip(name, MAX_NAME_BYTES);
        if let Some(e) = self.unmapped_names.iter_mut().find(|(n, _)| *n == name) {
            e.1 += 1;
        } else if self.unmapped_names.len() < MAX_UNMAPPED_NAMES {
            self.unmapped_names.push((name, 1));
        } else {
            self.unmapped_forgotten += 1;
        }
    }

    fn vmc_message(
        &mut self,
        m: &OscMessage,
        tag: Option<NtpTime>,
        bundled: bool,
        out: &mut Received,
    ) {
        let n = self.stats.datagrams;
        match m.addr.as_str() {
            vmc::BLEND_VAL_ADDR => {
                let name = match m.args.as_slice() {
                    [OscType::String(s), _] => s,
                    _ => {
                        let detail = format!(
                            "{}: expected (s name)(f value), got {}",
                            m.addr,
                            clip(&type_tags(m), 40)
                        );
                        return self.problem(out, ProblemKind::BadArguments, detail);
                    }
                };
                match float_arg(m, 1) {
                    Ok(v) => {
                        let slot = self.slot_of(name);
                        self.partial.touch(n, tag);
                        self.add_value(slot, v);
                    }
                    Err((kind, detail)) => {
                        self.problem(out, kind, format!("{detail} (shape `{}`)", clip(name, 64)))
                    }
                }
            }
            vmc::BLEND_APPLY_ADDR => {
                self.partial.touch(n, tag);
                if self.partial.blend == 0 && !self.partial.has_bones() {
                    let detail = format!(
                        "{}: closes a frame with no blendshape value and no Neck/Head bone ({} other messages ignored)",
                        m.addr, self.partial.ignored
                    );
                    self.partial = Partial::new();
                    return self.problem(out, ProblemKind::EmptyFrame, detail);
                }
                self.finish_partial(out);
            }
            vmc::BONE_ADDR => {
                let bone = match m.args.first() {
                    Some(OscType::String(s)) if s.eq_ignore_ascii_case(vmc::NECK_BONE) => {
                        Bone::Neck
                    }
                    Some(OscType::String(s)) if s.eq_ignore_ascii_case(vmc::HEAD_BONE) => {
                        Bone::Head
                    }
                    Some(OscType::String(_)) => {
                        self.partial.touch(n, tag);
                        self.partial.ignored += 1;
                        self.stats.ignored += 1;
                        return;
                    }
                    _ => {
                        let detail = format!(
                            "{}: expected (s name)(f px py pz qx qy qz qw), got {}",
                            m.addr,
                            clip(&type_tags(m), 40)
                        );
                        return self.problem(out, ProblemKind::BadArguments, detail);
                    }
                };
                let name = match bone {
                    Bone::Neck => vmc::NECK_BONE,
                    Bone::Head => vmc::HEAD_BONE,
                };
                if m.args.len() != 8 {
                    let detail = format!(
                        "{} `{name}`: expected (s name) and 7 floats, got {}",
                        m.addr,
                        clip(&type_tags(m), 40)
                    );
                    return self.problem(out, ProblemKind::BadArguments, detail);
                }
                let mut v = [0f32; 7];
                for (k, slot) in v.iter_mut().enumerate() {
                    match float_arg(m, k + 1) {
                        Ok(x) => *slot = x,
                        Err((kind, detail)) => {
                            return self.problem(out, kind, format!("{detail} (bone `{name}`)"))
                        }
                    }
                }
                let r = match vmc::unity_rotation_to_flame(glam::Quat::from_xyzw(
                    v[3], v[4], v[5], v[6],
                )) {
                    Ok(r) => r,
                    Err(_) => {
                        let detail = format!(
                            "{} `{name}`: rotation ({}, {}, {}, {}) is not a unit quaternion",
                            m.addr, v[3], v[4], v[5], v[6]
                        );
                        return self.problem(out, ProblemKind::BadRotation, detail);
                    }
                };
                let taken = match bone {
                    Bone::Neck => self.partial.neck.is_some(),
                    Bone::Head => self.partial.head.is_some(),
                };
                // Bare bone messages with no blendshapes to wait for: a repeated bone starts
                // the next frame.
                if taken && !bundled && self.partial.blend == 0 {
                    self.finish_partial(out);
                }
                self.partial.touch(n, tag);
                match bone {
                    Bone::Neck => self.partial.neck = Some(r),
                    Bone::Head => self.partial.head = Some(r),
                }
            }
            addr if addr.starts_with("/VMC/") => {
                if addr == vmc::TIME_ADDR {
                    if let [OscType::Float(t)] = m.args.as_slice() {
                        if t.is_finite() {
                            self.partial.time = Some(*t);
                        }
                    }
                }
                self.partial.touch(n, tag);
                self.partial.ignored += 1;
                self.stats.ignored += 1;
            }
            other => {
                let detail = format!(
                    "unknown address {} (a VMC stream's addresses start with /VMC/)",
                    clip(other, 80)
                );
                self.problem(out, ProblemKind::UnknownAddress, detail);
            }
        }
    }

    fn in_namespace(&self, ns: &str) -> bool {
        self.strict
            .config
            .namespace
            .as_deref()
            .is_none_or(|want| want == ns)
    }

    fn arkit_message(
        &mut self,
        m: &OscMessage,
        tag: Option<NtpTime>,
        bundled: bool,
        out: &mut Received,
    ) {
        let n = self.stats.datagrams;
        let addr = m.addr.as_str();
        if let Some(ns) = addr.strip_suffix("/arkit") {
            if !self.in_namespace(ns) {
                return self.outside_namespace(addr, out);
            }
            if m.args.len() != ARKIT_COUNT {
                let detail = format!(
                    "{}: expected {ARKIT_COUNT} floats, got {} arguments",
                    clip(addr, 80),
                    m.args.len()
                );
                return self.problem(out, ProblemKind::BadArguments, detail);
            }
            let mut values = [0f32; ARKIT_COUNT];
            for (i, slot) in values.iter_mut().enumerate() {
                match float_arg(m, i) {
                    Ok(v) => *slot = v,
                    Err((kind, detail)) => return self.problem(out, kind, detail),
                }
            }
            if self.partial.blend > 0 {
                self.finish_partial(out);
            }
            self.partial.values = values;
            self.partial.rank = [RANK_NAME; ARKIT_COUNT];
            self.partial.blend = ARKIT_COUNT;
            self.partial.namespace = Some(ns.to_string());
            self.partial.touch(n, tag);
            return self.finish_partial(out);
        }
        let per_shape = addr
            .rsplit_once('/')
            .and_then(|(head, name)| Some((head.strip_suffix("/arkit")?, name)));
        let Some((ns, name)) = per_shape else {
            let detail = format!(
                "unknown address {} (expected <ns>/arkit with {ARKIT_COUNT} floats or <ns>/arkit/<name> with one)",
                clip(addr, 80)
            );
            return self.problem(out, ProblemKind::UnknownAddress, detail);
        };
        if !self.in_namespace(ns) {
            return self.outside_namespace(addr, out);
        }
        if m.args.len() != 1 {
            let detail = format!(
                "{}: expected 1 float, got {} arguments",
                clip(addr, 80),
                m.args.len()
            );
            return self.problem(out, ProblemKind::BadArguments, detail);
        }
        let v = match float_arg(m, 0) {
            Ok(v) => v,
            Err((kind, detail)) => return self.problem(out, kind, detail),
        };
        let slot = self.slot_of(name);
        // A new namespace, or a shape already there under an equally good name, starts the
        // next frame.
        let repeated = slot.is_some_and(|(i, rank)| self.partial.rank[i] >= rank);
        if self.partial.blend > 0 && (repeated || self.partial.namespace.as_deref() != Some(ns)) {
            self.finish_partial(out);
        }
        self.partial.touch(n, tag);
        if self.partial.namespace.is_none() {
            self.partial.namespace = Some(ns.to_string());
        }
        self.add_value(slot, v);
        if !bundled && self.partial.shapes() == ARKIT_COUNT {
            self.finish_partial(out);
        }
    }

    fn outside_namespace(&mut self, addr: &str, out: &mut Received) {
        let want = self.strict.config.namespace.clone().unwrap_or_default();
        let detail = format!("{} is outside the namespace {want}", clip(addr, 80));
        self.problem(out, ProblemKind::UnknownAddress, detail);
    }

    /// Close the frame being collected: emit it, or report it if nothing in it has a slot.
    fn finish_partial(&mut self, out: &mut Received) {
        let p = std::mem::replace(&mut self.partial, Partial::new());
        let shapes = p.shapes();
        let profile = self.strict.config.profile;
        let mut groups = Vec::new();
        let mut values = Vec::new();
        if p.has_bones() {
            groups.extend([Group::Global, Group::Neck]);
            values.extend(p.neck.unwrap_or_default());
            values.extend(p.head.unwrap_or_default());
        }
        // VMC: values of unmapped names still make an (empty) arkit group, so the frame shows;
        // ARKit: a frame needs at least one shape.
        if (profile == Profile::Vmc && p.blend > 0) || shapes > 0 {
            groups.push(Group::Arkit);
            values.extend(p.values);
        }
        if groups.is_empty() {
            if p.blend > 0 {
                let detail = format!(
                    "{} per-shape values, none with an ARKit slot (see the unmapped names)",
                    p.blend
                );
                self.problem(out, ProblemKind::EmptyFrame, detail);
            }
            return;
        }
        let layout = match Layout::new(groups) {
            Ok(l) => l,
            Err(e) => return self.problem(out, ProblemKind::BadArguments, e.to_string()),
        };
        let layout = match &self.last_layout {
            Some(l) if **l == layout => l.clone(),
            _ => {
                let l = Arc::new(layout);
                self.last_layout = Some(l.clone());
                l
            }
        };
        let index = self.stats.frames;
        let time = p.time.map(f64::from);
        let frame = match Frame::new(layout, index, time.unwrap_or(0.0), values) {
            Ok(f) => f,
            Err(e) => return self.problem(out, ProblemKind::BadArguments, e.to_string()),
        };
        let received = ReceivedFrame {
            decoded: DecodedFrame {
                frame,
                time_tag: p.tag,
                namespace: p.namespace,
                parts: p.datagrams.max(1),
                stream: None,
            },
            with_header: false,
            sender_time: time,
            shapes,
            unmapped: p.unmapped,
            ignored: p.ignored,
        };
        self.emit(out, received);
    }
}
