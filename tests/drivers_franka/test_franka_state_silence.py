"""The Franka driver's lost-link watchdog: silence is counted in the time the process was reading state.

A robot whose state stops advancing is named (ConnectionLost) after stale_after_s of reads; one long gap between two
reads - this process stopped by the OS or a VM host, seen as a 290 ms freeze on the 2-core CI machine - adds at
most a few control periods, because a stalled reader is not a silent robot. No simulator: the robot object is a
stand-in with franky's state attributes.
"""

from __future__ import annotations

import time
from types import SimpleNamespace

import pytest

from drivers.franka.driver import FrankaDriver
from runtime.config.schema import FrankyDriver
from runtime.contracts.devices import ConnectionLost
from runtime.vendor_limits import FR3


class _Clock:
    def __init__(self) -> None:
        self.ms = 0

    def to_msec(self) -> int:
        return self.ms


class _FakeRobot:
    """franky.Robot as far as read_state looks: state.time.to_msec(), state.q, state.dq."""

    def __init__(self) -> None:
        self.clock = _Clock()
        self.state = SimpleNamespace(time=self.clock, q=[0.0] * 7, dq=[0.0] * 7)


def _driver(stale_after_s: float = 0.05) -> tuple[FrankaDriver, _FakeRobot]:
    cfg = FrankyDriver(type="franky", host="127.0.0.1", realtime="ignore", relative_dynamics_factor=0.5,
                       gripper="none", auto_recover=False)
    d = FrankaDriver(cfg, FR3, command_period=0.002, stale_after_s=stale_after_s)
    robot = _FakeRobot()
    d.robot = robot
    d._stale_reset()
    return d, robot


def _read_for(d: FrankaDriver, seconds: float, period: float = 0.002) -> None:
    end = time.monotonic() + seconds
    while time.monotonic() < end:
        d.read_state()
        time.sleep(period)


def test_a_robot_that_stops_advancing_is_named_after_stale_after_s_of_reads():
    d, robot = _driver(stale_after_s=0.05)
    for _ in range(5):
        robot.clock.ms += 1
        d.read_state()
    with pytest.raises(ConnectionLost, match=r"has not advanced for 0\.0[5-9]\d* s of reads .*stuck at 5 ms"):
        _read_for(d, 1.0)


def test_one_long_gap_between_reads_is_not_a_silent_robot():
    d, robot = _driver(stale_after_s=0.05)
    robot.clock.ms += 1
    d.read_state()
    time.sleep(0.3)  # this process did not run for 0.3 s; the robot's state was not read, not silent
    d.read_state()  # counts as at most max(4 periods, 20 ms) of silence
    robot.clock.ms += 1  # the state stream goes on at the next reads
    d.read_state()
    assert d._silence_s == 0.0


def test_silence_resets_when_the_state_advances():
    d, robot = _driver(stale_after_s=0.05)
    for _ in range(40):  # 80 ms of reads, the robot advancing every 3rd read: never 50 ms silent
        for _ in range(3):
            d.read_state()
            time.sleep(0.002)
        robot.clock.ms += 1
