#!/usr/bin/env bash
# Measures the facecast CLAP in a real CLAP host, Qtractor (Debian's 0.9.x), headless: Xvfb for its
# window, a JACK dummy server for audio. Per preset (low-latency, balanced, quality) it opens a
# session with a 60 s speech clip on an audio track through facecast.clap, plays it in real time
# (JACK transport), stops, and reports what `facecast monitor` received (frames, index range, gaps,
# out of order), whether the audio came out (peak of the recorded master output against the clip's)
# and two screenshots. Passes when frames 0..N-1 (N = 60 s x 30) arrived once, in order, with no gap,
# and the audio came through. A manual measurement tool (issue #25), not run in CI.
#
# Usage: scripts/qtractor-clap-test.sh <path to facecast.clap> <path to facecast binary>
# Environment: FC_WORK (work folder, default a new one under /tmp; kept), FC_PRESETS, FC_SECONDS.
#
# Debian packages: qtractor, xvfb, jackd2 (jackd, jack_transport, jack_rec, jack_lsp),
# x11-apps (xwd), imagemagick (convert), sox, python3, gcc and libasound2-dev (for the shim below).
#
# Qtractor will not start without an ALSA sequencer; where the kernel has none (no /dev/snd/seq, as
# in VMs and containers) scripts/qtractor-fakeseq.c is built and preloaded: a sequencer that never
# has any MIDI. Qtractor exposes only automatable CLAP parameters, so the OSC port and the preset are
# written into the plugin state in the session file (nice-plug's JSON, as the plugin saves it).
set -euo pipefail

