"""The stream transport (policy/transport/stream_*.py): the zenoh wire payloads, length-prefixed on one TCP / TLS
connection, served by the same PolicyServer handler.

In process: meta and infer against a PolicyServer around FakePolicy, errors as replies on a connection that stays
open, an oversized frame refused, a timeout that drops the connection (a late reply is never taken for the next
request), nothing listening = PolicyUnavailable, plain TLS and mutual TLS (certificates made with the openssl CLI).
As processes: `cogact-serve --stream-listen` (and the refusals before anything starts), and `cogact-run
--policy stream/...` reaching it through the robot YAML's remote source.
"""

from __future__ import annotations

import shutil
import socket
import sys
import time

import numpy as np
import pytest

from policy.transport.errors import PolicyError, PolicyReplyError, PolicyTimeout, PolicyUnavailable
from policy.transport.server import PolicyServer
from policy.transport.stream_client import StreamPolicyClient
from policy.transport.stream_frames import LENGTH, FrameReader, parse_stream_endpoint
from policy.transport.stream_server import StreamPolicyServer
from policy.transport.stream_tls import server_context
from policy.transport.wire import Status, decode_reply
from runtime import child_process
from runtime.contracts import Observation
from runtime.zenoh_session import free_tcp_port, open_session
from tests.policy_transport.fake_server import FakePolicy

IMG = np.full((8, 8, 3), 51, np.uint8)  # FakePolicy: row 0 = 0.2 + 0.001 * column, gripper 1


def obs(image=IMG, instruction="x") -> Observation:
    return Observation(image=image, t_obs=time.monotonic(), instruction=instruction)


@pytest.fixture
def zenoh_server():
    with open_session(listen=[f"tcp/127.0.0.1:{free_tcp_port()}"]) as session:
        server = PolicyServer(FakePolicy(0.0), session, prefix="stream-test")
        try:
            yield server
        finally:
            server.close()


def stream_front(server: PolicyServer, **kw) -> StreamPolicyServer:
    return StreamPolicyServer(server.serve_request, server.meta, "127.0.0.1", 0, model_id="fake-policy", **kw)


def test_meta_infer_and_errors_on_one_connection(zenoh_server):
    with stream_front(zenoh_server) as front, StreamPolicyClient(f"stream/127.0.0.1:{front.address[1]}",
                                                                 timeout=2.0) as client:
        assert client.meta()["model_id"] == "fake-policy"
        chunk = client.infer(obs())
        np.testing.assert_allclose(chunk.actions[0], [0.2, 0.201, 0.202, 0.203, 0.204, 0.205, 1.0], atol=1e-6)
        assert chunk.model_id == "fake-policy" and chunk.request_id == 1 and chunk.t_received >= chunk.t_obs
        with pytest.raises(PolicyReplyError, match="POLICY_ERROR: .*unnorm_key 'nope' unknown"):
            client.unnorm_key = "nope"
            client.infer(obs())
        client.unnorm_key = None
        assert client.infer(obs()).request_id == 3 and client.reconnects == 0  # the same connection serves on
        # the zenoh server counted the requests that came by the stream front end
        assert zenoh_server.requests_served >= 2 and zenoh_server.errors == 1


def test_an_oversized_frame_is_refused_before_it_is_read(zenoh_server):
    with stream_front(zenoh_server) as front, socket.create_connection(front.address, timeout=5) as sock:
        sock.sendall(LENGTH.pack(0xFFFFFFF0))  # declares 4 GB; nothing follows
        reply = decode_reply(bytes(FrameReader(sock).read()))
        assert reply.status == Status.BAD_REQUEST and "above the" in reply.error
        assert sock.recv(1) == b""  # then the server closes the connection
        with StreamPolicyClient(f"stream/127.0.0.1:{front.address[1]}", timeout=2.0) as client:
            assert client.infer(obs()).actions.shape == (16, 7)  # and serves the next client


def test_garbage_is_a_bad_request_reply(zenoh_server):
    with stream_front(zenoh_server) as front, socket.create_connection(front.address, timeout=5) as sock:
        sock.sendall(LENGTH.pack(5) + b"hello")
        reply = decode_reply(bytes(FrameReader(sock).read()))
        assert reply.status == Status.BAD_REQUEST and reply.request_id == 0 and "bad request" in reply.error


