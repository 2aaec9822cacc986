#!/usr/bin/env bash
# Installs what facecast needs, builds it, and runs the main job: the bundled speech clip streamed
# through the real-time engine on the default model to OSC on loopback, where `facecast monitor`
# decodes the frames; then a video of a face drawn from the recorded animation, with the speech.
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/install-deps.sh
cargo build --release --locked --bin facecast
bin=./target/release/facecast

if [ ! -f models/default/holistic.json ]; then
  echo "facecast is built, but this checkout has no default model (models/default/holistic.json)."
  echo "Run it on your own model: $bin stream assets/speech/hello.wav --model holistic.json --to 127.0.0.1:9000"
  $bin --help
  exit 0
fi

port=9000
frames=$(( ( $(stat -c %s assets/speech/hello.wav) - 44 ) / 2 * 30 / 16000 + 1 ))
$bin monitor --port "$port" --bind 127.0.0.1 --profile arkit --count "$frames" --timeout 120 &
monitor=$!
sleep 0.5
$bin stream assets/speech/hello.wav --to "127.0.0.1:$port" --profile arkit \
  --stats target/demo-stats.json --record target/demo.json
wait "$monitor"
# A drawn face of that animation with the speech, to judge the lip sync by eye; without ffmpeg,
# PNG frames in target/preview-frames/ and the ffmpeg command that makes the video of them.
$bin preview target/demo.json --audio assets/speech/hello.wav -o target/preview.mp4
preview=target/preview.mp4
command -v ffmpeg >/dev/null || preview=target/preview-frames/
echo "stats: target/demo-stats.json; animation: target/demo.json ($bin plot target/demo.json -o curves.png); preview: $preview"
