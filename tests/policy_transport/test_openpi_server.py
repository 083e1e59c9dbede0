"""`cogact-serve --openpi-listen`: the policy over openpi's websocket protocol (policy/transport/openpi_server.py).

In process (a websockets client of this venv): errors come back as text replies on a connection that stays open,
the request size and connection count are bounded, requests share the zenoh server's handler and counters. As a
process, with the real openpi-client in its own venv (.venv-openpi, made by scripts/setup.sh: openpi-client pins
numpy < 2): metadata, a rendered sim image in, a (16, 7) chunk out, a bad request as the client's RuntimeError, an
oversize message refused, and the round trip. Without .venv-openpi that test is skipped, except under CI=true.
"""

from __future__ import annotations

import json
import os
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from policy.transport.openpi_msgpack import packb, unpackb
from policy.transport.openpi_obs import IMAGE_KEYS
from policy.transport.openpi_server import OpenpiServer, check_openpi_exposure, parse_host_port
from policy.transport.server import PolicyServer
from runtime import child_process
from runtime.zenoh_session import free_tcp_port, open_session
from tests.policy_transport.fake_server import FakePolicy

ROOT = Path(__file__).resolve().parents[2]
OPENPI_PYTHON = ROOT / ".venv-openpi" / "bin" / "python"
CLIENT_CHECK = Path(__file__).resolve().parent / "openpi_client_check.py"
IMG = np.full((8, 8, 3), 51, np.uint8)  # FakePolicy: row 0 = 0.2 + 0.001 * column, gripper 1


@pytest.fixture
def served():
    """PolicyServer (zenoh, loopback) around FakePolicy, and the openpi front end on it: 4 kB, 2 clients at most."""
    with open_session(listen=[f"tcp/127.0.0.1:{free_tcp_port()}"]) as session:
        server = PolicyServer(FakePolicy(0.0), session, prefix="openpi-test")
        openpi = OpenpiServer(server, "127.0.0.1", 0, max_request_bytes=4096, max_connections=2)
        try:
            yield server, openpi
        finally:
            openpi.close()
            server.close()


@contextmanager
def client(openpi: OpenpiServer):
    """A connection as openpi-client opens it, and the metadata it gets first."""
    with connect(openpi.url, compression=None, max_size=None, open_timeout=5) as ws:
        yield ws, unpackb(ws.recv(timeout=5))


def infer(ws, obs: dict):
    ws.send(packb(obs))
    reply = ws.recv(timeout=5)
    return reply if isinstance(reply, str) else unpackb(reply)


def test_errors_are_replies_and_the_connection_keeps_serving(served):
    server, openpi = served
    with client(openpi) as (ws, meta):
        assert meta["model_id"] == "fake-policy" and meta["action_frame"] == "base"
        assert (meta["chunk_length"], meta["action_dim"], meta["chunk_shape"]) == (16, 7, [16, 7])
        assert meta["image_keys"] == list(IMAGE_KEYS) and meta["prompt_key"] == "prompt"
        assert meta["max_request_bytes"] == 4096 and meta["image_size"] is None
        ok = infer(ws, {"observation/image": IMG, "prompt": "x"})
        assert ok["actions"].shape == (16, 7) and ok["actions"].dtype == np.float32
        np.testing.assert_allclose(ok["actions"][0], [0.2, 0.201, 0.202, 0.203, 0.204, 0.205, 1.0], atol=1e-6)
        assert ok["model_id"] == "fake-policy" and ok["server_timing"]["infer_ms"] >= 0
        ws.send("hello")
        assert ws.recv(timeout=5) == "BAD_REQUEST: bad request: expected a binary msgpack observation, got text"
        ws.send(b"\xc1")
        assert ws.recv(timeout=5).startswith("BAD_REQUEST: bad request: not a msgpack message")
        assert infer(ws, {"image": IMG[:, :, :1], "prompt": "x"}).startswith(
            "BAD_REQUEST: bad request: image: image must be H x W x 3 uint8 RGB, got shape (8, 8, 1)")
        assert infer(ws, {"image": IMG, "prompt": "x", "unnorm_key": "nope"}).startswith(
            "POLICY_ERROR: LookupError: unnorm_key 'nope' unknown")
        assert infer(ws, {"image": IMG, "prompt": "x", "ddim_steps": 0}).startswith(
            "BAD_REQUEST: bad request: options: ddim_steps")
        assert infer(ws, {"image": IMG, "prompt": "x"})["actions"].shape == (16, 7)
    # the zenoh server's own handler answered them: its counters include the openpi requests
    assert server.requests_served == 2 and server.errors == 2


