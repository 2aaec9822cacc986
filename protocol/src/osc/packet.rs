//! Datagram-level coding: the frame header message, splitting a frame's messages into
//! datagrams, and a hardened packet decoder.

use rosc::{OscBundle, OscMessage, OscPacket, OscType};

use super::config::Packing;
use super::decoder::MAX_FRAME_PARTS;
use super::ntp::NtpTime;
use crate::error::{Error, Result};

/// Deepest bundle nesting accepted when decoding (facecast never nests; the bound keeps a
/// crafted packet from recursing deeply).
pub const MAX_BUNDLE_DEPTH: usize = 4;
/// Size of an OSC bundle's fixed head: `#bundle\0` and the 8-byte time tag.
const BUNDLE_HEAD: usize = 16;

fn pad4(n: usize) -> usize {
    (n + 3) & !3
}

/// Encoded size of a message whose arguments are `i`, `f` or `s` only.
pub(crate) fn message_size(m: &OscMessage) -> usize {
    let args: usize = m
        .args
        .iter()
        .map(|a| match a {
            OscType::String(s) => pad4(s.len() + 1),
            _ => 4,
        })
        .sum();
    pad4(m.addr.len() + 1) + pad4(m.args.len() + 2) + args
}

/// The first message of every datagram of a frame:
/// `(i index)(f time)(i part)(i parts)(i count)(i stream)`, where `count` is the number of
/// messages after the header in this datagram (so a datagram truncated at a message boundary is
/// detected) and `stream` the sender's stream id ([`super::stream`]). Headers of senders older
/// than the stream id have five arguments (`stream` is `None`).
#[derive(Clone, Copy, Debug, PartialEq)]
pub(crate) struct Header {
    pub index: u64,
    pub time: f32,
    pub part: u32,
    pub parts: u32,
    pub count: u32,
    pub stream: Option<u32>,
}

impl Header {
    /// The header of a one-part frame with no messages after it; [`packetize`] fills in the
    /// part fields of each datagram.
    pub fn of_frame(index: u64, time: f32, stream: Option<u32>) -> Header {
        Header {
            index,
            time,
            part: 0,
            parts: 1,
            count: 0,
            stream,
        }
    }

    pub fn message(&self, addr: &str) -> OscMessage {
        let mut args = vec![
            OscType::Int(self.index as i32),
            OscType::Float(self.time),
            OscType::Int(self.part as i32),
            OscType::Int(self.parts as i32),
            OscType::Int(self.count as i32),
        ];
        if let Some(id) = self.stream {
            // The id's bits as an int32: an opaque value, compared for equality only.
            args.push(OscType::Int(id as i32));
        }
        OscMessage {
            addr: addr.to_string(),
            args,
        }
    }

    /// Whether `m`'s arguments have a header's types: `(i f i i i)`, and the stream id `i`
    /// optional.
    pub fn has_header_arguments(m: &OscMessage) -> bool {
        matches!(
            m.args.as_slice(),
            [
                OscType::Int(_),
                OscType::Float(_),
                OscType::Int(_),
                OscType::Int(_),
                OscType::Int(_),
                ..
            ] if m.args.len() == 5 || (m.args.len() == 6 && matches!(m.args[5], OscType::Int(_)))
        )
    }

    /// Parse a header's arguments; errors on wrong types, negative values, `part >= parts`.
    pub fn parse(m: &OscMessage) -> Result<Header> {
        let (args, stream) = match m.args.as_slice() {
            [head @ .., OscType::Int(id)] if head.len() == 5 => (head, Some(*id as u32)),
            all => (all, None),
        };
        match args {
            [OscType::Int(index), OscType::Float(time), OscType::Int(part), OscType::Int(parts), OscType::Int(count)] =>
            {
                if *index < 0 || *part < 0 || *parts <= 0 || part >= parts || *count < 0 {
                    return Err(Error::Malformed(format!(
                        "{}: frame {index} part {part} of {parts} is out of range",
                        m.addr
                    )));
                }
                if *parts as u32 > MAX_FRAME_PARTS {
                    return Err(Error::Malformed(format!(
                        "{}: {parts} parts is more than {MAX_FRAME_PARTS}",
                        m.addr
                    )));
                }
                if !time.is_finite() {
                    return Err(Error::Malformed(format!("{}: time is {time}", m.addr)));
                }
                Ok(Header {
                    index: *index as u64,
                    time: *time,
                    part: *part as u32,
                    parts: *parts as u32,
                    count: *count as u32,
                    stream,
                })
            }
            _ => Err(Error::Malformed(format!(
                "{}: expected arguments (i frame)(f time)(i part)(i parts)(i count)(i stream), \
                 the stream id optional, got {}",
                m.addr,
                type_tags(m)
            ))),
        }
    }
}

