"""cogact-run's zenoh e-stop endpoint (estop.listen): reachable in every shipped profile, stops from any peer there,
resets only over mutual TLS when the YAML allows them, and an e-stop during a run ends it with exit 3."""

from __future__ import annotations

import os
import shutil
import subprocess
import sys
import threading
import time
from contextlib import ExitStack

import pytest

from runtime import child_process
from runtime.config import ConfigError, load_robot_config
from runtime.config.load import parse_robot_config
from runtime.config.load import shipped_robot_names
from runtime.config.schema import EStop, TlsConfig
from runtime.contracts.exit_codes import ExitCode
from runtime.endpoint_access import is_local_endpoint
from runtime.estop import EStopLatch
from runtime.estop_session import EStopEndpointError, estop_config_with_listen, open_estop_endpoint
from runtime.session import final_exit_code
from runtime.zenoh_session import free_tcp_port, open_session
from tests.waiting import wait_until

BIN = os.path.dirname(sys.executable)


def test_every_shipped_profile_listens_for_estops_on_loopback():
    for name in shipped_robot_names():
        est = load_robot_config(name).config.estop
        assert est.zenoh_key == "cogact/estop" and est.listen == ["tcp/127.0.0.1:7448"], name
        assert all(is_local_endpoint(ep) for ep in est.listen) and not est.network_reset, name


def yaml_with(section: dict) -> dict:
    import yaml

    raw = yaml.safe_load(load_robot_config("realman_sim").path.read_text())
    raw.update(section)
    return raw


@pytest.mark.parametrize("section, named", [
    ({"estop": {"network_reset": True}}, "estop.network_reset: true needs every estop.listen endpoint to be mutual TLS"),
    ({"estop": {"listen": ["tcp/0.0.0.0:7448"]}}, "estop.allow_unauthenticated"),
    ({"estop": {"listen": ["tls/robot-pc:7448"], "tls": {"root_ca_certificate": "ca.pem", "listen_certificate": "s.pem",
                                                        "listen_private_key": "s.key"}}},
     "TLS without client certificates"),
    ({"transport": {"listen": ["tcp/0.0.0.0:7447"]}}, "transport.allow_unauthenticated"),
])
def test_unprotected_network_estop_and_network_resets_are_refused(section, named):
    with pytest.raises(ConfigError, match="without access control" if "reset" not in named else "mutual TLS") as e:
        parse_robot_config(yaml_with(section), "test.yaml")
    assert named in str(e.value)


def test_explicitly_allowed_network_estop_is_accepted():
    cfg = parse_robot_config(yaml_with({"estop": {"listen": ["tcp/0.0.0.0:7448"], "allow_unauthenticated": True}}),
                             "test.yaml")
    assert cfg.estop.listen == ["tcp/0.0.0.0:7448"] and not cfg.estop.network_reset
    with pytest.raises(EStopEndpointError, match="estop.allow_unauthenticated"):
        estop_config_with_listen(EStop(), ["tcp/0.0.0.0:1234"])  # --estop-listen obeys the same rules


def test_a_taken_estop_port_stops_the_start_with_the_field_named():
    port = free_tcp_port()
    with open_session(listen=[f"tcp/127.0.0.1:{port}"]), ExitStack() as stack:
        with pytest.raises(EStopEndpointError, match=rf"estop.listen tcp/127.0.0.1:{port}.*--estop-listen"):
            open_estop_endpoint(EStop(listen=[f"tcp/127.0.0.1:{port}"]), None, EStopLatch(), stack, print)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs the openssl CLI")
