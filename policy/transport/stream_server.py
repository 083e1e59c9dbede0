"""`cogact-serve --stream-listen stream/HOST:PORT`: the policy over the stream transport (stream_frames.py).

The same PolicyServer answers: its `serve_request` (one request at a time through the model, whichever front end
it came by, with the deadline rule) and its `meta`. One thread accepts, one thread per connection reads a frame,
answers it and reads the next, so a slow client holds only its own connection. At most `max_connections` at once;
a connection beyond that is closed at once. A frame that is not a request gets a BAD_REQUEST reply (as zenoh's
front end does); an oversized one gets BAD_REQUEST and the connection is closed.

Why it exists beside zenoh: one policy request over zenoh's query / reply costs about twice the round trip of a
plain length-prefixed TCP exchange of the same bytes, most of it in zenoh's Python binding (`cogact-bench runtime`
shows both, with openpi's websocket + msgpack as the baseline).
"""

from __future__ import annotations

import json
import socket
import ssl
import threading
import time
from collections.abc import Callable
from typing import Any

from policy.transport.stream_frames import META_REQUEST, FrameError, FrameReader, FrameTooLarge, send_frame
from policy.transport.wire import Status, encode_reply

LISTEN_BACKLOG = 16


class StreamPolicyServer:
    """Serve `serve_request(payload, t_recv) -> reply` and `meta() -> dict` on host:port (TLS with `ssl_context`)."""

    def __init__(self, serve_request: Callable[[bytes, float], bytes], meta: Callable[[], dict[str, Any]],
                 host: str, port: int, ssl_context: ssl.SSLContext | None = None, max_connections: int = 8,
                 model_id: str = "") -> None:
        self._serve_request = serve_request
        self._meta = meta
        self._ssl = ssl_context
        self._model_id = model_id
        self._max_connections = max_connections
        self._stop = threading.Event()
        self._lock = threading.Lock()
        self._connections: set[socket.socket] = set()
        family = socket.AF_INET6 if ":" in host else socket.AF_INET
        self._listener = socket.socket(family, socket.SOCK_STREAM)
        self._listener.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
        self._listener.bind((host, port))
        self._listener.listen(LISTEN_BACKLOG)
        self.address: tuple[str, int] = self._listener.getsockname()[:2]
        self._acceptor = threading.Thread(target=self._accept_loop, name="stream-accept", daemon=True)
        self._acceptor.start()

    # ---------------------------------------------------------------------------------------------- accept
    def _accept_loop(self) -> None:
        while not self._stop.is_set():
            try:
                sock, _ = self._listener.accept()
            except OSError:  # the listener was closed: the server is stopping
                return
            with self._lock:
                full = len(self._connections) >= self._max_connections
                if not full:
                    self._connections.add(sock)
            if full:
                sock.close()
                continue
            threading.Thread(target=self._connection, args=(sock,), name="stream-conn", daemon=True).start()

    # ---------------------------------------------------------------------------------------------- one peer
    def _connection(self, sock: socket.socket) -> None:
        try:
            sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
            if self._ssl is not None:
                sock.settimeout(10.0)  # a peer that never finishes its handshake does not hold a thread forever
                raw, sock = sock, self._ssl.wrap_socket(sock, server_side=True)
                sock.settimeout(None)
                with self._lock:
                    self._connections.discard(raw)
                    self._connections.add(sock)
            reader = FrameReader(sock)
            while not self._stop.is_set():
                try:
                    payload = reader.read()
                except FrameTooLarge as e:
                    send_frame(sock, self._bad_request(str(e)))
                    return
                except FrameError:  # the peer closed the connection
                    return
                t_recv = time.monotonic()
                if payload == META_REQUEST:
                    send_frame(sock, META_REQUEST + json.dumps(self._meta()).encode())
                else:
                    send_frame(sock, self._serve_request(bytes(payload), t_recv))
        except (OSError, ssl.SSLError):  # the peer went away, or failed its TLS handshake
            return
        finally:
            with self._lock:
                self._connections.discard(sock)
            sock.close()

    def _bad_request(self, why: str) -> bytes:
        now = time.monotonic()
        return encode_reply(0, Status.BAD_REQUEST, 0.0, now, now, 0.0, self._model_id, error=f"bad request: {why}")

    # ---------------------------------------------------------------------------------------------- stop
    def close(self) -> None:
        self._stop.set()
        self._listener.close()
        with self._lock:
            connections = list(self._connections)
        for sock in connections:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
        self._acceptor.join(timeout=2.0)

    def __enter__(self) -> "StreamPolicyServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
