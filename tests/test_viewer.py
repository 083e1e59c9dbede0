"""cogact-run --view / --view-save (runtime/viewer): the chunk-to-path math against the runtime's own frame
conversions, the producer side never blocking (a full queue drops and counts), the rerun entities read back from
an .rrd with rerun's own reader, and one real realman_sim session with --record and --view-save side by side.

No test spawns a viewer: everything goes to .rrd files."""

from __future__ import annotations

import collections
import re
import threading
import time
from pathlib import Path

import numpy as np
import pytest

from runtime.contracts import ActionChunk, JointCommand, JointState, SafetyAction, SafetyEvent, SafetyLog
from runtime.motion.frames import ActionFrame, rotvec_to_matrix, rpy_to_matrix
from runtime.viewer.chunk_path import StateHistory, chunk_path
from runtime.viewer.queue import ViewerTap
from runtime.viewer.tap import SessionTap, SessionTee, combine_taps

rr = pytest.importorskip("rerun")
from rerun.chunk import RrdReader  # noqa: E402

T_BASE_CAM = np.eye(4)
T_BASE_CAM[:3, :3] = rpy_to_matrix(-2.2, 0.1, 1.4)
T_BASE_CAM[:3, 3] = [1.0, 0.2, 0.8]


# ------------------------------------------------------------------------------------------------------ reading an .rrd
def read_rrd(path: Path) -> dict[str, dict[str, list]]:
    """Entity path -> {"t": session_time in s per row, component name -> values per row}, temporal rows only,
    sorted by session_time."""
    import pyarrow as pa

    out: dict[str, dict[str, list]] = collections.defaultdict(lambda: collections.defaultdict(list))
    for chunk in RrdReader(path).stream():
        if chunk.is_static:
            continue
        rb = chunk.to_record_batch()
        entity = out[chunk.entity_path.lstrip("/")]
        if "session_time" not in rb.schema.names:
            continue
        entity["t"] += [v * 1e-9 for v in rb.column("session_time").cast(pa.int64()).to_pylist()]
        for name in rb.schema.names:
            if ":" in name:
                entity[name] += rb.column(name).to_pylist()
    for entity in out.values():  # one entity's rows may come in several chunks
        order = np.argsort(entity["t"], kind="stable")
        for k in list(entity):
            entity[k] = [entity[k][i] for i in order]
    return {k: dict(v) for k, v in out.items()}


# ------------------------------------------------------------------------------------------------------ chunk -> path
def random_chunk(rng: np.random.Generator, k: int = 16) -> np.ndarray:
    a = np.zeros((k, 7))
    a[:, :3] = rng.normal(0, 0.01, (k, 3))
    a[:, 3:6] = rng.normal(0, 0.05, (k, 3))
    a[:, 6] = rng.uniform(0, 1, k)
    return a


def test_a_base_frame_chunk_without_rotation_is_the_running_sum_of_its_translations():
    rng = np.random.default_rng(0)
    a = random_chunk(rng)
    a[:, 3:6] = 0.0
    p0 = np.array([0.4, -0.1, 0.3])
    path = chunk_path(a, p0, rpy_to_matrix(0.3, -0.2, 1.0), ActionFrame("base", "rpy"))
    assert path.shape == (16, 3)
    np.testing.assert_allclose(path, p0 + np.cumsum(a[:, :3], axis=0), atol=1e-12)


@pytest.mark.parametrize("rotation", ["rpy", "axis_angle"])
@pytest.mark.parametrize("frame_name", ["base", "camera", "ee"])
def test_chunk_path_retraces_a_base_frame_path_written_in_the_policy_frame(frame_name, rotation):
    """Write a known base-frame pose sequence as deltas in the policy's frame with ActionFrame.from_base (the
    runtime's inverse), and chunk_path must give its positions back."""
    rng = np.random.default_rng(1)
    frame = ActionFrame(frame_name, rotation, T_BASE_CAM if frame_name == "camera" else None)
    p, R = np.array([0.5, 0.0, 0.4]), rpy_to_matrix(3.0, 0.1, -0.4)
    p0, R0 = p.copy(), R.copy()
    rows, want = [], []
    for _ in range(16):
        dp, dR = rng.normal(0, 0.01, 3), rotvec_to_matrix(rng.normal(0, 0.08, 3))
        rows.append(np.concatenate([frame.from_base(dp, dR, R), [1.0]]))
        p, R = p + dp, dR @ R
        want.append(p.copy())
    path = chunk_path(np.array(rows), p0, R0, frame)
    np.testing.assert_allclose(path, np.array(want), atol=1e-9)


