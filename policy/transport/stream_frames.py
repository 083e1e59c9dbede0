"""The stream transport's framing: the zenoh transport's wire payloads (policy/transport/wire.py), length-prefixed
on one TCP (or TLS) connection.

    frame    = length u32 little-endian, then `length` bytes of payload
    payload  = an infer request (magic b"CGQ1", wire.py's request)   -> reply: wire.py's reply (magic b"CGA1")
             | the meta request, exactly b"CGM1"                     -> reply: b"CGM1" + UTF-8 JSON (PolicyServer.meta)

One connection carries one request at a time, answered in order; a client that wants several in flight opens
several connections. A frame longer than MAX_FRAME_BYTES (the largest raw image a request may declare, wire.MAX_SIDE
squared x 3, plus its header and texts) is refused before anything is read into memory: the server answers
BAD_REQUEST and closes the connection, since the rest of the frame cannot be skipped at a bounded cost.
"""

from __future__ import annotations

import socket
import ssl
import struct

from policy.transport.wire import MAX_SIDE, MAX_TEXT

LENGTH = struct.Struct("<I")
META_REQUEST = b"CGM1"
MAX_FRAME_BYTES = 3 * MAX_SIDE * MAX_SIDE + 4 * MAX_TEXT + 1024
SCHEMES = ("stream", "stream-tls")


class FrameError(ConnectionError):
    """The peer closed the connection mid-frame, or declared a frame too large to accept."""


class FrameTooLarge(FrameError):
    """A frame header declared more than the reader's limit; nothing of the frame was read."""


def parse_stream_endpoint(endpoint: str) -> tuple[str, str, int]:
    """'stream/HOST:PORT' or 'stream-tls/HOST:PORT' -> (scheme, host, port); ValueError naming what is wrong."""
    scheme, sep, address = endpoint.partition("/")
    if not sep or scheme.lower() not in SCHEMES:
        raise ValueError(f"endpoint {endpoint!r}: expected stream/HOST:PORT or stream-tls/HOST:PORT")
    host, colon, port_text = address.rpartition(":")
    host = host.strip("[]")
    if not colon or not host or not port_text.isdigit() or not 0 < int(port_text) < 65536:
        raise ValueError(f"endpoint {endpoint!r}: expected HOST:PORT after {scheme}/ with a port in 1..65535")
    return scheme.lower(), host, int(port_text)


def send_frame(sock: socket.socket, payload: bytes | bytearray | memoryview) -> None:
    """Length, then payload: one gathering sendmsg on a plain socket (the image is not copied), one sendall on TLS."""
    header = LENGTH.pack(len(payload))
    if isinstance(sock, ssl.SSLSocket):
        sock.sendall(header + bytes(payload))
        return
    view = memoryview(payload).cast("B")
    sent = sock.sendmsg([header, view])
    if sent < len(header):
        sock.sendall(header[sent:])
        sock.sendall(view)
    elif sent < len(header) + len(view):
        sock.sendall(view[sent - len(header):])


def _recv_exact(sock: socket.socket, view: memoryview) -> None:
    got = 0
    while got < len(view):
        n = sock.recv_into(view[got:])
        if n == 0:
            raise FrameError("connection closed" if got == 0 else f"connection closed after {got} of {len(view)} "
                             "bytes of a frame")
        got += n


class FrameReader:
    """Reads frames from one socket into a reusable buffer (grown on demand up to `max_bytes`)."""

    def __init__(self, sock: socket.socket, max_bytes: int = MAX_FRAME_BYTES) -> None:
        self.sock = sock
        self.max_bytes = max_bytes
        self._header = bytearray(LENGTH.size)
        self._buffer = bytearray(1 << 16)

    def read(self) -> memoryview:
        """The next frame's payload (valid until the next read); FrameError if it is too long or cut off."""
        _recv_exact(self.sock, memoryview(self._header))
        (length,) = LENGTH.unpack(self._header)
        if length > self.max_bytes:
            raise FrameTooLarge(f"frame of {length} bytes is above the {self.max_bytes}-byte limit")
        if length > len(self._buffer):
            self._buffer = bytearray(length)
        view = memoryview(self._buffer)[:length]
        _recv_exact(self.sock, view)
        return view
