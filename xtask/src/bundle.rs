//! `cargo xtask bundle facecast-plugin --release`: builds the plugin and lays out
//! `target/bundled/facecast.clap` and `target/bundled/facecast.vst3` with nice-plug's bundler
//! (names from `bundler.toml`). Other `cargo build` flags pass through.

use anyhow::Result;

pub fn run(args: &[String]) -> Result<()> {
    let args = std::iter::once("bundle".to_string()).chain(args.iter().cloned());
    nice_plug_xtask::main_with_args("cargo xtask", args)
}