def test_a_camera_frame_translation_goes_through_the_hand_eye_rotation():
    a = np.zeros((16, 7))
    a[:, 2] = 0.01  # 1 cm along the camera's z (its optical axis) per step
    path = chunk_path(a, np.zeros(3), np.eye(3), ActionFrame("camera", "rpy", T_BASE_CAM))
    np.testing.assert_allclose(path[-1], 0.16 * T_BASE_CAM[:3, 2], atol=1e-12)
    np.testing.assert_allclose(np.linalg.norm(np.diff(path, axis=0), axis=1), 0.01, atol=1e-12)


def test_an_ee_frame_chunk_turns_with_the_orientation_it_reaches():
    """ee frame: a forward step after a quarter turn about z goes along the turned x axis."""
    a = np.zeros((2, 7))
    a[0, 5] = np.pi / 2  # yaw +90 deg in the tool frame
    a[1, 0] = 0.1  # then 10 cm along the tool's x
    path = chunk_path(a, np.zeros(3), np.eye(3), ActionFrame("ee", "rpy"))
    np.testing.assert_allclose(path[1], [0.0, 0.1, 0.0], atol=1e-12)


@pytest.mark.parametrize("bad", [np.zeros((16, 5)), np.zeros(7), np.zeros((0, 7)), np.full((16, 7), np.nan)])
def test_a_malformed_chunk_is_refused(bad):
    with pytest.raises(ValueError):
        chunk_path(bad, np.zeros(3), np.eye(3), ActionFrame())


def test_state_history_gives_the_newest_state_at_or_before_a_time():
    h = StateHistory(maxlen=4)
    assert h.at(1.0) is None
    for i in range(6):
        h.add(float(i), np.full(7, float(i)))
    assert len(h) == 4  # 2, 3, 4, 5
    assert h.at(3.5)[0] == 3.0 and h.at(3.0)[0] == 3.0 and h.at(99.0)[0] == 5.0
    assert h.at(0.5)[0] == 2.0  # older than the history: the oldest kept
    h.add(1.0, np.zeros(7))  # out of order: ignored
    assert len(h) == 4 and h.at(99.0)[0] == 5.0


# ------------------------------------------------------------------------------------------------------ the tap
class ListSink:
    """A ViewerSink that keeps what it gets; `gate` (when set) blocks every call until it is opened."""

    def __init__(self, gate: threading.Event | None = None) -> None:
        self.calls: list[tuple] = []
        self.gate = gate
        self.entered = threading.Event()
        self.closed = False

    def _got(self, *row) -> None:
        self.entered.set()
        if self.gate is not None:
            self.gate.wait(30)
        self.calls.append(row)

    def state(self, t, q):
        self._got("state", t)

    def command(self, t, q):
        self._got("command", t)

    def target(self, t, pose):
        self._got("target", t)

    def action(self, t, action, t_obs):
        self._got("action", t)

    def chunk(self, chunk):
        self._got("chunk", chunk.t_obs)

    def frame(self, t, seq, image):
        self._got("frame", t)

    def event(self, event):
        self._got("event", event.kind)

    def close(self):
        self.closed = True


def js(t: float) -> JointState:
    return JointState(np.zeros(7), np.zeros(7), t)


def test_a_full_queue_drops_and_counts_and_never_blocks_the_caller():
    gate = threading.Event()
    sink = ListSink(gate)
    tap = ViewerTap(sink, queue_items=100, scalar_hz=1e9)
    try:
        tap.target(0.0, np.eye(4))
        assert sink.entered.wait(5), "the viewer thread did not take the first sample"
        worst = 0.0
        for i in range(1000):  # the sink is stuck: the first 100 are queued, the rest dropped
            t0 = time.perf_counter()
            tap.state(js(1.0 + i))
            worst = max(worst, time.perf_counter() - t0)
        # a blocking call would wait for the gate, which stays shut: any bound far below forever shows it did not
        # (a tight one only measures how busy the machine is)
        assert worst < 1.0, f"a producer call took {worst * 1e3:.1f} ms with the sink stuck"
        assert tap.dropped["state"] == 900
    finally:
        gate.set()
    result = tap.close()
    assert result.logged["target"] == 1 and result.logged["state"] == 100 and result.dropped["state"] == 900
    assert "dropped (queue full) 900 state" in result.describe()
    assert sink.closed and result.error is None
    tap.state(js(5000.0))  # after close: dropped, counted, no error
    assert tap.dropped["state"] == 901


