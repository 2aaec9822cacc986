#!/usr/bin/env bash
# Installs the Debian packages facecast needs to build, run its demo and run its tests.
# Used by scripts/demo.sh, scripts/test.sh's callers and .ci/run. Safe to run twice.
set -euo pipefail

PACKAGES=(
  build-essential pkg-config # C toolchain for -sys crates
  espeak-ng                  # speech for the demo clip, the corpus and the streaming tests
  festival festvox-kallpc16k festvox-kdlpc16k festvox-us-slt-hts  # corpus voices (exact Segment timings)
  wamerican                  # the corpus' word list
  liblo-tools                # oscdump: an independent OSC decoder the protocol tests compare against
  libasound2-dev             # ALSA capture (cpal)
  libjack-jackd2-dev jackd2  # JACK capture; the live test runs a JACK server with the dummy backend
  procps                     # pgrep: scripts/test.sh checks that no JACK server is alive
  strace                     # plugin/tests/threads.rs counts the plugin's opens of /proc/cpuinfo
  python3 python3-pip        # python-osc, a third-party VMC sender and decoder in the tests
  slurm-wlm                  # scripts/slurm-batch-test.sh: `facecast batch --shard` as a real job array
  ffmpeg                     # `facecast preview` encodes its MP4 with it; its tests check the MP4 with ffprobe
  # The plugin window loads X11, EGL and Mesa (software GL without a GPU) when it opens; building
  # it links none of them. Then a virtual X server, xwd and xwd-to-PNG for
  # scripts/plugin-window-screenshot.sh.
  libx11-xcb1 libxkbcommon-x11-0 libegl1 libegl-mesa0 libgl1-mesa-dri
  xvfb x11-apps netpbm
  mono-mcs mono-runtime libnunit-cil-dev  # receivers/unity/test.sh: the Unity receiver's C# core and its NUnit tests
  blender                    # receivers/blender/test.sh: the Blender add-on, headless (Workbench renders through surfaceless EGL)
)

SUDO=""
if [ "$(id -u)" -ne 0 ]; then
  command -v sudo >/dev/null || { echo "error: run as root or install sudo" >&2; exit 1; }
  SUDO=sudo
fi

missing=()
for p in "${PACKAGES[@]}"; do
  dpkg-query -W -f='${Status}' "$p" 2>/dev/null | grep -q "install ok installed" || missing+=("$p")
done
if [ ${#missing[@]} -gt 0 ]; then
  echo "installing: ${missing[*]}"
  $SUDO apt-get update -q
  DEBIAN_FRONTEND=noninteractive $SUDO apt-get install -y -q --no-install-recommends "${missing[@]}"
fi

# python-osc: a second independent OSC decoder for the protocol tests (PyPI; test-only).
if command -v python3 >/dev/null && ! python3 -c "import pythonosc" 2>/dev/null; then
  python3 -m pip install --quiet python-osc 2>/dev/null \
    || python3 -m pip install --quiet --break-system-packages python-osc \
    || echo "note: python-osc not installed; its protocol test skips and the monitor's third-party test fails"
fi

# numpy and scipy: the FLAME converter test (scripts/flame_convert.py on a synthetic FLAME pickle
# with a scipy sparse joint regressor; PyPI; test-only).
if command -v python3 >/dev/null && ! python3 -c "import numpy, scipy" 2>/dev/null; then
  python3 -m pip install --quiet numpy scipy 2>/dev/null \
    || python3 -m pip install --quiet --break-system-packages numpy scipy \
    || echo "note: numpy/scipy not installed; the FLAME converter test will say it skipped"
fi

if ! command -v cargo >/dev/null; then
  echo "error: cargo not found. Install Rust (stable) with rustup: https://rustup.rs" >&2
  exit 1
fi

# cargo-fuzz: scripts/fuzz.sh (run by scripts/test.sh) builds and runs the fuzz targets with it
# (crates.io; pinned, with its own lock file).
CARGO_FUZZ_VERSION=0.13.2
if ! command -v cargo-fuzz >/dev/null; then
  cargo install cargo-fuzz --version "$CARGO_FUZZ_VERSION" --locked
fi
