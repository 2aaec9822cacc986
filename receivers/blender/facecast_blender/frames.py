"""Reassembling facecast frames from OSC datagrams (PROTOCOL.md §1-§4, §10). No bpy.

FrameDecoder.feed(datagram) returns the frames that datagram completed. It never raises:
what it cannot use is counted in .stats (by reason) and skipped.

- Frames with facecast's header (`<ns>/frame` or `/VMC/Thru/facecast/frame`, `i f i i i i`
  or the older `i f i i i`) are reassembled by (stream, frame index) from their parts,
  bundled (each part a bundle: header + `count` messages) or unbundled (the header, then
  `parts - 1` bare messages).
- A new stream id on a namespace supersedes the one before: its waiting frames are dropped
  and its late datagrams are counted as superseded, never mixed in (§1.2).
- Streams without the header (other senders) are read leniently, as `facecast monitor` does:
  VMC values up to `Blend/Apply`, an ARKit array message, per-shape messages up to the end of
  the bundle or a repeated shape.
"""

import math

from .coords import unity_quat_to_flame_axis_angle
from .names import arkit_slot
from .osc import OscError, parse_datagram

VMC_HEADER = "/VMC/Thru/facecast/frame"
MAX_PENDING = 8       # frames waiting for parts, per decoder
MAX_PARTS = 320
SUPERSEDED_MEMORY = 8
PROFILES = ("auto", "arkit", "flame", "vmc")


class LiveFrame:
    """One decoded frame. Rotations are FLAME axis-angle (radians) or None.

    arkit: 52 weights in canonical order, None for a shape the frame did not carry
    (or None when the frame had no ARKit values at all)."""

    __slots__ = ("index", "time", "stream", "arkit", "neck", "global_", "jaw", "headered")

    def __init__(self, index=None, time=None, stream=None):
        self.index = index
        self.time = time
        self.stream = stream
        self.arkit = None
        self.neck = None
        self.global_ = None
        self.jaw = None
        self.headered = index is not None

    def set_shape(self, slot, value):
        if self.arkit is None:
            self.arkit = [None] * 52
        self.arkit[slot] = value

    def empty(self):
        return self.arkit is None and self.neck is None and self.global_ is None and self.jaw is None

    def __repr__(self):
        return "LiveFrame(index=%r, time=%r, stream=%r)" % (self.index, self.time, self.stream)


class FrameError(ValueError):
    """A frame whose messages are unusable; str() is the reason counted."""


def _floats(args, n):
    if len(args) != n or not all(isinstance(a, float) for a in args):
        raise FrameError("bad-arguments")
    if not all(math.isfinite(a) for a in args):
        raise FrameError("non-finite")
    return args


