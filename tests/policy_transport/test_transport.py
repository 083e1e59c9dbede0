"""Server and client over zenoh on loopback, the server in another process."""

from __future__ import annotations

import time

import numpy as np
import pytest

from policy.transport.client import ZenohPolicyClient
from policy.transport.errors import PolicyReplyError, PolicyTimeout, PolicyUnavailable
from runtime.contracts import Observation
from runtime.zenoh_session import free_tcp_port
from tests.waiting import wait_for_server

FAKE = "tests/policy_transport/fake_server.py"
IMG = np.full((224, 224, 3), 51, dtype=np.uint8)  # mean 51 -> 0.2


def obs(t: float | None = None) -> Observation:
    return Observation(image=IMG, t_obs=time.monotonic() if t is None else t, instruction="put the red block on the plate")


def expected_row0() -> np.ndarray:
    a = 0.2 + 0.001 * np.arange(7)
    a[6] = 1.0
    return a


@pytest.fixture
def endpoint():
    return f"tcp/127.0.0.1:{free_tcp_port()}"


def test_round_trip_meta_and_timing(server_processes, endpoint):
    server_processes([FAKE, "--listen", endpoint, "--mode", "normal"])
    with ZenohPolicyClient(endpoint, prefix="test", timeout=2.0) as client:
        meta = wait_for_server(client)
        assert meta["model_id"] == "fake-policy" and meta["chunk_shape"] == [16, 7]
        assert meta["action_frame"] == "base" and meta["unnorm_keys"] == ["fake_data"]
        o = obs()
        chunk = client.infer(o)
        assert chunk.t_obs == o.t_obs and chunk.t_received >= o.t_obs and chunk.model_id == "fake-policy"
        np.testing.assert_allclose(chunk.actions[0], expected_row0(), atol=1e-6)
        assert chunk.infer_ms >= 0 and client.last_reply.server_ms >= chunk.infer_ms
        ids = {client.infer(obs()).request_id for _ in range(5)} | {chunk.request_id}
        assert len(ids) == 6
        assert client.meta()["requests_served"] == 6


def test_server_errors_come_back_typed(server_processes, endpoint):
    server_processes([FAKE, "--listen", endpoint])
    with ZenohPolicyClient(endpoint, prefix="test", timeout=2.0, unnorm_key="nope") as client:
        wait_for_server(client)
        with pytest.raises(PolicyReplyError, match="POLICY_ERROR: LookupError") as e:
            client.infer(obs())
        assert e.value.status == "POLICY_ERROR"


def test_unknown_unnorm_key_status_in_process():
    from policy.cogact_policy import UnknownUnnormKey
    from policy.transport.server import PolicyServer
    from policy.transport.wire import Status, decode_reply, encode_request

    class KeyedPolicy:
        model_id, action_frame, unnorm_keys = "k", None, ("bridge_orig",)

        def predict(self, image, instruction, unnorm_key=None):
            raise UnknownUnnormKey(f"unnorm_key {unnorm_key!r} not in the policy's statistics; known: bridge_orig")

    server = PolicyServer.__new__(PolicyServer)  # handle() needs no session
    server.policy, server.errors, server.requests_served, server.busy = KeyedPolicy(), 0, 0, False
    rep = decode_reply(server.handle(encode_request(9, IMG, "x", "fractal"), time.monotonic()))
    assert rep.status is Status.UNKNOWN_UNNORM_KEY and "bridge_orig" in rep.error and rep.request_id == 9
    bad = decode_reply(server.handle(b"nonsense", time.monotonic()))
    assert bad.status is Status.BAD_REQUEST and "magic" in bad.error or "header" in bad.error


def test_timeout_and_late_reply_never_used(server_processes, endpoint):
    server_processes([FAKE, "--listen", endpoint, "--mode", "slow", "--delay", "0.6"])
    with ZenohPolicyClient(endpoint, prefix="test", timeout=0.2) as client:
        wait_for_server(client)
        first = obs()
        with pytest.raises(PolicyTimeout):
            client.infer(first)
        # the server is still working on the first request; its late answer must not become this one's
        second = obs()
        chunk = client.infer(second, timeout=3.0)
        assert chunk.t_obs == second.t_obs
        assert client.last_reply.request_id == chunk.request_id
        assert client.last_reply.client_send > first.t_obs


def first_rejected_reply(client: ZenohPolicyClient, what: str, timeout: float = 10.0) -> PolicyReplyError:
    """The error of the first reply a raw fake server sends (it has no meta key: wait until it answers at all);
    fails if that reply is accepted."""
    deadline = time.monotonic() + timeout
    while True:
        try:
            client.infer(obs())
        except PolicyUnavailable:
            assert time.monotonic() < deadline
            time.sleep(0.05)
            continue
        except PolicyReplyError as e:
            return e
        pytest.fail(f"a {what} reply was accepted")


def test_stale_reply_is_discarded(server_processes, endpoint):
    server_processes([FAKE, "--listen", endpoint, "--mode", "stale"])
    with ZenohPolicyClient(endpoint, prefix="test", timeout=0.5) as client:
        assert "stale" in first_rejected_reply(client, "stale").reason
        with pytest.raises(PolicyReplyError, match="stale"):
            client.infer(obs())
        assert client.stale_replies >= 2


def test_garbage_reply_is_rejected_with_reason(server_processes, endpoint):
    server_processes([FAKE, "--listen", endpoint, "--mode", "garbage"])
    with ZenohPolicyClient(endpoint, prefix="test", timeout=0.5) as client:
        assert "garbage reply" in first_rejected_reply(client, "garbage").reason
        assert client.garbage_replies >= 1


def test_reconnect_after_server_restart(server_processes, endpoint):
    first = server_processes([FAKE, "--listen", endpoint])
    with ZenohPolicyClient(endpoint, prefix="test", timeout=1.0) as client:
        pid1 = wait_for_server(client)["pid"]
        client.infer(obs())
        first.stop(kill=True)  # the server process crashes (SIGKILL)
        with pytest.raises(PolicyTimeout):  # PolicyUnavailable is a PolicyTimeout
            client.infer(obs(), timeout=0.3)
        server_processes([FAKE, "--listen", endpoint])  # a new process on the same endpoint
        meta = wait_for_server(client, timeout=15.0)
        assert meta["pid"] != pid1
        np.testing.assert_allclose(client.infer(obs()).actions[0], expected_row0(), atol=1e-6)


def test_no_server_is_unavailable_fast(endpoint):
    with ZenohPolicyClient(endpoint, prefix="test", timeout=2.0) as client:
        with pytest.raises(PolicyUnavailable, match="cogact-serve"):
            client.infer(obs())


def test_client_from_a_robot_yaml_policy_section(server_processes, endpoint):
    from policy.transport.client import client_from_config, tls_settings
    from runtime.config.schema import PolicyConfig, TlsConfig

    server_processes([FAKE, "--listen", endpoint])
    cfg = PolicyConfig(source="remote", endpoint=endpoint, key_prefix="test", request_timeout_s=2.0)
    with client_from_config(cfg) as client:
        wait_for_server(client)
        np.testing.assert_allclose(client.infer(obs()).actions[0], expected_row0(), atol=1e-6)
    t = tls_settings(TlsConfig(root_ca_certificate="ca.pem", enable_mtls=False), resolve=lambda p: f"/etc/{p}")
    assert t == {"root_ca_certificate": "/etc/ca.pem", "enable_mtls": False}
