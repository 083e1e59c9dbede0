"""Hardware-in-the-loop: the real RealmanDriver against the mock controller process over TCP + UDP on loopback."""

import math
import time

import numpy as np
import pytest

from drivers.realman import commands as cmds
from drivers.realman.errors import RealmanError, UnsafeCommand
from drivers.realman.smooth_stream import stream_trajectory
from runtime.contracts import JointCommand
from runtime.contracts.devices import DriverError, Gripper

HOME = np.array([0.0, 0.6, 0.0, 0.8, 0.0, 1.74, 0.0])  # the RM75-B sim model's home pose


def _cmd(q) -> JointCommand:
    return JointCommand(q=np.asarray(q, float), dq=np.zeros(7), ddq=np.zeros(7), t=time.monotonic())


def _after_pushes(driver, n: int = 2) -> None:
    """Wait until n more UDP pushes arrived (the mock has certainly handled what was sent before)."""
    push = driver.push_receiver()
    for _ in range(n):
        assert push.wait_newer(push.latest().seq, 2.0) is not None


def _settle(driver, seconds: float):
    t_end = time.monotonic() + seconds
    st = driver.read_state()
    while time.monotonic() < t_end:
        time.sleep(driver.command_period)
        st = driver.read_state()
    return st


def test_connect_reads_state_from_the_udp_push(driver):
    st = driver.read_state()
    assert st.q.shape == (7,) and np.allclose(st.q, HOME, atol=0.01)
    assert np.all(np.abs(st.dq) < 0.05) and time.monotonic() - st.t < 0.05
    push = driver.push_receiver()
    n0 = push.received
    time.sleep(0.2)
    assert 5 <= push.received - n0 <= 40  # about 20 at the 10 ms cycle (2 x 5 ms); loose for a loaded machine


def test_command_before_read_state_is_refused(driver):
    with pytest.raises(DriverError, match="read_state"):
        driver.command(_cmd(HOME))


def test_stream_smooth_trajectory_at_10ms_tracks(driver):
    q0 = driver.read_state().q
    amp = np.radians([8, -6, 8, 6, 10, 8, 15])
    res = stream_trajectory(driver, q0, amp, duration=1.5)
    err_same = res.tracking_error()
    err_lag = res.tracking_error(lag_ticks=2)
    per = res.periods() * 1000
    print(f"\n[realman HIL] {len(res.q_cmd)} frames; period median {np.median(per):.2f} ms, "
          f"p99 {np.percentile(per, 99):.2f} ms; tracking error max {math.degrees(err_same.max()):.3f} deg "
          f"(same tick), {math.degrees(err_lag.max()):.3f} deg (2-tick lag); polls {driver.polls}, "
          f"step warnings {driver.step_warnings}")
    assert driver.step_warnings == 0  # every frame obeyed the controller's rules
    assert driver.frames_sent >= len(res.q_cmd)
    end = _settle(driver, 0.3)
    assert np.allclose(end.q, res.q_cmd[-1], atol=math.radians(0.5))  # holds the last target
    # sanity, not a performance bound (a loaded machine stalls the loop now and then; see the bench for figures)
    assert np.median(err_lag) < math.radians(1.0)


def test_unsafe_commands_are_refused_and_nothing_is_sent(driver):
    q = driver.read_state().q
    sent = driver.frames_sent
    bad = [
        (np.where(np.arange(7) == 2, np.nan, q), "not finite"),
        (np.where(np.arange(7) == 0, math.radians(179.0), q), "outside"),
        (q + np.where(np.arange(7) == 3, math.radians(11.0), 0.0), "10 deg"),
        (q + np.where(np.arange(7) == 5, math.radians(2.0), 0.0), "deg/s"),  # 2 deg / 10 ms = 200 deg/s
        (q[:6], "7 joint"),
    ]
    for target, why in bad:
        with pytest.raises(UnsafeCommand, match=why):
            driver.command(_cmd(target))
    assert driver.frames_sent == sent
    ok = q + np.radians([1.0, 0, 0, 0, 0, 0, 0])  # 1 deg per frame = 100 deg/s: allowed
    driver.command(_cmd(ok))
    assert driver.frames_sent == sent + 1


