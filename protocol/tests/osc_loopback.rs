//! Loopback: frames encoded in each profile and packing, sent over real UDP to 127.0.0.1,
//! received, decoded and compared.

mod common;

use std::net::UdpSocket;
use std::time::{Duration, SystemTime};

use common::{assert_matches, expected_after, full_layout, sample_frame};
use facecast_protocol::osc::{Decoder, Encoder, NtpTime, OscConfig, Packing, Profile};

#[test]
fn every_profile_over_udp_loopback() {
    let rx = UdpSocket::bind("127.0.0.1:0").unwrap();
    rx.set_read_timeout(Some(Duration::from_secs(5))).unwrap();
    let tx = UdpSocket::bind("127.0.0.1:0").unwrap();
    tx.connect(rx.local_addr().unwrap()).unwrap();
    let start = NtpTime::from_system_time(SystemTime::now()).unwrap();
    let mut buf = vec![0u8; 65_536];

    for profile in [Profile::Flame, Profile::Arkit, Profile::Vmc] {
        for packing in [Packing::Bundled, Packing::Unbundled] {
            let mut config = OscConfig::new(profile).with_character("loop");
            config.packing = packing;
            let encoder = Encoder::new(config.clone()).unwrap();
            let mut decoder = Decoder::new(config.decoder()).unwrap();
            let mut received = Vec::new();
            for k in 0..10u64 {
                let frame = sample_frame(full_layout(), k);
                let tag = start.add_secs_f64(frame.time()).unwrap();
                for d in encoder.encode(&frame, tag).unwrap() {
                    tx.send(&d).unwrap();
                    // Receive as we go so the socket buffer never overflows.
                    let n = rx.recv(&mut buf).unwrap();
                    assert_eq!(n, d.len());
                    if let Some(out) = decoder.push(&buf[..n]).unwrap() {
                        received.push(out);
                    }
                }
                let got = received.last().expect("a frame per frame sent");
                assert_matches(profile, &got.frame, &expected_after(profile, &frame))
                    .unwrap_or_else(|e| panic!("{profile} {packing:?} frame {k}: {e}"));
                if packing == Packing::Bundled {
                    assert_eq!(got.time_tag, Some(tag));
                }
            }
            assert_eq!(received.len(), 10, "{profile} {packing:?}");
            assert_eq!(decoder.stats().malformed, 0);
        }
    }
}