def test_an_oversize_message_closes_that_connection_only(served):
    _, openpi = served
    with client(openpi) as (ws, _):
        ws.send(packb({"image": IMG, "prompt": "x", "observation/wrist_image": np.zeros(4096, np.uint8)}))
        with pytest.raises(ConnectionClosed) as e:
            ws.recv(timeout=5)
    assert e.value.rcvd.code == 1009 and "exceeds limit of 4096 bytes" in e.value.rcvd.reason
    with client(openpi) as (ws2, _):
        assert infer(ws2, {"image": IMG, "prompt": "x"})["actions"].shape == (16, 7)


def test_clients_beyond_the_limit_are_told_to_come_back_later_and_close_ends_the_rest(served):
    _, openpi = served
    with client(openpi) as (first, _), client(openpi) as (second, _):
        with connect(openpi.url, compression=None, open_timeout=5) as third:
            with pytest.raises(ConnectionClosed) as e:
                third.recv(timeout=5)
            assert e.value.rcvd.code == 1013 and "at most 2 openpi clients" in e.value.rcvd.reason
        openpi.close()
        for ws in (first, second):
            with pytest.raises(ConnectionClosed) as e:
                ws.recv(timeout=5)
            assert e.value.rcvd.code == 1001
    with pytest.raises(OSError):
        connect(openpi.url, open_timeout=2)


# ------------------------------------------------------------------------------------------------ where it listens
def test_host_port_forms_and_the_loopback_rule():
    assert parse_host_port("127.0.0.1:8000") == ("127.0.0.1", 8000)
    assert parse_host_port("[::1]:8000") == ("::1", 8000) and parse_host_port("localhost:0") == ("localhost", 0)
    for bad in ("8000", ":8000", "host:", "host:99999", "::1:8000", "[::1]8000", "h:80x"):
        with pytest.raises(ValueError, match="--openpi-listen"):
            parse_host_port(bad)
    for host in ("127.0.0.1", "127.0.0.2", "localhost", "::1"):
        assert check_openpi_exposure(host, 8000, False, "--allow-unauthenticated") == []
    (warning,) = check_openpi_exposure("0.0.0.0", 8000, True, "--allow-unauthenticated")
    assert "0.0.0.0:8000" in warning and "without access control" in warning


@pytest.fixture
def nothing_may_start(monkeypatch):
    """Opening the zenoh session or the openpi server fails the test."""
    import policy.transport.openpi_server
    import runtime.zenoh_session

    def tripwire(*_a, **_k):
        raise AssertionError("started before the bad --openpi-listen was refused")

    monkeypatch.setattr(runtime.zenoh_session, "open_session", tripwire)
    monkeypatch.setattr(policy.transport.openpi_server, "OpenpiServer", tripwire)


@pytest.mark.parametrize("address, expected", [
    ("0.0.0.0:8000", "the openpi endpoint 0.0.0.0:8000 would be reachable from the network without access control"),
    ("gpu-box:8000", "gpu-box:8000 would be reachable from the network"),
    ("[2001:db8::1]:8000", "2001:db8::1:8000 would be reachable from the network"),
    ("8000", "is not HOST:PORT"),
    ("localhost:70000", "port must be 0..65535"),
])
def test_cogact_serve_refuses_a_network_or_bad_openpi_address_before_anything_starts(nothing_may_start, capsys,
                                                                                    address, expected):
    from policy.serve_cli import main

    assert main(["--scripted", "franka_sim", "--openpi-listen", address]) == 2
    err = capsys.readouterr().err
    assert expected in err and len(err.strip().splitlines()) == 1, err
    if "reachable" in expected:
        assert "--allow-unauthenticated" in err and "127.0.0.1:8000" in err


