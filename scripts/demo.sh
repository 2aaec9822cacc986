#!/usr/bin/env bash
# Installs what facecast needs, builds it, and runs the main job.
set -euo pipefail
cd "$(dirname "$0")/.."

scripts/install-deps.sh
cargo build --release --locked --bin facecast
./target/release/facecast --help
