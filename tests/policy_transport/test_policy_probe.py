"""cogact-run with a remote policy nobody answers: said at start-up and exit 1 (not a whole run with the arm
still), unless asked to wait; with --wait-for-policy a server that comes up later is found."""

from __future__ import annotations

import os
import sys
import threading
import time

import pytest

from policy.transport.client import ZenohPolicyClient
from runtime import child_process
from runtime.policy_probe import PolicyNotAnswering, wait_for_policy
from runtime.zenoh_session import free_tcp_port

FAKE = "tests/policy_transport/fake_server.py"
BIN = os.path.dirname(sys.executable)


def test_cogact_run_with_no_policy_exits_1_at_start_up():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"  # nothing listens there
    t0 = time.monotonic()
    run = child_process.run([os.path.join(BIN, "cogact-run"), "--robot", "realman_sim", "--policy", endpoint,
                            "--duration", "60", "--no-status"], capture_output=True, text=True, timeout=60)
    assert run.returncode == 1, run.stderr
    assert f"no policy answers on {endpoint}" in run.stderr and "--wait-for-policy" in run.stderr
    assert "starting simulator" not in run.stderr  # refused before anything started
    assert time.monotonic() - t0 < 30


def test_cogact_run_refuses_a_bad_wait_value():
    run = child_process.run([os.path.join(BIN, "cogact-run"), "--robot", "realman_sim", "--wait-for-policy", "inf"],
                           capture_output=True, text=True, timeout=60)
    assert run.returncode == 2 and "--wait-for-policy" in run.stderr and "finite" in run.stderr


def test_wait_for_policy_finds_a_server_that_starts_later(server_processes):
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    logs: list[str] = []
    with ZenohPolicyClient(endpoint, prefix="test", timeout=0.5) as client:
        with pytest.raises(PolicyNotAnswering, match="--wait-for-policy"):
            wait_for_policy(client, endpoint, 0.5, None, logs.append)
        starter = threading.Timer(1.5, lambda: server_processes([FAKE, "--listen", endpoint]))
        starter.start()
        try:
            t0 = time.monotonic()
            meta = wait_for_policy(client, endpoint, 0.5, 30.0, logs.append)
        finally:
            starter.join()
        assert meta["model_id"] == "fake-policy" and time.monotonic() - t0 >= 1.0
    assert any("waiting up to 30 s" in m for m in logs) and any("'fake-policy' answered" in m for m in logs)


def test_policy_tls_paths_are_relative_to_the_robot_yaml(tmp_path, monkeypatch):
    """cogact-run's remote client gets policy.tls with the certificate paths resolved against the YAML's folder."""
    import policy.transport.client as client_mod
    from runtime.app import make_policy_client
    from runtime.config import load_robot_config
    from runtime.config.load import LoadedConfig
    from runtime.config.schema import TlsConfig

    seen = {}

    class Capture:
        def __init__(self, **kw):
            seen.update(kw)

    monkeypatch.setattr(client_mod, "ZenohPolicyClient", Capture)
    loaded = load_robot_config("realman")
    pol = loaded.config.policy.model_copy(update={"endpoint": "tls/gpu-box:7447",
                                                  "tls": TlsConfig(root_ca_certificate="certs/ca.pem")})
    cfg = loaded.config.model_copy(update={"policy": pol})
    make_policy_client(LoadedConfig(cfg, tmp_path / "robot.yaml"), cfg, None, None, None)
    assert seen["tls"] == {"root_ca_certificate": str((tmp_path / "certs/ca.pem").resolve()), "enable_mtls": False}
    assert seen["connect"] == ["tls/gpu-box:7447"]
