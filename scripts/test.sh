#!/usr/bin/env bash
# Runs facecast's whole test suite: formatting, lints, the crate-graph check, and every test of every
# crate (release build, because the model parity tests are heavy).
set -euo pipefail
cd "$(dirname "$0")/.."

# The live-capture test needs a JACK server; the dummy backend needs no sound card.
export JACK_NO_START_SERVER=1
if ! jack_lsp >/dev/null 2>&1; then
  # With no JACK server process alive, every entry of JACK's shared registry is stale (a killed
  # server never removes its own, and the registry holds eight); clear them so jackd can start.
  if ! pgrep -x 'jackd|jackdbus' >/dev/null; then
    rm -rf /dev/shm/jack-shm-registry /dev/shm/jack-[0-9]* /dev/shm/jack_*
  fi
  jackd --no-realtime -d dummy -r 48000 -p 512 -C 2 -P 2 >"${TMPDIR:-/tmp}/facecast-jackd.log" 2>&1 &
  JACKD_PID=$!
  trap 'kill $JACKD_PID 2>/dev/null; wait $JACKD_PID 2>/dev/null' EXIT
  jack_wait -w -t 10 >/dev/null
fi

cargo fmt --all --check
cargo clippy --workspace --all-targets --release --locked -- -D warnings
# The crate graph: no forbidden edge (docs/ARCHITECTURE.md), e.g. engine → candle, plugin → cpal.
cargo xtask deps
cargo test --workspace --release --locked
# The Unity package's engine-independent core: unit tests and end to end against the release
# binary (Mono; Unity itself is not used).
receivers/unity/test.sh "${CARGO_TARGET_DIR:-target}/release/facecast"
# The Blender add-on: unit tests, import, render and live checks in Blender, the zip install, and
# live in a window under Xvfb.
receivers/blender/test.sh "${CARGO_TARGET_DIR:-target}/release/facecast"
# `facecast batch --shard` as a 3-task Slurm job array on a one-node cluster it starts itself
# (slurmd runs jobs as their user, so it needs root).
if [ "$(id -u)" = 0 ]; then
  scripts/slurm-batch-test.sh "${CARGO_TARGET_DIR:-target}/release/facecast"
else
  echo "note: the Slurm batch test needs root and did not run"
fi
# Every fuzz target for 15 s over its committed corpus; fails on any crash. Without a sanitizer:
# a cheaper build and several times the executions of an AddressSanitizer one (fuzz/README.md).
FUZZ_SANITIZER=none scripts/fuzz.sh 15