def test_mock_ignores_a_large_step_and_flags_the_joint(driver):
    """A frame that bypasses the driver's checks: the controller ignores it and raises the step warning."""
    q = driver.read_state().q
    jump = q + np.where(np.arange(7) == 4, math.radians(15.0), 0.0)
    driver.link.send(cmds.movej_canfd([int(v) for v in np.round(np.degrees(jump) * 1000)], follow=True))
    time.sleep(0.02)
    _after_pushes(driver)
    st = driver.read_state()
    assert driver.step_warnings == 1
    assert abs(st.q[4] - q[4]) < math.radians(0.5)  # ignored: the joint did not jump
    rep = driver.push_receiver().latest().report
    assert rep.joint_errors[4] & 0x4000 and not any(rep.joint_errors[i] for i in range(7) if i != 4)


def test_target_beyond_limits_gives_0x1002(driver):
    q = driver.read_state().q
    beyond = q.copy()
    beyond[0] = math.radians(179.0)
    driver.link.send(cmds.movej_canfd([int(v) for v in np.round(np.degrees(beyond) * 1000)], follow=True))
    time.sleep(0.02)
    _after_pushes(driver)
    with pytest.raises(RealmanError) as e:
        driver.read_state()
    assert e.value.code == 0x1002 and e.value.name == "target_beyond_limit"
    driver.clear_errors()
    assert np.allclose(driver.read_state().q, q, atol=math.radians(0.5))


def test_follow_mode_holds_when_frames_stop(driver):
    q = driver.read_state().q
    for k in range(1, 21):  # ramp joint 7 at 90 deg/s, then stop sending
        driver.command(_cmd(q + np.where(np.arange(7) == 6, math.radians(0.9 * k), 0.0)))
        time.sleep(0.01)
    held = _settle(driver, 0.3)
    assert abs(held.dq[6]) < 0.05
    assert abs(held.q[6] - (q[6] + math.radians(18.0))) < math.radians(0.5)


def test_planned_move_and_stops(driver):
    driver.move_to(HOME, speed_percent=30)
    _after_pushes(driver)  # a state pushed after the completion message
    assert np.allclose(driver.read_state().q, HOME, atol=math.radians(0.3))
    driver.stop()
    driver.stop(slow=True)
    st = driver.read_state()
    driver.command(_cmd(st.q))  # streaming works again after a stop


def test_gripper_close_open_and_pick(driver):
    """The tool-port gripper as the shared Gripper interface: connect() checks the arm's link, close() leaves it."""
    gripper = driver.gripper
    assert isinstance(gripper, Gripper) and driver.gripper is gripper
    gripper.connect()
    assert gripper.state().opening > 0.95
    gripper.set_opening(0.0)
    g = _wait_gripper(driver, lambda s: not s.moving and s.opening < 0.05)
    assert not g.grasped  # nothing between the fingers
    gripper.set_opening(1.0)
    g = _wait_gripper(driver, lambda s: not s.moving and s.opening > 0.95)
    gripper.set_opening(0.0, force=20.0)  # pick: close with force
    _wait_gripper(driver, lambda s: not s.moving and s.opening < 0.05)
    gripper.set_opening(1.0, force=20.0)  # release
    g = _wait_gripper(driver, lambda s: not s.moving and s.opening > 0.95)
    assert g.opening > 0.95
    assert driver.read_state().gripper == pytest.approx(g.opening)
    gripper.close()
    assert driver.read_state().q.shape == (7,) and gripper.state().opening > 0.95  # the link is still the driver's


def _wait_gripper(driver, cond, timeout=5.0):
    t_end = time.monotonic() + timeout
    while True:
        s = driver.gripper.state()
        if cond(s) or time.monotonic() > t_end:
            assert cond(s), f"gripper did not get there: {s}"
            return s
        time.sleep(0.05)


def test_state_falls_back_to_polling_when_the_push_stops(driver):
    driver.link.request({"command": "mock_fault", "freeze_push": True})
    try:
        time.sleep(driver.push_stale_s + 0.05)
        st = driver.read_state()  # the push is stale: answered by get_current_arm_state instead
        assert driver.polls >= 1 and np.allclose(st.q, driver.read_state().q, atol=0.01)
    finally:
        driver.link.request({"command": "mock_fault", "freeze_push": False})
    time.sleep(0.05)
    polls = driver.polls
    driver.read_state()
    assert driver.polls == polls  # back on the push
