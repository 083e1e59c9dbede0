"""CAN gripper adapter against the mock PiPER gripper on python-can's virtual bus."""

import itertools
import time

import pytest

from drivers.can_gripper.driver import CanGripper
from runtime.contracts.devices import ConnectionLost
from drivers.can_gripper.piper_protocol import (
    GripperControl,
    GripperFeedback,
    decode_control,
    decode_feedback,
    encode_control,
    encode_feedback,
)
from sim_mocks.can_gripper_mock import MockPiperGripper
from tests.waiting import wait_until

_channels = itertools.count()


def wait_for(predicate, timeout=2.0):
    return wait_until(predicate, timeout, poll_s=0.005)


def test_protocol_units_and_byte_order():
    raw = encode_control(GripperControl(stroke_m=0.05, effort_nm=1.5, enable=True))
    assert raw == bytes([0x00, 0x00, 0xC3, 0x50, 0x05, 0xDC, 0x01, 0x00])  # 50000 um, 1500 mNm, enable
    assert decode_control(raw) == GripperControl(0.05, 1.5, True, False, False)
    fb = GripperFeedback(0.0123, -0.25, frozenset({"enabled", "driver_error"}))
    back = decode_feedback(encode_feedback(fb))
    assert back == fb and back.faults == {"driver_error"}
    with pytest.raises(ValueError, match="effort"):
        encode_control(GripperControl(0.01, 9.0))
    with pytest.raises(ValueError, match="enable flag"):
        decode_control(bytes([0, 0, 0, 0, 0, 0, 0x07, 0]))


@pytest.fixture
def bus_pair():
    channel = f"gripper-test-{next(_channels)}"
    mock = MockPiperGripper(channel).start()
    gripper = CanGripper(interface="virtual", channel=channel, timeout_s=0.1)
    yield mock, gripper
    gripper.close()
    mock.close()


def test_open_close_and_grasp(bus_pair):
    mock, gripper = bus_pair
    gripper.connect()
    assert gripper.state().opening == pytest.approx(1.0, abs=0.02)
    gripper.set_opening(0.2)
    assert wait_for(lambda: abs(gripper.state().opening - 0.2) < 0.03)
    assert not gripper.state().grasped
    gripper.set_opening(1.0)
    assert wait_for(lambda: gripper.state().opening > 0.97)
    mock.object_width_m = 0.04  # a 4 cm block between the fingers
    gripper.set_opening(0.0, force=2.0)
    assert wait_for(lambda: gripper.state().grasped)
    assert gripper.state().opening == pytest.approx(0.04 / 0.07, abs=0.03)


def test_lost_frames_are_recovered_by_resending():
    channel = f"gripper-test-{next(_channels)}"
    mock = MockPiperGripper(channel, drop_rate=0.5, seed=3).start()
    gripper = CanGripper(interface="virtual", channel=channel, timeout_s=0.2)
    try:
        gripper.connect()
        gripper.set_opening(0.3)
        assert wait_for(lambda: abs(mock.stroke_m - 0.3 * 0.07) < 0.002, timeout=3.0)
        assert gripper.frames_sent > 2  # the target was re-sent after drops
    finally:
        gripper.close()
        mock.close()


def test_silent_gripper_raises_connection_lost(bus_pair):
    mock, gripper = bus_pair
    gripper.connect()
    mock.silent = True
    time.sleep(0.25)
    with pytest.raises(ConnectionLost, match="no feedback"):
        gripper.state()


def test_no_gripper_on_bus_fails_connect_clearly():
    gripper = CanGripper(interface="virtual", channel=f"empty-{next(_channels)}", timeout_s=0.05)
    with pytest.raises(ConnectionLost, match="no feedback frame 0x2A8"):
        gripper.connect()
