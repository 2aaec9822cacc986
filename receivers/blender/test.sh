#!/usr/bin/env bash
# Tests of the Blender add-on receiver: unit tests (plain python3); inside Blender the import,
# coordinate, render and live-stream checks; a zip install as a user does it; and, where
# xvfb-run exists, live mode driven by Blender's own event loop.
#
#   receivers/blender/test.sh [FACECAST_BIN] [OUT_DIR]
#
# FACECAST_BIN defaults to target/release/facecast; OUT_DIR (renders, logs, live recordings, the
# zip) to target/blender-receiver. BLENDER picks the Blender binary (default: blender on PATH).
# BPY_PYTHON, if set, is a python with the PyPI `bpy` module (another Blender version) that runs
# the Blender and install tests again.
set -euo pipefail
HERE="$(cd "$(dirname "$0")" && pwd)"
ROOT="$(cd "$HERE/../.." && pwd)"
FACECAST="$(realpath "${1:-$ROOT/target/release/facecast}")"
OUT="${2:-$ROOT/target/blender-receiver}"
BLENDER="${BLENDER:-blender}"
export PYTHONDONTWRITEBYTECODE=1
mkdir -p "$OUT"
OUT="$(realpath "$OUT")"

[ -x "$FACECAST" ] || { echo "error: no facecast binary at $FACECAST" >&2; exit 1; }
command -v "$BLENDER" >/dev/null || { echo "error: $BLENDER not found (Debian: apt-get install blender)" >&2; exit 1; }

passed=0
failed=0
step() {  # step NAME COMMAND...: run one suite, count it, go on
  local name="$1"; shift
  echo "== $name"
  if "$@"; then passed=$((passed + 1)); else failed=$((failed + 1)); echo "== $name FAILED"; fi
}

# in_blender RUNNER LOG SCRIPT ARGS...: a test script in Blender (RUNNER "blender") or in the
# bpy module (RUNNER a python); the full log is kept, the summary shown.
in_blender() {
  local runner="$1" log="$2" script="$3" rc=0
  shift 3
  if [ "$runner" = blender ]; then
    "$BLENDER" -b --factory-startup --python-exit-code 1 --python "$script" -- "$@" >"$log" 2>&1 || rc=$?
  else
    "$runner" "$script" -- "$@" >"$log" 2>&1 || rc=$?
  fi
  grep -e '^FAIL' -e 'passed, ' -e '^Blender ' -e '^  ' -e 'Traceback' -e 'Error:' "$log" \
    | grep -v -e 'No such file.*\.missing' || true
  [ "$rc" -eq 0 ] || echo "(exit $rc, log: $log)"
  return "$rc"
}

install_test() {  # install_test RUNNER LOG: zip, install into a scratch user folder, enable, import
  local tmp rc=0
  tmp="$(mktemp -d)"
  BLENDER_USER_SCRIPTS="$tmp/scripts" BLENDER_USER_CONFIG="$tmp/config" \
    in_blender "$1" "$2" "$HERE/tests/test_install.py" "$OUT/facecast_blender.zip" || rc=$?
  rm -rf "$tmp"
  return "$rc"
}

python3 "$HERE/make_zip.py" "$OUT/facecast_blender.zip" >/dev/null

step "unit tests (python3, no bpy)" python3 "$HERE/tests/test_unit.py"
step "Blender: import, bones, render, live" in_blender blender "$OUT/blender.log" "$HERE/tests/test_blender.py" "$FACECAST" "$OUT"
step "Blender: zip install, enable, import operator" install_test blender "$OUT/install.log"

if command -v xvfb-run >/dev/null; then
  gui_test() {
    local rc=0
    timeout 180 xvfb-run -a -s "-screen 0 1280x1024x24" "$BLENDER" --factory-startup --python-exit-code 1 \
      --python "$HERE/tests/test_gui.py" -- "$FACECAST" "$OUT" >"$OUT/gui.log" 2>&1 || rc=$?
    grep -e '^gui:' -e 'Traceback' "$OUT/gui.log" || true
    return "$rc"
  }
  step "Blender GUI (Xvfb): live mode on the add-on's timer" gui_test
else
  echo "note: xvfb-run not found; the GUI live test did not run"
fi

if [ -n "${BPY_PYTHON:-}" ]; then
  mkdir -p "$OUT/bpy"
  step "bpy module: import, bones, render, live" in_blender "$BPY_PYTHON" "$OUT/bpy/blender.log" "$HERE/tests/test_blender.py" "$FACECAST" "$OUT/bpy"
  step "bpy module: zip install" install_test "$BPY_PYTHON" "$OUT/bpy/install.log"
fi

echo "renders and logs: $OUT"
echo "blender receiver: $passed passed, $failed failed"
[ "$failed" -eq 0 ]