def test_rate_limits_keep_joints_at_50_hz_and_frames_at_most_once_per_period():
    now = [0.0]
    sink = ListSink()
    tap = ViewerTap(sink, frame_period_s=0.2, scalar_hz=50.0, queue_frames=32, clock=lambda: now[0])
    for k in range(1000):  # 1 s of a 1 kHz loop
        tap.state(js(k * 1e-3))
        tap.command(JointCommand(np.zeros(7), np.zeros(7), np.zeros(7), k * 1e-3))
    image = np.zeros((4, 4, 3), np.uint8)
    for k in range(20):  # frames handed over every 50 ms for 1 s: at most one per 0.2 s
        now[0] = k * 0.05
        tap.frame(k * 0.05, k, image)
    result = tap.close()
    # due every 20 ms with 4 ms slack: kept at 0, 16, 36, ..., 996 ms
    assert result.logged["state"] == result.logged["command"] == 51
    assert result.decimated["state"] == 1000 - 51
    assert result.logged["frame"] == 5 and result.decimated["frame"] == 15


def test_a_failing_sink_stops_the_viewer_not_the_caller():
    class Broken(ListSink):
        def target(self, t, pose):
            raise OSError("viewer gone")

    log = SafetyLog()
    tap = ViewerTap(Broken(), safety_log=log)
    tap.target(0.0, np.eye(4))
    deadline = time.monotonic() + 5
    while tap.error is None and time.monotonic() < deadline:
        time.sleep(0.01)
    tap.state(js(1.0))  # the session goes on: the call returns, the sample is counted as dropped
    result = tap.close()
    assert result.error == "OSError: viewer gone" and result.dropped["state"] == 1


def test_the_tee_hands_every_call_to_each_tap_in_order():
    seen: list[str] = []

    class Tap:
        def __init__(self, name):
            self.name = name

        def __getattr__(self, method):
            return lambda *a: seen.append(f"{self.name}.{method}")

    a, b = Tap("rec"), Tap("view")
    assert combine_taps(None, None) is None and combine_taps(a, None) is a
    tee = combine_taps(a, b)
    assert isinstance(tee, SessionTee) and isinstance(tee, SessionTap)
    tee.state(js(0.0))
    tee.command(None)
    tee.target(0.0, np.eye(4))
    tee.action(0.0, np.zeros(7), 0.0)
    tee.chunk(None)
    tee.frame(0.0, 0, None)
    assert seen == [f"{n}.{m}" for m in ("state", "command", "target", "action", "chunk", "frame") for n in ("rec", "view")]


