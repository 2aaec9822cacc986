"""A non-blocking UDP receiver of facecast OSC frames. No bpy.

poll() drains the socket, feeds every datagram to a FrameDecoder and returns the newest
complete frame (or None): a renderer that redraws at its own rate applies only the latest
state, as the OSC receivers in PROTOCOL.md §7 do.
"""

import socket

from .frames import FrameDecoder

DEFAULT_PORT = 9000
# facecast --fast sends a whole file at once; a larger buffer keeps the kernel from
# dropping datagrams between two polls. The kernel caps it at net.core.rmem_max.
RECV_BUFFER = 8 << 20
MAX_DATAGRAM = 65535


class Receiver:
    def __init__(self, port=DEFAULT_PORT, host="127.0.0.1", profile="auto",
                 namespace="/facecast/default", on_frame=None):
        self.decoder = FrameDecoder(profile, namespace)
        self.on_frame = on_frame  # called with every complete frame, oldest first
        self.frames_received = 0
        self.last_frame = None
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self.sock = socket.socket(family, socket.SOCK_DGRAM)
        try:
            self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, RECV_BUFFER)
        except OSError:
            pass
        try:
            self.sock.bind((host, port))
        except OSError:
            self.sock.close()
            raise
        self.sock.setblocking(False)
        self.port = self.sock.getsockname()[1]

    def poll(self, max_datagrams=100000):
        """Read what has arrived (at most max_datagrams); the newest complete frame or None."""
        newest = None
        for _ in range(max_datagrams):
            try:
                data = self.sock.recv(MAX_DATAGRAM)
            except (BlockingIOError, InterruptedError):
                break
            except OSError as e:
                # ICMP errors (ECONNREFUSED on some platforms) come through recv: count, go on.
                self.decoder.stats["bad"]["socket"] = self.decoder.stats["bad"].get("socket", 0) + 1
                if isinstance(e, ConnectionError):
                    continue
                break
            for frame in self.decoder.feed(data):
                self.frames_received += 1
                newest = frame
                if self.on_frame is not None:
                    self.on_frame(frame)
        if newest is not None:
            self.last_frame = newest
        return newest

    @property
    def stats(self):
        return self.decoder.stats

    def close(self):
        try:
            self.sock.close()
        except OSError:
            pass
