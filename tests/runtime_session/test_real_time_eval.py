"""cogact-eval --real-time (runtime/sim_time/real_time_eval.py): each attempt one real-time cogact-run; its verdict
and figures read from cogact-run's summary, a crashed or hung attempt reported and counted as a failure, the
command's refusals, and (slow) one real attempt through the Realman mock controller's protocol."""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from runtime import child_process
from runtime.contracts.exit_codes import ExitCode
from runtime.sim_time.evaluate import main
from runtime.sim_time.real_time_eval import attempt_command, format_real_time_figures, parse_summary, run_attempts

TASK = "put the red block on the blue plate"
DONE = """cogact-run: running: 'put the red block on the blue plate' with policy small_model, control 250 Hz
ended: task completed (exit 0 TASK_DONE) after 12.0 s
task: completed (done; simulator at 0.98x real time)
policy: 60 chunks, 5.0 Hz, round trip median 67.7 ms (model 67.6 ms), failures 0
control: 3000 ticks at 250.0 Hz (target 250 Hz), missed 1
safety events: brake x1, ik_unreachable x3
"""
NOT_DONE = """ended: duration 25 s elapsed (exit 4 TASK_FAILED) after 25.0 s
task: not completed (in progress; simulator at 0.34x real time)
policy: 114 chunks, 4.8 Hz, round trip median 213.1 ms (model 213.0 ms), failures 0
safety events: none
"""


def test_the_summary_gives_the_verdict_and_the_figures():
    done = parse_summary(DONE, 0)
    assert done == {"success": True, "exit_code": 0, "elapsed_s": 12.0, "sim_pace": 0.98, "chunks": 60,
                    "policy_hz": 5.0, "round_trip_ms": 67.7, "safety_events": "brake x1, ik_unreachable x3"}
    failed = parse_summary(NOT_DONE, 4)
    assert not failed["success"] and failed["sim_pace"] == 0.34 and failed["elapsed_s"] == 25.0
    assert not parse_summary(DONE, 3)["success"]  # the exit code is the verdict, not the text alone
    assert parse_summary("", -1)["sim_pace"] is None
    text = format_real_time_figures([{**done}, {**failed}])
    assert "median 12.0 s" in text and "0.34-0.98x real time" in text


def test_each_job_is_one_cogact_run_and_a_faulted_attempt_is_a_reported_failure(capsys):
    calls = []

    def fake_run(cmd, timeout, **kw):
        calls.append((cmd, timeout))
        seed = int(cmd[cmd.index("--seed") + 1])
        if seed == 2:
            raise subprocess.TimeoutExpired(cmd, timeout, "", "")
        code, out = {0: (0, DONE), 1: (4, NOT_DONE), 3: (1, "cogact-run: driver: connection refused")}[seed]
        return subprocess.CompletedProcess(cmd, code, "", out)

    jobs = [{"robot": "franka_sim", "seed": s, "instruction": TASK, "ensemble": "adaptive", "max_seconds": 25.0,
             "policy": None, "precision": "bf16" if s == 0 else None} for s in range(4)]
    seen = []
    rows = run_attempts(jobs, seen.append, run=fake_run)
    assert seen == rows and [r["success"] for r in rows] == [True, False, False, False]
    assert "fault" not in rows[0] and "fault" not in rows[1]
    assert rows[2]["fault"] == "timed out" and "connection refused" in rows[3]["fault"]
    assert "seed 3: cogact-run exited 1" in capsys.readouterr().err
    first = calls[0][0]
    assert first[:3] == [sys.executable, "-m", "runtime.cli.run"]
    assert first[first.index("--seed") + 1] == "0" and first[first.index("--duration") + 1] == "25"
    assert first[first.index("--precision") + 1] == "bf16" and "--precision" not in calls[1][0]
    assert all(timeout > 25.0 for _, timeout in calls)
    assert attempt_command("realman_sim", 7, TASK, 30.0, "scripted")[-2:] == ["--policy", "scripted"]


@pytest.mark.parametrize("argv, message", [
    (["--ensembles", "temporal"], "--real-time runs the robot YAML's ensemble (adaptive)"),
    (["--latency-ms", "40"], "--real-time: --latency-ms"),
    (["--cfg-scale", "2"], "--real-time: --cfg-scale"),
])
def test_real_time_refusals_name_the_option(tmp_path, capsys, argv, message):
    rc = main(["--robot", "realman_sim", "--real-time", "--out", str(tmp_path / "e")] + argv)
    assert rc == int(ExitCode.BAD_CONFIG)
    assert message in capsys.readouterr().err
    assert not (tmp_path / "e" / "eval.csv").exists()


@pytest.mark.slow
def test_one_real_time_attempt_through_the_realman_mock_controller(tmp_path):
    """The command as a user runs it: one scripted attempt on realman_sim in real time (the mock controller's JSON /
    UDP protocol, camera and sim state over zenoh); what is asserted holds whatever the expert's luck."""
    out = tmp_path / "rt"
    done = child_process.run(
        [sys.executable, "-m", "runtime.sim_time.evaluate", "--robot", "realman_sim", "--policy", "scripted",
         "--real-time", "--episodes", "1", "--max-seconds", "20", "--out", str(out)],
        capture_output=True, text=True, timeout=300)
    assert done.returncode == 0, done.stderr[-2000:]
    assert "in real time" in done.stdout and "95 % Wilson" in done.stdout
    report = json.loads((out / "eval.json").read_text())
    assert report["real_time"] is True and report["ensembles"] == ["adaptive"] and report["seeds"] == [100000]
    (attempt,) = report["attempts"]
    assert attempt["exit_code"] in (int(ExitCode.TASK_DONE), int(ExitCode.TASK_FAILED)), attempt
    assert attempt["success"] == (attempt["exit_code"] == int(ExitCode.TASK_DONE))
    assert 0.0 < attempt["sim_pace"] <= 1.1  # the mock controller publishes its clock; it never runs ahead
    assert attempt["chunks"] > 10 and attempt["policy_hz"] > 2.0
    assert 0.0 < attempt["elapsed_s"] <= 21.0
    assert (out / "eval.png").read_bytes().startswith(b"\x89PNG\r\n\x1a\n")
