"""LeRobot datasets both ways (policy/lerobot_format): what `--record --record-format lerobot` and
`cogact-demos --format lerobot` write is read back by the real lerobot, with its frames, actions, tasks and stats;
a dataset lerobot's own writer made, with other column names, is trained on by `cogact-train --dataset` through a
declared action map, and a map that does not fit fails naming the column; the map's parsing and checks; a crash
mid-episode leaves the finished episodes readable.

The real lerobot lives in .venv-lerobot (scripts/setup.sh: lerobot 0.4.4 wants an older torch than the project's),
driven as a script (tests/lerobot_side/check.py) that prints JSON. Without it those tests skip, saying so; under
CI (CI=true) they fail instead.
"""

from __future__ import annotations

import json
import os
import signal
import sys
import textwrap
from pathlib import Path

import numpy as np
import pytest

from policy.episodes import load_episodes
from policy.lerobot_format.action_map import ActionMap, ActionMapError, default_map
from policy.lerobot_format.reader import LeRobotReader
from policy.lerobot_format.schema import ACTION_NAMES, CAMERA_KEY, INFO, LeRobotFormatError
from policy.lerobot_format.writer import PARTIAL_DIR, DatasetWriter
from runtime import child_process
from runtime.contracts import JointState
from runtime.recorder import EpisodeRecorder

ROOT = Path(__file__).resolve().parents[1]
LEROBOT_PY = ROOT / ".venv-lerobot" / "bin" / "python"
SIDE = ROOT / "tests" / "lerobot_side" / "check.py"
BIN = Path(sys.executable).parent
YY, XX = np.mgrid[0:48, 0:64]


def need_lerobot() -> Path:
    ok = LEROBOT_PY.exists() and child_process.run(
        [str(LEROBOT_PY), "-c", "import importlib.util as u, sys; sys.exit(u.find_spec('lerobot') is None)"],
        capture_output=True, timeout=60).returncode == 0
    if not ok:
        why = f"the real lerobot is not installed in {LEROBOT_PY.parent.parent} (run scripts/setup.sh)"
        if os.environ.get("CI") == "true":
            pytest.fail(why)
        pytest.skip(why)
    return LEROBOT_PY


def lerobot_side(*args: str) -> dict:
    py = need_lerobot()
    env = {k: v for k, v in os.environ.items() if k not in ("PYTHONPATH", "VIRTUAL_ENV")}
    proc = child_process.run([str(py), str(SIDE), *args], capture_output=True, text=True, env=env, timeout=300)
    assert proc.returncode == 0, proc.stderr[-4000:]
    return json.loads(proc.stdout.strip().splitlines()[-1])


