"""OpenpiServer: the policy server's model over openpi's websocket protocol, for robots that run `openpi-client`.

The protocol (openpi-client's WebsocketClientPolicy; connect with compression off), every message binary msgpack
with numpy values (policy/transport/openpi_msgpack.py) unless said otherwise:

    server -> client   on connect, once: the metadata dict (policy/transport/openpi_obs.py `openpi_metadata`)
    client -> server   an observation dict (openpi_obs.py: the image, "prompt", optional "unnorm_key")
    server -> client   the reply dict {"actions": (16, 7) float32, "model_id", "server_timing"}, or on any failure
                       a TEXT message "STATUS: reason", which openpi-client raises as RuntimeError; the connection
                       stays open and the next request is served as usual
    ... request / reply again, in order, until either side closes

Every request goes through PolicyServer.serve_request, the zenoh server's own handler: the same checks of the
image and the texts, the same sampler options, statuses and counters, and one request at a time through the
model whichever front end it came from. The limits: a message over `max_request_bytes` (openpi_obs.py
MAX_REQUEST_BYTES) closes that connection with code 1009 (message too big) before it is read; at most
`max_connections` clients at a time (one more is closed with 1013, try again later). Where it listens follows the
zenoh server's rule (runtime/endpoint_access.py): a loopback host by default, a network address only when allowed
explicitly (`cogact-serve --allow-unauthenticated`), since this protocol has neither authentication nor encryption.
"""

from __future__ import annotations

import itertools
import sys
import threading
import time
from typing import Any, Protocol

from websockets.exceptions import ConnectionClosed
from websockets.sync.server import ServerConnection, serve

from policy.transport.openpi_msgpack import packb, unpackb
from policy.transport.openpi_obs import MAX_REQUEST_BYTES, error_text, openpi_metadata, reply_message, request_from_obs
from policy.transport.wire import Status
from runtime.endpoint_access import is_local_endpoint

MAX_CONNECTIONS = 8
CLOSE_TRY_AGAIN_LATER = 1013


class RequestHandler(Protocol):
    """What the openpi server needs of PolicyServer (policy/transport/server.py)."""

    policy: Any

    def meta(self) -> dict[str, Any]: ...

    def serve_request(self, payload: bytes, t_recv: float) -> bytes: ...


def parse_host_port(text: str) -> tuple[str, int]:
    """'127.0.0.1:8000' -> ('127.0.0.1', 8000); '[::1]:8000' -> ('::1', 8000); ValueError for anything else.
    Port 0 picks a free port."""
    if text.startswith("["):
        host, sep, port = text[1:].partition("]:")
    else:
        host, sep, port = text.rpartition(":")
    if not sep or not host or (":" in host and not text.startswith("[")):
        raise ValueError(f"--openpi-listen {text!r} is not HOST:PORT (e.g. 127.0.0.1:8000, [::1]:8000)")
    if not port.isdigit() or not 0 <= int(port) <= 65535:
        raise ValueError(f"--openpi-listen {text!r}: port must be 0..65535")
    return host, int(port)


def check_openpi_exposure(host: str, port: int, allow: bool, allow_name: str) -> list[str]:
    """Warnings to print; ValueError naming `allow_name` when `host` is reachable from the network and `allow` is off
    (openpi's protocol lets in anyone who reaches the port: no client check, no encryption)."""
    endpoint = f"tcp/[{host}]:{port}" if ":" in host else f"tcp/{host}:{port}"
    if is_local_endpoint(endpoint):
        return []
    problem = (f"the openpi endpoint {host}:{port} would be reachable from the network without access control "
               f"(openpi's websocket protocol checks no client and encrypts nothing)")
    if not allow:
        raise ValueError(f"{problem}. Use a loopback address (127.0.0.1:{port}), or allow it explicitly with "
                         f"{allow_name}")
    return [problem]


class OpenpiServer:
    """Serves `handler` at ws://host:port on its own threads (one per connection) until `close()`."""

    def __init__(self, handler: RequestHandler, host: str, port: int,
                 max_request_bytes: int = MAX_REQUEST_BYTES, max_connections: int = MAX_CONNECTIONS) -> None:
        self.handler = handler
        self.max_request_bytes = max_request_bytes
        self._ids = itertools.count(1)
        self._slots = threading.BoundedSemaphore(max_connections)
        self._max_connections = max_connections
        self._open: set[ServerConnection] = set()
        self._open_lock = threading.Lock()
        self._server = serve(self._connection, host, port, compression=None, max_size=max_request_bytes)
        self.host, self.port = host, int(self._server.socket.getsockname()[1])
        self._thread = threading.Thread(target=self._server.serve_forever, name="openpi-server", daemon=True)
        self._thread.start()

    @property
    def url(self) -> str:
        return f"ws://[{self.host}]:{self.port}" if ":" in self.host else f"ws://{self.host}:{self.port}"

    def metadata(self) -> dict[str, Any]:
        return openpi_metadata(self.handler.meta(), self.handler.policy, self.max_request_bytes)

    # ---------------------------------------------------------------------------------------------- requests
    def answer(self, message: bytes | str) -> bytes | str:
        """One client message -> one reply message (bytes: msgpack reply, str: error text)."""
        t_recv = time.monotonic()
        if isinstance(message, str):
            return error_text(Status.BAD_REQUEST, "bad request: expected a binary msgpack observation, got text")
        try:
            payload = request_from_obs(unpackb(message), next(self._ids))
        except ValueError as e:  # OpenpiDecodeError included
            return error_text(Status.BAD_REQUEST, f"bad request: {e}")
        return reply_message(self.handler.serve_request(payload, t_recv))

    def _connection(self, ws: ServerConnection) -> None:
        if not self._slots.acquire(blocking=False):
            ws.close(CLOSE_TRY_AGAIN_LATER, f"at most {self._max_connections} openpi clients at a time")
            return
        peer: object = "?"
        try:
            with self._open_lock:
                self._open.add(ws)
            peer = ws.remote_address  # read first: the socket is gone by the time a refusal is reported
            ws.send(packb(self.metadata()))
            for message in ws:
                ws.send(self.answer(message))
        except OSError:  # the client vanished (reset) while its reply was being sent
            pass
        except ConnectionClosed as e:
            if e.sent is not None and e.sent.code not in (1000, 1001):  # this side refused it (1009: too big)
                print(f"cogact-serve: openpi client {peer}: closed: {e.sent.code} {e.sent.reason}",
                      file=sys.stderr, flush=True)
        finally:
            with self._open_lock:
                self._open.discard(ws)
            self._slots.release()

    # ---------------------------------------------------------------------------------------------- life
    def close(self) -> None:
        """Stop accepting and close every connection (1001 going away; websockets' shutdown does that itself in
        its recent versions, not in every version pyproject.toml allows)."""
        self._server.shutdown()
        self._thread.join(timeout=5.0)
        with self._open_lock:
            still_open = list(self._open)
        for ws in still_open:
            ws.close(1001, "cogact-serve is stopping")

    def __enter__(self) -> "OpenpiServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
