//! `facecast`: speech in, face and head animation out over OSC.

mod cli;

use clap::{Parser, Subcommand};

/// Speech-driven 3D face and head animation (3DiFACE) streamed over OSC.
#[derive(Parser, Debug)]
#[command(name = "facecast", version)]
struct Cli {
    #[command(subcommand)]
    command: Command,
}

#[derive(Subcommand, Debug)]
enum Command {
    /// Animate a speech file offline (face + head) and write the animation (JSON or CSV).
    Render(cli::render::RenderArgs),
    /// Re-generate parts of an animation around kept frames (in-betweening, keyframes).
    Edit(cli::render::EditArgs),
    /// Stream a speech file through the real-time engine to OSC receivers.
    Stream(cli::stream::StreamArgs),
    /// Animate live from a capture device (ALSA, JACK) to OSC receivers.
    Live(cli::stream::LiveArgs),
    /// List audio input devices.
    Devices,
    /// Draw an animation's channels over time (PNG), chunk boundaries marked.
    Plot(cli::plot::PlotArgs),
    /// Tie converted face and head models into a model bundle for --model.
    Bundle(cli::bundle::BundleArgs),
    /// Listen for a facecast OSC stream and print the decoded frames (flame, arkit or vmc).
    Monitor(cli::monitor::MonitorArgs),
    /// Convert an official 3DiFACE checkpoint (model*.pt + args.yml) to safetensors + manifest.
    Convert(cli::convert::ConvertArgs),
    /// Train the face and head models on a facecast dataset (see DATASET.md) into a model folder.
    Train(cli::train::TrainArgs),
    /// Personalise a trained model on a short target dataset (style maps and output layer only).
    Finetune(cli::train::FinetuneArgs),
    /// Pre-train the small Wav2Vec2 audio encoder on a dataset with phoneme timings.
    TrainEncoder(cli::train_encoder::TrainEncoderArgs),
    /// Rig retargeting: learn a linear map between rigs, or run a recording through the adapters.
    Retarget(cli::retarget::RetargetArgs),
}

fn main() -> anyhow::Result<()> {
    facecast_runtime::kernels::pin_thread_count();
    match Cli::parse().command {
        Command::Render(a) => cli::render::run_render(a),
        Command::Edit(a) => cli::render::run_edit(a),
        Command::Stream(a) => cli::stream::run_stream(a),
        Command::Live(a) => cli::stream::run_live(a),
        Command::Devices => cli::stream::run_devices(),
        Command::Bundle(a) => cli::bundle::run(a),
        Command::Plot(a) => cli::plot::run(a),
        Command::Convert(a) => cli::convert::run(a),
        Command::Train(a) => cli::train::run_train(a),
        Command::Finetune(a) => cli::train::run_finetune(a),
        Command::TrainEncoder(a) => cli::train_encoder::run(a),
        Command::Monitor(a) => cli::monitor::run(a),
        Command::Retarget(a) => cli::retarget::run(a),
    }
}