def test_a_timeout_drops_the_connection_and_the_late_reply_with_it():
    with open_session(listen=[f"tcp/127.0.0.1:{free_tcp_port()}"]) as session:
        server = PolicyServer(FakePolicy(0.3), session, prefix="stream-slow")  # 300 ms per request
        with stream_front(server) as front, StreamPolicyClient(f"stream/127.0.0.1:{front.address[1]}",
                                                               timeout=0.1) as client:
            with pytest.raises(PolicyTimeout, match="no reply from stream/127.0.0.1:.* within 0.100 s"):
                client.infer(obs())
            assert client.reconnects == 1
            chunk = client.infer(obs(), timeout=2.0)  # a new connection: request 2's own reply, not request 1's
            assert chunk.request_id == 2 and client.stale_replies == 0
        server.close()


def test_nothing_listening_is_unavailable():
    with pytest.raises(PolicyUnavailable, match="no policy server accepts connections on stream/127.0.0.1"):
        StreamPolicyClient(f"stream/127.0.0.1:{free_tcp_port()}", timeout=0.5).infer(obs())


@pytest.mark.parametrize("endpoint, message", [
    ("stream/127.0.0.1", "expected HOST:PORT"),
    ("stream/:7448", "expected HOST:PORT"),
    ("stream/h:99999", "port in 1..65535"),
    ("zmq/h:1", "expected stream/HOST:PORT or stream-tls/HOST:PORT"),
])
def test_bad_endpoints_are_named(endpoint, message):
    with pytest.raises(ValueError, match=message):
        parse_stream_endpoint(endpoint)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_tls_and_mutual_tls(zenoh_server, tmp_path):
    from tests.certificates import make_certificates

    c = make_certificates(tmp_path)
    server_tls = {"listen_certificate": str(c["cert"]), "listen_private_key": str(c["key"]),
                  "root_ca_certificate": str(c["ca"]), "enable_mtls": True}
    robot = {"root_ca_certificate": str(c["ca"]), "connect_certificate": str(c["client_cert"]),
             "connect_private_key": str(c["client_key"])}
    with stream_front(zenoh_server, ssl_context=server_context(server_tls)) as front:
        endpoint = f"stream-tls/localhost:{front.address[1]}"
        with StreamPolicyClient(endpoint, timeout=2.0, tls=robot) as client:
            assert client.infer(obs()).actions.shape == (16, 7)
        with pytest.raises(PolicyUnavailable):  # no client certificate: the mutual-TLS server refuses it
            StreamPolicyClient(endpoint, timeout=2.0, tls={"root_ca_certificate": str(c["ca"])}).meta()
        (tmp_path / "other").mkdir()
        other = make_certificates(tmp_path / "other")  # a CA the server's certificate was not signed by
        with pytest.raises(PolicyUnavailable, match="TLS handshake"):
            StreamPolicyClient(endpoint, timeout=2.0, tls={**robot, "root_ca_certificate": str(other["ca"])}).meta()
        with pytest.raises(PolicyError):  # plain TCP to the TLS port gets no usable reply
            StreamPolicyClient(f"stream/127.0.0.1:{front.address[1]}", timeout=0.5).meta()


# ------------------------------------------------------------------------------------------------ as processes
def test_cogact_serve_stream_listen_and_its_refusals(server_processes, tmp_path):
    port = free_tcp_port()
    for bad, message in ((f"stream/0.0.0.0:{port}", "reachable from the network without access control"),
                         (f"stream-tls/127.0.0.1:{port}", "needs --tls-config"),
                         ("stream/localhost", "expected HOST:PORT")):
        done = child_process.run([sys.executable, "-m", "policy.serve_cli", "--scripted", "realman_sim",
                                  "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--stream-listen", bad],
                                 capture_output=True, text=True, timeout=60)
        assert done.returncode == 2 and message in done.stderr, done.stderr
    server_processes(["-m", "policy.serve_cli", "--small-model", "policy/weights/cogact_small_sim.pt", "--threads",
                      "1", "--listen", f"tcp/127.0.0.1:{free_tcp_port()}", "--stream-listen",
                      f"stream/127.0.0.1:{port}"], ready="serving the stream transport", timeout=60)
    with StreamPolicyClient(f"stream/127.0.0.1:{port}", timeout=5.0) as client:
        meta = client.meta()
        assert meta["model_id"] == "cogact-small-cpu" and meta["chunk_shape"] == [16, 7]
        chunk = client.infer(obs(np.zeros((128, 128, 3), np.uint8), "put the red block on the blue plate"))
        assert chunk.actions.shape == (16, 7) and np.isfinite(chunk.actions).all() and chunk.infer_ms > 0
