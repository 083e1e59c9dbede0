"""cogact-eval's parts: Wilson intervals against known values, the table's counts, the ensemble switched per run,
the command's refusals before anything starts, and (slow) a small scripted evaluation writing its table, CSV and
bar chart."""

from __future__ import annotations

import csv
import json

import pytest

from runtime.app import LaunchError
from runtime.contracts.exit_codes import ExitCode
from runtime.sim_time.eval_report import ALL, format_endings, format_table, tabulate, wilson_interval
from runtime.sim_time.evaluate import main, parse_ensembles, parse_seeds
from runtime.sim_time.session import SimTimeOptions, SimTimeRun


def test_wilson_interval_known_values():
    assert wilson_interval(5, 10) == pytest.approx((0.236593, 0.763407), abs=1e-6)
    assert wilson_interval(0, 10) == pytest.approx((0.0, 0.277533), abs=1e-6)
    assert wilson_interval(81, 100) == pytest.approx((0.722212, 0.874852), abs=1e-6)
    lo, hi = wilson_interval(1, 1)
    assert lo == pytest.approx(0.206549, abs=1e-6) and hi == pytest.approx(1.0)
    assert wilson_interval(0, 0) == (0.0, 1.0)
    with pytest.raises(ValueError):
        wilson_interval(3, 2)


def test_table_counts_add_up_and_pool_the_instructions():
    ins, ens = ["a", "b"], ["adaptive", "none"]
    rows = [{"instruction": i, "ensemble": e, "success": (k + len(i) + len(e)) % 2 == 0}
            for k in range(3) for i in ins for e in ens]
    cells = tabulate(rows, ins, ens)
    by = {(c.instruction, c.ensemble): c for c in cells}
    for e in ens:
        assert by[(ALL, e)].episodes == 6 == sum(by[(i, e)].episodes for i in ins)
        assert by[(ALL, e)].successes == sum(by[(i, e)].successes for i in ins)
        assert by[(ALL, e)].successes == sum(r["success"] for r in rows if r["ensemble"] == e)
    text = format_table(cells, ins, ens)
    assert text.splitlines()[0].split()[1:] == ens and text.count("/3)") == 4 and text.count("/6)") == 2
    with pytest.raises(ValueError, match="not in the run"):
        tabulate([{"instruction": "c", "ensemble": "adaptive", "success": True}], ins, ens)


def test_seed_and_ensemble_lists():
    assert parse_seeds("100", 3) == [100, 101, 102]
    assert parse_seeds("5-9", 2) == [5, 6]
    assert parse_seeds("4,2,9", 3) == [4, 2, 9]
    for bad in ("x", "1,1", "-3", "5-6"):
        with pytest.raises(ValueError, match="--seeds"):
            parse_seeds(bad, 3)
    assert parse_ensembles("adaptive, chunking") == ["adaptive", "chunking"]
    with pytest.raises(ValueError, match="must be one of"):
        parse_ensembles("adaptive,median")


def test_the_ensemble_kind_is_switched_per_run():
    assert SimTimeRun(SimTimeOptions(robot="realman_sim", ensemble="chunking")).cfg.policy.ensemble.kind == "chunking"
    assert SimTimeRun(SimTimeOptions(robot="realman_sim", ensemble="none")).cfg.policy.ensemble.kind == "none"
    default = SimTimeRun(SimTimeOptions(robot="realman_sim")).cfg.policy.ensemble.kind
    assert default == "adaptive"
    with pytest.raises(LaunchError, match="'median'"):
        SimTimeRun(SimTimeOptions(robot="realman_sim", ensemble="median"))


def test_the_inference_precision_is_switched_per_run():
    assert SimTimeRun(SimTimeOptions(robot="realman_sim", precision="bf16")).cfg.policy.precision == "bf16"
    assert SimTimeRun(SimTimeOptions(robot="realman_sim", precision="fp32")).cfg.policy.precision == "fp32"
    assert SimTimeRun(SimTimeOptions(robot="realman_sim")).cfg.policy.precision == "auto"  # the YAML's
    with pytest.raises(LaunchError, match="'half'"):
        SimTimeRun(SimTimeOptions(robot="realman_sim", precision="half"))


