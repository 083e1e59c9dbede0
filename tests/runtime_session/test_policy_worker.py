"""The policy worker with a fake camera and a fake client that can be made slow: hold, brake, recover."""

from __future__ import annotations

import threading
import time

import numpy as np

from policy.transport.errors import PolicyTimeout
from runtime.config.schema import Watchdog
from runtime.contracts import ActionChunk, CameraFrame, SafetyAction
from runtime.ensemble import NewestChunkEnsembler
from runtime.policy_worker import PolicyState, PolicyWorker

WD = Watchdog(action_stale_s=0.25, brake_after_s=0.5, camera_stale_s=0.3)


class FakeCamera:
    def __init__(self) -> None:
        self.seq = 0
        self.frozen = False
        self._frame: CameraFrame | None = None

    def latest(self) -> CameraFrame:
        if self._frame is None or not self.frozen:
            self.seq += 1
            self._frame = CameraFrame(image=np.zeros((8, 8, 3), np.uint8), t=time.monotonic(), seq=self.seq)
        return self._frame


class FakeClient:
    def __init__(self) -> None:
        self.slow = threading.Event()
        self.seen_t_obs: list[float] = []

    def infer(self, obs, timeout=None):
        if self.slow.is_set():
            time.sleep(0.1)
            raise PolicyTimeout("no reply within 0.100 s")
        self.seen_t_obs.append(obs.t_obs)
        return ActionChunk(t_obs=obs.t_obs, actions=np.full((16, 7), 0.01), model_id="fake", infer_ms=1.0,
                           t_received=time.monotonic())

    def meta(self):
        return {}

    def close(self):
        pass


def wait_for(worker: PolicyWorker, state: PolicyState, timeout: float = 10.0):
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        s = worker.status()
        if s.state == state:
            return s
        time.sleep(0.01)
    raise AssertionError(f"never reached {state}; last status {worker.status()}")


def test_hold_brake_recover_with_a_slow_client():
    cam, client, ens = FakeCamera(), FakeClient(), NewestChunkEnsembler(0.05)
    worker = PolicyWorker(cam, client, ens, "put the red block on the blue plate", period=0.05, watchdog=WD)
    assert worker.status().state == PolicyState.WAITING
    worker.start()
    try:
        s = wait_for(worker, PolicyState.OK)
        assert s.chunks >= 1 and ens.action_at(time.monotonic()) is not None
        # every chunk carries its frame's time
        assert all(t <= time.monotonic() for t in client.seen_t_obs)
        client.slow.set()
        hold = wait_for(worker, PolicyState.HOLD)
        assert "PolicyTimeout" in hold.reason and hold.failures >= 1
        brake = wait_for(worker, PolicyState.BRAKE)
        assert "brake_after_s" in brake.reason
        client.slow.clear()
        wait_for(worker, PolicyState.OK)
    finally:
        worker.stop()
    kinds = [(e.kind, e.action) for e in worker.safety_log.events]
    assert ("action_stale", SafetyAction.HOLD) in kinds and ("action_timeout", SafetyAction.BRAKE) in kinds
    assert [t.new for t in worker.transitions][-3:] == [PolicyState.HOLD, PolicyState.BRAKE, PolicyState.OK]
    assert "chunks are back" in worker.transitions[-1].reason


def test_frozen_camera_is_detected_and_named():
    cam, client, ens = FakeCamera(), FakeClient(), NewestChunkEnsembler(0.05)
    worker = PolicyWorker(cam, client, ens, "x", period=0.05, watchdog=WD)
    worker.start()
    try:
        wait_for(worker, PolicyState.OK)
        cam.frozen = True
        s = wait_for(worker, PolicyState.HOLD)
        assert "camera" in s.reason
        n = len(client.seen_t_obs)
        s = wait_for(worker, PolicyState.BRAKE)
        assert s.camera_frozen and "camera frozen" in s.reason
        assert len(client.seen_t_obs) <= n + 1  # no requests for the frozen frame
        cam.frozen = False
        s = wait_for(worker, PolicyState.OK)
        assert not s.camera_frozen
    finally:
        worker.stop()
    assert [e.kind for e in worker.safety_log.events].count("camera_stale") == 1


def test_unexpected_client_exception_is_a_named_failure_not_a_dead_thread():
    class Broken(FakeClient):
        def infer(self, obs, timeout=None):
            raise ZeroDivisionError("bug in the client")

    worker = PolicyWorker(FakeCamera(), Broken(), NewestChunkEnsembler(0.2), "x", period=0.2, watchdog=WD)
    assert not worker.step()
    s = worker.status()
    assert s.failures == 1 and "ZeroDivisionError: bug in the client" in s.reason


def test_status_with_an_explicit_clock():
    cam, client, ens = FakeCamera(), FakeClient(), NewestChunkEnsembler(0.2)
    worker = PolicyWorker(cam, client, ens, "x", period=0.2, watchdog=WD)
    assert worker.step()
    t = time.monotonic()
    assert worker.status(t).state == PolicyState.OK
    assert worker.status(t + 0.3).state == PolicyState.HOLD
    assert worker.status(t + 0.6).state == PolicyState.BRAKE
    assert worker.step()  # a new chunk
    assert worker.status().state == PolicyState.OK
    assert worker.status().policy_hz > 0


def test_scripted_policy_through_the_in_process_client_and_the_worker():
    """The scripted source takes the same path as a model: client -> chunk(t_obs) -> ensembler."""
    from sim_mocks.scripted_expert import ScriptedPolicy
    from policy.transport.client import InProcessPolicyClient
    from runtime.ensemble import AdaptiveEnsembler
    from runtime.motion.frames import ActionFrame
    from sim_mocks.sim_state import SimState

    tcp = np.array([[1.0, 0, 0, 0.4], [0, -1.0, 0, 0.0], [0, 0, -1.0, 0.3], [0, 0, 0, 1]])
    block, plate = np.eye(4), np.eye(4)
    block[:3, 3] = [0.5, 0.1, 0.0]
    plate[:3, 3] = [0.4, -0.2, 0.0]
    seen: list[float] = []

    class Source:
        def latest(self):
            return SimState(t=time.monotonic(), objects={"red_block": block, "blue_plate": plate}, tcp=tcp,
                            gripper=1.0, q=np.zeros(7))

        def at(self, t):
            seen.append(t)
            return self.latest()

    client = InProcessPolicyClient(ScriptedPolicy(Source(), ActionFrame("base", "rpy")))
    ens = AdaptiveEnsembler(2, 0.2)
    cam = FakeCamera()
    worker = PolicyWorker(cam, client, ens, "put the red block on the blue plate", period=0.2, watchdog=WD)
    assert worker.step()
    assert seen == [cam._frame.t]  # planned from the observation time
    a = ens.action_at(cam._frame.t)
    assert a is not None and a[6] == 1.0
    direction = block[:2, 3] - tcp[:2, 3]
    assert float(a[:2] @ direction) > 0  # the first step heads for the block
    assert client.meta()["model_id"] == "scripted-sim"
