#!/usr/bin/env bash
# Runs facecast's whole test suite: formatting, lints, and every test of every crate (release build,
# because the model parity tests are heavy).
set -euo pipefail
cd "$(dirname "$0")/.."

cargo fmt --all --check
cargo clippy --workspace --all-targets --release --locked -- -D warnings
cargo test --workspace --release --locked
