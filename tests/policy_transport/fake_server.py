"""A policy server process for the transport tests: the real PolicyServer around a deterministic fake policy, or a
misbehaving raw queryable (garbage / stale replies). Prints READY once it serves, runs until SIGTERM.

    python tests/policy_transport/fake_server.py --listen tcp/127.0.0.1:PORT --mode normal|slow|garbage|stale
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[2]))

from policy.transport.keys import infer_key  # noqa: E402
from policy.transport.server import PolicyServer  # noqa: E402
from policy.transport.wire import Status, decode_request, encode_reply  # noqa: E402
from runtime.zenoh_session import open_session  # noqa: E402


class FakePolicy:
    """Row i, column c = mean(image) / 255 + 0.01 i + 0.001 c; the gripper column is 1."""

    model_id = "fake-policy"
    action_frame = "base"
    unnorm_keys = ("fake_data",)

    def __init__(self, delay: float = 0.0) -> None:
        self.delay = delay

    def predict(self, image, instruction, unnorm_key=None):
        if unnorm_key not in (None, "fake_data"):
            raise LookupError(f"unnorm_key {unnorm_key!r} unknown; known: fake_data")
        if self.delay:
            time.sleep(self.delay)
        a = np.asarray(image).mean() / 255.0 + 0.01 * np.arange(16)[:, None] + 0.001 * np.arange(7)[None, :]
        a[:, 6] = 1.0
        return a.astype(np.float32), np.clip(a, -1, 1).astype(np.float32)


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--listen", required=True)
    p.add_argument("--mode", default="normal")
    p.add_argument("--delay", type=float, default=0.5)
    p.add_argument("--tls-ca", default="")
    p.add_argument("--tls-cert", default="")
    p.add_argument("--tls-key", default="")
    p.add_argument("--mtls", action="store_true")
    args = p.parse_args()
    tls = None
    if args.tls_cert:
        tls = {"root_ca_certificate": args.tls_ca, "listen_certificate": args.tls_cert,
               "listen_private_key": args.tls_key, "enable_mtls": args.mtls}
    session = open_session(listen=[args.listen], tls=tls)
    stop = threading.Event()
    signal.signal(signal.SIGTERM, lambda *_: stop.set())
    server = queryable = None
    if args.mode in ("normal", "slow"):
        server = PolicyServer(FakePolicy(args.delay if args.mode == "slow" else 0.0), session, prefix="test")
    else:
        previous: list[bytes] = []

        def on_query(q):
            req = decode_request(q.payload.to_bytes())
            if args.mode == "garbage":
                q.reply(infer_key("test"), b"CGA1\x01\x00" + b"\xff" * 30)
            else:  # stale: answer with a well-formed reply for the previous request
                a = np.zeros((16, 7), dtype=np.float32)
                stale_id = previous[-1] if previous else req.request_id - 1
                q.reply(infer_key("test"), encode_reply(int(stale_id), Status.OK, req.client_send - 1.0, 0, 0, 1.0,
                                                        "stale", a))
                previous.append(req.request_id)

        queryable = session.declare_queryable(infer_key("test"), on_query)
    print("READY", flush=True)
    stop.wait()
    if server is not None:
        server.close()
    if queryable is not None:
        queryable.undeclare()
    session.close()
    return 0


if __name__ == "__main__":
    sys.exit(main())
