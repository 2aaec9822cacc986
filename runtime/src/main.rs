//! `facecast`: speech in, face and head animation out over OSC.

use clap::Parser;

/// Speech-driven 3D face and head animation (3DiFACE) streamed over OSC.
#[derive(Parser, Debug)]
#[command(name = "facecast", version, about)]
struct Cli {}

fn main() -> anyhow::Result<()> {
    let _cli = Cli::parse();
    Ok(())
}
