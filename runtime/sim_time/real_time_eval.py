"""`cogact-eval --real-time`: the same held-out layouts, each attempt a real-time `cogact-run` through the vendor
protocol, one at a time.

Simulated time (the rest of cogact-eval) steps the in-process scene in lock-step with the control ticks; it is
what makes hundreds of attempts affordable and deterministic. It cannot show what only the real-time path has: the
simulator process on the wall clock (franky-sim's libfranka protocol, the Realman mock controller's JSON and UDP),
camera frames over zenoh at the camera's own rate, the policy's real latency on a CPU shared with the simulator,
the renderer and the control loop, and a simulator that may fall behind real time. Each attempt here is

    cogact-run --robot ROBOT --seed S --instruction I --duration MAX_SECONDS --no-status [--policy P] [--precision X]

in its own process group (runtime/child_process.py), so every attempt starts a fresh simulator and leaves nothing
behind. Its verdict is cogact-run's (exit 0: the simulator's task check held; 4: it did not within the duration);
any other exit is a fault of the attempt, reported with its last output and counted as a failure. The figures per
attempt are read from cogact-run's summary: the time to done, the simulator's pace (runtime/sim_pace.py), the
policy's rate and round trip.

What differs from a simulated-time attempt: the ensemble is the robot YAML's (cogact-run has no switch for it); the
scene is not randomized (lighting, camera pose, hand-eye error: cogact-run runs the profile's scene as is); the
camera image is the profile's camera through its crop; the latency is whatever the policy takes. Real time has one
core's worth of slack at most on a 2-core machine, so attempts never run side by side.
"""

from __future__ import annotations

import re
import subprocess
import sys
from statistics import median
from typing import Callable, Sequence

from runtime import child_process
from runtime.contracts.exit_codes import ExitCode

#: wall time an attempt may take beyond its duration: simulator start, model load, the brake at the end
START_AND_STOP_S = 120.0

_ENDED = re.compile(r"^ended: .* after ([\d.]+) s$", re.M)
_PACE = re.compile(r"simulator at ([\d.]+)x real time")
_POLICY = re.compile(r"^policy: (\d+) chunks, ([\d.]+) Hz, round trip median ([\d.]+) ms", re.M)
_SAFETY = re.compile(r"^safety events: (.*)$", re.M)


def attempt_command(robot: str, seed: int, instruction: str, max_seconds: float, policy: str | None = None,
                    precision: str | None = None) -> list[str]:
    cmd = child_process.python_module("runtime.cli.run", "--robot", robot, "--seed", str(seed), "--instruction",
                                      instruction, "--duration", f"{max_seconds:g}", "--no-status")
    return cmd + (["--policy", policy] if policy else []) + (["--precision", precision] if precision else [])


def parse_summary(output: str, exit_code: int) -> dict:
    """The attempt's figures from cogact-run's output (its summary lines, runtime/session.py format_summary)."""
    ended, pace, pol, safety = _ENDED.search(output), _PACE.search(output), _POLICY.search(output), _SAFETY.search(output)
    success = exit_code == int(ExitCode.TASK_DONE) and "task: completed" in output
    return {
        "success": success,
        "exit_code": exit_code,
        "elapsed_s": float(ended.group(1)) if ended else None,
        "sim_pace": float(pace.group(1)) if pace else None,
        "chunks": int(pol.group(1)) if pol else None,
        "policy_hz": float(pol.group(2)) if pol else None,
        "round_trip_ms": float(pol.group(3)) if pol else None,
        "safety_events": safety.group(1) if safety else None,
    }


def run_attempts(jobs: Sequence[dict], on_row: Callable[[dict], None],
                 run: Callable[..., subprocess.CompletedProcess] = child_process.run) -> list[dict]:
    """Each job (robot, seed, instruction, ensemble, max_seconds, policy) as one cogact-run, in order."""
    rows = []
    for job in jobs:
        cmd = attempt_command(job["robot"], job["seed"], job["instruction"], job["max_seconds"], job.get("policy"),
                              job.get("precision"))
        try:
            done = run(cmd, capture_output=True, text=True, timeout=job["max_seconds"] + START_AND_STOP_S)
            output, code = (done.stdout or "") + (done.stderr or ""), done.returncode
        except subprocess.TimeoutExpired as e:
            output, code = str(e.stdout or "") + str(e.stderr or ""), -1
        row = {"instruction": job["instruction"], "ensemble": job["ensemble"], "seed": job["seed"],
               **parse_summary(output, code)}
        if code not in (int(ExitCode.TASK_DONE), int(ExitCode.TASK_FAILED)):
            row["fault"] = output[-1500:] if code != -1 else "timed out"
            print(f"cogact-eval: seed {job['seed']}: cogact-run exited {code}:\n{row['fault']}", file=sys.stderr)
        rows.append(row)
        on_row(row)
    return rows


def format_real_time_figures(rows: Sequence[dict]) -> str:
    """Median time to done of the completed attempts, the simulator's pace and the policy's round trip."""

    done = [r["elapsed_s"] for r in rows if r["success"] and r["elapsed_s"] is not None]
    paces = [r["sim_pace"] for r in rows if r["sim_pace"] is not None]
    trips = [r["round_trip_ms"] for r in rows if r["round_trip_ms"] is not None]
    parts = [f"completed attempts took a median {median(done):.1f} s" if done else "no attempt completed"]
    if paces:
        parts.append(f"simulator at {min(paces):.2f}-{max(paces):.2f}x real time (median {median(paces):.2f})")
    if trips:
        parts.append(f"policy round trip median {median(trips):.0f} ms")
    return "; ".join(parts)
