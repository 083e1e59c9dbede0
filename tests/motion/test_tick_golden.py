"""The control tick's commands are those of the motion core before it was optimized (issue 15, item 3).

``tick_golden_b52179f.json`` holds every 25th command (q, dq, ddq) of a fixed tracking run on both arms - policy
deltas every step, then a push through the workspace box's top face (the filter's workspace rows and its QP act) -
as commit b52179f computed them. The optimized tick must reproduce them: on the machine that recorded them it does so
bit for bit; the tolerance only allows for another CPU's or BLAS's rounding. Regenerate (only for an intended change
of behaviour) by running this file with an old tree first on the path:

    PYTHONPATH=<runtime/ of the commit> python tests/motion/test_tick_golden.py tests/motion/tick_golden_b52179f.json
"""

from __future__ import annotations

import json
import math
import sys
from pathlib import Path

import numpy as np
import pytest

GOLDEN = Path(__file__).with_name("tick_golden_b52179f.json")
#: the control rate and length of each arm's run (the motion tests' rates, tests/motion/conftest.py)
RUNS = {"franka_sim": (500.0, 1500), "realman_sim": (100.0, 400)}
EVERY = 25
TOL = 1e-9


def delta(step: int, push_from: int) -> np.ndarray:
    """The policy delta of one step: a slow wobble, then straight up (through the box's top face) from push_from."""
    if step >= push_from:
        return np.array([0.0, 0.0, 0.02, 0.0, 0.0, 0.0])
    return np.array([0.01 * math.cos(0.4 * step), 0.01 * math.sin(0.4 * step), 0.004 * math.cos(0.8 * step),
                     0.0, 0.0, 0.03 * math.sin(0.3 * step)])


def run(robot: str) -> tuple[np.ndarray, int]:
    """The sampled command stream (rows: tick, then q, dq, ddq) and how many ticks ran the filter's QP."""
    from runtime.config.load import load_robot_config
    from runtime.contracts import JointState
    from runtime.kinematics import ArmKinematics
    from runtime.motion.controller import MotionController
    from runtime.motion.ik import home_configuration

    hz, ticks = RUNS[robot]
    cfg = load_robot_config(robot).config
    cfg = cfg.model_copy(update={"rates": cfg.rates.model_copy(update={"control_hz": hz})})
    t_bc = None
    if cfg.policy.action_frame == "camera":
        t_bc = np.eye(4)
        t_bc[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]
    ctrl = MotionController(cfg, ArmKinematics.from_model(cfg.robot.model), t_bc)
    q = home_configuration(cfg)
    ctrl.reset(JointState(q, np.zeros(7), 0.0))
    steps = int(round(cfg.rates.policy_period_s * hz))
    n_steps = ticks // steps
    rows = []
    t = 0.0
    for k in range(ticks):
        if k % steps == 0:
            ctrl.apply_action(delta(k // steps, push_from=n_steps // 2), t)
        t += ctrl.dt
        cmd = ctrl.tick(JointState(q, np.zeros(7), t), t)
        q = cmd.q
        if k % EVERY == 0 or k == ticks - 1:
            rows.append(np.concatenate([[k], cmd.q, cmd.dq, cmd.ddq]))
    return np.array(rows), ctrl.filter.qp_solves


@pytest.mark.parametrize("robot", sorted(RUNS))
def test_commands_match_the_recorded_stream(robot):
    golden = json.loads(GOLDEN.read_text())[robot]
    rows, qp_solves = run(robot)
    expected = np.array(golden["rows"])
    assert rows.shape == expected.shape
    assert np.array_equal(rows[:, 0], expected[:, 0])
    err = float(np.max(np.abs(rows[:, 1:] - expected[:, 1:])))
    assert err <= TOL, f"{robot}: commands differ from the recorded stream by up to {err:.3e}"
    assert qp_solves == golden["qp_solves"]


def test_the_recorded_run_exercises_the_workspace_rows():
    golden = json.loads(GOLDEN.read_text())
    assert all(golden[r]["qp_solves"] > 0 for r in RUNS)


if __name__ == "__main__":
    out = {}
    for name in sorted(RUNS):
        r, n_qp = run(name)
        out[name] = {"rows": r.tolist(), "qp_solves": n_qp}
    import runtime

    print(f"recorded with {runtime.__file__}", file=sys.stderr)
    Path(sys.argv[1]).write_text(json.dumps(out))
