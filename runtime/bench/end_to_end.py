"""The end-to-end part of `cogact-bench runtime`: observation -> first command that reflects it, with the policy
running over zenoh, and the control loop's deadline misses meanwhile.

Setup: the franka_sim profile's session with the arm and camera in process (sim_mocks/inprocess_session.py: the
same ControlSession, MotionController, ensembler, PolicyWorker and zenoh PolicyServer / client as cogact-run), the
scripted policy made to take `--infer-ms` per chunk, control at the YAML's rate. Per chunk the session logs when
its observation was taken (t_obs), when it arrived (t_received) and when the first command computed from it left
(t_command); the policy step is phase-locked to chunk arrival (runtime/session.py).

Rows:
- observation -> first command: t_command - t_obs (includes the frame's age when the worker picked it up, the
  round trip and the model's time);
- chunk arrival -> first command: t_command - t_received, the runtime's own added latency; target: within
  inference time + 2 control ticks overall, i.e. this row under 2 ticks;
- deadline misses with the policy running: missed + overrun ticks as a percentage.
Baselines in the notes: observation -> command against its floor (the model's time plus the mean frame age, half a
frame period), chunk -> first command against its 2-tick target, as ratios.
"""

from __future__ import annotations

import argparse
import statistics

import numpy as np

from runtime.contracts.exit_codes import ExitCode


def end_to_end_rows(args: argparse.Namespace) -> list:
    from runtime.bench.runtime_suite import Row  # import cycle: runtime.bench.runtime_suite imports this module
    from sim_mocks.inprocess_session import build_harness  # MuJoCo, placo and zenoh: only when these rows run

    h = build_harness("franka_sim", duration_s=args.e2e_seconds, camera_fps=args.camera_fps)
    h.policy.delay_s = args.infer_ms / 1000.0
    try:
        outcome = h.session.run()
    finally:
        h.session.request_stop("bench over", ExitCode.INTERRUPTED)
        h.close()
    lat = h.session.latencies[2:]  # the first chunks include start-up
    if not lat:
        return [Row("observation -> command", float("nan"), float("nan"), 0, "no chunk was acted on")]
    tick_ms = 1000.0 / h.parts.cfg.rates.control_hz
    total = [1e3 * (x.t_command - x.t_obs) for x in lat]
    dispatch = [1e3 * (x.t_command - x.t_received) for x in lat]
    obs_to_arrival = [1e3 * (x.t_received - x.t_obs) for x in lat]
    st = h.session._loop.stats
    due = st.ticks + st.missed
    misses = 100.0 * (st.missed + st.overruns) / due if due else float("nan")
    p99 = lambda xs: float(np.percentile(xs, 99))  # noqa: E731
    # the floor an ideal stack reaches: the model's time plus the mean age of the newest frame (half a frame period)
    floor_ms = args.infer_ms + 500.0 / args.camera_fps
    return [
        Row("observation -> command", statistics.median(total), p99(total), len(total),
            f"policy {args.infer_ms:.0f} ms + round trip + frame age ({args.camera_fps:g} fps camera); "
            f"median x{statistics.median(total) / floor_ms:.2f} the floor {floor_ms:.1f} ms"),
        Row("  observation -> chunk", statistics.median(obs_to_arrival), p99(obs_to_arrival), len(total),
            "frame age at request + round trip + inference"),
        Row("  chunk -> first command", statistics.median(dispatch), p99(dispatch), len(total),
            f"target < 2 ticks = {2 * tick_ms:.1f} ms at {h.parts.cfg.rates.control_hz:g} Hz: median "
            f"x{statistics.median(dispatch) / (2 * tick_ms):.2f}, p99 x{p99(dispatch) / (2 * tick_ms):.2f} of it"),
        Row("deadline misses, policy on", misses, misses, due,
            f"% of ticks missed or overrun ({outcome.loop_summary.split(',')[0]})"),
    ]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--e2e-seconds", type=float, default=15.0, help="length of the end-to-end session")
    p.add_argument("--infer-ms", type=float, default=50.0, help="model time the scripted policy is made to take")
    p.add_argument("--camera-fps", type=float, default=30.0, help="in-process camera rate for the end-to-end part")
    p.add_argument("--no-e2e", action="store_true", help="transport rows only")
