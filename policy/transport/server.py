"""PolicyServer: serve any `Policy` (policy/cogact_policy.py) as a zenoh queryable.

    {prefix}/infer   request -> reply (policy/transport/wire.py); one request at a time, in arrival order
    {prefix}/meta    JSON: model_id, action_frame, unnorm_keys, chunk_shape, wire_version, uptime_s,
                     requests_served, errors, busy, pid

`serve_request` is the one way into the model, for zenoh's worker and for the openpi front end
(policy/transport/openpi_server.py) alike: one request at a time, whichever protocol it came by.

Queries are handed from zenoh's callback to a queue and answered by one worker thread, so a slow model never blocks zenoh's own
threads (the meta key keeps answering while the model runs). Every reply carries the server's receive and send
times and the time spent in `predict`. A request whose client asked for a deadline (option "deadline_s") and that
waited longer than that in the queue is answered EXPIRED instead of being run: after a stall the server catches up
at once instead of working through answers nobody waits for. At most MAX_QUEUED requests wait; one more is answered
BUSY from zenoh's callback at once, so a flood of requests cannot hold unbounded memory.

The server knows nothing about robots. A policy that wants the observation time (the scripted sim policy plans
from the observation time) implements `predict_at(image, instruction, unnorm_key, t_obs)`; t_obs is on the
server's monotonic clock: t_recv - obs_age_s.

Sampler settings: a request may carry the options "cfg_scale" and "ddim_steps" (the robot YAML's policy.cfg_scale /
policy.ddim_steps, sent by ZenohPolicyClient); a diffusion policy samples that request with them, a policy that
samples nothing (scripted) ignores them. Meta's "sampler" reports the policy's own defaults (null: no sampler).
"""

from __future__ import annotations

import json
import os
import queue
import sys
import threading
import time
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from policy.sampler_options import predict_with_sampler, sampler_defaults, sampler_options
from policy.transport.keys import infer_key, meta_key
from policy.transport.statistics_meta import statistics_meta
from policy.transport.wire import VERSION, Status, WireDecodeError, decode_request, encode_reply, peek_request_ids
from runtime.contracts import ACTION_DIM, CHUNK_LENGTH

if TYPE_CHECKING:  # the model code (and torch) is imported only by whoever builds the policy
    from runtime.contracts.policy import Policy

CHUNK_SHAPE = (CHUNK_LENGTH, ACTION_DIM)
#: requests waiting for the model at most; one more is answered BUSY at once (its payload is not held)
MAX_QUEUED = 16


def _is_unknown_unnorm_key(exc: BaseException) -> bool:
    mod = sys.modules.get("policy.cogact_policy")
    return mod is not None and isinstance(exc, mod.UnknownUnnormKey)