def picture(k: int, shade: int) -> np.ndarray:
    """A smooth pattern moving with k (what a lossy video keeps well, unlike noise: H.264 in 4:2:0 at crf 18 is off
    by ~1.7 levels on average; frames 20 ticks apart differ by ~10)."""
    return np.stack([np.clip(XX * 2 + k, 0, 255), np.clip(YY * 4 + k // 2, 0, 255), np.full_like(XX, shade)],
                    -1).astype(np.uint8)


def record_session(folder: Path, instruction: str, shade: int, steps: int = 120) -> None:
    """A session as cogact-run's threads feed the recorder: joint states every tick, a frame every 20 ticks, two
    actions per frame (each with the camera time of the frame its chunk came from)."""
    rec = EpisodeRecorder(folder, instruction, {"robot": "unit_arm", "policy_period_s": 0.1, "rotation": "rpy"},
                          training_format="both")
    last = None
    for k in range(steps):
        t = 50.0 + 0.01 * k
        rec.state(JointState(q=np.full(7, 0.01 * k), dq=np.zeros(7), t=t))
        if k % 20 == 0:
            rec.frame(t, k, picture(k, shade))
            last = t
        if k % 20 in (10, 15):
            rec.action(t, np.r_[np.full(3, 0.001 * k), np.full(3, -0.002 * k), 1.0 if k < steps // 2 else 0.0], last)
    result = rec.close()
    assert result.complete and result.error is None and "LeRobot episode" in result.describe(), result.describe()


CRASH = textwrap.dedent("""
    import os, signal, sys
    import numpy as np
    from policy.lerobot_format.live import LiveEpisode
    live = LiveEpisode(sys.argv[1], "never finished", {"robot": "unit_arm", "policy_period_s": 0.1}, 7)
    for k in range(6):
        live.state(k, np.zeros(7)); live.frame(k, k, np.zeros((48, 64, 3), np.uint8)); live.action(k, np.zeros(7), k)
    live.flush()
    os.kill(os.getpid(), signal.SIGKILL)  # mid-episode: the dataset's finished episodes must stay readable
""")


@pytest.fixture(scope="module")
def both_ways(tmp_path_factory):
    """Two recorded sessions (and a third killed mid-episode) read by lerobot; a dataset lerobot makes itself."""
    need_lerobot()
    base = tmp_path_factory.mktemp("lerobot")
    rec = base / "rec"
    record_session(rec, "pick the red block", 40)
    record_session(rec, "put it in the basket", 200)
    crash = child_process.run([sys.executable, "-c", CRASH, str(rec)], cwd=ROOT, capture_output=True,
                              env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=120)
    assert crash.returncode == -signal.SIGKILL, crash.stderr.decode()[-2000:]
    assert any((rec / PARTIAL_DIR).iterdir())  # the killed episode's files, outside what readers look at
    out = lerobot_side("--read", str(rec), "--frames-out", str(base / "frames.npz"), "--make", str(base / "made"))
    with np.load(base / "frames.npz") as z:
        frames = {k: z[k] for k in z.files}
    return {"rec": rec, "read": out["read"], "frames": frames, "made": out["made"], "made_root": base / "made",
            "base": base}


def test_a_recording_in_lerobot_format_is_read_by_lerobot_with_its_frames_actions_tasks_and_stats(both_ways):
    read, rec = both_ways["read"], both_ways["rec"]
    episodes = load_episodes(rec)  # the same sessions in the project's own format (--record-format both)
    assert read["total_episodes"] == 2 and read["len"] == read["total_frames"] == sum(len(e) for e in episodes) == 24
    assert read["fps"] == 10 and read["tasks"] == ["pick the red block", "put it in the basket"]
    assert read["features"][CAMERA_KEY] == {"dtype": "video", "shape": [48, 64, 3]}
    assert read["video_info"][CAMERA_KEY]["video.codec"] == "h264"
    assert [e["length"] for e in read["episodes"]] == [12, 12] and read["episodes"][1]["from"] == 12
    rows = read["frames"]
    for ep in episodes:
        mine = [r for r in rows if r["task"] == ep.instruction]
        assert [r["frame_index"] for r in mine] == list(range(len(ep)))
        assert np.array_equal(np.array([r["action"] for r in mine], np.float32), ep.actions)  # exactly
        # each row's image is the frame its action's chunk was computed from, as in the .npz episode
        start = mine[0]["index"]
        decoded = both_ways["frames"][CAMERA_KEY][start:start + len(ep)]
        assert np.abs(decoded.astype(int) - ep.images.astype(int)).mean() < 3  # H.264, 4:2:0, crf 18
        assert np.allclose([r["observation.state"][0] for r in mine][::2], 0.01 * np.arange(10, 120, 20), atol=1e-6)
    actions = np.array([r["action"] for r in rows], dtype=np.float64)
    stats = read["stats"]
    assert np.allclose(stats["action"]["mean"], actions.mean(0), atol=1e-6)
    assert np.allclose(stats["action"]["std"], actions.std(0), atol=1e-6)
    assert np.allclose(stats["action"]["min"], actions.min(0)) and np.allclose(stats["action"]["max"], actions.max(0))
    assert stats["action"]["count"] == [24] and stats["index"]["max"] == [23] and stats["task_index"]["max"] == [1]
    per_channel = both_ways["frames"][CAMERA_KEY].reshape(-1, 3).mean(0) / 255
    assert np.allclose(np.array(stats[CAMERA_KEY]["mean"]).reshape(3), per_channel, atol=0.01)
    assert np.array(stats[CAMERA_KEY]["std"]).shape == (3, 1, 1)
    # the killed session added nothing; the next writer clears what it left
    DatasetWriter(rec, 10, {"action": ACTION_NAMES["rpy"], "observation.state": [f"joint_{i}" for i in range(7)]},
                  CAMERA_KEY)
    assert not any((rec / PARTIAL_DIR).iterdir()) and LeRobotReader(rec).num_episodes == 2


def test_a_dataset_lerobot_wrote_is_trained_on_through_a_declared_mapping(both_ways, tmp_path, capsys):
    made, made_root = both_ways["made"], both_ways["made_root"]
    assert made["codec"] == "av1"  # lerobot's default codec, not the one this project writes
    spec = "ee_delta[0:3]=xyz,ee_delta[3:6]=axis_angle,grip[closed]=gripper@1:0"
    out = tmp_path / "run"
    proc = child_process.run([str(BIN / "cogact-train"), "--dataset", str(made_root), "--action-map", spec,
                           "--image-key", "observation.images.top", "--output", str(out), "--small-model", "new",
                           "--image-size", "32", "--steps", "2", "--batch-size", "4", "--repeats", "1",
                           "--precision", "fp32", "--no-progress", "--threads", "1"],
                          capture_output=True, text=True, env=dict(os.environ, PYTHONPATH=str(ROOT)), timeout=300)
    assert proc.returncode == 0, proc.stderr[-3000:]
    assert "trained 2 steps" in proc.stdout and (out / "model" / "small_policy.pt").is_file()
    from scipy.spatial.transform import Rotation

    converted = load_episodes(out / "lerobot_episodes")
    assert [e.instruction for e in converted] == ["pick up the cube", "push the cube left"]
    for ep, src in zip(converted, made["episodes"]):
        ee = np.array(src["ee_delta"])
        assert np.allclose(ep.actions[:, :3], ee[:, :3], atol=1e-6)
        assert np.allclose(ep.actions[:, 3:6], Rotation.from_rotvec(ee[:, 3:]).as_euler("xyz"), atol=1e-5)
        assert np.array_equal(ep.actions[:, 6], 1.0 - np.array(src["grip"])[:, 0])  # 1 = closed there, open here
        assert np.abs(ep.images.reshape(len(ep), -1, 3).mean(1) - np.array(src["mean_rgb"])).max() < 4
        assert ep.meta["source"] == "lerobot" and ep.meta["action_map"] == spec

    from policy.train_cli import main as train_main

    base = ["--dataset", str(made_root), "--output", str(tmp_path / "bad"), "--small-model", "new", "--steps", "1"]
    for mapping, says in [
        (None, "no `action` column"),  # the default needs a 7-wide `action`
        ("ee_delta[0:2]=xyz,ee_delta[3:6]=axis_angle,grip[closed]=gripper@1:0",
         "ee_delta[0:2] gives 2 values; xyz needs 3"),
        ("ee[0:3]=xyz,ee_delta[3:6]=axis_angle,grip[closed]=gripper@1:0", "no column 'ee'"),
        ("ee_delta[0:3]=xyz,ee_delta[3:6]=axis_angle,grip[effort]=gripper", "grip[effort] (gripper) in episode 0"),
        ("ee_delta[0:3]=xyz,ee_delta[3:6]=axis_angle", "no gripper"),
    ]:
        rc = train_main(base + ([] if mapping is None else ["--action-map", mapping]))
        assert rc == 2 and says in capsys.readouterr().err, mapping
    rc = train_main(base + ["--action-map", spec, "--image-key", "observation.state"])
    assert rc == 2 and "not a video or image" in capsys.readouterr().err


# ------------------------------------------------------------------------------------------------ the mapping
FEATURES = {
    "action": {"dtype": "float32", "shape": [7], "names": ["x", "y", "z", "r", "p", "w", "g"]},
    "ee": {"dtype": "float32", "shape": [6], "names": ["dx", "dy", "dz", "rx", "ry", "rz"]},
    "grip": {"dtype": "float32", "shape": [2], "names": ["closed", "effort"]},
    "observation.images.cam": {"dtype": "video", "shape": [8, 8, 3], "names": ["height", "width", "channels"]},
}


def test_the_action_map_parses_every_form_and_names_what_does_not_fit(tmp_path):
    assert default_map(FEATURES).text() == "action[0:3]=xyz,action[3:6]=rpy,action[6]=gripper"
    m = ActionMap.parse("grip[closed]=gripper@1:0, ee[dx,dy,dz]=xyz, ee[3:]=axis_angle")
    assert m.text() == "ee[dx,dy,dz]=xyz,ee[3:]=axis_angle,grip[closed]=gripper@1:0"
    assert m.validate(FEATURES) == {"gripper": [0], "xyz": [0, 1, 2], "axis_angle": [3, 4, 5]}
    y = tmp_path / "map.yaml"
    y.write_text("xyz: ee[0:3]\naxis_angle: ee[3:6]\ngripper: {source: 'grip[0]', closed: 1, open: 0}\n")
    assert ActionMap.parse(str(y)).text() == "ee[0:3]=xyz,ee[3:6]=axis_angle,grip[0]=gripper@1:0"
    for spec, says in [
        ("action[0:3]=xyz,action[3:6]=rpy", "no gripper"),
        ("action[0:3]=xyz,action[3:6]=rpy,action[6]=gripper,ee[3:6]=axis_angle", "rotation twice"),
        ("action[0:3]=xyz,action[0:3]=xyz,action[3:6]=rpy,action[6]=gripper", "xyz more than once"),
        ("action[0:3]=pos,action[3:6]=rpy,action[6]=gripper", "unknown target 'pos'"),
        ("action[0:3]", "SOURCE=TARGET"),
        ("action[6]=gripper@1:1,action[0:3]=xyz,action[3:6]=rpy", "two different numbers"),
    ]:
        with pytest.raises(ActionMapError, match=says):
            ActionMap.parse(spec)
    for spec, says in [
        ("act[0:3]=xyz,action[3:6]=rpy,action[6]=gripper", "no column 'act'"),
        ("action[0:2]=xyz,action[3:6]=rpy,action[6]=gripper", r"action\[0:2\] gives 2 values; xyz needs 3"),
        ("action[4:7]=xyz,action[3:6]=rpy,action[7]=gripper", "index 7 is outside column 'action', which is 7 wide"),
        ("action[5:9]=xyz,action[3:6]=rpy,action[6]=gripper", "slice 5:9 goes past column 'action'"),
        ("ee[dx,dy,dq]=xyz,action[3:6]=rpy,action[6]=gripper", r"no \['dq'\]"),
        ("observation.images.cam[0:3]=xyz,action[3:6]=rpy,action[6]=gripper", "is video, not numbers"),
        ("grip=gripper,action[0:3]=xyz,action[3:6]=rpy", "grip gives 2 values; gripper needs 1"),
    ]:
        with pytest.raises(ActionMapError, match=says):
            ActionMap.parse(spec).validate(FEATURES)
    with pytest.raises(ActionMapError, match=r"`action` column of shape \[6\], not 7 wide.*ee \[6\]"):
        default_map({**FEATURES, "action": {"dtype": "float32", "shape": [6], "names": None}})


def test_the_action_map_checks_the_values_and_converts_axis_angle_as_the_runtime_does():
    from runtime.motion.frames import matrix_to_rpy, rotvec_to_matrix

    rng = np.random.default_rng(3)
    ee = rng.normal(0, 0.3, (5, 6))
    grip = np.c_[[-1.0, -0.5, 0.0, 0.5, 1.0], np.zeros(5)]
    m = ActionMap.parse("ee[0:3]=xyz,ee[3:6]=axis_angle,grip[0]=gripper@-1:1")
    a = m.apply({"ee": ee, "grip": grip}, FEATURES, where=" in episode 4")
    assert a.shape == (5, 7) and a.dtype == np.float32
    assert np.allclose(a[:, 6], [0, 0.25, 0.5, 0.75, 1.0])
    for row, w in zip(a, ee[:, 3:]):  # the same rpy the motion stack turns back into a rotation
        assert np.allclose(row[3:6], matrix_to_rpy(rotvec_to_matrix(w)), atol=1e-5)
    bad = ee.copy()
    bad[2, 4] = np.nan
    with pytest.raises(ActionMapError, match=r"ee\[3:6\] \(axis_angle\) in episode 4: NaN or infinite at frame 2"):
        m.apply({"ee": bad, "grip": grip}, FEATURES, where=" in episode 4")
    half = np.c_[[0.0, 0.1, 0.2, 0.3, 1.0], np.zeros(5)]
    with pytest.raises(ActionMapError, match=r"grip\[0\] \(gripper\): 1 at frame 4 lies outside 0 \.\. 0\.5"):
        ActionMap.parse("ee[0:3]=xyz,ee[3:6]=rpy,grip[0]=gripper@0:0.5").apply({"ee": ee, "grip": half}, FEATURES)


# ------------------------------------------------------------------------------------------------ the writer alone
def test_a_dataset_survives_a_crash_between_its_files_and_refuses_what_does_not_fit(tmp_path):
    root = tmp_path / "ds"
    w = DatasetWriter(root, 5, {"action": ACTION_NAMES["rpy"]}, CAMERA_KEY, robot_type="unit")
    actions = np.c_[np.zeros((6, 6)), np.linspace(0, 1, 6)]
    images = np.stack([picture(k, 90) for k in range(6)])
    first = w.write_episode(actions, "wipe the table", images, {"robot": "unit"})
    assert first.index == 0 and first.length == 6
    # a crash after the episode rows (the commit) but before info.json: the next writer brings info.json up
    info = json.loads((root / INFO).read_text())
    w.write_episode(actions, "wipe the table", images)
    (root / INFO).write_text(json.dumps(info))
    DatasetWriter(root, 5, {"action": ACTION_NAMES["rpy"]}, CAMERA_KEY)
    info = json.loads((root / INFO).read_text())
    assert info["total_episodes"] == 2 and info["total_frames"] == 12 and info["total_tasks"] == 1
    # frames of another size are fitted to the dataset's stream (and the episode says so)
    small = w.write_episode(actions, "wipe again", np.stack([picture(k, 90)[::2, ::2] for k in range(6)]))
    assert small.resized_from == (24, 32)
    r = LeRobotReader(root)
    assert r.num_episodes == 3 and r.tasks == ["wipe the table", "wipe again"]
    ep = r.episode(0, r.action_map(None), r.image_key(None))
    assert np.array_equal(ep.actions, actions.astype(np.float32)) and ep.meta["robot"] == "unit"
    assert np.abs(np.stack(list(ep.frames)).astype(int) - images).mean() < 3
    with pytest.raises(LeRobotFormatError, match="the dataset is 5 fps, this recording 10 fps"):
        DatasetWriter(root, 10, {"action": ACTION_NAMES["rpy"]}, CAMERA_KEY)
    with pytest.raises(LeRobotFormatError, match="'observation.state' only in this episode"):
        DatasetWriter(root, 5, {"action": ACTION_NAMES["rpy"], "observation.state": ["q0"]}, CAMERA_KEY)
    with pytest.raises(LeRobotFormatError, match="not a LeRobot dataset"):
        LeRobotReader(tmp_path)


def test_record_format_lerobot_is_refused_where_it_cannot_work(tmp_path, capsys):
    from runtime.cli.run import main as run_main

    assert run_main(["--robot", "realman_sim", "--record-format", "lerobot"]) == 2
    assert "--record-format lerobot needs --record DIR" in capsys.readouterr().err
    assert run_main(["--robot", "realman_sim", "--record", str(tmp_path / "r"), "--record-format", "lerobot",
                     "--sim-time"]) == 2
    assert "cogact-demos --format lerobot" in capsys.readouterr().err
    DatasetWriter(tmp_path / "other", 25, {"action": ACTION_NAMES["rpy"]}, CAMERA_KEY).write_episode(
        np.zeros((2, 7)), "x", np.zeros((2, 8, 8, 3), np.uint8))
    assert run_main(["--robot", "realman_sim", "--record", str(tmp_path / "other"), "--record-format", "both"]) == 2
    assert "the dataset is 25 fps, this recording 5 fps" in capsys.readouterr().err


@pytest.mark.slow
def test_cogact_demos_writes_a_lerobot_dataset_that_lerobot_reads(tmp_path):
    need_lerobot()
    out = tmp_path / "demos"
    proc = child_process.run([str(BIN / "cogact-demos"), "--robot", "realman_sim", "--out", str(out), "--episodes", "1",
                           "--workers", "1", "--image-size", "64", "--max-seconds", "30", "--format", "lerobot"],
                          capture_output=True, text=True, timeout=300,
                          env=dict(os.environ, PYTHONPATH=str(ROOT), MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl")))
    assert proc.returncode == 0, proc.stderr[-3000:]
    attempt = json.loads((out / "demos.json").read_text())["attempts"][0]
    assert attempt["success"] and attempt["lerobot_episode"] == 0
    read = lerobot_side("--read", str(out), "--frames-out", str(tmp_path / "frames.npz"))["read"]
    assert read["total_episodes"] == 1 and read["len"] == attempt["steps"] and read["tasks"] == [attempt["instruction"]]
    mine = LeRobotReader(out)
    ep = mine.episode(0, mine.action_map(None), mine.image_key(None))
    assert np.array_equal(np.array([r["action"] for r in read["frames"]], np.float32), ep.actions)
    with np.load(tmp_path / "frames.npz") as z:  # both decoders give the same pixels
        assert np.abs(z[CAMERA_KEY].astype(int) - np.stack(list(ep.frames)).astype(int)).max() <= 1
    assert ep.meta["robot"] == "realman_sim" and ep.meta["sim_time"] is True
