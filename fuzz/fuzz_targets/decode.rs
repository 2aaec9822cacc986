//! Arbitrary bytes into the OSC decoder: first as one datagram, then split into several
//! datagrams (at `\xff\xfe` markers) fed in order to stateful decoders of every profile, so
//! reassembly of split frames is exercised too. Any panic is a bug; errors are expected.
#![no_main]

use facecast_protocol::osc::{decode_packet, Decoder, DecoderConfig, OscConfig, Profile};
use libfuzzer_sys::fuzz_target;

fuzz_target!(|data: &[u8]| {
    let _ = decode_packet(data);
    let configs = [
        DecoderConfig::any(Profile::Flame),
        DecoderConfig::any(Profile::Arkit),
        DecoderConfig::any(Profile::Vmc),
        OscConfig::flame().decoder(),
        OscConfig::arkit().decoder(),
    ];
    for config in configs {
        let Ok(mut decoder) = Decoder::new(config) else {
            return;
        };
        let _ = decoder.push(data);
        for datagram in split(data) {
            if let Ok(Some(frame)) = decoder.push(datagram) {
                // A decoded frame must be self-consistent.
                assert_eq!(frame.frame.values().len(), frame.frame.layout().len());
            }
        }
    }
});

fn split(data: &[u8]) -> Vec<&[u8]> {
    let mut out = Vec::new();
    let mut start = 0;
    let mut i = 0;
    while i + 1 < data.len() {
        if data[i] == 0xff && data[i + 1] == 0xfe {
            out.push(&data[start..i]);
            start = i + 2;
            i += 2;
        } else {
            i += 1;
        }
    }
    out.push(&data[start..]);
    out
}
