"""Polling helpers shared by tests that wait for something another thread or process does."""

from __future__ import annotations

import time
from collections.abc import Callable

from policy.transport.client import ZenohPolicyClient
from policy.transport.errors import PolicyUnavailable


def wait_until(predicate: Callable[[], object], timeout: float, poll_s: float = 0.01) -> bool:
    """True as soon as `predicate()` is truthy; False after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(poll_s)
    return bool(predicate())


def wait_for_server(client: ZenohPolicyClient, timeout: float = 10.0) -> dict:
    """The server's meta as soon as it answers; PolicyUnavailable after `timeout` seconds."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            return client.meta(timeout=0.5)
        except PolicyUnavailable:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.05)
