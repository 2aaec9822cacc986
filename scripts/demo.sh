#!/usr/bin/env bash
# Installs what facecast needs, builds it, and runs the main job: the bundled speech clip streamed
# through the real-time engine on the default model to OSC on loopback, where `facecast monitor`
# decodes the frames.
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
echo "stats: target/demo-stats.json; animation: target/demo.json ($bin plot target/demo.json -o curves.png)"
