#!/usr/bin/env bash
# Opens the plugin window (plugin/examples/editor_window.rs: the plugin playing the speech clip in
# real time to a local receiver) on a virtual X server with Mesa's software OpenGL, waits until
# frames flow, and saves a screenshot of the window as a PNG.
#
#   scripts/plugin-window-screenshot.sh [OUT.png] [-- editor_window args, e.g. --unreachable]
#
# OUT defaults to /tmp/facecast-window.png. Needs Xvfb, xwd, netpbm and the libraries the window
# loads (installed with apt-get when missing; scripts/install-deps.sh installs them too).
set -euo pipefail
cd "$(dirname "$0")/.."

OUT=/tmp/facecast-window.png
if [ $# -gt 0 ] && [ "$1" != "--" ]; then
  OUT=$1
  shift
fi
[ "${1:-}" = "--" ] && shift
# How long the model may take to load before frames flow; then the status needs a refresh or two.
WAIT_S=${FACECAST_SCREENSHOT_WAIT:-120}

# The same as scripts/install-deps.sh's for the window, for a machine set up without it.
PACKAGES=(libx11-xcb1 libxkbcommon-x11-0 libegl1 libegl-mesa0 libgl1-mesa-dri xvfb x11-apps netpbm)
missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  SUDO=""
  [ "$(id -u)" -ne 0 ] && SUDO=sudo
  echo "installing: ${missing[*]}"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

cargo build -p facecast-plugin --release --example editor_window
BIN="${CARGO_TARGET_DIR:-target}/release/examples/editor_window"

# A free display number.
D=99
while [ -e "/tmp/.X11-unix/X$D" ] || [ -e "/tmp/.X$D-lock" ]; do D=$((D + 1)); done
export DISPLAY=":$D"
LOG=$(mktemp)
APP=""
Xvfb "$DISPLAY" -screen 0 1280x1024x24 -nolisten tcp >/dev/null 2>&1 &
XVFB=$!
cleanup() {
  [ -n "$APP" ] && kill "$APP" 2>/dev/null || true
  kill "$XVFB" 2>/dev/null || true
  rm -f "$LOG"
}
trap cleanup EXIT
for _ in $(seq 50); do [ -e "/tmp/.X11-unix/X$D" ] && break; sleep 0.1; done

# Mesa's software rasteriser (llvmpipe): no GPU needed for the window's OpenGL 3.2.
LIBGL_ALWAYS_SOFTWARE=1 "$BIN" --seconds $((WAIT_S + 30)) "$@" >"$LOG" 2>&1 &
APP=$!
for _ in $(seq $((WAIT_S * 10))); do
  grep -q "editor_window: running" "$LOG" && break
  kill -0 "$APP" 2>/dev/null || { cat "$LOG" >&2; echo "error: the window exited" >&2; exit 1; }
  sleep 0.1
done
grep -q "editor_window: running" "$LOG" || echo "note: no frames after ${WAIT_S} s; the screenshot shows why" >&2
# A few status refreshes (and a measured real-time factor: one per second of audio).
sleep 3
xwd -silent -name facecast | xwdtopnm 2>/dev/null | pnmtopng >"$OUT"
echo "wrote $OUT"
