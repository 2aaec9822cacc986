//! `facecast`: speech in, face and head animation out over OSC.

mod batch;
mod bundle;
mod convert;
mod digest;
mod model_args;
mod monitor;
mod output;
mod plot;
mod preview;
mod render;
mod retarget;
mod stream;
mod train;
mod train_encoder;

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
    Render(render::RenderArgs),
    /// Re-generate parts of an animation around kept frames (in-betweening, keyframes).
    Edit(render::EditArgs),
    /// Render a whole list of speech files (folder, glob, CSV/JSON manifest) on every core,
    /// resuming where a previous run stopped; `--shard I/N` for job arrays (docs/BATCH.md).
    Batch(batch::BatchArgs),
    /// One worker of `facecast batch` (started by it; reads jobs on stdin).
    #[command(hide = true)]
    BatchWorker,
    /// Stream a speech file through the real-time engine to OSC receivers.
    Stream(stream::StreamArgs),
    /// Animate live from a capture device (ALSA, JACK) to OSC receivers.
    Live(stream::LiveArgs),
    /// List audio input devices.
    Devices,
    /// Draw an animation's channels over time (PNG), chunk boundaries marked.
    Plot(plot::PlotArgs),
    /// Draw a face animated by an animation, with its speech, as a video (or PNG frames), to
    /// judge lip sync by eye.
    Preview(preview::PreviewArgs),
    /// Tie converted face and head models into a model bundle for --model.
    Bundle(bundle::BundleArgs),
    /// Listen for a facecast OSC stream and print the decoded frames (flame, arkit or vmc).
    Monitor(monitor::MonitorArgs),
    /// Convert an official 3DiFACE checkpoint (model*.pt + args.yml) to safetensors + manifest.
    Convert(convert::ConvertArgs),
    /// Train the face and head models on a facecast dataset (see DATASET.md) into a model folder.
    Train(train::TrainArgs),
    /// Personalise a trained model on a short target dataset (style maps and output layer only).
    Finetune(train::FinetuneArgs),
    /// Pre-train the small Wav2Vec2 audio encoder on a dataset with phoneme timings.
    TrainEncoder(train_encoder::TrainEncoderArgs),
    /// Rig retargeting: learn a linear map between rigs, or run a recording through the adapters.
    Retarget(retarget::RetargetArgs),
}

fn main() -> anyhow::Result<()> {
    facecast_model::kernels::pin_thread_count();
    match Cli::parse().command {
        Command::Render(a) => render::run_render(a),
        Command::Edit(a) => render::run_edit(a),
        Command::Batch(a) => batch::run(a),
        Command::BatchWorker => batch::run_worker(),
        Command::Stream(a) => stream::run_stream(a),
        Command::Live(a) => stream::run_live(a),
        Command::Devices => stream::run_devices(),
        Command::Bundle(a) => bundle::run(a),
        Command::Plot(a) => plot::run(a),
        Command::Preview(a) => preview::run(a),
        Command::Convert(a) => convert::run(a),
        Command::Train(a) => train::run_train(a),
        Command::Finetune(a) => train::run_finetune(a),
        Command::TrainEncoder(a) => train_encoder::run(a),
        Command::Monitor(a) => monitor::run(a),
        Command::Retarget(a) => retarget::run(a),
    }
}
