"""Fault tests: the driver against a misbehaving mock controller (dropped link, hung or killed controller, error
codes, lost and malformed replies, ports in use)."""

import json
import math
import os
import signal
import socket
import sys
import time

import numpy as np
import pytest

from drivers.realman.driver import RealmanDriver
from drivers.realman.errors import RealmanError, ReplyTimeout
from runtime.contracts.devices import ConnectionLost, DriverError
from runtime import child_process
from runtime.contracts import JointCommand
from tests.drivers_realman.conftest import FAST_RETRY, LOADED_MACHINE_STALE_S, free_udp_port, start_mock


def _fault(driver, **fields):
    driver.link.request({"command": "mock_fault", **fields})


def _stream_until_lost(driver, on_tick, max_ticks=300, retries=3):
    """Stream a slow ramp on joint 7 every command period; on_tick(k) injects the fault (returns True when it did).
    Returns (tick of the fault, tick ConnectionLost was raised, the exception).

    With the default 3-period staleness limit a loaded shared machine can stall a process long enough for a real
    (if harmless) silence before the fault; such an early ConnectionLost is reported, then the driver reconnects
    and the run starts over (at most `retries` times)."""
    for attempt in range(retries + 1):
        q = driver.read_state().q
        period = driver.command_period
        t0 = time.perf_counter()
        fault_tick = None
        for k in range(max_ticks):
            due = t0 + k * period
            while (left := due - time.perf_counter()) > 0:
                time.sleep(left)
            try:
                driver.read_state()
                driver.command(JointCommand(q=q + np.where(np.arange(7) == 6, math.radians(0.3 * k), 0.0),
                                            dq=np.zeros(7), ddq=np.zeros(7), t=time.monotonic()))
            except ConnectionLost as e:
                if fault_tick is None and attempt < retries:
                    print(f"\n[realman fault] silence before the fault (machine load): {e}; reconnecting")
                    driver.reconnect()
                    break
                assert fault_tick is not None, f"ConnectionLost before the fault: {e}"
                return fault_tick, k, e
            if fault_tick is None and on_tick(k):
                fault_tick = k
        else:
            raise AssertionError("ConnectionLost never raised")
    raise AssertionError("unreachable")


def test_connection_dropped_mid_motion_is_noticed_within_3_periods(mock):
    # a closed TCP connection is noticed by the reader thread at once; staleness is loosened for the shared machine
    d = RealmanDriver(mock.driver_config(), reconnect_policy=FAST_RETRY, stale_after_s=LOADED_MACHINE_STALE_S)
    d.connect()
    try:
        def drop(k):  # at tick 20 the mock is told to close the link on the next message (tick 21's frame)
            return k == 20 and _fault(d, drop_after=1) is None

        fault, lost, err = _stream_until_lost(d, drop)
        print(f"\n[realman fault] link dropped after tick {fault}; ConnectionLost at tick {lost}: {err}")
        assert "closed the connection" in str(err) or "broken" in str(err)
        assert lost - fault <= 4  # the close comes with tick fault+1; noticed within 3 periods of it
        # reconnect: bounded retries, then the driver holds and refuses to stream until state is re-read
        d.reconnect()
        with pytest.raises(DriverError, match="read_state"):
            d.command(JointCommand(q=np.zeros(7), dq=np.zeros(7), ddq=np.zeros(7), t=0.0))
        st = d.read_state()
        d.command(JointCommand(q=st.q, dq=np.zeros(7), ddq=np.zeros(7), t=time.monotonic()))
    finally:
        d.close()


def test_killed_controller_is_noticed_within_3_periods(fresh_mock):
    # whichever comes first: the kernel closing the dead process's socket, or 3 periods without state
    d = RealmanDriver(fresh_mock.driver_config(), reconnect_policy=FAST_RETRY)
    d.connect()
    try:
        def kill(k):
            return k == 5 and os.kill(fresh_mock.proc.pid, signal.SIGKILL) is None

        fault, lost, err = _stream_until_lost(d, kill)
        print(f"\n[realman fault] controller killed at tick {fault}; ConnectionLost at tick {lost}: {err}")
        assert lost - fault <= 4  # 3 periods, plus the tick it is checked on
        fresh_mock.proc.wait(timeout=5)
        with pytest.raises(ConnectionLost, match="refused"):
            d.reconnect()  # nobody listens any more: bounded retries, then a clear error
    finally:
        d.close()


def test_hung_controller_is_noticed_within_3_periods(fresh_mock):
    """SIGSTOP: the TCP connection stays open but nothing answers and the push stops."""
    d = RealmanDriver(fresh_mock.driver_config(), reconnect_policy=FAST_RETRY)
    d.connect()
    try:
        stopped = []

        def freeze(k):
            if k == 5:  # early: the default 3-period staleness limit is exposed to machine load before it
                os.kill(fresh_mock.proc.pid, signal.SIGSTOP)
                stopped.append(time.monotonic())
                return True
            return False

        fault, lost, err = _stream_until_lost(d, freeze)
        dt = time.monotonic() - stopped[0]
        print(f"\n[realman fault] controller frozen at tick {fault}; ConnectionLost at tick {lost} "
              f"({1000 * dt:.0f} ms): {err}")
        assert "no state" in str(err) and "get_current_arm_state" in str(err)
        assert lost - fault <= 4  # 3 periods of silence, plus the tick it is checked on
    finally:
        os.kill(fresh_mock.proc.pid, signal.SIGCONT)
        d.close()