class FrameDecoder:
    def __init__(self, profile="auto", namespace="/facecast/default"):
        if profile not in PROFILES:
            raise ValueError("profile must be one of %s" % ", ".join(PROFILES))
        self.profile = profile
        self.namespace = namespace.rstrip("/")
        self.stats = {"datagrams": 0, "frames": 0, "incomplete": 0, "superseded": 0,
                      "ignored_messages": 0, "headerless_frames": 0, "bad": {}}
        self._pending = {}        # (ns, stream, index) -> dict
        self._order = []          # keys of _pending, oldest first
        self._current = {}        # ns -> current stream id
        self._superseded = {}     # ns -> list of superseded stream ids
        self._unbundled = {}      # ns -> key of the frame whose bare messages come next
        self.last_error = None
        self._loose = None        # headerless frame being collected
        self._loose_bundle_vals = False

    # --- public ------------------------------------------------------------

    def feed(self, data):
        self.stats["datagrams"] += 1
        try:
            messages = parse_datagram(data)
        except OscError as e:
            self._bad("not-osc", e)
            return []
        try:
            return self._datagram(messages)
        except FrameError as e:
            self._bad(str(e))
        except Exception as e:  # a receiver must never stop on a datagram
            self._bad("internal", e)
        return []

    def bad_total(self):
        return sum(self.stats["bad"].values())

    # --- internals -----------------------------------------------------------

    def _bad(self, reason, detail=None):
        self.stats["bad"][reason] = self.stats["bad"].get(reason, 0) + 1
        self.last_error = "%s: %s" % (reason, detail) if detail else reason

    def _header_ns(self, address):
        """The namespace key of a header address, or None if it is not a header."""
        if address == VMC_HEADER:
            return "vmc" if self.profile in ("auto", "vmc") else None
        if self.profile == "vmc" or not address.endswith("/frame"):
            return None
        ns = address[: -len("/frame")]
        if self.namespace and ns != self.namespace:
            return None
        return ns

    def _datagram(self, messages):
        if not messages:
            raise FrameError("empty-frame")  # a bundle with no elements
        first = messages[0]
        ns = self._header_ns(first.address)
        if ns is not None:
            return self._headered(ns, first, messages[1:])
        if first.timetag is None and len(messages) == 1:
            key = self._unbundled_key(first)
            if key is not None:
                return self._unbundled_part(key, first)
        if any(self._header_ns(m.address) is not None for m in messages):
            raise FrameError("missing-header")  # a header, but not first
        return self._headerless(messages)

    def _parse_header(self, msg):
        a = msg.args
        types = [type(x) for x in a]
        if types not in ([int, float, int, int, int, int], [int, float, int, int, int]):
            raise FrameError("bad-header")
        index, time, part, parts, count = a[:5]
        stream = a[5] if len(a) == 6 else None
        if not (index >= 0 and 0 <= part < parts <= MAX_PARTS and count >= 0 and math.isfinite(time)):
            raise FrameError("bad-header")
        return index, time, part, parts, count, stream

    def _track_stream(self, ns, stream):
        """False if the datagram belongs to a superseded stream (and must be dropped)."""
        current = self._current.get(ns, "none")
        if current == stream:
            return True
        old = self._superseded.setdefault(ns, [])
        if stream in old:
            self.stats["superseded"] += 1
            return False
        if current != "none":
            old.append(current)
            del old[:-SUPERSEDED_MEMORY]
            for key in [k for k in self._order if k[0] == ns]:
                self._drop(key)
        self._current[ns] = stream
        return True

    def _drop(self, key, incomplete=True):
        if key in self._pending:
            del self._pending[key]
            self._order.remove(key)
            if incomplete:
                self.stats["incomplete"] += 1
        for ns, k in list(self._unbundled.items()):
            if k == key:
                del self._unbundled[ns]

    def _entry(self, ns, index, time, parts, stream, timetag):
        key = (ns, stream, index)
        entry = self._pending.get(key)
        if entry is not None and (entry["parts"] != parts or entry["time"] != time or entry["timetag"] != timetag):
            self._drop(key)  # restarted stream or stale parts: the newcomer replaces it
            entry = None
        if entry is None:
            while len(self._order) >= MAX_PENDING:
                self._drop(self._order[0])
            entry = {"parts": parts, "time": time, "timetag": timetag, "got": {}, "messages": []}
            self._pending[key] = entry
            self._order.append(key)
        return key, entry

    def _headered(self, ns, header, rest):
        index, time, part, parts, count, stream = self._parse_header(header)
        if not self._track_stream(ns, stream):
            return []
        bundled = header.timetag is not None
        if bundled:
            if count != len(rest):
                raise FrameError("truncated")  # the header says how many messages follow
            key, entry = self._entry(ns, index, time, parts, stream, header.timetag)
            if part in entry["got"]:
                raise FrameError("duplicate-part")
            entry["got"][part] = rest
            if len(entry["got"]) < parts:
                return []
            messages = [m for p in sorted(entry["got"]) for m in entry["got"][p]]
            return self._complete(key, ns, index, time, stream, messages)
        # Unbundled: the header (part 0) first, then parts - 1 bare messages.
        if rest or count != 0 or part != 0:
            raise FrameError("bad-header")
        key, entry = self._entry(ns, index, time, parts, stream, None)
        previous = self._unbundled.get(ns)
        if previous is not None and previous != key:
            self._drop(previous)
        entry["got"] = {0: []}
        entry["messages"] = []
        if parts == 1:
            return self._complete(key, ns, index, time, stream, [])
        self._unbundled[ns] = key
        return []

    def _unbundled_key(self, msg):
        """The waiting unbundled frame a bare message belongs to, if any."""
        addr = msg.address
        for ns, key in self._unbundled.items():
            if (ns == "vmc" and addr.startswith("/VMC/")) or (ns != "vmc" and addr.startswith(ns + "/")):
                return key
        return None

    def _unbundled_part(self, key, msg):
        entry = self._pending[key]
        entry["messages"].append(msg)
        if 1 + len(entry["messages"]) < entry["parts"]:
            return []
        ns, stream, index = key
        return self._complete(key, ns, index, entry["time"], stream, entry["messages"])

    def _complete(self, key, ns, index, time, stream, messages):
        self._drop(key, incomplete=False)
        frame = LiveFrame(index, time, stream)
        for m in messages:
            self._apply(frame, m, ns)
        if frame.empty():
            raise FrameError("empty-frame")
        self.stats["frames"] += 1
        return [frame]

    def _apply(self, frame, m, ns):
        """Put one message's values into `frame` (ns None: headerless, any namespace)."""
        addr, args = m.address, m.args
        if addr.startswith("/VMC/"):
            if addr == "/VMC/Ext/Blend/Val":
                if len(args) != 2 or not isinstance(args[0], str) or not isinstance(args[1], float):
                    raise FrameError("bad-arguments")
                if not math.isfinite(args[1]):
                    raise FrameError("non-finite")
                slot = arkit_slot(args[0])
                if slot is None:
                    self.stats["ignored_messages"] += 1
                else:
                    frame.set_shape(slot, args[1])
            elif addr == "/VMC/Ext/Bone/Pos":
                if len(args) != 8 or not isinstance(args[0], str):
                    raise FrameError("bad-arguments")
                q = _floats(args[1:], 7)[3:]
                try:
                    rot = unity_quat_to_flame_axis_angle(*q)
                except ValueError:
                    raise FrameError("bad-rotation") from None
                if args[0] == "Neck":
                    frame.global_ = rot
                elif args[0] == "Head":
                    frame.neck = rot
                else:
                    self.stats["ignored_messages"] += 1
            else:
                self.stats["ignored_messages"] += 1  # OK, T, Apply, other bones ...
            return
        if ns is None:
            # Headerless: any namespace unless one is set.
            if self.namespace and not addr.startswith(self.namespace + "/"):
                self.stats["ignored_messages"] += 1
                return
            head, _, leaf = addr.rpartition("/")
            shape = leaf if head.endswith("/arkit") else None
        else:
            if not addr.startswith(ns + "/"):
                self.stats["ignored_messages"] += 1
                return
            leaf = addr[len(ns) + 1:]
            shape = leaf[6:] if leaf.startswith("arkit/") else None
        if shape is not None:
            slot = arkit_slot(shape)
            if slot is None:
                self.stats["ignored_messages"] += 1
                return
            frame.set_shape(slot, _floats(args, 1)[0])
        elif leaf == "arkit":
            frame.arkit = list(_floats(args, 52))
        elif leaf in ("neck", "global", "jaw"):
            setattr(frame, "global_" if leaf == "global" else leaf, tuple(_floats(args, 3)))
        else:
            self.stats["ignored_messages"] += 1  # eyes, expression, vertices, unknown

    # --- headerless streams (lenient) ---------------------------------------

    def _headerless(self, messages):
        if self.profile != "auto" and not self._lenient_profile_ok(messages):
            self.stats["ignored_messages"] += len(messages)
            return []
        out = []
        bundled = messages[0].timetag is not None
        for m in messages:
            if m.address == "/VMC/Ext/Blend/Apply":
                self._flush_loose(out)
                continue
            probe = LiveFrame()
            self._apply(probe, m, None)
            loose = self._loose
            if loose is not None and self._repeats(loose, probe):
                self._flush_loose(out)
                loose = None
            if probe.empty():
                continue
            if loose is None:
                loose = self._loose = LiveFrame()
                self._loose_bundle_vals = False
            self._merge(loose, probe)
            if m.address == "/VMC/Ext/Blend/Val":
                self._loose_bundle_vals = True  # VMC values wait for Apply
            elif not bundled and loose.arkit is not None and None not in loose.arkit:
                self._flush_loose(out)
        if bundled and self._loose is not None and not self._loose_bundle_vals:
            self._flush_loose(out)
        return out

    def _lenient_profile_ok(self, messages):
        vmc = messages[0].address.startswith("/VMC/")
        return vmc == (self.profile == "vmc")

    @staticmethod
    def _repeats(frame, probe):
        if probe.arkit is not None and frame.arkit is not None:
            if any(a is not None and b is not None for a, b in zip(frame.arkit, probe.arkit)):
                return True
        return any(getattr(probe, g) is not None and getattr(frame, g) is not None
                   for g in ("neck", "global_", "jaw"))

    @staticmethod
    def _merge(frame, probe):
        if probe.arkit is not None:
            for slot, v in enumerate(probe.arkit):
                if v is not None:
                    frame.set_shape(slot, v)
        for g in ("neck", "global_", "jaw"):
            if getattr(probe, g) is not None:
                setattr(frame, g, getattr(probe, g))

    def _flush_loose(self, out):
        frame, self._loose = self._loose, None
        self._loose_bundle_vals = False
        if frame is None or frame.empty():
            return
        self.stats["frames"] += 1
        self.stats["headerless_frames"] += 1
        frame.index = self.stats["headerless_frames"] - 1  # numbered by the receiver
        out.append(frame)
