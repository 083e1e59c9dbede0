"""PolicyServer holds at most MAX_QUEUED requests: a flood beyond that is answered BUSY at once, each BUSY reply
carrying its own request's id (so the client that sent it knows), and the queued ones are still served."""

from __future__ import annotations

import time

import numpy as np

from policy.transport.keys import infer_key
from policy.transport.server import MAX_QUEUED, PolicyServer
from policy.transport.wire import Status, decode_reply, encode_request
from runtime.zenoh_session import free_tcp_port, open_session
from tests.policy_transport.fake_server import FakePolicy


def test_a_flood_beyond_the_queue_is_answered_busy_with_its_own_ids():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    image = np.zeros((8, 8, 3), np.uint8)
    with open_session(listen=[endpoint]) as served, open_session(connect=[endpoint]) as client:
        server = PolicyServer(FakePolicy(0.05), served, prefix="flood")
        try:
            time.sleep(0.5)  # the link comes up
            n = MAX_QUEUED + 8
            pending = [client.get(infer_key("flood"), payload=encode_request(i, image, "x", None, client_send=float(i)),
                                  timeout=10.0) for i in range(1, n + 1)]
            replies = [decode_reply(r.ok.payload.to_bytes()) for handler in pending for r in handler if r.ok]
        finally:
            server.close()
    assert len(replies) == n
    busy = [r for r in replies if r.status == Status.BUSY]
    served_ok = [r for r in replies if r.status == Status.OK]
    assert len(busy) >= n - MAX_QUEUED - 1 and len(served_ok) >= MAX_QUEUED
    assert all(r.client_send == float(r.request_id) and "server busy" in r.error for r in busy)
    assert len(busy) + len(served_ok) == n
