"""cogact-serve as a process: TLS with a self-signed certificate (made here with the openssl CLI), and the scripted
sim source served end to end (sim state published by this process, chunks back over TLS)."""

from __future__ import annotations

import shutil
import time

import numpy as np
import pytest

from policy.serve_cli import is_loopback_endpoint, load_tls_config
from policy.transport.client import ZenohPolicyClient
from policy.transport.errors import PolicyError
from runtime.contracts import Observation
from runtime.zenoh_session import free_tcp_port
from tests.certificates import make_certificates
from tests.waiting import wait_for_server

pytestmark = pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")


@pytest.fixture(scope="module")
def certs(tmp_path_factory):
    return make_certificates(tmp_path_factory.mktemp("tls"))


def wait_meta(client: ZenohPolicyClient, timeout: float = 20.0) -> dict:
    return wait_for_server(client, timeout)


def test_tls_round_trip_with_a_self_signed_certificate(server_processes, certs):
    port = free_tcp_port()
    endpoint = f"tls/localhost:{port}"
    server_processes(["tests/policy_transport/fake_server.py", "--listen", endpoint, "--tls-ca", str(certs["ca"]),
                      "--tls-cert", str(certs["cert"]), "--tls-key", str(certs["key"])])
    img = np.full((224, 224, 3), 51, np.uint8)
    with ZenohPolicyClient(endpoint, prefix="test", timeout=2.0,
                           tls={"root_ca_certificate": str(certs["ca"])}) as client:
        assert wait_meta(client)["model_id"] == "fake-policy"
        chunk = client.infer(Observation(image=img, t_obs=time.monotonic(), instruction="x"))
        assert abs(chunk.actions[0, 0] - 0.2) < 1e-6
    # plain TCP to the TLS port gets nothing, and a client that does not trust the CA gets nothing either
    with ZenohPolicyClient(f"tcp/127.0.0.1:{port}", prefix="test", timeout=0.5) as plain:
        time.sleep(0.5)
        with pytest.raises(PolicyError):
            plain.infer(Observation(image=img, t_obs=time.monotonic(), instruction="x"))


def test_untrusted_certificate_is_refused(server_processes, certs, tmp_path):
    other = make_certificates(tmp_path)  # a different CA
    endpoint = f"tls/localhost:{free_tcp_port()}"
    server_processes(["tests/policy_transport/fake_server.py", "--listen", endpoint, "--tls-ca", str(certs["ca"]),
                      "--tls-cert", str(certs["cert"]), "--tls-key", str(certs["key"])])
    img = np.zeros((8, 8, 3), np.uint8)
    with ZenohPolicyClient(endpoint, prefix="test", timeout=0.5,
                           tls={"root_ca_certificate": str(other["ca"])}) as client:
        time.sleep(1.0)
        with pytest.raises(PolicyError):
            client.infer(Observation(image=img, t_obs=time.monotonic(), instruction="x"))


def test_mutual_tls_needs_a_client_certificate(server_processes, certs):
    endpoint = f"tls/localhost:{free_tcp_port()}"
    server_processes(["tests/policy_transport/fake_server.py", "--listen", endpoint, "--tls-ca", str(certs["ca"]),
                      "--tls-cert", str(certs["cert"]), "--tls-key", str(certs["key"]), "--mtls"])
    img = np.zeros((8, 8, 3), np.uint8)
    with ZenohPolicyClient(endpoint, prefix="test", timeout=2.0, tls={
            "root_ca_certificate": str(certs["ca"]), "enable_mtls": True,
            "connect_certificate": str(certs["client_cert"]), "connect_private_key": str(certs["client_key"])}) as ok:
        assert wait_meta(ok)["model_id"] == "fake-policy"
        ok.infer(Observation(image=img, t_obs=time.monotonic(), instruction="x"))
    with ZenohPolicyClient(endpoint, prefix="test", timeout=0.5,
                           tls={"root_ca_certificate": str(certs["ca"])}) as anonymous:
        time.sleep(1.0)
        with pytest.raises(PolicyError):
            anonymous.infer(Observation(image=img, t_obs=time.monotonic(), instruction="x"))


