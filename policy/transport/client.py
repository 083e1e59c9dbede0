"""Policy clients: the same interface in-process and over zenoh.

    client.infer(obs: Observation, timeout: float | None = None) -> ActionChunk
        raises PolicyTimeout (PolicyUnavailable when nobody answered at all) or PolicyReplyError
    client.meta() -> dict
    client.close()

The chunk's t_obs is the observation's t_obs (the runtime's clock) and t_received the moment the reply arrived, so
the ensembler can align rows by time. ZenohPolicyClient never lets a reply for an older request stand in for a new
one: every request carries a fresh id, and a reply whose id (or echoed send time) is not the pending request's is
discarded and counted (`stale_replies`). Garbage replies are rejected with the wire decoder's reason.

Reconnect: the client's zenoh session keeps retrying its connect endpoint (runtime/zenoh_session.py sets an
infinite connect timeout; this client shortens the retry period to RETRY_MAX_MS), so after a server restart the
next request that finds the server answers; requests in between fail fast with PolicyUnavailable.
"""

from __future__ import annotations

import itertools
import json
import threading
import time
from collections.abc import Callable, Sequence
from typing import TYPE_CHECKING, Any

import numpy as np
import zenoh

from policy.sampler_options import predict_with_sampler, sampler_defaults, sampler_options
from policy.transport.errors import PolicyReplyError, PolicyTimeout, PolicyUnavailable
from policy.transport.keys import infer_key, meta_key
from policy.transport.reply_check import RejectedReply, chunk_from_reply
from policy.transport.statistics_meta import statistics_meta
from policy.transport.wire import WireDecodeError, decode_reply, encode_request
from runtime.contracts import ACTION_DIM, CHUNK_LENGTH, ActionChunk, Observation
from runtime.zenoh_session import session_config

if TYPE_CHECKING:
    from runtime.contracts.policy import Policy
    from runtime.config.schema import PolicyConfig

CHUNK_SHAPE = (CHUNK_LENGTH, ACTION_DIM)

RETRY_INIT_MS = 100
RETRY_MAX_MS = 500


def _monotonic_ids() -> "itertools.count[int]":
    # ids start from the clock so that two client processes in a row never reuse each other's ids
    return itertools.count(time.monotonic_ns() & ((1 << 62) - 1))


def open_client_session(connect: Sequence[str], tls: dict[str, object] | None = None) -> zenoh.Session:
    """A peer session that only connects out (listens nowhere) and retries its endpoints quickly."""
    conf = session_config(listen=(), connect=connect, tls=tls)
    conf.insert_json5("connect/retry", json.dumps({"period_init_ms": RETRY_INIT_MS, "period_max_ms": RETRY_MAX_MS,
                                                   "period_increase_factor": 1.5}))
    return zenoh.open(conf)


class ZenohPolicyClient:
    def __init__(
        self,
        connect: Sequence[str] | str = ("tcp/127.0.0.1:7447",),
        prefix: str = "cogact",
        timeout: float = 1.0,
        unnorm_key: str | None = None,
        tls: dict[str, object] | None = None,
        session: zenoh.Session | None = None,
        jpeg_quality: int | None = None,
        want_normalized: bool = False,
        sampler: dict[str, Any] | None = None,
    ) -> None:
        if not timeout > 0:
            raise ValueError(f"policy.request_timeout_s must be > 0, got {timeout}")
        endpoints = [connect] if isinstance(connect, str) else list(connect)
        self._own_session = session is None
        self.session = session if session is not None else open_client_session(endpoints, tls)
        self.endpoints = endpoints
        self.prefix = prefix
        self.timeout = float(timeout)
        self.unnorm_key = unnorm_key
        self.jpeg_quality = jpeg_quality
        self.want_normalized = want_normalized
        #: cfg_scale / ddim_steps sent with every request (policy/sampler_options.py); empty: the server's defaults
        self.sampler = sampler_options(sampler or {})
        self._ids = _monotonic_ids()
        self._lock = threading.Lock()  # one request in flight per client
        self.stale_replies = 0
        self.garbage_replies = 0
        self.last_normalized: np.ndarray | None = None
        self.last_reply = None

    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        timeout = self.timeout if timeout is None else float(timeout)
        with self._lock:
            rid = next(self._ids)
            t_send = time.monotonic()
            payload = encode_request(
                rid, obs.image, obs.instruction, self.unnorm_key, client_send=t_send,
                obs_age_s=max(0.0, t_send - obs.t_obs), want_normalized=self.want_normalized,
                options={"deadline_s": timeout, **self.sampler}, jpeg_quality=self.jpeg_quality)
            replies = self.session.get(infer_key(self.prefix), payload=payload, timeout=timeout,
                                       target=zenoh.QueryTarget.BEST_MATCHING)
            rejected: list[str] = []
            answered = False
            for reply in replies:
                if reply.ok is None:
                    err = reply.err.payload.to_bytes()
                    if err.strip().lower() != b"timeout":  # zenoh's own end-of-query after `timeout`
                        rejected.append(f"zenoh error reply: {err[:200]!r}")
                    continue
                answered = True
                try:
                    rep = decode_reply(reply.ok.payload.to_bytes())
                except WireDecodeError as e:
                    self.garbage_replies += 1
                    rejected.append(f"garbage reply ({e})")
                    continue
                try:
                    chunk = chunk_from_reply(rep, rid, t_send, obs, time.monotonic())
                except RejectedReply as e:
                    self.stale_replies += int(e.stale)
                    rejected.append(e.reason)
                    continue
                self.last_reply = rep
                self.last_normalized = rep.normalized
                return chunk
            elapsed = time.monotonic() - t_send
        where = f"{infer_key(self.prefix)} via {', '.join(self.endpoints) or 'the session'}"
        if rejected:
            raise PolicyReplyError(f"no usable reply from {where}: " + "; ".join(rejected))
        if not answered and elapsed < 0.9 * timeout:
            raise PolicyUnavailable(f"no policy server answers on {where} (is cogact-serve running and reachable?)")
        raise PolicyTimeout(f"no reply from {where} within {timeout:.3f} s")

    def meta(self, timeout: float | None = None) -> dict[str, Any]:
        timeout = self.timeout if timeout is None else timeout
        for reply in self.session.get(meta_key(self.prefix), timeout=timeout):
            if reply.ok is not None:
                try:
                    d = json.loads(reply.ok.payload.to_bytes())
                except ValueError as e:
                    raise PolicyReplyError(f"meta reply is not JSON ({e})") from None
                if isinstance(d, dict):
                    return d
                raise PolicyReplyError("meta reply is not a JSON object")
        raise PolicyUnavailable(f"no policy server answers on {meta_key(self.prefix)}")

    def close(self) -> None:
        if self._own_session:
            self.session.close()

    def __enter__(self) -> "ZenohPolicyClient":
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()


