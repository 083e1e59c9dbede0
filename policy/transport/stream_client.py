"""StreamPolicyClient: the PolicyClient of the stream transport (stream_frames.py), `policy.endpoint:
stream/HOST:PORT` or `stream-tls/HOST:PORT` in the robot YAML.

One connection, one request in flight, the same request and reply payloads as ZenohPolicyClient and the same
errors: PolicyUnavailable when nothing accepts the connection, PolicyTimeout when the reply does not come within the
request's timeout, PolicyReplyError for a reply that cannot be used. After a timeout or a broken connection the
socket is dropped (a late reply can never be taken for the next request's) and the next request connects again.
"""

from __future__ import annotations

import json
import socket
import ssl
import threading
import time
from collections.abc import Mapping
from typing import Any

from policy.sampler_options import sampler_options
from policy.transport.errors import PolicyReplyError, PolicyTimeout, PolicyUnavailable
from policy.transport.reply_check import RejectedReply, chunk_from_reply
from policy.transport.stream_frames import META_REQUEST, FrameError, FrameReader, parse_stream_endpoint, send_frame
from policy.transport.stream_tls import client_context
from policy.transport.wire import WireDecodeError, decode_reply, encode_request
from runtime.contracts import ActionChunk, Observation

MAX_REPLY_BYTES = 1 << 20  # a reply is a few hundred bytes (two 16 x 7 float32 arrays and texts at most)


class StreamPolicyClient:
    def __init__(self, endpoint: str, timeout: float = 1.0, unnorm_key: str | None = None,
                 tls: Mapping[str, object] | None = None, jpeg_quality: int | None = None,
                 want_normalized: bool = False, sampler: dict[str, Any] | None = None) -> None:
        if not timeout > 0:
            raise ValueError(f"policy.request_timeout_s must be > 0, got {timeout}")
        self.scheme, self.host, self.port = parse_stream_endpoint(endpoint)
        self.endpoint = endpoint
        self._ssl = client_context(tls or {}) if self.scheme == "stream-tls" else None
        self.timeout = float(timeout)
        self.unnorm_key = unnorm_key
        self.jpeg_quality = jpeg_quality
        self.want_normalized = want_normalized
        self.sampler = sampler_options(sampler or {})
        self._sock: socket.socket | None = None
        self._reader: FrameReader | None = None
        self._next_id = 1
        self._lock = threading.Lock()  # one request in flight per client
        self.reconnects = 0
        self.stale_replies = 0
        self.garbage_replies = 0
        self.last_normalized = None
        self.last_reply = None

    # ---------------------------------------------------------------------------------------------- link
    def _connect(self, timeout: float) -> socket.socket:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=timeout)
        except OSError as e:
            raise PolicyUnavailable(f"no policy server accepts connections on {self.endpoint} ({e}; is cogact-serve "
                                    "running with --stream-listen and reachable?)") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        if self._ssl is not None:
            try:
                sock = self._ssl.wrap_socket(sock, server_hostname=self.host)
            except (ssl.SSLError, OSError) as e:
                sock.close()
                raise PolicyUnavailable(f"TLS handshake with {self.endpoint} failed: {e}") from None
        self._sock, self._reader = sock, FrameReader(sock, MAX_REPLY_BYTES)
        return sock

    def _drop(self) -> None:
        if self._sock is not None:
            self._sock.close()
            self._sock = self._reader = None
            self.reconnects += 1

    def _exchange(self, payload: bytes, timeout: float) -> tuple[bytes, float]:
        """Send one frame and read one back within `timeout`: (reply payload, receive time)."""
        t0 = time.monotonic()
        sock = self._sock or self._connect(timeout)
        try:
            sock.settimeout(max(1e-3, timeout - (time.monotonic() - t0)))
            send_frame(sock, payload)
            reply = bytes(self._reader.read())
            return reply, time.monotonic()
        except socket.timeout:
            self._drop()
            raise PolicyTimeout(f"no reply from {self.endpoint} within {timeout:.3f} s") from None
        except (FrameError, OSError) as e:
            self._drop()
            raise PolicyUnavailable(f"the connection to {self.endpoint} broke: {e}") from None

    # ---------------------------------------------------------------------------------------------- requests
    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        timeout = self.timeout if timeout is None else float(timeout)
        with self._lock:
            rid, self._next_id = self._next_id, self._next_id + 1
            t_send = time.monotonic()
            payload = encode_request(
                rid, obs.image, obs.instruction, self.unnorm_key, client_send=t_send,
                obs_age_s=max(0.0, t_send - obs.t_obs), want_normalized=self.want_normalized,
                options={"deadline_s": timeout, **self.sampler}, jpeg_quality=self.jpeg_quality)
            data, t_recv = self._exchange(payload, timeout)
            try:
                rep = decode_reply(data)
            except WireDecodeError as e:
                self.garbage_replies += 1
                self._drop()
                raise PolicyReplyError(f"no usable reply from {self.endpoint}: garbage reply ({e})") from None
            try:
                chunk = chunk_from_reply(rep, rid, t_send, obs, t_recv)
            except RejectedReply as e:
                self.stale_replies += int(e.stale)
                self._drop()
                raise PolicyReplyError(f"no usable reply from {self.endpoint}: {e.reason}") from None
            self.last_reply = rep
            self.last_normalized = rep.normalized
            return chunk

    def meta(self, timeout: float | None = None) -> dict[str, Any]:
        timeout = self.timeout if timeout is None else float(timeout)
        with self._lock:
            data, _ = self._exchange(META_REQUEST, timeout)
        if not data.startswith(META_REQUEST):
            raise PolicyReplyError(f"{self.endpoint}: the meta reply does not start with {META_REQUEST!r}")
        try:
            return json.loads(data[len(META_REQUEST):])
        except json.JSONDecodeError as e:
            raise PolicyReplyError(f"{self.endpoint}: the meta reply is not JSON ({e})") from None

    def close(self) -> None:
        with self._lock:
            if self._sock is not None:
                self._sock.close()
                self._sock = self._reader = None

    def __enter__(self) -> "StreamPolicyClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