def test_controller_error_code_is_named_and_clears(driver):
    _fault(driver, error=0x100D)  # collision: the controller stops the arm
    push = driver.push_receiver()
    for _ in range(2):
        push.wait_newer(push.latest().seq, 2.0)
    with pytest.raises(RealmanError) as e:
        driver.read_state()
    assert e.value.code == 0x100D and e.value.name == "collision" and "collision" in str(e.value)
    reply = driver.link.request({"command": "movej", "joint": [0, 34377, 0, 45837, 0, 99695, 0], "v": 10, "r": 0,
                                 "trajectory_connect": 0}, check_ok=False)
    assert reply["receive_state"] is False  # motion refused while the error is latched
    driver.clear_errors()
    driver.read_state()


def test_reply_that_never_comes_times_out_naming_the_command(driver):
    _fault(driver, no_reply="get_gripper_state")
    t0 = time.monotonic()
    with pytest.raises(ReplyTimeout, match="get_gripper_state") as e:
        driver.gripper.state()
    assert e.value.command == "get_gripper_state" and time.monotonic() - t0 >= driver.cfg.reply_timeout_s * 0.9
    assert driver.gripper.state().opening > 0.9  # the next query is answered again
    driver.read_state()


def test_malformed_reply_is_counted_and_the_link_survives(driver):
    _fault(driver, malformed=1)
    with pytest.raises(ReplyTimeout, match="get_current_arm_state"):
        driver.link.request({"command": "get_current_arm_state"}, timeout_s=0.3)
    assert driver.link.bad_lines == 1 and "not JSON" in driver.link.last_bad_line
    assert driver.link.request({"command": "get_current_arm_state"})["state"] == "current_arm_state"


def test_malformed_json_to_the_controller_gets_an_error_reply_not_a_crash(mock):
    with socket.create_connection(("127.0.0.1", mock.tcp_port), timeout=2) as s:
        f = s.makefile("rb")
        s.sendall(b'{"command":"get_current_arm_state"\r\n')  # missing brace
        err = json.loads(f.readline())
        assert err["state"] == "command_error" and "malformed JSON" in err["error"]
        s.sendall(b'{"command":"movej","joint":[1,2,3],"v":50,"r":0}\r\n')  # wrong joint count
        bad = json.loads(f.readline())
        assert bad["command"] == "movej" and bad["receive_state"] is False and "joint" in bad["error"]
        s.sendall(b'{"command":"no_such_command"}\r\n')
        assert "unknown command" in json.loads(f.readline())["error"]
        s.sendall(b'{"command":"get_current_arm_state"}\r\n')
        assert json.loads(f.readline())["state"] == "current_arm_state"
    assert mock.proc.poll() is None


def test_err_list_firmware_error_at_connect_is_cleared_once(tmp_path):
    m = start_mock("--state-format", "err_list", "--inject-error", "0x1013", "--inject-after", "1")
    try:
        d = RealmanDriver(m.driver_config(), reconnect_policy=FAST_RETRY, stale_after_s=LOADED_MACHINE_STALE_S)
        d.connect()  # the first state reply carries err [0x1013]; the driver clears it and goes on
        d.read_state()
        reply = d.link.request({"command": "get_current_arm_state"})
        assert reply["arm_state"]["err"] == [0] and "sys_err" not in reply["arm_state"]
        d.close()
    finally:
        m.stop()


def test_port_already_in_use_mock_and_driver(mock):
    busy = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
    busy.bind(("127.0.0.1", 0))
    busy.listen(1)
    port = busy.getsockname()[1]
    try:
        r = child_process.run([sys.executable, "-m", "sim_mocks.realman_controller", "--port", str(port)],
                              capture_output=True, text=True, timeout=60)
        assert r.returncode == 2 and f"TCP port 127.0.0.1:{port} is already in use" in r.stderr
    finally:
        busy.close()

    udp = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
    udp.bind(("127.0.0.1", 0))
    try:
        d = RealmanDriver(mock.driver_config(udp_port=udp.getsockname()[1]), reconnect_policy=FAST_RETRY)
        with pytest.raises(DriverError, match="already in use"):
            d.connect()
        d.close()
    finally:
        udp.close()

    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        closed = s.getsockname()[1]
    d = RealmanDriver(mock.driver_config(port=closed, udp_port=free_udp_port()), reconnect_policy=FAST_RETRY)
    with pytest.raises(ConnectionLost, match="refused"):
        d.connect()
    d.close()
