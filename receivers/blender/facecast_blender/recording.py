"""facecast recordings, JSON and CSV (PROTOCOL.md §8). No bpy.

A Recording holds the layout's groups and, per frame, its index, time (seconds) and
values (one float per channel, groups in layout order). Values are kept as Python
floats, exactly as written (they were written to parse back bit-exactly).
"""

import csv
import json
import math
import os

from .names import ARKIT_NAMES

# Fixed-size groups and their CSV column suffixes.
_AXES = ("x", "y", "z")
_FIXED = {
    "global": _AXES,
    "neck": _AXES,
    "jaw": _AXES,
    "eyes": ("left_x", "left_y", "left_z", "right_x", "right_y", "right_z"),
    "arkit": ARKIT_NAMES,
}
_COUNTED = ("expression", "vertices")


class RecordingError(ValueError):
    pass


class Group:
    __slots__ = ("kind", "count", "offset")

    def __init__(self, kind, count=None, offset=0):
        if kind in _FIXED:
            count = len(_FIXED[kind])
        elif kind == "expression":
            if not isinstance(count, int) or count <= 0:
                raise RecordingError("expression group needs a positive count")
        elif kind == "vertices":
            if not isinstance(count, int) or count <= 0:
                raise RecordingError("vertices group needs a positive count")
            count = count * 3
        else:
            raise RecordingError("unknown layout group %r" % (kind,))
        self.kind = kind
        self.count = count  # channels (vertices: 3 per vertex)
        self.offset = offset

    def columns(self):
        if self.kind in _FIXED:
            return ["%s.%s" % (self.kind, s) for s in _FIXED[self.kind]]
        if self.kind == "expression":
            return ["expression.%d" % i for i in range(self.count)]
        return ["vertices.%d.%s" % (i, a) for i in range(self.count // 3) for a in _AXES]


class Frame:
    __slots__ = ("index", "time", "values")

    def __init__(self, index, time, values):
        self.index = index
        self.time = time
        self.values = values


class Recording:
    def __init__(self, groups, frames, fps=30.0, header=None, path=None):
        self.groups = groups
        self.frames = frames
        self.fps = fps
        self.header = header or {}
        self.path = path

    @property
    def metadata(self):
        return self.header.get("metadata") or {}

    def group(self, kind):
        for g in self.groups:
            if g.kind == kind:
                return g
        return None

    def values(self, frame, kind):
        """The values of group `kind` in one frame, or None if the layout lacks it."""
        g = self.group(kind)
        if g is None:
            return None
        return frame.values[g.offset:g.offset + g.count]

    def audio_path(self):
        """The recording's audio file, if its metadata names one that exists (relative
        paths are tried against the recording's folder, its parents and the working dir)."""
        audio = self.metadata.get("audio")
        if not isinstance(audio, str) or not audio:
            return None
        if os.path.isabs(audio):
            return audio if os.path.exists(audio) else None
        bases = [os.getcwd()]
        if self.path:
            d = os.path.dirname(os.path.abspath(self.path))
            while True:
                bases.append(d)
                parent = os.path.dirname(d)
                if parent == d:
                    break
                d = parent
        for base in bases:
            candidate = os.path.join(base, audio)
            if os.path.exists(candidate):
                return candidate
        return None


def _layout(groups_json):
    if not isinstance(groups_json, list) or not groups_json:
        raise RecordingError("layout.groups must be a non-empty list")
    groups = []
    offset = 0
    for g in groups_json:
        if not isinstance(g, dict) or "kind" not in g:
            raise RecordingError("bad layout group %r" % (g,))
        if any(x.kind == g["kind"] for x in groups):
            raise RecordingError("duplicate layout group %r" % g["kind"])
        group = Group(g["kind"], g.get("count"), offset)
        offset += group.count
        groups.append(group)
    return groups


def _check_header(header):
    if header.get("format") != "facecast-recording":
        raise RecordingError("not a facecast recording (format is %r)" % header.get("format"))
    if header.get("version") != 1:
        raise RecordingError("unsupported recording version %r" % header.get("version"))
    fps = header.get("fps", 30.0)
    if not isinstance(fps, (int, float)) or not fps > 0:
        raise RecordingError("bad fps %r" % (fps,))
    return float(fps)


def _check_frames(frames, width, where):
    last = None
    for i, fr in enumerate(frames):
        if len(fr.values) != width:
            raise RecordingError("%s: frame %d has %d values, the layout %d"
                                 % (where(i), fr.index, len(fr.values), width))
        if not all(math.isfinite(v) for v in fr.values) or not math.isfinite(fr.time):
            raise RecordingError("%s: non-finite value" % where(i))
        if last is not None and fr.index <= last:
            raise RecordingError("%s: frame indices must strictly increase" % where(i))
        last = fr.index


def read_json(path):
    with open(path, "r", encoding="utf-8") as f:
        text = f.read()
    try:
        doc = json.loads(text)
    except json.JSONDecodeError as e:
        hint = " (cut off? see PROTOCOL.md §8)" if '"frames":[' in text and not text.rstrip().endswith("}") else ""
        raise RecordingError("%s: line %d column %d: %s%s" % (path, e.lineno, e.colno, e.msg, hint)) from None
    if not isinstance(doc, dict):
        raise RecordingError("%s: not a JSON object" % path)
    fps = _check_header(doc)
    groups = _layout((doc.get("layout") or {}).get("groups"))
    width = sum(g.count for g in groups)
    frames = []
    for i, fr in enumerate(doc.get("frames") or []):
        try:
            frames.append(Frame(int(fr["index"]), float(fr["time"]), [float(v) for v in fr["values"]]))
        except (KeyError, TypeError, ValueError):
            raise RecordingError("%s: frames[%d] is malformed" % (path, i)) from None
    _check_frames(frames, width, lambda i: "%s: frames[%d]" % (path, i))
    header = {k: v for k, v in doc.items() if k != "frames"}
    return Recording(groups, frames, fps, header, path)


def _layout_from_columns(columns):
    """Rebuild the layout from CSV column names (a CSV without its header line)."""
    groups_json = []
    counts = {}
    for col in columns:
        kind = col.split(".", 1)[0]
        if not groups_json or groups_json[-1]["kind"] != kind:
            groups_json.append({"kind": kind})
        counts[kind] = counts.get(kind, 0) + 1
    for g in groups_json:
        if g["kind"] == "expression":
            g["count"] = counts["expression"]
        elif g["kind"] == "vertices":
            g["count"] = counts["vertices"] // 3
    return groups_json


def read_csv(path):
    with open(path, "r", encoding="utf-8", newline="") as f:
        lines = f.read().splitlines()
    header = {}
    first = 0
    if lines and lines[0].startswith("#"):
        prefix = "# facecast-recording "
        if not lines[0].startswith(prefix):
            raise RecordingError("%s: line 1: unknown comment line" % path)
        try:
            header = json.loads(lines[0][len(prefix):])
        except json.JSONDecodeError as e:
            raise RecordingError("%s: line 1: bad header JSON: %s" % (path, e.msg)) from None
        first = 1
    rows = list(csv.reader(lines[first:]))
    if not rows or rows[0][:2] != ["frame", "time"]:
        raise RecordingError("%s: line %d: expected a 'frame,time,...' column header" % (path, first + 1))
    columns = rows[0][2:]
    if header:
        fps = _check_header(header)
        groups = _layout((header.get("layout") or {}).get("groups"))
    else:
        fps = 30.0
        groups = _layout(_layout_from_columns(columns))
        header = {"format": "facecast-recording", "version": 1, "fps": fps}
    expected = [c for g in groups for c in g.columns()]
    if columns != expected:
        bad = next((i for i, (a, b) in enumerate(zip(columns, expected)) if a != b), min(len(columns), len(expected)))
        raise RecordingError("%s: line %d column %d: columns do not match the layout (%r)"
                             % (path, first + 1, bad + 3, columns[bad] if bad < len(columns) else None))
    frames = []
    for n, row in enumerate(rows[1:]):
        line = first + 2 + n
        if not row:
            continue
        if len(row) != len(columns) + 2:
            raise RecordingError("%s: line %d: %d columns, expected %d" % (path, line, len(row), len(columns) + 2))
        try:
            frames.append(Frame(int(row[0]), float(row[1]), [float(v) for v in row[2:]]))
        except ValueError as e:
            raise RecordingError("%s: line %d: %s" % (path, line, e)) from None
    _check_frames(frames, len(expected), lambda i: "%s: line %d" % (path, first + 2 + i))
    return Recording(groups, frames, fps, header, path)


def read_recording(path):
    """Read a .json or .csv recording (by extension; otherwise by its first byte)."""
    ext = os.path.splitext(path)[1].lower()
    if ext == ".json":
        return read_json(path)
    if ext == ".csv":
        return read_csv(path)
    with open(path, "rb") as f:
        start = f.read(1)
    return read_json(path) if start == b"{" else read_csv(path)