# ------------------------------------------------------------------------------------------------------ rerun entities
def test_the_rerun_sink_writes_every_entity_to_an_rrd(tmp_path):
    from runtime.kinematics import ArmKinematics
    from runtime.viewer.rerun_log import RerunSink, open_recording

    kin = ArmKinematics.from_model("rm75b")
    q = (kin.q_min + kin.q_max) / 2
    frame = ActionFrame("camera", "rpy", T_BASE_CAM)
    rec, where = open_recording(None, str(tmp_path / "x.rrd"), "test")
    assert where == f"file {tmp_path / 'x.rrd'}"
    log = SafetyLog()
    tap = ViewerTap(RerunSink(rec, kin, frame, kin.q_min, kin.q_max, t0=100.0), safety_log=log, frame_period_s=0.0,
                    scalar_hz=1e6)
    rng = np.random.default_rng(2)
    actions = random_chunk(rng)
    tap.chunk(ActionChunk(100.05, actions, t_received=100.1, infer_ms=3.0))  # before any state: waits for one
    for k in range(10):
        tap.state(JointState(q + 0.01 * k, np.zeros(7), 100.0 + 0.02 * k))
        tap.command(JointCommand(q + 0.01 * k, np.zeros(7), np.zeros(7), 100.0 + 0.02 * k))
    pose = kin.fk(q)
    tap.target(100.2, pose)
    tap.action(100.2, np.r_[np.zeros(6), 0.7], 100.05)
    tap.frame(100.15, 3, rng.integers(0, 255, (48, 64, 3), dtype=np.uint8))
    log.add(SafetyEvent("target_lead", "target 0.1 m from the TCP", 100.3, SafetyAction.CLAMP, "target"))
    log.add(SafetyEvent("brake", "session ending", 100.4, SafetyAction.BRAKE, "controller"))
    result = tap.close()
    assert result.error is None and not sum(result.skipped.values()), result.describe()

    got = read_rrd(tmp_path / "x.rrd")
    assert len(got["camera/image"]["EncodedImage:blob"]) == 1
    (strips,) = got["world/chunks"]["LineStrips3D:strips"]
    (path,) = strips
    T0 = kin.fk(q + 0.02)  # the chunk's t_obs 100.05 lies between the states at 100.04 (k = 2) and 100.06
    np.testing.assert_allclose(np.array(path), chunk_path(actions, T0[:3, 3], T0[:3, :3], frame), atol=1e-5)
    assert got["world/chunks"]["t"] == [pytest.approx(0.1)]
    np.testing.assert_allclose(got["world/target"]["Points3D:positions"][0][0], pose[:3, 3], atol=1e-6)
    measured = np.array([p[0] for p in got["world/tcp/measured"]["Points3D:positions"]])
    np.testing.assert_allclose(measured, kin.tcp_positions(np.array([q + 0.01 * k for k in range(10)])), atol=1e-5)
    assert len(got["world/tcp/commanded"]["t"]) == 10
    for i in range(7):
        assert len(got[f"joints/q{i}/measured"]["t"]) == len(got[f"joints/q{i}/commanded"]["t"]) == 10
        assert got[f"joints/q{i}/lower"]["Scalars:scalars"] == [[pytest.approx(kin.q_min[i])]] * 2
        assert got[f"joints/q{i}/upper"]["Scalars:scalars"] == [[pytest.approx(kin.q_max[i])]] * 2
    assert got["events"]["TextLog:level"] == [["INFO"], ["ERROR"]] and "target_lead" in got["events"]["TextLog:text"][0][0]
    assert got["policy/gripper"]["Scalars:scalars"] == [[pytest.approx(0.7)]]


def test_view_options_that_cannot_work_are_refused_with_a_reason(tmp_path, monkeypatch):
    from runtime.viewer.rerun_log import SPAWN, ViewerError, check_view_options

    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    with pytest.raises(ViewerError, match="no display.*--view-save"):
        check_view_options(SPAWN, None)
    with pytest.raises(ViewerError, match="is a folder"):
        check_view_options(None, str(tmp_path))
    with pytest.raises(ViewerError, match="does not exist"):
        check_view_options(None, str(tmp_path / "no" / "x.rrd"))
    with pytest.raises(ViewerError, match="rerun viewer URL"):
        check_view_options("http://localhost:9876", None)
    with pytest.raises(ViewerError, match="--sim-time"):
        check_view_options(None, str(tmp_path / "x.rrd"), sim_time=True)
    check_view_options(None, str(tmp_path / "x.rrd"))
    check_view_options("rerun+http://127.0.0.1:9876/proxy", None)


def test_a_viewer_url_nobody_answers_is_refused_with_a_reason():
    import socket

    from runtime.viewer.rerun_log import ViewerError, open_recording

    with socket.socket() as s:  # a port that was free a moment ago
        s.bind(("127.0.0.1", 0))
        port = s.getsockname()[1]
    with pytest.raises(ViewerError, match=f"no rerun viewer answers at 127.0.0.1:{port}.*--view-save"):
        open_recording(f"rerun+http://127.0.0.1:{port}/proxy", None, "test")


def test_cogact_run_refuses_view_without_a_display_before_anything_starts():
    import os

    from runtime import child_process
    from tests.test_record_cli import RUN, ROOT

    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY")}
    done = child_process.run(RUN + ["--view", "--duration", "5"], capture_output=True, text=True, timeout=60,
                             env=dict(env, PYTHONPATH=str(ROOT)))
    assert done.returncode == 2, done.stderr
    assert "--view: no display" in done.stderr and "--view-save" in done.stderr
    assert "starting simulator" not in done.stderr


