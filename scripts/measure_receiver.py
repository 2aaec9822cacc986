#!/usr/bin/env python3
"""What a receiver sees of a facecast OSC stream, measured with python-osc (an independent decoder).

Listens on a UDP port until the stream has been idle for --idle seconds, then prints one JSON
object:
- frames, datagrams, and frames whose parts never all arrived;
- inter-arrival of complete frames (ms): p50, p95, max;
- a 60 Hz "latest value per tick" receiver (OscJack, extOSC and Unreal's OSC plugin apply the
  latest message they got each frame of the game): the share of frames it ever shows;
- time tags: how far the latest tag lay in the future of its arrival (ms), and immediate tags;
- ARKit weights outside [0, 1] (arkit array, per-shape, VMC Blend/Val).

Usage: measure_receiver.py --port 9000 [--idle 2] [--first-timeout 120] [--tick-hz 60]
"""

import argparse
import json
import socket
import sys
import time

from pythonosc import osc_bundle, osc_message
from pythonosc.parsing import osc_types


def messages(dgram):
    """(time tag or None for a bare message / 'immediate', [messages]) of one datagram."""
    if osc_bundle.OscBundle.dgram_is_bundle(dgram):
        b = osc_bundle.OscBundle(dgram)
        tag = "immediate" if b.timestamp == osc_types.IMMEDIATELY else b.timestamp
        out = []

        def walk(bundle):
            for c in bundle:
                if isinstance(c, osc_message.OscMessage):
                    out.append(c)
                else:
                    walk(c)

        walk(b)
        return tag, out
    return None, [osc_message.OscMessage(dgram)]


def percentile(sorted_values, p):
    if not sorted_values:
        return None
    return sorted_values[min(len(sorted_values) - 1, int(round(p * (len(sorted_values) - 1))))]


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--port", type=int, required=True)
    ap.add_argument("--idle", type=float, default=2.0)
    ap.add_argument("--first-timeout", type=float, default=120.0)
    ap.add_argument("--tick-hz", type=float, default=60.0)
    a = ap.parse_args()

    sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4 << 20)
    sock.bind(("127.0.0.1", a.port))
    sock.settimeout(a.first_timeout)

    parts_seen = {}  # frame index -> parts received
    complete = []  # (arrival, index) of each frame when its last part arrived
    datagrams = 0
    future_ms = []
    immediate = 0
    untagged = 0
    arkit_values = 0
    out_of_range = 0
    min_w, max_w = None, None
    errors = 0

    def weight(v):
        nonlocal arkit_values, out_of_range, min_w, max_w
        arkit_values += 1
        if not 0.0 <= v <= 1.0:
            out_of_range += 1
        min_w = v if min_w is None else min(min_w, v)
        max_w = v if max_w is None else max(max_w, v)

    while True:
        try:
            dgram = sock.recv(65536)
        except socket.timeout:
            break
        now = time.time()
        sock.settimeout(a.idle)
        datagrams += 1
        try:
            tag, msgs = messages(dgram)
        except Exception:  # a datagram python-osc cannot parse
            errors += 1
            continue
        if tag == "immediate":
            immediate += 1
        elif tag is None:
            untagged += 1
        else:
            future_ms.append((tag - now) * 1e3)
        for m in msgs:
            addr, p = m.address, m.params
            if addr.endswith("/frame"):
                index, part, parts = p[0], p[2], p[3]
                seen = parts_seen.get(index, 0) + 1
                parts_seen[index] = seen
                if seen == parts:
                    complete.append((now, index))
            elif addr.endswith("/arkit") and len(p) == 52:
                for v in p:
                    weight(v)
            elif "/arkit/" in addr and len(p) == 1:
                weight(p[0])
            elif addr == "/VMC/Ext/Blend/Val":
                weight(p[1])

    complete.sort()
    arrivals = [t for t, _ in complete]
    gaps = sorted((b - a_) * 1e3 for a_, b in zip(arrivals, arrivals[1:]))
    shown = set()
    if arrivals:
        # Every tick shows the latest frame complete by then.
        tick = 1.0 / a.tick_hz
        t = arrivals[0]
        i = 0
        latest = None
        while t <= arrivals[-1] + tick:
            while i < len(complete) and complete[i][0] <= t:
                latest = complete[i][1]
                i += 1
            if latest is not None:
                shown.add(latest)
            t += tick
    future_ms.sort()
    print(
        json.dumps(
            {
                "datagrams": datagrams,
                "unparsed_datagrams": errors,
                "frames": len(complete),
                "incomplete_frames": sum(1 for i, n in parts_seen.items() if i not in {c[1] for c in complete}),
                "inter_arrival_ms": {
                    "p50": percentile(gaps, 0.5),
                    "p95": percentile(gaps, 0.95),
                    "max": gaps[-1] if gaps else None,
                },
                "tick_receiver": {
                    "hz": a.tick_hz,
                    "frames_shown": len(shown),
                    "share_shown": len(shown) / len(complete) if complete else None,
                },
                "time_tags": {
                    "immediate": immediate,
                    "untagged": untagged,
                    "future_ms_max": future_ms[-1] if future_ms else None,
                    "future_ms_p50": percentile(future_ms, 0.5),
                },
                "arkit": {
                    "values": arkit_values,
                    "outside_0_1": out_of_range,
                    "min": min_w,
                    "max": max_w,
                },
            }
        )
    )
    return 0


if __name__ == "__main__":
    sys.exit(main())