def test_cogact_serve_scripted_over_tls(server_processes, certs, tmp_path):
    """The real CLI: --scripted franka_sim, TLS from a YAML file with relative paths, sim state from this process."""
    from sim_mocks.sim_state import SimStatePublisher
    from sim_mocks.world import SimWorld

    for name in ("ca", "cert", "key"):
        shutil.copy(certs[name], tmp_path / certs[name].name)
    (tmp_path / "tls.yaml").write_text("root_ca_certificate: ca.pem\nlisten_certificate: server.pem\n"
                                       "listen_private_key: server.key\n")
    endpoint = f"tls/localhost:{free_tcp_port()}"
    server_processes(["-m", "policy.serve_cli", "--scripted", "franka_sim", "--listen", endpoint,
                      "--tls-config", str(tmp_path / "tls.yaml"), "--key-prefix", "simtest",
                      "--sim-state-key", "simtest/state"], ready="cogact-serve: serving")
    with SimWorld("franka_table", 0) as world:
        tcp, objects, q = world.tcp_pose(), world.object_poses(), world.joint_positions()
    with ZenohPolicyClient(endpoint, prefix="simtest", timeout=2.0, tls=load_tls_config(str(tmp_path / "tls.yaml"))
                           ) as client:
        meta = wait_meta(client)
        assert meta["model_id"] == "scripted-sim:franka_sim" and meta["action_frame"] == "base"
        pub = SimStatePublisher(client.session, "simtest/state")
        try:
            deadline = time.monotonic() + 15
            while True:
                pub.publish(objects, tcp, 1.0, q, time.monotonic())
                try:
                    chunk = client.infer(Observation(image=np.zeros((8, 8, 3), np.uint8), t_obs=time.monotonic(),
                                                     instruction="put the red block on the blue plate"))
                    break
                except PolicyError as e:  # "no sim state received yet" until the subscription is matched
                    assert "sim state" in str(e) and time.monotonic() < deadline
                    time.sleep(0.1)
        finally:
            pub.close()
    assert chunk.actions.shape == (16, 7) and np.isfinite(chunk.actions).all()
    block = objects["red_block"][:3, 3]
    moved = tcp[:3, 3] + chunk.actions[:4, :3].sum(axis=0)
    assert np.linalg.norm(moved[:2] - block[:2]) < np.linalg.norm(tcp[:2, 3] - block[:2])  # toward the block


def test_tls_config_errors_and_loopback_detection(tmp_path):
    (tmp_path / "t.yaml").write_text("listen_certificate: missing.pem\n")
    with pytest.raises(ValueError, match="listen_certificate file not found"):
        load_tls_config(str(tmp_path / "t.yaml"))
    (tmp_path / "u.yaml").write_text("listen_certficate: x.pem\n")
    with pytest.raises(ValueError, match="listen_certficate"):
        load_tls_config(str(tmp_path / "u.yaml"))
    assert is_loopback_endpoint("tcp/127.0.0.1:7447") and is_loopback_endpoint("tls/localhost:7447")
    assert is_loopback_endpoint("tcp/[::1]:7447")
    assert not is_loopback_endpoint("tcp/0.0.0.0:7447") and not is_loopback_endpoint("tcp/192.168.1.5:7447")


def test_serve_cli_refuses_tls_endpoint_without_config():
    from policy.serve_cli import main

    assert main(["--scripted", "franka_sim", "--listen", "tls/localhost:1"]) == 2


def test_serve_cli_refuses_network_endpoints_without_access_control(certs, tmp_path, capsys):
    """Anything a network peer can query without a client certificate is refused before a session opens, naming
    --allow-unauthenticated: plain TCP on 0.0.0.0, TLS without mTLS on a network address, and a plain network
    endpoint beside an mTLS one (which would bypass the certificate check)."""
    from policy.serve_cli import main

    plain_tls = tmp_path / "tls.yaml"
    plain_tls.write_text(f"root_ca_certificate: {certs['ca']}\nlisten_certificate: {certs['cert']}\n"
                         f"listen_private_key: {certs['key']}\n")
    mtls = tmp_path / "mtls.yaml"
    mtls.write_text(plain_tls.read_text() + "enable_mtls: true\n")
    port = free_tcp_port()
    for argv, culprit in (
            (["--listen", f"tcp/0.0.0.0:{port}"], f"tcp/0.0.0.0:{port}"),
            (["--listen", f"tls/0.0.0.0:{port}", "--tls-config", str(plain_tls)], "TLS without client certificates"),
            (["--listen", f"tls/localhost:{port}", "--listen", f"tcp/0.0.0.0:{free_tcp_port()}",
              "--tls-config", str(mtls)], "tcp/0.0.0.0"),
    ):
        assert main(["--scripted", "franka_sim", *argv]) == 2
        err = capsys.readouterr().err
        assert culprit in err and "--allow-unauthenticated" in err and "without access control" in err, err


def test_listen_access_rules(certs):
    from policy.serve_cli import check_listen_access

    mtls = {"root_ca_certificate": str(certs["ca"]), "listen_certificate": str(certs["cert"]),
            "listen_private_key": str(certs["key"]), "enable_mtls": True}
    assert check_listen_access(["tcp/127.0.0.1:7447"], None, False) == []
    assert check_listen_access(["tls/gpu-box:7447"], mtls, False) == []  # mTLS on the network: fine
    # a loopback endpoint beside mTLS is allowed, with a warning that local processes skip the certificate check
    (w,) = check_listen_access(["tls/gpu-box:7447", "tcp/127.0.0.1:7447"], mtls, False)
    assert "tcp/127.0.0.1:7447" in w and "without a client certificate" in w
    # explicitly allowed: served, with the reason as a warning
    (w,) = check_listen_access(["tcp/0.0.0.0:7447"], None, True)
    assert "tcp/0.0.0.0:7447" in w and "anyone" in w
    with pytest.raises(ValueError, match="--allow-unauthenticated"):
        check_listen_access(["tls/gpu-box:7447"], {**mtls, "enable_mtls": False}, False)
