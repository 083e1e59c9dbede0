"""The gripper as a channel of its own (runtime/gripper/): every arm driver hands out its gripper as the shared
`Gripper` interface (or None when the robot YAML puts it elsewhere), and one commander drives whichever it is.

The Realman and Franka grippers are moved against their mock controller / franky-sim in
tests/drivers_realman/test_driver_hil.py and tests/drivers_franka/test_franka_sim_driver.py; the CAN gripper in
tests/test_can_gripper.py. Here: the in-process MuJoCo arm's, which arm drivers have none, and the commander."""

from __future__ import annotations

import threading

import numpy as np
import pytest

from drivers.mujoco_inprocess import MujocoInProcessDriver
from drivers.realman.driver import RealmanDriver
from runtime.config.schema import RealmanDriver as RealmanDriverConfig
from runtime.contracts.devices import ConnectionLost, DriverError, Gripper, GripperState
from runtime.gripper import GripperCommander, NoGripper, gripper_channel
from tests.waiting import wait_until


@pytest.fixture
def mujoco():
    d = MujocoInProcessDriver.for_scene("realman_table", command_period=0.002)
    yield d
    d.close()
    d.world.close()


def _run(driver: MujocoInProcessDriver, seconds: float) -> None:
    for _ in range(int(round(seconds / driver.command_period))):
        driver.step_idle()


def test_the_mujoco_gripper_is_a_gripper_that_moves_the_fingers(mujoco):
    gripper = mujoco.gripper
    assert isinstance(gripper, Gripper) and mujoco.gripper is gripper
    with pytest.raises(ConnectionLost):
        gripper.connect()  # the arm driver owns the world: not connected yet
    with pytest.raises(ConnectionLost):
        gripper.set_opening(0.0)
    mujoco.connect()
    gripper.connect()
    assert gripper.state().opening > 0.95
    gripper.set_opening(0.0, force=20.0)
    assert gripper.state().moving
    _run(mujoco, 1.5)
    st = gripper.state()
    assert st.opening < 0.05 and not st.moving and st.t == pytest.approx(mujoco.time)
    assert mujoco.read_state().gripper == pytest.approx(st.opening)
    gripper.set_opening(7.0)  # clipped to fully open, as the world's actuator is
    _run(mujoco, 1.5)
    assert gripper.state().opening > 0.95
    with pytest.raises(DriverError, match="finite"):
        gripper.set_opening(float("nan"))
    gripper.close()
    assert mujoco.read_state().q.shape == (7,)  # close() left the arm's world alone


@pytest.mark.parametrize("where", ["none", "can"])
def test_a_realman_without_the_tool_port_gripper_has_none(where):
    assert RealmanDriver(RealmanDriverConfig(type="realman", gripper=where)).gripper is None


def test_the_realman_gripper_needs_the_connected_driver():
    gripper = RealmanDriver(RealmanDriverConfig(type="realman", gripper="controller")).gripper
    assert isinstance(gripper, Gripper)
    with pytest.raises(ConnectionLost, match="not connected"):
        gripper.connect()
    with pytest.raises(ConnectionLost, match="not connected"):
        gripper.set_opening(1.0)


class _RecordingGripper(Gripper):
    """Records openings; the first `set_opening` blocks until released (a vendor call that waits for the fingers)."""

    def __init__(self, fail: bool = False) -> None:
        self.sent: list[tuple[float, float | None]] = []
        self.release = threading.Event()
        self.fail = fail

    def connect(self) -> None:
        pass

    def set_opening(self, opening: float, force: float | None = None) -> None:
        self.release.wait(5.0)
        if self.fail:
            raise DriverError("gripper refused")
        self.sent.append((opening, force))

    def state(self) -> GripperState:
        return GripperState(self.sent[-1][0] if self.sent else 1.0, False, 0.0)

    def close(self) -> None:
        pass


def test_the_commander_sends_the_newest_request_off_the_callers_thread():
    gripper = _RecordingGripper()
    commander = GripperCommander(gripper, lambda e: None)
    try:
        commander.request(0.0, 20.0)  # the worker takes it and blocks in set_opening
        assert wait_until(lambda: commander._wanted is None, 5.0)
        commander.request(0.5)  # replaced by the next one before it is sent
        commander.request(np.float64(1.0))
        gripper.release.set()
        assert wait_until(lambda: commander.sent == 2, 5.0)
        assert gripper.sent == [(0.0, 20.0), (1.0, None)] and type(gripper.sent[1][0]) is float
    finally:
        commander.close()


def test_the_commander_reports_a_failing_gripper():
    gripper = _RecordingGripper(fail=True)
    gripper.release.set()
    errors: list[Exception] = []
    commander = gripper_channel(gripper, errors.append)
    try:
        assert isinstance(commander, GripperCommander)
        commander.request(0.0)
        assert wait_until(lambda: errors, 5.0)
        assert "refused" in str(errors[0]) and commander.sent == 0
    finally:
        commander.close()


def test_an_arm_without_a_gripper_gets_a_channel_that_drops_requests():
    channel = gripper_channel(None, lambda e: pytest.fail(f"no gripper, no error: {e}"))
    assert isinstance(channel, NoGripper)
    channel.request(0.0, 20.0)
    channel.close()
