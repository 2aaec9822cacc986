//! Malformed packets of every kind give errors, never panics and never a frame: truncation at
//! every length, wrong type tags, wrong argument counts, huge sizes, unknown addresses, broken
//! headers, and random bytes.

mod common;

use common::{full_layout, sample_frame};
use facecast_protocol::osc::{
    decode_packet, Decoder, DecoderConfig, Encoder, NtpTime, OscConfig, Packing, Profile,
};
use rosc::{OscBundle, OscMessage, OscPacket, OscType};

fn configs() -> Vec<OscConfig> {
    let mut out = Vec::new();
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        for packing in [Packing::Bundled, Packing::Unbundled] {
            let mut c = OscConfig::new(profile);
            c.packing = packing;
            out.push(c);
        }
    }
    out
}

fn datagrams(config: &OscConfig) -> Vec<Vec<u8>> {
    let frame = sample_frame(full_layout(), 3);
    Encoder::new(config.clone())
        .unwrap()
        .encode(&frame, NtpTime::IMMEDIATELY)
        .unwrap()
}

/// Push `bad` in place of datagram `j` of a frame (after the datagrams before it) and return
/// whether any push produced a frame or `bad` itself was accepted without error.
fn accepted(config: &OscConfig, good: &[Vec<u8>], j: usize, bad: &[u8]) -> bool {
    let mut d = Decoder::new(config.decoder()).unwrap();
    for g in &good[..j] {
        d.push(g).unwrap();
    }
    match d.push(bad) {
        Err(_) => false,
        Ok(Some(_)) => true,
        // Not an error yet: feeding the rest must then not produce a frame.
        Ok(None) => good[j + 1..]
            .iter()
            .any(|g| matches!(d.push(g), Ok(Some(_)))),
    }
}

fn encode(p: &OscPacket) -> Vec<u8> {
    rosc::encoder::encode(p).unwrap()
}

/// Apply `f` to every data message (not the frame header) of a datagram; `None` if unchanged.
fn mutate(bytes: &[u8], header: &str, f: &dyn Fn(&mut OscMessage) -> bool) -> Vec<Vec<u8>> {
    let packet = decode_packet(bytes).unwrap();
    let mut out = Vec::new();
    match packet {
        OscPacket::Message(m) => {
            let mut m2 = m.clone();
            if !m.addr.ends_with(header) && f(&mut m2) {
                out.push(encode(&OscPacket::Message(m2)));
            }
        }
        OscPacket::Bundle(b) => {
            for i in 1..b.content.len() {
                let mut b2: OscBundle = b.clone();
                if let OscPacket::Message(m) = &mut b2.content[i] {
                    if f(m) {
                        out.push(encode(&OscPacket::Bundle(b2)));
                    }
                }
            }
        }
    }
    out
}

fn header_suffix(config: &OscConfig) -> &'static str {
    match config.profile.profile() {
        Profile::Vmc => "/VMC/Thru/facecast/frame",
        _ => "/frame",
    }
}

#[test]
fn every_truncation_is_an_error() {
    for c in configs() {
        let good = datagrams(&c);
        for (j, d) in good.iter().enumerate() {
            for len in 0..d.len() {
                assert!(
                    !accepted(&c, &good, j, &d[..len]),
                    "{:?} datagram {j} cut to {len} of {} bytes was accepted",
                    c.profile.profile(),
                    d.len()
                );
            }
        }
    }
}