def test_the_sampler_is_switched_per_run():
    """--cfg-scale / --ddim-steps reach the run's policy settings, which make_policy_client sends with every request."""
    pol = SimTimeRun(SimTimeOptions(robot="realman_sim", cfg_scale=3.0, ddim_steps=5)).cfg.policy
    assert (pol.cfg_scale, pol.ddim_steps) == (3.0, 5)
    pol = SimTimeRun(SimTimeOptions(robot="realman_sim", cfg_scale=1.0)).cfg.policy
    assert (pol.cfg_scale, pol.ddim_steps) == (1.0, 10)  # guidance off; the YAML's steps
    default = SimTimeRun(SimTimeOptions(robot="realman_sim")).cfg.policy
    assert (default.cfg_scale, default.ddim_steps) == (1.5, 10)  # the YAML's
    for bad, field in (({"cfg_scale": -1.0}, "cfg_scale"), ({"cfg_scale": float("nan")}, "cfg_scale"),
                       ({"ddim_steps": 0}, "ddim_steps"), ({"ddim_steps": 101}, "ddim_steps")):
        with pytest.raises(LaunchError, match=field):
            SimTimeRun(SimTimeOptions(robot="realman_sim", **bad))


@pytest.mark.parametrize("argv, message", [
    (["--ensembles", "adaptive,median"], "--ensembles"),
    (["--instructions", "put the gold block on the blue plate"], "gold"),
    (["--policy", "small-model:/nonexistent/small_policy.pt"], "does not exist"),
    (["--episodes", "0"], "--episodes 0"),
    (["--seeds", "3-4", "--episodes", "5"], "--seeds"),
    (["--cfg-scale", "-1"], "--cfg-scale must be a finite number >= 0, got -1.0"),
    (["--ddim-steps", "0"], "--ddim-steps must be an integer >= 1, got 0"),
    (["--ddim-steps", "500"], "--ddim-steps must be at most 100, got 500"),
    (["--policy", "scripted", "--cfg-scale", "3"], "the scripted policy samples nothing"),
])
def test_refusals_name_the_problem_before_anything_runs(tmp_path, capsys, argv, message):
    rc = main(["--robot", "realman_sim", "--out", str(tmp_path / "e")] + argv)
    assert rc == int(ExitCode.BAD_CONFIG)
    assert message in capsys.readouterr().err
    assert not (tmp_path / "e" / "eval.csv").exists()


@pytest.mark.slow
def test_a_small_scripted_evaluation_writes_table_csv_and_chart(tmp_path):
    """The command as a user runs it, in its own process (its worker pool's resource tracker ends with it)."""
    import sys

    from runtime import child_process

    out = tmp_path / "eval"
    done = child_process.run(
        [sys.executable, "-m", "runtime.sim_time.evaluate", "--robot", "realman_sim", "--policy", "scripted",
         "--episodes", "1", "--ensembles", "adaptive,none", "--workers", "2", "--max-seconds", "30",
         "--image-size", "96", "--out", str(out)], capture_output=True, text=True, timeout=400)
    assert done.returncode == 0, done.stderr[-2000:]
    text = done.stdout
    assert "95 % Wilson" in text and "adaptive" in text and "none" in text
    assert "simulated policy latency" in done.stderr and "measured median" in done.stderr  # no --latency-ms given
    with (out / "eval.csv").open() as f:
        rows = list(csv.DictReader(f))
    assert [(r["instruction"], r["ensemble"]) for r in rows] == [
        ("put the red block on the blue plate", "adaptive"), ("put the red block on the blue plate", "none"),
        (ALL, "adaptive"), (ALL, "none")]
    assert all(r["episodes"] == "1" for r in rows)
    report = json.loads((out / "eval.json").read_text())
    assert report["latency_ms"] >= 0 and float(report["latency_ms"]).is_integer()  # measured, rounded up to 1 ms
    assert len(report["attempts"]) == 2 and {a["ensemble"] for a in report["attempts"]} == {"adaptive", "none"}
    assert {a["seed"] for a in report["attempts"]} == {100000}  # both ensembles on the same held-out layout
    for r in rows:
        done = [a for a in report["attempts"] if a["ensemble"] == r["ensemble"]]
        assert int(r["successes"]) == sum(a["success"] for a in done)
    assert "how far the attempts got" in text and "where the unfinished attempts ended" in text
    for a in report["attempts"]:  # the expert's attempts reach and lift the block on their way to success
        assert (a["end_state"] == "done") == a["success"], a  # the checker's word at the attempt's end
        if a["success"]:
            assert a["reached"] and a["grasped"] and a["closest_cm"] <= 3.0 and a["lift_cm"] >= 2.0, a
            assert a["to_target_cm"] < 10.0
    assert (out / "eval.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")


