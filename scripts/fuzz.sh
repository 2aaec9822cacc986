#!/usr/bin/env bash
# Builds every fuzz target once and runs each for a fixed budget over its committed corpus
# (fuzz/corpus/<target>/, copied to a temporary folder so nothing is written into the
# repository). Fails on any crash, leak, timeout or out-of-memory; the failing input is copied
# to fuzz/artifacts/<target>/ (ignored by git) and its reproduction command printed.
#
#   scripts/fuzz.sh [SECONDS_PER_TARGET] [TARGET...]     # default 15 s, every target
#
# FUZZ_SANITIZER=address|none (default: address) picks the sanitizer; fuzz/README.md says why.
# Needs cargo-fuzz (scripts/install-deps.sh installs it) and stable Rust: RUSTC_BOOTSTRAP=1 lets
# cargo-fuzz pass the nightly-only flags it needs.
set -euo pipefail
cd "$(dirname "$0")/../fuzz"

SECONDS_PER_TARGET="${1:-15}"
shift || true
SANITIZER="${FUZZ_SANITIZER:-address}"
export RUSTC_BOOTSTRAP=1
# candle captures a backtrace for every error it makes when RUST_BACKTRACE is set, which slows
# the checkpoint targets down; panics keep theirs.
export RUST_LIB_BACKTRACE=0

command -v cargo-fuzz >/dev/null || {
  echo "error: cargo-fuzz is not installed (scripts/install-deps.sh installs it)" >&2
  exit 1
}

# Longest input each target is given (libFuzzer's -max_len).
declare -A MAX_LEN=(
  [decode]=8192 [recording]=4096 [audio]=8192 [safetensors]=4096 [pickle]=8192
  [manifest]=4096 [map]=4096
)

if [ $# -gt 0 ]; then
  TARGETS=("$@")
else
  mapfile -t TARGETS < <(cargo fuzz list)
fi

start=$(date +%s)
# -O: optimised; fuzz/Cargo.toml turns debug assertions and overflow checks on for facecast's crates.
cargo fuzz build -O --sanitizer "$SANITIZER" >&2
echo "fuzz build: $(($(date +%s) - start)) s (sanitizer: $SANITIZER)"

TRIPLE="$(rustc -vV | sed -n 's/^host: //p')"
BIN_DIR="${CARGO_TARGET_DIR:-target}/$TRIPLE/release"
WORK="$(mktemp -d "${TMPDIR:-/tmp}/facecast-fuzz.XXXXXX")"
trap 'rm -rf "$WORK"' EXIT

failed=()
printf '%-12s %10s %9s %7s %7s %14s %14s\n' target runs exec/s cov ft "corpus before" "corpus after"
for t in "${TARGETS[@]}"; do
  corpus="$WORK/$t/corpus"
  artifacts="$WORK/$t/artifacts"
  mkdir -p "$corpus" "$artifacts"
  if [ -d "corpus/$t" ]; then
    cp -r "corpus/$t/." "$corpus/"
  fi
  before=$(find "$corpus" -type f | wc -l)
  log="$WORK/$t/log"
  rc=0
  "$BIN_DIR/$t" "$corpus" -max_total_time="$SECONDS_PER_TARGET" -max_len="${MAX_LEN[$t]:-4096}" \
    -timeout=10 -rss_limit_mb=2048 -print_final_stats=1 -artifact_prefix="$artifacts/" \
    >"$log" 2>&1 &
  pid=$!
  wait "$pid" || rc=$?
  # The targets' scratch files (a crash leaves its last one behind).
  rm -f /dev/shm/facecast-fuzz-*-"$pid".*
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  eps=$(sed -n 's/^stat::average_exec_per_sec: *//p' "$log" | tail -1)
  last=$(grep -E '^#[0-9]+.*cov: ' "$log" | tail -1 || true)
  cov=$(sed -n 's/.* cov: \([0-9]*\).*/\1/p' <<<"$last")
  ft=$(sed -n 's/.* ft: \([0-9]*\).*/\1/p' <<<"$last")
  after=$(find "$corpus" -type f | wc -l)
  printf '%-12s %10s %9s %7s %7s %14s %14s\n' "$t" "${runs:-?}" "${eps:-?}" "${cov:-?}" "${ft:-?}" \
    "$before" "$after"
  if [ "$rc" -ne 0 ]; then
    failed+=("$t")
    mkdir -p "artifacts/$t"
    for a in "$artifacts"/*; do
      [ -e "$a" ] || continue
      cp "$a" "artifacts/$t/"
      echo "  $t: failing input kept in fuzz/artifacts/$t/$(basename "$a"); reproduce with" >&2
      echo "    cd fuzz && RUSTC_BOOTSTRAP=1 cargo fuzz run -O $t artifacts/$t/$(basename "$a")" >&2
    done
    echo "---- $t (exit $rc), end of its log:" >&2
    tail -n 60 "$log" >&2
  fi
done
echo "fuzz total: $(($(date +%s) - start)) s"
if [ ${#failed[@]} -gt 0 ]; then
  echo "error: fuzz targets failed: ${failed[*]}" >&2
  exit 1
fi