class PolicyServer:
    def __init__(self, policy: "Policy", session: zenoh.Session, prefix: str = "cogact",
                 action_frame: str | None = None) -> None:
        self.policy = policy
        self.session = session
        self.prefix = prefix
        self.action_frame = action_frame if action_frame is not None else getattr(policy, "action_frame", None)
        self.requests_served = 0
        self.errors = 0
        self.busy = False
        self._started = time.monotonic()
        self._stop = threading.Event()
        self._handle_lock = threading.Lock()  # one request at a time through the policy, from any front end
        self._queue: "queue.Queue[tuple[zenoh.Query, float] | None]" = queue.Queue()
        self._infer = session.declare_queryable(infer_key(prefix), self._on_infer)
        self._meta = session.declare_queryable(meta_key(prefix), self._on_meta)
        self._thread = threading.Thread(target=self._serve, name=f"policy-server:{prefix}", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------------------------------------- meta
    def meta(self) -> dict[str, Any]:
        return {
            "model_id": getattr(self.policy, "model_id", ""),
            "action_frame": self.action_frame,
            "unnorm_keys": list(getattr(self.policy, "unnorm_keys", ())),
            "chunk_shape": list(CHUNK_SHAPE),
            "wire_version": VERSION,
            "uptime_s": time.monotonic() - self._started,
            "requests_served": self.requests_served,
            "errors": self.errors,
            "busy": self.busy,
            "pid": os.getpid(),
            "sampler": sampler_defaults(self.policy),
            "statistics": statistics_meta(self.policy),
        }

    def _on_meta(self, query: zenoh.Query) -> None:
        query.reply(meta_key(self.prefix), json.dumps(self.meta()).encode())

    # ---------------------------------------------------------------------------------------------- infer
    def _on_infer(self, query: zenoh.Query) -> None:
        t_recv = time.monotonic()
        if self._queue.qsize() >= MAX_QUEUED:  # a flood: answer BUSY at once instead of holding its payloads
            self._answer_busy(query, t_recv)
            return
        self._queue.put((query, t_recv))

    def _answer_busy(self, query: zenoh.Query, t_recv: float) -> None:
        payload = query.payload.to_bytes() if query.payload is not None else b""
        ids = peek_request_ids(payload)
        request_id, client_send = ids if ids is not None else (0, 0.0)
        self.errors += 1
        try:
            query.reply(infer_key(self.prefix), encode_reply(
                request_id, Status.BUSY, client_send, t_recv, time.monotonic(), 0.0,
                getattr(self.policy, "model_id", ""), error=f"server busy: {MAX_QUEUED} requests already queued"))
        finally:
            query.drop()

    def _serve(self) -> None:
        while True:
            item = self._queue.get()
            if item is None or self._stop.is_set():
                return
            query, t_recv = item
            try:
                payload = query.payload.to_bytes() if query.payload is not None else b""
                reply = self.serve_request(payload, t_recv)
                query.reply(infer_key(self.prefix), reply)
            except Exception:  # a client gone before its reply is not the server's problem
                self.errors += 1
            finally:
                query.drop()

    def serve_request(self, payload: bytes, t_recv: float) -> bytes:
        """`handle`, one request at a time: what every front end calls (zenoh's worker, the openpi server's
        connections), so they share the policy, its counters and the deadline rule (the wait here counts)."""
        with self._handle_lock:
            return self.handle(payload, t_recv)

    def handle(self, payload: bytes, t_recv: float) -> bytes:
        """One request payload -> one reply payload (also usable without zenoh)."""
        model_id = getattr(self.policy, "model_id", "")
        try:
            req = decode_request(payload)
        except WireDecodeError as e:
            self.errors += 1
            return encode_reply(0, Status.BAD_REQUEST, 0.0, t_recv, time.monotonic(), 0.0, model_id,
                                error=f"bad request: {e}")
        deadline = req.options.get("deadline_s")
        if isinstance(deadline, (int, float)) and time.monotonic() - t_recv > float(deadline):
            self.errors += 1
            return encode_reply(req.request_id, Status.EXPIRED, req.client_send, t_recv, time.monotonic(), 0.0,
                                model_id, error=f"waited longer than the client's deadline of {deadline} s")
        try:
            sampler = sampler_options(req.options)
        except ValueError as e:
            self.errors += 1
            return encode_reply(req.request_id, Status.BAD_REQUEST, req.client_send, t_recv, time.monotonic(), 0.0,
                                model_id, error=f"bad request: options: {e}")
        status, actions, normalized, error = Status.OK, None, None, ""
        self.busy = True
        t0 = time.perf_counter()
        try:
            actions, normalized = predict_with_sampler(self.policy, req.image, req.instruction, req.unnorm_key,
                                                       sampler, t_recv - req.obs_age_s)
            actions = np.asarray(actions, dtype=np.float32)
            if actions.shape != CHUNK_SHAPE or not np.isfinite(actions).all():
                status, error = Status.BAD_OUTPUT, (f"policy returned a chunk of shape {actions.shape}"
                                                    if actions.shape != CHUNK_SHAPE else
                                                    "policy returned non-finite actions")
            elif normalized is not None:
                normalized = np.asarray(normalized, dtype=np.float32)
                if normalized.shape != CHUNK_SHAPE:
                    normalized = None
        except Exception as e:  # noqa: BLE001 - the reason goes back to the client
            if _is_unknown_unnorm_key(e):
                status, error = Status.UNKNOWN_UNNORM_KEY, str(e)
            else:
                status, error = Status.POLICY_ERROR, f"{type(e).__name__}: {e}"
        finally:
            self.busy = False
        infer_ms = (time.perf_counter() - t0) * 1e3
        if status != Status.OK:
            self.errors += 1
            return encode_reply(req.request_id, status, req.client_send, t_recv, time.monotonic(), infer_ms,
                                model_id, error=error)
        self.requests_served += 1
        return encode_reply(req.request_id, Status.OK, req.client_send, t_recv, time.monotonic(), infer_ms, model_id,
                            actions, normalized if req.want_normalized else None)

    # ---------------------------------------------------------------------------------------------- life
    def close(self) -> None:
        self._stop.set()
        self._queue.put(None)
        for q in (self._infer, self._meta):
            try:
                q.undeclare()
            except Exception:  # already gone with the session
                pass
        self._thread.join(timeout=5.0)

    def __enter__(self) -> "PolicyServer":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()