def test_task_progress_records_the_stages_of_an_attempt():
    import threading

    import numpy as np

    from runtime.sim_time.eval_report import format_progress
    from runtime.sim_time.task_progress import TaskProgress
    from sim_mocks.tasks import Task

    def pose(x, y, z):
        m = np.eye(4)
        m[:3, 3] = (x, y, z)
        return m

    class World:
        lock = threading.Lock()
        finger_bodies = ("left_finger", "right_finger")

        def __init__(self):
            self.tcp, self.block, self.contact = pose(0.3, 0.0, 0.3), pose(0.5, 0.1, 0.02), 0

        def object_poses(self):
            return {"red_block": self.block, "blue_plate": pose(0.5, -0.2, 0.0)}

        def tcp_pose(self):
            return self.tcp

        def contacts_between(self, a, b):
            return self.contact if a == "left_finger" and b == "red_block" else 0

    world = World()
    progress = TaskProgress(world, Task("put the red block on the blue plate", "block_on_plate", "red_block",
                                        "blue_plate"))
    assert progress.summary()["closest_cm"] is None  # nothing observed yet
    progress.observe(0.0)
    first = progress.summary()
    assert not first["reached"] and not first["grasped"] and first["lift_cm"] == 0.0
    world.tcp, world.contact = pose(0.5, 0.1, 0.03), 1  # at the block, a finger on it
    progress.observe(0.2)
    world.block = world.tcp = pose(0.5, -0.1, 0.10)  # carried 8 cm up and towards the plate
    progress.observe(0.4)
    s = progress.summary()
    assert s["reached"] and s["touched"] and s["grasped"]
    assert s["closest_cm"] == pytest.approx(0.0, abs=1e-6) and s["lift_cm"] == pytest.approx(8.0)
    assert s["to_target_cm"] == pytest.approx(10.0)
    rows = [{"instruction": "a", "ensemble": "adaptive", **s}, {"instruction": "a", "ensemble": "adaptive", **first}]
    table = format_progress(rows, ["a"], ["adaptive"])
    assert "1/2 / 1/2 / " in table and table.splitlines()[-1].startswith("all")


def test_the_endings_of_unfinished_attempts_are_counted_by_the_checkers_first_failing_check():
    rows = [{"ensemble": "adaptive", "success": True, "end_state": "done", "grasped": True},
            {"ensemble": "adaptive", "success": False, "end_state": "not_at_target", "grasped": False},
            {"ensemble": "adaptive", "success": False, "end_state": "not_at_target", "grasped": True},
            {"ensemble": "adaptive", "success": False, "end_state": "still_held", "grasped": True},
            {"ensemble": "adaptive", "success": False, "end": "policy failed: ValueError", "exit_code": 1},
            {"ensemble": "none", "success": True, "end_state": "done", "grasped": True}]
    lines = format_endings(rows, ["adaptive", "none"]).splitlines()
    assert lines == ["adaptive: 3 unfinished: not at the target 2 (1 grasped); in place, still held 1 (1 grasped)",
                     "none: 0 unfinished: -"]


def test_attempts_that_ended_by_a_fault_are_said_not_counted_as_task_failures(capsys):
    from runtime.sim_time.episode_options import report_faults

    rows = [{"end": "task completed", "exit_code": 0}, {"end": "task not done", "exit_code": 4},
            {"end": "policy failed: ValueError: unnorm_key", "exit_code": 1},
            {"end": "policy failed: ValueError: unnorm_key", "exit_code": 1}]
    assert report_faults(rows[:2]) == 0 and capsys.readouterr().err == ""
    assert report_faults(rows) == 2
    err = capsys.readouterr().err
    assert "2 of 4 attempts ended by a fault" in err and "2 x policy failed" in err


def test_the_bar_chart_draws_cells_of_one_episode_and_all_or_nothing(tmp_path):
    from runtime.sim_time.eval_report import write_bar_chart

    ins, ens = ["a", "b"], ["adaptive"]
    rows = [{"instruction": "a", "ensemble": "adaptive", "success": False} for _ in range(14)]
    rows.append({"instruction": "b", "ensemble": "adaptive", "success": True})
    cells = tabulate(rows, ins, ens)  # 0/14 (lower bound 1.4e-17), 1/1: Wilson bounds a rounding error from the rate
    path = write_bar_chart(cells, ins, ens, tmp_path / "eval.png", "one episode per cell")
    assert path.read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