/// The type tag string of a message, for error messages.
pub(crate) fn type_tags(m: &OscMessage) -> String {
    let mut s = String::from(",");
    for a in &m.args {
        s.push(match a {
            OscType::Int(_) => 'i',
            OscType::Float(_) => 'f',
            OscType::String(_) => 's',
            OscType::Blob(_) => 'b',
            OscType::Time(_) => 't',
            OscType::Long(_) => 'h',
            OscType::Double(_) => 'd',
            OscType::Char(_) => 'c',
            OscType::Color(_) => 'r',
            OscType::Midi(_) => 'm',
            OscType::Bool(true) => 'T',
            OscType::Bool(false) => 'F',
            OscType::Array(_) => '[',
            OscType::Nil => 'N',
            OscType::Inf => 'I',
        });
    }
    s
}

fn encode(p: &OscPacket) -> Result<Vec<u8>> {
    rosc::encoder::encode(p).map_err(|e| Error::Config(format!("OSC encoding failed: {e}")))
}

/// Split a frame's messages into datagrams no larger than `max`, each led by `frame`'s header
/// (its part fields set per datagram).
pub(crate) fn packetize(
    messages: Vec<OscMessage>,
    header_addr: &str,
    frame: Header,
    time_tag: NtpTime,
    packing: Packing,
    max: usize,
) -> Result<Vec<Vec<u8>>> {
    let index = frame.index;
    if index > i32::MAX as u64 {
        return Err(Error::Encode {
            frame: index,
            message: format!("frame index is above {} (int32 on the wire)", i32::MAX),
        });
    }
    let header_size = message_size(&frame.message(header_addr));
    let too_large = |m: &OscMessage, need: usize| Error::Encode {
        frame: index,
        message: format!(
            "message {} needs a {need}-byte datagram, over the {max}-byte limit",
            m.addr
        ),
    };

    let groups: Vec<Vec<OscMessage>> = match packing {
        Packing::Unbundled => {
            for m in &messages {
                let need = message_size(m);
                if need > max {
                    return Err(too_large(m, need));
                }
            }
            // Part 0 is the header alone; each message is one more part.
            std::iter::once(Vec::new())
                .chain(messages.into_iter().map(|m| vec![m]))
                .collect()
        }
        Packing::Bundled => {
            let base = BUNDLE_HEAD + 4 + header_size;
            let mut groups: Vec<Vec<OscMessage>> = vec![Vec::new()];
            let mut used = base;
            for m in messages {
                let cost = 4 + message_size(&m);
                if base + cost > max {
                    return Err(too_large(&m, base + cost));
                }
                let last = groups.len() - 1;
                if used + cost > max && !groups[last].is_empty() {
                    groups.push(Vec::new());
                    used = base;
                }
                used += cost;
                let last = groups.len() - 1;
                groups[last].push(m);
            }
            groups
        }
    };
    let parts = groups.len() as u32;
    if parts > MAX_FRAME_PARTS {
        return Err(Error::Encode {
            frame: index,
            message: format!("frame needs {parts} datagrams, more than {MAX_FRAME_PARTS}"),
        });
    }

    let mut out = Vec::with_capacity(groups.len());
    for (part, group) in groups.into_iter().enumerate() {
        let count = match packing {
            Packing::Bundled => group.len() as u32,
            Packing::Unbundled => 0,
        };
        let header = Header {
            part: part as u32,
            parts,
            count,
            ..frame
        }
        .message(header_addr);
        let packet = match packing {
            Packing::Bundled => {
                let mut content = Vec::with_capacity(group.len() + 1);
                content.push(OscPacket::Message(header));
                content.extend(group.into_iter().map(OscPacket::Message));
                OscPacket::Bundle(OscBundle {
                    timetag: time_tag.into(),
                    content,
                })
            }
            Packing::Unbundled => match group.into_iter().next() {
                Some(m) => OscPacket::Message(m),
                None => OscPacket::Message(header),
            },
        };
        let bytes = encode(&packet)?;
        debug_assert!(bytes.len() <= max, "{} > {max}", bytes.len());
        out.push(bytes);
    }
    Ok(out)
}