# ------------------------------------------------------------------------------------------------------ a real run
@pytest.mark.slow
def test_a_real_session_streams_what_the_recorder_records(tmp_path):
    """realman_sim, scripted policy, --record and --view-save together (the tee): the .rrd holds every chunk as a
    16-point path from the measured TCP, the frames, the targets, the joints at 50 Hz and the safety events."""
    from runtime.config import load_robot_config
    from runtime.kinematics import ArmKinematics
    from runtime.recorder import load_recording
    from tests.test_record_cli import cogact_run, safety_counts

    rec_dir, rrd = tmp_path / "rec", tmp_path / "run.rrd"
    with cogact_run(["--duration", "6", "--record", str(rec_dir), "--view-save", str(rrd)]) as proc:
        out, _ = proc.communicate(timeout=180)
    assert proc.returncode in (0, 1, 3, 4) and re.search(r"^ended: ", out, re.M), out[-3000:]
    assert re.search(r"^cogact-run: viewer: file \S+run\.rrd: \d+ state", out, re.M) and "error:" not in out, out[-3000:]
    rec = load_recording(rec_dir)
    got = read_rrd(rrd)

    chunks = int(re.search(r"policy: (\d+) chunks", out).group(1))
    assert chunks >= 10 and len(rec["chunk_t_obs"]) == chunks
    strips = got["world/chunks"]["LineStrips3D:strips"]
    assert len(strips) == chunks and all(len(s) == 1 and len(s[0]) == 16 for s in strips)
    # each path starts from the measured TCP at its observation time: recomputed from the recorder's own log
    # (100 Hz states; the viewer keeps 50 Hz, so its start pose may be one tick older)
    cfg = load_robot_config("realman_sim").config
    kin = ArmKinematics.from_model(rec.meta["model"], cfg.robot.tcp_frame)
    frame = ActionFrame(rec.meta["action_frame"], rec.meta["rotation"], np.array(rec.meta["T_base_cam"]))
    st, sq = rec["state_t"], rec["state_q"]
    for (path,), t_obs, actions in zip(strips, rec["chunk_t_obs"], rec["chunk_actions"]):
        i = max(int(np.searchsorted(st, t_obs, side="right")) - 1, 0)
        T0 = kin.fk(sq[i])
        np.testing.assert_allclose(np.array(path), chunk_path(actions, T0[:3, 3], T0[:3, :3], frame), atol=0.005)

    frames = len(got["camera/image"]["EncodedImage:blob"])
    assert 0.8 * len(rec["frame_t"]) <= frames <= len(rec["frame_t"])
    assert len(got["world/target"]["t"]) == len(rec["target_t"]) > 0
    np.testing.assert_allclose(np.array([p[0] for p in got["world/target"]["Points3D:positions"]]),
                               rec["target_pose"][:, :3, 3], atol=1e-6)
    n_meas, n_cmd = len(got["world/tcp/measured"]["t"]), len(got["world/tcp/commanded"]["t"])
    control_hz = rec.meta["control_hz"]  # 100 Hz: the viewer keeps 50 Hz
    assert 0.35 * len(rec["state_t"]) <= n_meas <= 0.55 * len(rec["state_t"]) + 2
    assert 0.35 * len(rec["command_t"]) <= n_cmd <= 0.55 * len(rec["command_t"]) + 2 and control_hz == 100
    lo, hi = cfg.joint_limits()
    for i in range(7):
        assert len(got[f"joints/q{i}/measured"]["t"]) == n_meas and len(got[f"joints/q{i}/commanded"]["t"]) == n_cmd
        assert got[f"joints/q{i}/lower"]["Scalars:scalars"] == [[pytest.approx(lo[i])]] * 2
        assert got[f"joints/q{i}/upper"]["Scalars:scalars"] == [[pytest.approx(hi[i])]] * 2
    events = safety_counts(out)
    if events:
        kinds = collections.Counter(text.split(" ", 1)[0] for (text,) in got["events"]["TextLog:text"])
        assert dict(kinds) == events
    else:
        assert "events" not in got