if [ $# -ne 2 ]; then
    echo "usage: $0 <path to facecast.clap> <path to facecast binary>" >&2
    exit 2
fi
clap=$(realpath "$1")
facecast=$(realpath "$2")
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/.." && pwd)
presets=${FC_PRESETS:-low-latency balanced quality}
seconds=${FC_SECONDS:-60}
work=${FC_WORK:-$(mktemp -d /tmp/facecast-qtractor.XXXXXX)}
mkdir -p "$work"
for tool in qtractor Xvfb jackd jack_transport jack_rec jack_lsp xwd convert sox python3 cc; do
    command -v "$tool" >/dev/null || { echo "missing: $tool" >&2; exit 2; }
done

pids=()
cleanup() { for p in "${pids[@]}"; do kill -9 "$p" 2>/dev/null || true; done; }
trap cleanup EXIT

# Our own X display and JACK server, so nothing else on the machine is touched.
display=99
while [ -e "/tmp/.X11-unix/X$display" ] || [ -e "/tmp/.X$display-lock" ]; do display=$((display + 1)); done
Xvfb ":$display" -screen 0 1600x1000x24 >"$work/xvfb.log" 2>&1 &
pids+=($!)
export DISPLAY=":$display"
export JACK_DEFAULT_SERVER="facecast-qtractor-$$"

preload=
if [ ! -e /dev/snd/seq ]; then
    cc -shared -fPIC -O1 -o "$work/fakeseq.so" "$here/qtractor-fakeseq.c"
    preload="$work/fakeseq.so"
fi

clip="$work/speech-${seconds}s.wav"
sox "$repo"/assets/speech/*.wav -r 48000 -c 1 -b 16 "$clip" repeat 9 trim 0 "$seconds"
samples=$(soxi -s "$clip")
clip_peak=$(sox "$clip" -n stat 2>&1 | awk '/Maximum amplitude/ {print $3}')
expected=$((seconds * 30))

# write_session <file> <port> <preset>
write_session() {
    python3 - "$1" "$2" "$3" "$clap" "$clip" "$samples" <<'PY'
import base64, json, os, struct, sys, zlib
out, port, preset, clap, clip, samples = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4], sys.argv[5], int(sys.argv[6])
state = {"version": "0.1.0", "params": {
    "bf16": {"bool": False}, "blinks": {"bool": False}, "enable": {"bool": True},
    "expressiveness": {"f32": 1.0}, "gaze": {"bool": False}, "guidance": {"f32": 1.0},
    "head": {"bool": True}, "only-playing": {"bool": True}, "port": {"i32": port},
    "preset": {"string": preset}, "profile": {"string": "arkit"}, "seed": {"i32": 10},
    "smoothing": {"bool": False}, "steps": {"i32": 1}},
    "fields": {"error": "\"\"", "text": json.dumps({"osc_host": "127.0.0.1", "character": "default",
                                                    "model_path": "", "map": ""})}}
data = json.dumps(state, separators=(",", ":")).encode()
data = struct.pack("<Q", len(data)) + data          # nice-plug's CLAP state: u64 LE length, JSON
blob = struct.pack(">I", len(data)) + zlib.compress(data)   # Qt's qCompress
cfg = base64.b64encode(blob).decode()
open(out, "w").write(f"""<?xml version="1.0" encoding="UTF-8"?>
<!DOCTYPE qtractorSession>
<session version="0.9.31" name="fcqt">
 <properties>
  <directory>{os.path.dirname(os.path.abspath(out))}</directory>
  <sample-rate>48000</sample-rate>
  <tempo>120</tempo>
  <ticks-per-beat>960</ticks-per-beat>
  <beats-per-bar>4</beats-per-bar>
  <beat-divisor>2</beat-divisor>
 </properties>
 <tracks>
  <track name="speech" type="audio">
   <properties><input-bus>Master</input-bus><output-bus>Master</output-bus></properties>
   <state><mute>0</mute><solo>0</solo><record>0</record><monitor>0</monitor><gain>1</gain><panning>0</panning></state>
   <clips>
    <clip name="speech">
     <properties><name>speech</name><start>0</start><offset>0</offset><length>{samples}</length>
      <gain>1</gain><panning>0</panning><mute>0</mute></properties>
     <audio-clip><filename>{clip}</filename></audio-clip>
    </clip>
   </clips>
   <plugins>
    <plugin type="CLAP">
     <filename>{clap}</filename><index>0</index><activated>1</activated>
     <configs><config key="state">{cfg}</config></configs>
    </plugin>
   </plugins>
  </track>
 </tracks>
</session>
""")
PY
}

free_port() {
    python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

status=0
for preset in $presets; do
    d="$work/$preset"
    rm -rf "$d"
    mkdir -p "$d"
    jackd -n "$JACK_DEFAULT_SERVER" --no-realtime -d dummy -r 48000 -p 512 >"$d/jackd.log" 2>&1 &
    jack=$!
    pids+=($jack)
    sleep 3
    port=$(free_port)
    write_session "$d/fcqt.qtr" "$port" "$preset"
    "$facecast" monitor --port "$port" --profile arkit --quiet --timeout 36000 >"$d/monitor.log" 2>&1 &
    mon=$!
    XDG_CONFIG_HOME="$d/config" CLAP_PATH="$(dirname "$clap")" LD_PRELOAD="$preload" \
        qtractor "$d/fcqt.qtr" >"$d/qtractor.log" 2>&1 &
    qt=$!
    pids+=($qt)
    for _ in $(seq 60); do
        jack_lsp 2>/dev/null | grep -q '^Qtractor:Master/out_2' && break
        sleep 1
    done
    sleep 3
    sender=$(ss -uapn 2>/dev/null | grep "pid=$qt," | awk '{print $5}' | head -1)
    echo "locate 0" | jack_transport >/dev/null 2>&1
    jack_rec -f "$d/master.wav" -d $((seconds + 6)) -b 16 Qtractor:Master/out_1 Qtractor:Master/out_2 \
        >"$d/jack_rec.log" 2>&1 &
    rec=$!
    t0=$(date +%s.%N)
    echo play | jack_transport >/dev/null 2>&1           # Qtractor follows the JACK transport
    sleep $((seconds / 2))
    xwd -root -silent | convert xwd:- "$d/playing.png"
    sleep $((seconds - seconds / 2 + 1))
    echo stop | jack_transport >/dev/null 2>&1
    t1=$(date +%s.%N)
    sleep 8                                             # the frames owed at a stop
    xwd -root -silent | convert xwd:- "$d/stopped.png"
    kill -INT "$mon" 2>/dev/null || true
    wait "$mon" || true
    wait "$rec" || true
    kill -9 "$qt" 2>/dev/null || true
    wait "$qt" 2>/dev/null || true
    kill "$jack" 2>/dev/null || true
    wait "$jack" 2>/dev/null || true
    played=$(python3 -c "print('%.1f' % ($t1 - $t0))")
    peak=$(sox "$d/master.wav" -n stat 2>&1 | awk '/Maximum amplitude/ {print $3}')
    summary=$(grep '^summary:' "$d/monitor.log" | tail -1 || true)
    read -r frames first last gaps ooo < <(python3 - "$summary" <<'PY'
import re, sys
s = sys.argv[1]
g = lambda p: (re.search(p, s) or [None, "-"])[1]
rng = re.search(r"indices (\d+)\.\.=(\d+)", s)
print(g(r"frames (\d+)"), rng[1] if rng else "-", rng[2] if rng else "-", g(r"gaps (\d+)"), g(r"out of order (\d+)"))
PY
)
    audio_ok=$(python3 -c "print(int(float('${peak:-0}') > 0.5 * float('$clip_peak')))")
    verdict=PASS
    if [ "$first" != 0 ] || [ "$last" = - ] || [ "$last" -lt $((expected - 1)) ] || [ "$gaps" != 0 ]; then
        verdict="FAIL (frames lost)"
    elif [ "$ooo" != 0 ] || [ "$frames" != $((last + 1)) ]; then
        verdict="FAIL (frames repeated or out of order)"
    elif [ "$audio_ok" != 1 ]; then
        verdict="FAIL (no audio at the master output)"
    fi
    [ "$verdict" = PASS ] || status=1
    echo "$preset [qtractor]: $verdict frames $frames (at least $expected), indices $first..=$last, gaps $gaps, out of order $ooo, played ${played} s, master peak ${peak:-?} (clip $clip_peak), JACK xruns $(grep -c XRun "$d/jackd.log" || true), plugin OSC socket -> ${sender:-?} (monitor port $port), screenshots $d/playing.png $d/stopped.png"
done
echo "work folder: $work"
exit $status
