#!/usr/bin/env bash
# Measures the facecast VST3 in a real host's offline render: Ardour 7 headless export
# (ardour7-export) of a 60 s speech clip through the plugin, once per preset (low-latency,
# balanced, quality), with `facecast monitor` counting the frames that arrive over OSC/UDP.
# A preset passes when every frame index 0..N-1 (N = 60 s x 30 fps = 1800) arrives once, in order
# (frames past N-1 are reported, not failed: Ardour also renders the latency pre-roll).
# Prints one result line per preset; exits non-zero if any preset loses, repeats or reorders a
# frame (or the export fails). A manual measurement tool (issue #25), not run in CI.
#
# Usage: scripts/ardour-bounce-test.sh <path to facecast.vst3> <path to facecast binary>
# Environment: FC_WORK (work folder, default a new one under /tmp; kept), FC_PRESETS (default
# "low-latency balanced quality"), FC_SECONDS (clip length, default 60), FC_DRAIN (seconds the
# monitor keeps listening after ardour7-export exits, default 2), FC_EXPORTER (ardour7-export, the
# default, or lua: scripts/ardour-bounce-export.lua renders with Ardour's own SimpleExport in
# ardour7-lua and keeps the session, and so the plugin, alive until the monitor has counted N
# frames and none came for FC_SETTLE_S seconds (default 3), or FC_HOLD_S seconds (default 900) passed).
#
# Debian packages: ardour (7.x: ardour7-lua, ardour7-export, /usr/lib/ardour7/ardour-vst3-scanner),
# sox, python3. Ardour 7.3 has no CLAP support, hence the VST3.
#
# How: ardour7-lua runs scripts/ardour-bounce-session.lua to make a session with a mono track and
# the plugin ("Send only while playing" on, so nothing streams while the session loads); Ardour 7's
# Lua cannot import a file headless and does not show non-automatable VST3 parameters, so this
# script then adds the clip (Source, Region, session range) to the session file and writes the
# OSC port and the preset into the plugin's saved state (nice-plug's JSON in Ardour's VST3 chunk).
set -euo pipefail

if [ $# -ne 2 ]; then
    echo "usage: $0 <path to facecast.vst3> <path to facecast binary>" >&2
    exit 2
fi
vst3=$(realpath "$1")
facecast=$(realpath "$2")
here=$(cd "$(dirname "$0")" && pwd)
repo=$(cd "$here/.." && pwd)
presets=${FC_PRESETS:-low-latency balanced quality}
seconds=${FC_SECONDS:-60}
drain=${FC_DRAIN:-2}
exporter=${FC_EXPORTER:-ardour7-export}
hold=${FC_HOLD_S:-900}
settle=${FC_SETTLE_S:-3}
case "$exporter" in ardour7-export|lua) ;; *) echo "FC_EXPORTER: ardour7-export or lua" >&2; exit 2;; esac
work=${FC_WORK:-$(mktemp -d /tmp/facecast-ardour.XXXXXX)}
mkdir -p "$work"
uid=6661636563617374506C7567696E3031

for tool in ardour7-lua ardour7-export sox python3; do
    command -v "$tool" >/dev/null || { echo "missing: $tool" >&2; exit 2; }
done
scanner=/usr/lib/ardour7/ardour-vst3-scanner
[ -x "$scanner" ] || { echo "missing: $scanner (Debian package ardour)" >&2; exit 2; }
[ -f "$vst3/Contents/x86_64-linux/facecast.so" ] || { echo "not a facecast VST3 bundle: $vst3" >&2; exit 2; }

# Ardour's plugin cache and config, and the plugin's model cache, live in the work folder.
export XDG_CACHE_HOME="$work/cache" XDG_CONFIG_HOME="$work/config"
mkdir -p "$XDG_CACHE_HOME" "$XDG_CONFIG_HOME" "$work/vst3"
ln -sfn "$vst3" "$work/vst3/facecast.vst3"
export VST3_PATH="$work/vst3"

