"""`cogact-report RECORDING` (runtime/report/, runtime/cli/report.py): every picture of a recording is written as a
PNG and report.md's figures are the values computed directly from the recording; the adaptive ensemble's weights
replayed from the recorded chunks reproduce the recorded actions; an incomplete (crashed) log is reported with the
warning; a path that is not a recording is refused with exit 2 naming it.

The recordings are built in-process with runtime/recorder.py's writer (a synthetic session whose actions come from
the project's AdaptiveEnsembler); one slow test reports a real `cogact-run --record` session on realman_sim."""

from __future__ import annotations

import json
import os
import re
import struct
from pathlib import Path

import numpy as np
import pytest

from runtime import record_format as fmt
from runtime.cli.report import main
from runtime.contracts import ActionChunk, JointCommand, JointState, SafetyAction, SafetyEvent, SafetyLog
from runtime.ensemble.adaptive import AdaptiveEnsembler
from runtime.kinematics import ArmKinematics
from runtime.recorder import EpisodeRecorder, load_recording
from runtime.report.builder import figures_from_markdown

PICTURES = ["tracking_error.png", "joint_positions.png", "joint_speeds.png", "policy_timing.png",
            "ensemble_weights.png", "safety_events.png"]
T0 = 5000.0
HZ, PERIOD = 100.0, 0.2
LATENCY = (0.05, 0.06, 0.07, 0.09, 0.12)  # s, chunk j observed LATENCY[j % 5] before it arrives
OVER_SPEED = (150, 151, 152)  # states whose joint 2 speed exceeds realman_sim's 72 deg/s