/// Decode one datagram. Stricter than `rosc` alone: the length must be a multiple of 4, every
/// byte must be consumed, bundle element sizes must fit and be multiples of 4, and bundles may
/// nest at most [`MAX_BUNDLE_DEPTH`] deep. Never panics.
pub fn decode_packet(bytes: &[u8]) -> Result<OscPacket> {
    if bytes.is_empty() {
        return Err(Error::Malformed("empty datagram".into()));
    }
    if !bytes.len().is_multiple_of(4) {
        return Err(Error::Malformed(format!(
            "datagram length {} is not a multiple of 4",
            bytes.len()
        )));
    }
    if bytes.len() > MAX_DATAGRAM_BYTES {
        return Err(Error::Malformed(format!(
            "datagram of {} bytes is larger than UDP allows",
            bytes.len()
        )));
    }
    check_structure(bytes, 0)?;
    let (rest, packet) = rosc::decoder::decode_udp(bytes)
        .map_err(|e| Error::Malformed(format!("not valid OSC: {e}")))?;
    if !rest.is_empty() {
        return Err(Error::Malformed(format!(
            "{} bytes left over after the OSC packet",
            rest.len()
        )));
    }
    Ok(packet)
}

const MAX_DATAGRAM_BYTES: usize = 65_535;

/// Walk bundle framing without recursion beyond `MAX_BUNDLE_DEPTH`.
fn check_structure(b: &[u8], depth: usize) -> Result<()> {
    if !b.starts_with(b"#bundle\0") {
        return Ok(());
    }
    if depth >= MAX_BUNDLE_DEPTH {
        return Err(Error::Malformed(format!(
            "bundles nested more than {MAX_BUNDLE_DEPTH} deep"
        )));
    }
    if b.len() < BUNDLE_HEAD {
        return Err(Error::Malformed("bundle shorter than its time tag".into()));
    }
    let mut pos = BUNDLE_HEAD;
    while pos < b.len() {
        let size_bytes: [u8; 4] = b
            .get(pos..pos + 4)
            .and_then(|s| s.try_into().ok())
            .ok_or_else(|| Error::Malformed("bundle element size is truncated".into()))?;
        let size = u32::from_be_bytes(size_bytes) as usize;
        let start = pos + 4;
        let end = start
            .checked_add(size)
            .filter(|&e| e <= b.len())
            .ok_or_else(|| {
                Error::Malformed(format!(
                    "bundle element of {size} bytes runs past the end of the datagram"
                ))
            })?;
        if size == 0 || !size.is_multiple_of(4) {
            return Err(Error::Malformed(format!(
                "bundle element size {size} is not a positive multiple of 4"
            )));
        }
        check_structure(&b[start..end], depth + 1)?;
        pos = end;
    }
    Ok(())
}

/// Argument accessors for decoding with errors that name the address.
pub(crate) fn floats(m: &OscMessage, skip: usize) -> Result<Vec<f32>> {
    m.args[skip.min(m.args.len())..]
        .iter()
        .enumerate()
        .map(|(i, a)| match a {
            OscType::Float(v) if v.is_finite() => Ok(*v),
            OscType::Float(v) => Err(Error::Malformed(format!(
                "{}: argument {} is {v}",
                m.addr,
                i + skip
            ))),
            _ => Err(Error::Malformed(format!(
                "{}: argument {} is not a float (type tags {})",
                m.addr,
                i + skip,
                type_tags(m)
            ))),
        })
        .collect()
}

