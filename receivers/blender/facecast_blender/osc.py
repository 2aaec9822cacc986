"""OSC 1.0 datagram parsing (and encoding, for tests and tools). No bpy.

Only what facecast sends is accepted: `i` (int32), `f` (float32) and `s` (string)
arguments, messages and bundles nested at most MAX_DEPTH deep (PROTOCOL.md §1).
Anything else raises OscError with a short reason, so a receiver can count and
skip the datagram.
"""

import struct

MAX_DEPTH = 4
BUNDLE_TAG = b"#bundle\x00"
IMMEDIATELY = 1  # the OSC time tag "immediately"


class OscError(ValueError):
    """A datagram that is not OSC we accept; str() is the reason."""


class Message:
    __slots__ = ("address", "args", "timetag", "bundle")

    def __init__(self, address, args, timetag=None, bundle=None):
        self.address = address
        self.args = args
        # timetag: the enclosing bundle's NTP time tag (None for a bare message);
        # bundle: an id shared by the messages of one bundle element list.
        self.timetag = timetag
        self.bundle = bundle

    def __repr__(self):
        return "Message(%r, %r)" % (self.address, self.args)


def _read_string(data, pos, end):
    nul = data.find(b"\x00", pos, end)
    if nul < 0:
        raise OscError("unterminated string at byte %d" % pos)
    raw = data[pos:nul]
    pos = (nul + 4) & ~3  # NUL plus padding to a multiple of 4
    if pos > end:
        raise OscError("string padding past the end at byte %d" % nul)
    if any(data[nul:pos]):
        raise OscError("non-zero string padding at byte %d" % nul)
    try:
        return raw.decode("utf-8"), pos
    except UnicodeDecodeError:
        raise OscError("string is not UTF-8 at byte %d" % (pos,)) from None


def _parse_message(data, pos, end, timetag, bundle):
    address, pos = _read_string(data, pos, end)
    if not address.startswith("/"):
        raise OscError("address does not start with '/': %r" % address[:40])
    if pos >= end:
        raise OscError("message %s has no type tag string" % address)
    tags, pos = _read_string(data, pos, end)
    if not tags.startswith(","):
        raise OscError("type tags of %s do not start with ','" % address)
    args = []
    for tag in tags[1:]:
        if tag in "if":
            if pos + 4 > end:
                raise OscError("truncated argument in %s" % address)
            args.append(struct.unpack_from(">i" if tag == "i" else ">f", data, pos)[0])
            pos += 4
        elif tag == "s":
            value, pos = _read_string(data, pos, end)
            args.append(value)
        else:
            raise OscError("unsupported type tag %r in %s" % (tag, address))
    if pos != end:
        raise OscError("%d trailing bytes after %s" % (end - pos, address))
    return Message(address, args, timetag, bundle)


def parse_datagram(data):
    """Every message of one datagram, in order, nested bundles flattened.

    Each message has .timetag and .bundle set from its innermost bundle."""
    data = bytes(data)
    if not data:
        raise OscError("empty datagram")
    if len(data) % 4:
        raise OscError("length %d is not a multiple of 4" % len(data))
    out = []
    counter = [0]
    _parse_tagged(data, 0, len(data), 0, out, counter, None, None)
    return out


def _parse_tagged(data, pos, end, depth, out, counter, timetag, bundle):
    if data.startswith(BUNDLE_TAG, pos):
        if depth >= MAX_DEPTH:
            raise OscError("bundles nested more than %d deep" % MAX_DEPTH)
        if end - pos < 16:
            raise OscError("truncated bundle time tag")
        timetag = struct.unpack_from(">Q", data, pos + 8)[0]
        counter[0] += 1
        bundle = counter[0]
        pos += 16
        while pos < end:
            if pos + 4 > end:
                raise OscError("truncated bundle element size at byte %d" % pos)
            size = struct.unpack_from(">i", data, pos)[0]
            pos += 4
            if size <= 0 or size % 4 or pos + size > end:
                raise OscError("bad bundle element size %d at byte %d" % (size, pos - 4))
            _parse_tagged(data, pos, pos + size, depth + 1, out, counter, timetag, bundle)
            pos += size
        return
    out.append(_parse_message(data, pos, end, timetag, bundle))


# --- encoding (tests, tools) -------------------------------------------------


def _pad_string(text):
    raw = text.encode("utf-8") + b"\x00"
    return raw + b"\x00" * (-len(raw) % 4)


def encode_message(address, *args):
    """One OSC message; ints become `i`, floats `f`, strings `s`."""
    tags = ","
    payload = b""
    for arg in args:
        if isinstance(arg, bool) or not isinstance(arg, (int, float, str)):
            raise TypeError("unsupported OSC argument %r" % (arg,))
        if isinstance(arg, int):
            tags += "i"
            payload += struct.pack(">i", arg)
        elif isinstance(arg, float):
            tags += "f"
            payload += struct.pack(">f", arg)
        else:
            tags += "s"
            payload += _pad_string(arg)
    return _pad_string(address) + _pad_string(tags) + payload


def encode_bundle(elements, timetag=IMMEDIATELY):
    """A bundle of already encoded messages or bundles."""
    out = BUNDLE_TAG + struct.pack(">Q", timetag)
    for element in elements:
        out += struct.pack(">i", len(element)) + element
    return out