# ------------------------------------------------------------------------------------------------ real openpi-client
@pytest.fixture(scope="module")
def openpi_python() -> Path:
    if not OPENPI_PYTHON.exists():
        why = (f"{OPENPI_PYTHON.relative_to(ROOT)} is missing: bash scripts/setup.sh makes it (openpi-client pins "
               f"numpy < 2, so it has its own venv)")
        if os.environ.get("CI") == "true":
            pytest.fail(f"CI=true: {why}")
        pytest.skip(why)
    probe = child_process.run([str(OPENPI_PYTHON), "-c", "import openpi_client.websocket_client_policy"],
                              timeout=60, capture_output=True, text=True)
    assert probe.returncode == 0, f"{OPENPI_PYTHON} cannot import openpi-client: {probe.stderr[-1000:]}"
    return OPENPI_PYTHON


@pytest.fixture(scope="module")
def sim_image(tmp_path_factory) -> Path:
    """A 224 x 224 frame of the realman_table scene (the small model's training scene), as .npy for the client."""
    from sim_mocks.world import SimWorld

    with SimWorld("realman_table", 0) as world:
        image = world.render(width=224, height=224)
    path = tmp_path_factory.mktemp("openpi") / "frame.npy"
    np.save(path, image)
    return path


@pytest.mark.slow
def test_the_real_openpi_client_drives_cogact_serve(server_processes, openpi_python, sim_image):
    from policy.transport.client import ZenohPolicyClient
    from tests.waiting import wait_for_server

    zenoh_at, port = f"tcp/127.0.0.1:{free_tcp_port()}", free_tcp_port()
    server_processes(["-m", "policy.serve_cli", "--small-model", "policy/weights/cogact_small_sim.pt", "--threads",
                      "1", "--listen", zenoh_at, "--openpi-listen", f"127.0.0.1:{port}"],
                     ready="cogact-serve: serving openpi clients at", timeout=90)
    done = child_process.run([str(openpi_python), str(CLIENT_CHECK), "--port", str(port), "--image", str(sim_image),
                              "--calls", "50"], timeout=180, capture_output=True, text=True, cwd=ROOT)
    assert done.returncode == 0, done.stderr[-3000:]
    out = json.loads(done.stdout.strip().splitlines()[-1])
    meta = out["metadata"]
    assert meta["model_id"] == "cogact-small-cpu" and meta["protocol"] == "openpi-websocket-msgpack"
    assert (meta["chunk_length"], meta["action_dim"], meta["image_size"]) == (16, 7, 128)
    assert meta["action_columns"][-1] == "gripper" and meta["max_request_bytes"] == 3 * 4096 * 4096 + 16 * 2**20
    for reply in (out["first"], out["after_bad_request"], out["after_oversize"]):
        assert reply["shape"] == [16, 7] and reply["dtype"] == "float32" and reply["finite"], reply
        assert set(reply["gripper"]) <= {0.0, 1.0} and reply["timing"]["infer_ms"] > 0
    assert out["bad_request"].startswith("Error in inference server:\nBAD_REQUEST: bad request: observation/image: "
                                         "image must be H x W x 3 uint8 RGB, got shape (224, 224, 2)")
    assert out["oversize"]["code"] == 1009 and "exceeds limit" in out["oversize"]["reason"]
    rt = out["round_trip_ms"]
    print(f"openpi-client round trip over {rt['calls']} calls: median {rt['median']:.1f} ms "
          f"(min {rt['min']:.1f}, max {rt['max']:.1f})")
    # one server behind both protocols: the zenoh meta counts every chunk the openpi client got
    with ZenohPolicyClient(zenoh_at, prefix="cogact", timeout=2.0) as zc:
        assert wait_for_server(zc)["requests_served"] == 53