def test_network_reset_only_over_mutual_tls(tmp_path):
    from tests.certificates import make_certificates

    c = make_certificates(tmp_path)
    port = free_tcp_port()
    est = EStop(listen=[f"tls/localhost:{port}"], network_reset=True,
                tls=TlsConfig(root_ca_certificate=str(c["ca"]), listen_certificate=str(c["cert"]),
                              listen_private_key=str(c["key"]), enable_mtls=True))
    latch, logs = EStopLatch(), []
    with ExitStack() as stack:
        open_estop_endpoint(est, None, latch, stack, logs.append)
        assert "reset: zenoh 'reset' over mutual TLS" in logs[-1]
        client_tls = {"root_ca_certificate": str(c["ca"]), "enable_mtls": True,
                      "connect_certificate": str(c["client_cert"]), "connect_private_key": str(c["client_key"])}
        with open_session(connect=[f"tls/localhost:{port}"], tls={"root_ca_certificate": str(c["ca"])}) as anon:
            time.sleep(1.0)
            anon.put("cogact/estop", b"stop")  # no client certificate: the link never comes up
            time.sleep(0.5)
            assert not latch.active
        with open_session(connect=[f"tls/localhost:{port}"], tls=client_tls) as operator:
            assert wait_until(lambda: (operator.put("cogact/estop", b"stop"), latch.active)[1], 10.0, 0.2)
            operator.put("cogact/estop", b"reset")
            assert wait_until(lambda: latch.poll()[1], 5.0) and not latch.active


def test_exit_code_is_safety_stop_whenever_an_estop_latched():
    done, failed, intr = ExitCode.TASK_DONE, ExitCode.TASK_FAILED, ExitCode.INTERRUPTED
    assert final_exit_code(done, "task completed", "", True, True) == (done, "task completed")
    assert final_exit_code(done, "duration 5 s elapsed", "", True, False)[0] == failed
    code, reason = final_exit_code(done, "task completed", "zenoh: e-stop", True, True)  # reset, then done
    assert code == ExitCode.SAFETY_STOP and "e-stop latched during the run (zenoh: e-stop)" in reason
    assert final_exit_code(failed, "duration 5 s elapsed", "zenoh: e-stop", True, False)[0] == ExitCode.SAFETY_STOP
    assert final_exit_code(done, "duration 5 s elapsed", "keyboard: e-stop key", False, False)[0] == ExitCode.SAFETY_STOP
    assert final_exit_code(intr, "signal SIGINT", "zenoh: e-stop", True, False)[0] == intr


@pytest.mark.slow
def test_estop_published_to_cogact_run_stops_the_run_and_a_network_reset_is_refused():
    """The shipped realman_sim profile, a peer that connects only to cogact-run's e-stop endpoint: its `stop`
    latches, its `reset` is refused (and said so), the arm stays stopped and the run exits 3."""
    port = free_tcp_port()
    endpoint = f"tcp/127.0.0.1:{port}"
    proc = child_process.spawn([os.path.join(BIN, "cogact-run"), "--robot", "realman_sim", "--estop-listen", endpoint,
                               "--policy", "scripted", "--duration", "12", "--no-status"], stderr=subprocess.PIPE, text=True,
                              stdin=subprocess.DEVNULL)
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.extend(iter(proc.stderr.readline, "")), daemon=True)
    reader.start()
    try:
        assert wait_until(lambda: any("running:" in ln for ln in lines), 90.0, 0.2), "".join(lines)
        assert any(f"e-stop: publish 'stop' on cogact/estop via {endpoint} (reset: keyboard r or CAN only)" in ln
                   for ln in lines)
        with open_session(connect=[endpoint]) as operator:
            time.sleep(0.5)
            operator.put("cogact/estop", b"stop")
            time.sleep(1.0)
            operator.put("cogact/estop", b"reset")
            assert proc.wait(timeout=120) == ExitCode.SAFETY_STOP, "".join(lines)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
        reader.join(5)
    out = "".join(lines)
    assert "reset on cogact/estop refused" in out and "estop x1" in out
    assert "an e-stop latched during the run (zenoh: e-stop on cogact/estop: b'stop')" in out


def test_an_empty_estop_endpoint_list_is_a_config_error():
    with pytest.raises(ConfigError, match="estop.listen is empty"):
        parse_robot_config(yaml_with({"estop": {"listen": []}}), "test.yaml")
    assert parse_robot_config(yaml_with({"estop": {"zenoh_key": "", "listen": []}}), "t.yaml").estop.zenoh_key == ""