# The clip: the repository's speech, repeated and cut to $seconds s, 48 kHz mono.
clip="$work/speech-${seconds}s.wav"
sox "$repo"/assets/speech/*.wav -r 48000 -c 1 -b 16 "$clip" repeat 9 trim 0 "$seconds"
samples=$(soxi -s "$clip")
expected=$((seconds * 30))

# Ardour indexes VST3 bundles with its scanner (headless sessions read only that cache).
LD_LIBRARY_PATH=/usr/lib/ardour7 "$scanner" -f -q "$work/vst3/facecast.vst3" >"$work/scan.log" 2>&1 \
    || { echo "ardour-vst3-scanner failed:" >&2; cat "$work/scan.log" >&2; exit 1; }

base="$work/base/fcbounce"
rm -rf "$work/base"
mkdir -p "$work/base"
FC_SESSION_DIR="$base" FC_PLUGIN_UID="$uid" \
    ardour7-lua "$here/ardour-bounce-session.lua" >"$work/session.log" 2>&1 \
    || { echo "ardour7-lua failed:" >&2; tail -20 "$work/session.log" >&2; exit 1; }
[ -f "$base/fcbounce.ardour" ] || { echo "no session written:" >&2; tail -20 "$work/session.log" >&2; exit 1; }

# patch_session <session dir> <port> <preset>: the clip as a region at 0 on the track's playlist,
# the session range over it, and port + preset in the plugin state.
patch_session() {
    python3 - "$1" "$2" "$3" "$clip" "$samples" <<'PY'
import base64, os, re, shutil, struct, sys, json
import xml.etree.ElementTree as ET
sdir, port, preset, clip, samples = sys.argv[1], int(sys.argv[2]), sys.argv[3], sys.argv[4], int(sys.argv[5])
name = os.path.basename(sdir)
path = os.path.join(sdir, name + ".ardour")
tree = ET.parse(path)
root = tree.getroot()
sc = int(root.find("TempoMap").get("superclocks-per-second"))  # Ardour 7: 282240000
rate = int(root.get("sample-rate"))
length = samples * sc // rate
counter = int(root.get("id-counter"))
def new_id():
    global counter
    counter += 1
    return str(counter)
audiofiles = os.path.join(sdir, "interchange", name, "audiofiles")
os.makedirs(audiofiles, exist_ok=True)
fname = os.path.basename(clip)
shutil.copy(clip, os.path.join(audiofiles, fname))
src = new_id()
sources = root.find("Sources")
ET.SubElement(sources, "Source", {"name": fname, "type": "audio", "flags": "", "id": src,
    "captured-for": "", "take-id": "", "channel": "0", "origin": "", "gain": "1"})
route = next(r for r in root.find("Routes") if r.get("name") == "speech")
pl_id = route.get("audio-playlist")
playlist = next(p for p in root.find("Playlists") if p.get("id") == pl_id)
ET.SubElement(playlist, "Region", {"name": os.path.splitext(fname)[0], "id": new_id(), "type": "audio",
    "muted": "0", "opaque": "1", "locked": "0", "video-locked": "0", "automatic": "0", "whole-file": "0",
    "import": "0", "external": "0", "sync-marked": "0", "left-of-split": "0", "right-of-split": "0",
    "hidden": "0", "position-locked": "0", "valid-transients": "0", "start": "a0",
    "length": "a%d@a0" % length, "sync-position": "a0", "ancestral-start": "a0",
    "ancestral-length": "a0@a0", "stretch": "1", "shift": "1", "layering-index": "0", "tags": "",
    "contents": "0", "first-edit": "nothing", "source-0": src, "master-source-0": src,
    "channels": "1", "envelope-active": "0", "default-fade-in": "0", "default-fade-out": "0",
    "fade-in-active": "0", "fade-out-active": "0", "scale-amplitude": "1"})
locations = root.find("Locations")
ET.SubElement(locations, "Location", {"id": new_id(), "name": "session", "start": "a0",
    "end": "a%d" % length, "flags": "IsSessionRange", "locked": "0", "timestamp": "0", "cue": "0"})
root.set("id-counter", str(counter + 1))
# The plugin state: Ardour's VST3 chunk ("VST3", version, class id, list offset; Comp and Cont data;
# a List of (id, offset, size)); the component state is nice-plug's JSON.
proc = next(p for p in route.iter("Processor") if p.get("type") == "vst3")
chunk = proc.find("vst3").find("chunk")
blob = base64.b64decode(chunk.text)
assert blob[:4] == b"VST3", "unexpected VST3 chunk"
head, listoff = blob[:40], struct.unpack("<q", blob[40:48])[0]
assert blob[listoff:listoff + 4] == b"List"
n = struct.unpack("<i", blob[listoff + 4:listoff + 8])[0]
parts = {}
order = []
for i in range(n):
    e = blob[listoff + 8 + 20 * i:listoff + 28 + 20 * i]
    off, size = struct.unpack("<qq", e[4:])
    parts[e[:4]] = blob[off:off + size]
    order.append(e[:4])
state = json.loads(parts[b"Comp"])
state["params"]["port"] = {"i32": port}
state["params"]["preset"] = {"string": preset}
state["params"]["only-playing"] = {"bool": True}
parts[b"Comp"] = json.dumps(state, separators=(",", ":")).encode()
body, entries, off = b"", b"", 48
for k in order:
    entries += k + struct.pack("<qq", off, len(parts[k]))
    body += parts[k]
    off += len(parts[k])
blob = head + struct.pack("<q", off) + body + b"List" + struct.pack("<i", len(order)) + entries
chunk.text = base64.b64encode(blob).decode()
tree.write(path, encoding="UTF-8", xml_declaration=True)
print("patched %s: %d samples (%s), port %d, preset %s" % (path, samples, "a%d" % length, port, preset))
PY
}

free_port() {
    python3 -c 'import socket; s=socket.socket(socket.AF_INET, socket.SOCK_DGRAM); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])'
}

status=0
for preset in $presets; do
    sdir="$work/$preset/fcbounce"
    rm -rf "$work/$preset"
    mkdir -p "$work/$preset"
    cp -a "$base" "$sdir"
    port=$(free_port)
    patch_session "$sdir" "$port" "$preset" >"$work/$preset/patch.log"
    out="$work/$preset/export.wav"
    rc=0
    # The monitor prints one line per frame (stdout, with its summary at the end); problems go to stderr.
    "$facecast" monitor --port "$port" --profile arkit --timeout 36000 \
        >"$work/$preset/frames.log" 2>"$work/$preset/monitor.err" &
    mon=$!
    sleep 0.5
    t0=$(date +%s.%N)
    if [ "$exporter" = lua ]; then
        # Tell the Lua exporter to close the session once N frames have arrived and no more came
        # for $settle s (so frames past N-1, if any, are still counted).
        done_file="$work/$preset/monitor.done"
        rm -f "$done_file"
        (
            last=-1; still=0
            while :; do
                n=$(grep -vc '^facecast monitor:\|^summary:' "$work/$preset/frames.log" || true)
                if [ "$n" = "$last" ]; then still=$((still + 1)); else still=0; last=$n; fi
                if [ "$n" -ge "$expected" ] && [ "$still" -ge $((settle * 2)) ]; then touch "$done_file"; break; fi
                sleep 0.5
            done
        ) &
        watcher=$!
        FC_SESSION_DIR="$sdir" FC_EXPORT_DIR="$work/$preset" FC_DONE_FILE="$done_file" FC_HOLD_S="$hold" \
            ardour7-lua "$here/ardour-bounce-export.lua" >"$work/$preset/export.log" 2>&1 || rc=$?
        kill "$watcher" 2>/dev/null || true
        wait "$watcher" 2>/dev/null || true
        [ -f "$out" ] || out=$(ls "$work/$preset"/export*.wav 2>/dev/null | head -1)
        grep -q '^export: ' "$work/$preset/export.log" || [ "$rc" -ne 0 ] || rc=1
        t1=$(python3 -c "import re,sys; m=re.search(r'^export: ([0-9.]+) s', open(sys.argv[1]).read(), re.M); print($t0 + float(m[1]) if m else 0)" "$work/$preset/export.log")
        held=$(grep -o 'held the session [0-9.]* s' "$work/$preset/export.log" | grep -oE '[0-9]+(\.[0-9]+)? s' | head -1 || echo '? s')
    else
        ardour7-export -o "$out" "$sdir" fcbounce >"$work/$preset/export.log" 2>&1 || rc=$?
        t1=$(date +%s.%N)
        held="0 s (ardour7-export exits after the render)"
    fi
    sleep "$drain"
    kill -INT "$mon" 2>/dev/null || true
    wait "$mon" || true
    wall=$(python3 -c "print('%.1f' % ($t1 - $t0))")
    summary=$(grep '^summary:' "$work/$preset/frames.log" | tail -1 || true)
    # "summary: frames F (indices A..=B), ..., gaps G (M frames missing), out of order O; ..."
    read -r frames first last gaps missing ooo < <(python3 - "$summary" <<'PY'
import re, sys
s = sys.argv[1]
g = lambda p: (re.search(p, s) or [None, "-"])[1]
rng = re.search(r"indices (\d+)\.\.=(\d+)", s)
print(g(r"frames (\d+)"), rng[1] if rng else "-", rng[2] if rng else "-", g(r"gaps (\d+)"),
      g(r"\((\d+) frames missing\)"), g(r"out of order (\d+)"))
PY
)
    # The time each frame carries (t=) against its index: how far the index runs ahead of the audio.
    lag=$(awk -v k=$((expected - 1)) '$1 == "frame" && $2 == k { t = $3; sub(/^t=/, "", t); if (t == "") t = $4; sub(/s$/, "", t); printf "%.3f", k / 30 - t; exit }' "$work/$preset/frames.log")
    verdict=PASS
    if [ "$rc" -ne 0 ] || [ -z "$out" ] || [ ! -f "$out" ]; then
        verdict="FAIL ($exporter exit $rc, see $work/$preset/export.log)"
    elif [ "$first" != 0 ] || [ "$last" = - ] || [ "$last" -lt $((expected - 1)) ] || [ "$gaps" != 0 ]; then
        verdict="FAIL (frames lost)"
    elif [ "$ooo" != 0 ] || [ "$frames" != $((last + 1)) ]; then
        verdict="FAIL (frames repeated or out of order)"
    fi
    [ "$verdict" = PASS ] || status=1
    extra=-
    [ "$last" = - ] || extra=$((last - expected + 1))
    echo "$preset [$exporter]: $verdict frames $frames (expected $expected = ${seconds} s x 30), indices $first..=$last ($extra past N-1), gaps $gaps ($missing missing), out of order $ooo, export ${wall} s, session held after export ${held}, frame N-1 carries t = (N-1)/30 - ${lag:-?} s, port $port"
    grep -i 'facecast' "$work/$preset/export.log" | sed "s/^/  [$preset log] /" | head -20 || true
done
echo "work folder: $work"
exit $status
