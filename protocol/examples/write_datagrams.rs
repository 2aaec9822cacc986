//! Write the datagrams of a few sample frames in every profile to a folder, one file each
//! (`<profile>-<mode>-<frame>-<part>.osc`). Used as the fuzzing seed corpus and to feed
//! independent decoders: `cargo run --release -p facecast-protocol --example write_datagrams -- DIR`.

use std::sync::Arc;

use facecast_protocol::osc::{ArkitMode, Encoder, NtpTime, OscConfig, Packing, ProfileOptions};
use facecast_protocol::{Frame, Group, Layout};

fn main() -> Result<(), Box<dyn std::error::Error>> {
    let dir = std::env::args()
        .nth(1)
        .ok_or("usage: write_datagrams DIR")?;
    std::fs::create_dir_all(&dir)?;
    let layout = Arc::new(Layout::new(vec![
        Group::Expression { count: 50 },
        Group::Global,
        Group::Neck,
        Group::Jaw,
        Group::Eyes,
        Group::Arkit,
        Group::Vertices { count: 40 },
    ])?);
    let mut configs = vec![
        ("flame", OscConfig::flame()),
        ("arkit", OscConfig::arkit()),
        ("vmc", OscConfig::vmc()),
    ];
    let mut per_shape = OscConfig::arkit();
    if let ProfileOptions::Arkit(o) = &mut per_shape.profile {
        o.mode = ArkitMode::PerShape;
    }
    configs.push(("arkit-pershape", per_shape));
    let tag = NtpTime::from_unix_secs_f64(1_765_000_000.25)?;
    for (name, config) in configs {
        for packing in [Packing::Bundled, Packing::Unbundled] {
            let mut config = config.clone();
            config.packing = packing;
            let encoder = Encoder::new(config)?;
            for k in 0..2u64 {
                let values = (0..layout.len())
                    .map(|i| ((i as f32 * 0.618 + k as f32) % 1.0) * 0.5)
                    .collect();
                let frame = Frame::new(layout.clone(), k, k as f64 / 30.0, values)?;
                let tag = tag.add_secs_f64(k as f64 / 30.0)?;
                let mode = if packing == Packing::Bundled {
                    "bundled"
                } else {
                    "unbundled"
                };
                for (p, d) in encoder.encode(&frame, tag)?.iter().enumerate() {
                    std::fs::write(format!("{dir}/{name}-{mode}-{k}-{p:03}.osc"), d)?;
                }
            }
        }
    }
    Ok(())
}