#[test]
fn wrong_type_tags_are_errors() {
    let swaps: [fn(&OscType) -> Option<OscType>; 4] = [
        |a| match a {
            OscType::Float(v) => Some(OscType::Double(*v as f64)),
            _ => None,
        },
        |a| match a {
            OscType::Float(v) => Some(OscType::Int(*v as i32)),
            _ => None,
        },
        |a| match a {
            OscType::String(s) => Some(OscType::Blob(s.as_bytes().to_vec())),
            _ => None,
        },
        |a| match a {
            OscType::Int(v) => Some(OscType::Long(*v as i64)),
            _ => None,
        },
    ];
    for c in configs() {
        let good = datagrams(&c);
        let mut tried = 0;
        for (j, d) in good.iter().enumerate() {
            for swap in swaps {
                let f = |m: &mut OscMessage| {
                    for a in m.args.iter_mut() {
                        if let Some(b) = swap(a) {
                            *a = b;
                            return true;
                        }
                    }
                    false
                };
                for bad in mutate(d, header_suffix(&c), &f) {
                    tried += 1;
                    assert!(!accepted(&c, &good, j, &bad), "{:?}", c.profile.profile());
                }
            }
        }
        assert!(tried > 0);
    }
}

#[test]
fn wrong_argument_counts_are_errors() {
    for c in configs() {
        let good = datagrams(&c);
        let mut tried = 0;
        for (j, d) in good.iter().enumerate() {
            // Expression counts are self-describing (any n ≥ 1), so only removing its last
            // value would be a different valid frame; skip it here.
            let drop_last = |m: &mut OscMessage| {
                if m.addr.ends_with("/expression") || m.args.is_empty() {
                    return false;
                }
                m.args.pop();
                true
            };
            let add_one = |m: &mut OscMessage| {
                if m.addr.ends_with("/expression") {
                    return false;
                }
                m.args.push(OscType::Float(0.5));
                true
            };
            for bad in mutate(d, header_suffix(&c), &drop_last)
                .into_iter()
                .chain(mutate(d, header_suffix(&c), &add_one))
            {
                tried += 1;
                assert!(!accepted(&c, &good, j, &bad), "{:?}", c.profile.profile());
            }
        }
        assert!(tried > 0);
    }
}

#[test]
fn unknown_addresses_are_errors() {
    for c in configs() {
        let good = datagrams(&c);
        for (j, d) in good.iter().enumerate() {
            let rename = |m: &mut OscMessage| {
                m.addr.push_str("Extra");
                true
            };
            for bad in mutate(d, header_suffix(&c), &rename) {
                assert!(!accepted(&c, &good, j, &bad), "{:?}", c.profile.profile());
            }
        }
    }
    // A foreign message on its own.
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        let mut d = Decoder::new(DecoderConfig::any(profile)).unwrap();
        let m = OscMessage {
            addr: "/some/other/app".into(),
            args: vec![OscType::Float(1.0)],
        };
        assert!(d.push(&encode(&OscPacket::Message(m))).is_err());
        assert_eq!(d.stats().malformed, 1);
    }
}

#[test]
fn broken_headers_are_errors() {
    let c = OscConfig::flame();
    let jaw = OscMessage {
        addr: "/facecast/default/jaw".into(),
        args: vec![OscType::Float(0.0); 3],
    };
    let bundle = |header: Vec<OscType>| {
        encode(&OscPacket::Bundle(OscBundle {
            timetag: rosc::OscTime::from((0, 1)),
            content: vec![
                OscPacket::Message(OscMessage {
                    addr: "/facecast/default/frame".into(),
                    args: header,
                }),
                OscPacket::Message(jaw.clone()),
            ],
        }))
    };
    let i = OscType::Int;
    let f = OscType::Float;
    // The valid one decodes, so the variants below fail for the stated reason only.
    let mut d = Decoder::new(c.decoder()).unwrap();
    assert!(d
        .push(&bundle(vec![i(0), f(0.0), i(0), i(1), i(1)]))
        .unwrap()
        .is_some());
    for bad in [
        vec![i(-1), f(0.0), i(0), i(1), i(1)],        // negative frame
        vec![i(0), f(0.0), i(1), i(1), i(1)],         // part ≥ parts
        vec![i(0), f(0.0), i(0), i(0), i(1)],         // zero parts
        vec![i(0), f(0.0), i(0), i(1), i(2)],         // count disagrees with content
        vec![i(0), f(0.0), i(0), i(1_000_000), i(1)], // absurd part count
        vec![i(0), f(f32::NAN), i(0), i(1), i(1)],    // time NaN
        vec![i(0), f(0.0), i(0), i(1)],               // too few arguments
        vec![f(0.0), f(0.0), i(0), i(1), i(1)],       // wrong type
    ] {
        let mut d = Decoder::new(c.decoder()).unwrap();
        assert!(d.push(&bundle(bad.clone())).is_err(), "{bad:?}");
    }
    // No header at all.
    let mut d = Decoder::new(c.decoder()).unwrap();
    let no_header = encode(&OscPacket::Bundle(OscBundle {
        timetag: rosc::OscTime::from((0, 1)),
        content: vec![OscPacket::Message(jaw.clone())],
    }));
    assert!(d.push(&no_header).is_err());
    // Wrong namespace for a decoder that expects one.
    let mut d = Decoder::new(c.decoder()).unwrap();
    let other = encode(&OscPacket::Bundle(OscBundle {
        timetag: rosc::OscTime::from((0, 1)),
        content: vec![OscPacket::Message(OscMessage {
            addr: "/facecast/other/frame".into(),
            args: vec![i(0), f(0.0), i(0), i(1), i(0)],
        })],
    }));
    assert!(d.push(&other).is_err());
}