/// Exactly `n` float arguments.
pub(crate) fn exact_floats(m: &OscMessage, n: usize) -> Result<Vec<f32>> {
    if m.args.len() != n {
        return Err(Error::Malformed(format!(
            "{}: expected {n} floats, got {} arguments",
            m.addr,
            m.args.len()
        )));
    }
    floats(m, 0)
}

#[cfg(test)]
mod tests {
    use super::*;

    fn msg(addr: &str, args: Vec<OscType>) -> OscMessage {
        OscMessage {
            addr: addr.into(),
            args,
        }
    }

    #[test]
    fn size_formula_matches_rosc() {
        for m in [
            msg("/a", vec![]),
            msg("/abc", vec![OscType::Float(1.0)]),
            msg(
                "/VMC/Ext/Blend/Val",
                vec![OscType::String("JawOpen".into()), OscType::Float(0.5)],
            ),
            msg("/x/yy", vec![OscType::Int(1); 7]),
        ] {
            let n = encode(&OscPacket::Message(m.clone())).unwrap().len();
            assert_eq!(message_size(&m), n, "{m:?}");
        }
    }

    #[test]
    fn splits_respect_limit_and_share_tag() {
        let msgs: Vec<_> = (0..100)
            .map(|i| msg(&format!("/m/{i}"), vec![OscType::Float(i as f32); 10]))
            .collect();
        let tag = NtpTime {
            seconds: 5,
            fraction: 6,
        };
        let frame = Header::of_frame(3, 0.1, Some(42));
        let d = packetize(msgs, "/h", frame, tag, Packing::Bundled, 600).unwrap();
        assert!(d.len() > 1);
        for (i, bytes) in d.iter().enumerate() {
            assert!(bytes.len() <= 600);
            match decode_packet(bytes).unwrap() {
                OscPacket::Bundle(b) => {
                    assert_eq!(NtpTime::from(b.timetag), tag);
                    let OscPacket::Message(h) = &b.content[0] else {
                        panic!("header")
                    };
                    let h = Header::parse(h).unwrap();
                    assert_eq!(
                        (h.index, h.part, h.parts, h.stream),
                        (3, i as u32, d.len() as u32, Some(42))
                    );
                }
                _ => panic!("bundle expected"),
            }
        }
    }

    #[test]
    fn oversized_message_is_an_error() {
        let m = msg("/big", vec![OscType::Float(0.0); 400]);
        let e = packetize(
            vec![m],
            "/h",
            Header::of_frame(0, 0.0, None),
            NtpTime::IMMEDIATELY,
            Packing::Bundled,
            1472,
        );
        assert!(e.unwrap_err().to_string().contains("/big"));
        let e = packetize(
            vec![],
            "/h",
            Header::of_frame(1 << 40, 0.0, None),
            NtpTime::IMMEDIATELY,
            Packing::Bundled,
            1472,
        );
        assert!(e.is_err());
    }

    #[test]
    fn hardened_decoder_rejects_bad_framing() {
        assert!(decode_packet(&[]).is_err());
        assert!(decode_packet(b"/ab").is_err());
        // Deeply nested bundles.
        let mut p = encode(&OscPacket::Message(msg("/a", vec![]))).unwrap();
        for _ in 0..10 {
            let mut b = b"#bundle\0\0\0\0\0\0\0\0\x01".to_vec();
            b.extend_from_slice(&(p.len() as u32).to_be_bytes());
            b.extend_from_slice(&p);
            p = b;
        }
        assert!(decode_packet(&p)
            .unwrap_err()
            .to_string()
            .contains("nested"));
        // Element size larger than the datagram.
        let mut b = b"#bundle\0\0\0\0\0\0\0\0\x01".to_vec();
        b.extend_from_slice(&u32::MAX.to_be_bytes());
        assert!(decode_packet(&b).is_err());
        // Trailing garbage after a message.
        let mut m = encode(&OscPacket::Message(msg("/a", vec![]))).unwrap();
        m.extend_from_slice(b"\0\0\0\0");
        assert!(decode_packet(&m).is_err());
    }
}