def synthetic_session(folder: Path, robot: str = "realman_sim", seconds: float = 3.0,
                      handed_over_late: tuple[int, ...] = ()) -> Path:
    """A recorded session: a 7-joint sine trajectory commanded at 100 Hz and measured 30 ms late; a chunk every
    0.2 s (observed 50 to 120 ms before it arrives), the executed action the AdaptiveEnsembler(K=2, alpha=0.1) output;
    three safety events. The chunks of the policy steps in `handed_over_late` are stamped as arrived before their
    step but reach the ensembler only after it (the worker's thread was between the two). Returns the log folder."""
    rng = np.random.default_rng(3)
    log = SafetyLog()
    meta = {"robot": robot, "model": "rm75b", "action_frame": "camera", "rotation": "rpy",
            "policy_period_s": PERIOD, "control_hz": HZ, "T_base_cam": None}
    rec = EpisodeRecorder(folder, "put the red block on the blue plate", meta, safety_log=log)
    q0 = np.array([0.0, 0.6, 0.0, 1.2, 0.0, 1.0, 0.0])
    amp, w = np.array([0.3, 0.2, 0.25, 0.2, 0.3, 0.2, 0.4]), 2 * np.pi * 0.4
    ens = AdaptiveEnsembler(2, PERIOD, 0.1)
    base_action = rng.normal(0, 0.01, 7)
    for k in range(int(seconds * HZ)):
        t = T0 + k / HZ
        q_cmd = q0 + amp * np.sin(w * t)
        q_meas = q0 + amp * np.sin(w * (t - 0.03))
        dq_meas = amp * w * np.cos(w * (t - 0.03))
        if k in OVER_SPEED:
            dq_meas = dq_meas.copy()
            dq_meas[1] = 1.5  # rad/s, above 180 deg/s * 0.4
        rec.state(JointState(q=q_meas, dq=dq_meas, t=t))
        rec.command(JointCommand(q=q_cmd, dq=amp * w * np.cos(w * t), ddq=np.zeros(7), t=t))
        if k % 20 == 0:  # a policy step every 0.2 s: the chunk observed LATENCY ago has just arrived
            t_obs = t - LATENCY[(k // 20) % len(LATENCY)]
            actions = base_action + rng.normal(0, 0.005, (16, 7))
            actions[:, 6] = 1.0
            chunk = ActionChunk(t_obs=t_obs, actions=actions.astype(np.float32), request_id=k, infer_ms=20.0 + k / 50,
                                t_received=t)
            rec.frame(t_obs, k, rng.integers(0, 256, (8, 8, 3), dtype=np.uint8))
            late = k // 20 in handed_over_late
            if not late:
                rec.chunk(chunk)
                ens.add(chunk)
            action = ens.action_at(t)
            if action is not None:  # the session records the newest chunk the action combined
                rec.action(t, action, ens.last_rows[-1].chunk.t_obs)
                pose = np.eye(4)
                pose[:3, 3] = [0.4, 0.0, 0.3]
                rec.target(t, pose)
            if late:
                rec.chunk(chunk)
                ens.add(chunk)
    for dt, kind, action in ((0.5, "ik_unreachable", SafetyAction.CLAMP), (1.2, "ik_unreachable", SafetyAction.CLAMP),
                             (2.9, "brake", SafetyAction.BRAKE)):
        log.add(SafetyEvent(kind, "test", T0 + dt, action, "ik" if kind != "brake" else "controller"))
    result = rec.close()
    assert result.complete, result.describe()
    return result.log


def png_size(path: Path) -> tuple[int, int]:
    data = path.read_bytes()
    assert data[:8] == b"\x89PNG\r\n\x1a\n", f"{path} is not a PNG"
    return struct.unpack(">II", data[16:24])


def assert_pictures(out: Path, names: list[str]) -> None:
    for name in names:
        path = out / name
        assert path.is_file(), f"{name} not written"
        w, h = png_size(path)
        assert 600 <= w <= 3000 and 300 <= h <= 3000 and path.stat().st_size > 10_000, (name, w, h, path.stat().st_size)


def report(capsys, *args: str) -> tuple[int, str, str]:
    rc = main([str(a) for a in args])
    cap = capsys.readouterr()
    return rc, cap.out, cap.err


def close(a: float, b: float, rel: float = 1e-4, abs_: float = 1e-9) -> bool:
    return abs(a - b) <= max(rel * abs(b), abs_)


def direct_tracking(rec) -> tuple[np.ndarray, np.ndarray]:
    """(worst-joint error in deg, TCP error in mm) at every state inside the command span, computed here."""
    st, ct = rec["state_t"], rec["command_t"]
    inside = (st >= ct.min()) & (st <= ct.max())
    q_meas = rec["state_q"][inside]
    q_cmd = np.stack([np.interp(st[inside], ct, rec["command_q"][:, j]) for j in range(7)], axis=1)
    kin = ArmKinematics.from_model("rm75b")
    tcp = np.array([np.linalg.norm(kin.fk(a)[:3, 3] - kin.fk(b)[:3, 3]) for a, b in zip(q_cmd, q_meas)]) * 1000
    return np.degrees(np.abs(q_cmd - q_meas).max(axis=1)), tcp


def test_the_report_draws_every_picture_and_its_figures_are_the_recordings(tmp_path, capsys):
    log = synthetic_session(tmp_path / "rec")
    rc, out, err = report(capsys, tmp_path / "rec")  # the --record folder: its newest log
    assert rc == 0, err
    folder = log / "report"
    assert_pictures(folder, PICTURES)
    md = (folder / "report.md").read_text()
    figs = figures_from_markdown(md)
    for name in PICTURES:
        assert f"]({name})" in md
    assert "closed cleanly: yes" in md and "Warnings" not in md and "warning" not in err

    rec = load_recording(log)
    joint_deg, tcp_mm = direct_tracking(rec)
    assert close(figs["joint tracking error (worst joint), max"], joint_deg.max())
    assert close(figs["joint tracking error (worst joint), median"], np.median(joint_deg))
    assert close(figs["joint tracking error (worst joint), p99"], np.percentile(joint_deg, 99))
    assert close(figs["TCP position tracking error, max"], tcp_mm.max())
    assert close(figs["TCP position tracking error, p99"], np.percentile(tcp_mm, 99))
    assert 1.0 < joint_deg.max() < 10.0 and tcp_mm.max() > 1.0  # a 30 ms lag on these sines: a visible error

    latency = (rec["chunk_t_received"] - rec["chunk_t_obs"]) * 1000
    assert close(figs["policy latency t_received - t_obs, median"], np.median(latency))
    assert close(figs["policy latency t_received - t_obs, p99"], np.percentile(latency, 99))
    assert close(figs["policy latency t_received - t_obs, max"], max(LATENCY) * 1000)
    assert close(figs["server inference time infer_ms, p99"], np.percentile(rec["chunk_infer_ms"], 99))
    age = (rec["action_t"] - rec["action_t_obs"]) * 1000
    assert close(figs["chunk age at use, max"], age.max()) and figs["policy steps executed"] == len(age) == 15
    assert close(figs["policy step interval, median"], PERIOD * 1000)

    # limits from realman_sim.yaml (meta.json records none): 180 deg/s * 0.4 on joint 2, joint range less 0.05 rad
    assert figs["states with a joint over its speed limit"] == len(OVER_SPEED)
    assert figs["states with a joint outside its limits"] == 0
    assert "realman_sim.yaml" in md and "meta.json records no limits" in md
    from runtime.config.load import load_robot_config

    lo, hi = load_robot_config("realman_sim").config.joint_limits()
    margin = np.minimum(rec["state_q"] - lo, hi - rec["state_q"]).min()
    assert close(next(v for k, v in figs.items() if k.startswith("closest approach")), np.degrees(margin))

    # the ensemble replayed from the recorded chunks gives the recorded actions (K = 2, alpha 0.1 from the YAML)
    assert figs["ensemble horizon K"] == 2 and figs["ensemble alpha"] == 0.1
    assert figs["replayed ensemble vs recorded action, max abs difference"] < 1e-6
    assert figs["steps with a single contributing chunk"] == 1 and figs["chunks contributing per step, median"] == 2

    counts = {e["kind"]: 0 for e in rec.events}
    for e in rec.events:
        counts[e["kind"]] += 1
    assert figs["safety events"] == 3 and figs["safety events: ik_unreachable"] == counts["ik_unreachable"] == 2
    assert figs["safety events: brake"] == 1
    assert figs["states recorded"] == len(rec["state_t"]) == 300

    # the summary printed is report.md's
    assert f"wrote {folder / 'report.md'}" in out
    assert re.search(r"joint tracking error \(worst joint\), max\s+" + re.escape(f"{joint_deg.max():.5g}") + " deg", out)


def test_the_replay_holds_a_chunk_from_its_first_use_not_from_its_arrival_stamp(tmp_path, capsys):
    log = synthetic_session(tmp_path / "rec", handed_over_late=(3, 7, 8))
    rec = load_recording(log)
    late = rec["chunk_t_received"][[3, 7, 8]]
    assert np.isin(late, rec["action_t"]).all()  # stamped at their step's time, and yet not held at it
    assert (rec["action_t_obs"][[3, 7, 8]] < rec["chunk_t_obs"][[3, 7, 8]]).all()  # those steps used older ones
    rc, out, err = report(capsys, log, "--out", tmp_path / "out")
    assert rc == 0, err
    figs = figures_from_markdown((tmp_path / "out" / "report.md").read_text())
    assert figs["policy steps executed"] == 15
    assert figs["replayed ensemble vs recorded action, max abs difference"] < 1e-6


def test_without_the_robot_yaml_the_vendor_limits_are_used_and_k_is_found_from_the_recording(tmp_path, capsys):
    log = synthetic_session(tmp_path / "rec", robot="a_robot_nobody_shipped", seconds=1.5)
    rc, out, err = report(capsys, log, "--out", tmp_path / "out")
    assert rc == 0, err
    assert_pictures(tmp_path / "out", PICTURES)
    md = (tmp_path / "out" / "report.md").read_text()
    figs = figures_from_markdown(md)
    assert "vendor ceilings of rm75b" in md and "a_robot_nobody_shipped" in err
    assert figs["ensemble horizon K"] == 2 and "K = 2 inferred" in md
    assert figs["replayed ensemble vs recorded action, max abs difference"] < 1e-6
    assert figs["states with a joint over its speed limit"] == 0  # 1.5 rad/s is under the vendor's 180 deg/s


def test_an_incomplete_log_is_reported_as_far_as_it_reached_the_disk_with_the_warning(tmp_path, capsys):
    log = synthetic_session(tmp_path / "rec")
    meta = json.loads((log / fmt.META).read_text())
    for k in ("rows", "dropped", "closed_unix"):
        meta.pop(k)
    meta["complete"] = False  # as a killed session leaves it
    (log / fmt.META).write_text(json.dumps(meta))
    state = log / "state.bin"
    record = fmt.dtype_of(meta["streams"]["state"]["fields"]).itemsize
    os.truncate(state, 120 * record + record // 3)  # 120 states and a torn one
    (log / "episode_0000.npz").unlink(missing_ok=True)

    rc, out, err = report(capsys, log, "--out", tmp_path / "out")
    assert rc == 0, err
    assert "was not closed cleanly" in err and f"{record // 3} bytes of a partly written record" in err
    assert_pictures(tmp_path / "out", PICTURES)
    md = (tmp_path / "out" / "report.md").read_text()
    assert "INCOMPLETE LOG" in md and "was not closed cleanly" in md
    figs = figures_from_markdown(md)
    assert figs["states recorded"] == 120
    rec = load_recording(log)
    joint_deg, _ = direct_tracking(rec)
    assert close(figs["joint tracking error (worst joint), max"], joint_deg.max())

    # killed before its first flush: only meta.json; the report says what is missing
    for p in log.iterdir():
        if p.is_file() and p.name != fmt.META:
            p.unlink()
    rc, out, err = report(capsys, log, "--out", tmp_path / "out2")
    assert rc == 0, err
    md = (tmp_path / "out2" / "report.md").read_text()
    assert "was not closed cleanly" in err and "## Not drawn" in md
    for name in ("tracking_error.png", "joint_positions.png", "policy_timing.png", "ensemble_weights.png"):
        assert f"- {name}: " in md and not (tmp_path / "out2" / name).exists()
    assert_pictures(tmp_path / "out2", ["safety_events.png"])
    assert figures_from_markdown(md)["safety events"] == 0


def test_a_path_that_is_not_a_recording_is_refused_with_exit_2_naming_it(tmp_path, capsys):
    (tmp_path / "empty").mkdir()
    (tmp_path / "notes.txt").write_text("hello")
    (tmp_path / "other").mkdir()
    (tmp_path / "other" / "meta.json").write_text(json.dumps({"format": "something-else"}))
    for path, why in ((tmp_path / "missing", "no such file or folder"), (tmp_path / "empty", "not a recording"),
                      (tmp_path / "notes.txt", "not a recording"), (tmp_path / "other", "not a cogact-log")):
        rc, out, err = report(capsys, path)
        assert rc == 2 and str(path) in err and why in err, (path, err)
        assert out == ""
    assert not (tmp_path / "empty" / "report").exists() and not (tmp_path / "other" / "report").exists()


@pytest.mark.slow
def test_the_report_of_a_real_cogact_run_recording(tmp_path, capsys):
    from tests.test_record_cli import cogact_run

    rec_dir = tmp_path / "rec"
    with cogact_run(["--duration", "6", "--record", str(rec_dir)]) as proc:
        run_out, _ = proc.communicate(timeout=180)
    assert re.search(r"^ended: ", run_out, re.M), run_out[-3000:]
    rc, out, err = report(capsys, rec_dir)
    assert rc == 0, err
    rec = load_recording(rec_dir)
    assert rec.complete
    assert_pictures(rec.path / "report", PICTURES)
    figs = figures_from_markdown((rec.path / "report" / "report.md").read_text())
    joint_deg, tcp_mm = direct_tracking(rec)
    assert close(figs["joint tracking error (worst joint), max"], joint_deg.max())
    assert close(figs["TCP position tracking error, max"], tcp_mm.max())
    assert figs["chunks received"] == len(rec["chunk_t_obs"]) > 5
    assert figs["replayed ensemble vs recorded action, max abs difference"] < 1e-5  # the session's own ensemble
    assert figs["safety events"] == len(rec.events)
    # the session recorded what it enforced and ensembled with, and the report took them from there
    from runtime.app import session_limits
    from runtime.config import load_robot_config

    assert rec.meta["limits"] == session_limits(load_robot_config(rec.meta["robot"]).config)
    assert rec.meta["ensemble"]["kind"] == "adaptive" and rec.meta["ensemble"]["horizon_k"] >= 1
    text = (rec.path / "report" / "report.md").read_text()
    assert "meta.json (the limits the session ran with)" in text and "meta.json (the session's ensemble)" in text