#[test]
fn huge_sizes_are_errors() {
    let mut d = Decoder::new(DecoderConfig::any(Profile::Flame)).unwrap();
    // Bundle element claiming 2 GiB.
    let mut b = b"#bundle\0\0\0\0\0\0\0\0\x01".to_vec();
    b.extend_from_slice(&0x7fff_fff0u32.to_be_bytes());
    b.extend_from_slice(b"/a\0\0,\0\0\0");
    assert!(d.push(&b).is_err());
    // Blob claiming 4 GiB.
    let mut m = b"/facecast/x/jaw\0,b\0\0".to_vec();
    m.extend_from_slice(&u32::MAX.to_be_bytes());
    assert!(d.push(&m).is_err());
    // Over the UDP maximum.
    assert!(d.push(&vec![0u8; 70_000]).is_err());
    // A string with no terminator running to the end.
    assert!(d.push(&[b'/'; 64]).is_err());
    // Expression count above the layout bound.
    let big = OscMessage {
        addr: "/facecast/x/expression".into(),
        args: vec![OscType::Float(0.0); 5000],
    };
    let bytes = encode(&OscPacket::Bundle(OscBundle {
        timetag: rosc::OscTime::from((0, 1)),
        content: vec![
            OscPacket::Message(OscMessage {
                addr: "/facecast/x/frame".into(),
                args: vec![
                    OscType::Int(0),
                    OscType::Float(0.0),
                    OscType::Int(0),
                    OscType::Int(1),
                    OscType::Int(1),
                ],
            }),
            OscPacket::Message(big),
        ],
    }));
    assert!(d.push(&bytes).is_err());
    assert_eq!(d.stats().malformed, 5);
    assert_eq!(d.stats().frames, 0);
}

#[test]
fn random_bytes_never_panic() {
    let mut s: u64 = 0x9e37_79b9_7f4a_7c15;
    let mut next = || {
        s ^= s << 13;
        s ^= s >> 7;
        s ^= s << 17;
        s
    };
    let seeds: Vec<Vec<u8>> = configs().iter().flat_map(datagrams).collect();
    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        let mut d = Decoder::new(DecoderConfig::any(profile)).unwrap();
        for k in 0..3000 {
            // Half pure noise, half valid datagrams with a few bytes flipped.
            let bytes: Vec<u8> = if k % 2 == 0 {
                let n = (next() % 400) as usize;
                (0..n).map(|_| next() as u8).collect()
            } else {
                let mut b = seeds[(next() as usize) % seeds.len()].clone();
                for _ in 0..1 + next() % 4 {
                    let i = (next() as usize) % b.len();
                    b[i] ^= 1 << (next() % 8);
                }
                b
            };
            let _ = d.push(&bytes);
        }
    }
}