class InProcessPolicyClient:
    """The same interface around a Policy in this process (simulation, tests, the small CPU model).

    `infer` runs the policy in the caller's thread (the policy worker's). A call that overran `timeout` raises
    PolicyTimeout after it returns, so the in-process and the networked client fail the same way."""

    def __init__(self, policy: "Policy", unnorm_key: str | None = None, timeout: float | None = None,
                 sampler: dict[str, Any] | None = None) -> None:
        self.policy = policy
        self.unnorm_key = unnorm_key
        self.timeout = timeout
        #: cfg_scale / ddim_steps for every call (policy/sampler_options.py); empty: the policy's own defaults
        self.sampler = sampler_options(sampler or {})
        self._ids = _monotonic_ids()
        self._lock = threading.Lock()
        self.requests_served = 0
        self._started = time.monotonic()
        self.last_normalized: np.ndarray | None = None

    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        timeout = self.timeout if timeout is None else timeout
        with self._lock:
            rid = next(self._ids)
            t0 = time.monotonic()
            try:
                actions, normalized = predict_with_sampler(self.policy, obs.image, obs.instruction, self.unnorm_key,
                                                           self.sampler, obs.t_obs)
            except Exception as e:  # noqa: BLE001
                raise PolicyReplyError(f"policy failed: {type(e).__name__}: {e}", "POLICY_ERROR") from e
            t1 = time.monotonic()
            if timeout is not None and t1 - t0 > timeout:
                raise PolicyTimeout(f"in-process policy took {t1 - t0:.3f} s, over the {timeout:.3f} s timeout")
            a = np.asarray(actions, dtype=np.float32)
            if a.shape != CHUNK_SHAPE or not np.isfinite(a).all():
                raise PolicyReplyError(f"policy returned an unusable chunk (shape {a.shape}, "
                                       f"finite {bool(np.isfinite(a).all())})", "BAD_OUTPUT")
            self.requests_served += 1
            self.last_normalized = None if normalized is None else np.asarray(normalized, dtype=np.float32)
            return ActionChunk(t_obs=obs.t_obs, actions=a, model_id=getattr(self.policy, "model_id", ""),
                               request_id=rid, infer_ms=(t1 - t0) * 1e3, t_received=t1)

    def meta(self) -> dict[str, Any]:
        return {
            "model_id": getattr(self.policy, "model_id", ""),
            "action_frame": getattr(self.policy, "action_frame", None),
            "unnorm_keys": list(getattr(self.policy, "unnorm_keys", ())),
            "chunk_shape": list(CHUNK_SHAPE),
            "uptime_s": time.monotonic() - self._started,
            "requests_served": self.requests_served,
            "in_process": True,
            "sampler": sampler_defaults(self.policy),
            "statistics": statistics_meta(self.policy),
        }

    def close(self) -> None:
        close = getattr(self.policy, "close", None)
        if callable(close):
            close()


def tls_settings(tls: Any, resolve: "Callable[[str], Any] | None" = None) -> dict[str, object] | None:
    """zenoh TLS settings from a runtime.config.schema.TlsConfig (None -> None); file paths through `resolve`
    (e.g. LoadedConfig.resolve, so that paths in a robot YAML are relative to that YAML)."""
    if tls is None:
        return None
    out: dict[str, object] = {}
    for key, value in tls.model_dump().items():
        if isinstance(value, bool):
            out[key] = value
        elif value:
            out[key] = str(resolve(value)) if resolve is not None else str(value)
    return out


def client_from_config(policy_cfg: Any, resolve: "Callable[[str], Any] | None" = None,
                       session: zenoh.Session | None = None) -> ZenohPolicyClient:
    """The networked client a robot YAML's `policy:` section (source: remote) describes."""
    return ZenohPolicyClient(
        connect=[policy_cfg.endpoint], prefix=policy_cfg.key_prefix, timeout=policy_cfg.request_timeout_s,
        unnorm_key=policy_cfg.unnorm_key or None, tls=tls_settings(policy_cfg.tls, resolve), session=session,
        sampler=sampler_from_config(policy_cfg))


def sampler_from_config(policy_cfg: "PolicyConfig") -> dict[str, Any]:
    """The robot YAML's sampler settings (policy.cfg_scale, policy.ddim_steps) for a client's every request."""
    return {"cfg_scale": policy_cfg.cfg_scale, "ddim_steps": policy_cfg.ddim_steps}
