"""The final guard: every rule rejects exactly what it should and names the field; it shares no code."""

from __future__ import annotations

import ast
from pathlib import Path

import numpy as np
import pytest

from runtime.contracts import JointCommand
from runtime.motion.guard import FinalGuard

DT = 0.002
V = np.full(7, 1.0)
A = np.full(7, 10.0)
J = np.full(7, 1000.0)


@pytest.fixture
def guard():
    g = FinalGuard(np.full(7, -2.0), np.full(7, 2.0), V, A, J, DT)
    g.reset(np.zeros(7))
    return g


def cmd(q, dq=None, ddq=None):
    z = np.zeros(7)
    return JointCommand(np.asarray(q, float), z if dq is None else np.asarray(dq, float),
                        z if ddq is None else np.asarray(ddq, float), 0.0)


def test_accepts_a_consistent_stream(guard):
    q, dq, ddq = np.zeros(7), np.zeros(7), np.zeros(7)
    jerk = J * 0.5
    for _ in range(50):
        ddq_n = np.clip(ddq + jerk * DT, -A, A)
        dq_n = np.clip(dq + ddq_n * DT, -V, V)
        q = q + dq_n * DT
        dq, ddq = dq_n, ddq_n
        assert guard.check(cmd(q, dq, ddq)) is None
    assert guard.violations == 0 and guard.checked == 50


@pytest.mark.parametrize("field", ["q", "dq", "ddq"])
@pytest.mark.parametrize("value", [np.nan, np.inf, -np.inf])
def test_non_finite(guard, field, value):
    arrays = {"q": np.zeros(7), "dq": np.zeros(7), "ddq": np.zeros(7)}
    arrays[field][3] = value
    why = guard.check(cmd(arrays["q"], arrays["dq"], arrays["ddq"]))
    assert why is not None and f"command.{field}[3]" in why and "not finite" in why


def test_wrong_shape(guard):
    assert "7 numbers" in guard.check(cmd(np.zeros(6)))


def test_outside_joint_range(guard):
    g = FinalGuard(np.full(7, -2.0), np.full(7, 2.0), V, A, J, DT)
    g.reset(np.full(7, 1.999))
    why = g.check(cmd(np.full(7, 2.0005)))
    assert "command.q[0]" in why and "joint range" in why


def test_velocity_and_acceleration_bounds(guard):
    assert "velocity limit" in guard.check(cmd(np.zeros(7), dq=np.full(7, 1.01)))
    assert "acceleration limit" in guard.check(cmd(np.zeros(7), ddq=np.full(7, 10.5)))


def test_steps_between_commands(guard):
    step = V[0] * DT
    assert "changed by" in guard.check(cmd(np.full(7, 1.1 * step)))
    assert guard.check(cmd(np.full(7, 0.9 * step), dq=np.full(7, 0.01), ddq=np.full(7, 0.01))) is None
    # velocity jump above a dt
    why = guard.check(cmd(np.full(7, 0.9 * step) + 0.9 * step, dq=np.full(7, 0.01 + 1.5 * A[0] * DT), ddq=np.full(7, 0.01)))
    assert "command.dq" in why and "changed by" in why
    # acceleration jump above j dt
    why = guard.check(cmd(np.full(7, 1.8 * step), dq=np.full(7, 0.01), ddq=np.full(7, 0.01 + 1.5 * J[0] * DT)))
    assert "command.ddq" in why and "changed by" in why


def test_a_rejected_command_does_not_become_the_reference(guard):
    guard.check(cmd(np.full(7, 0.5)))
    assert np.array_equal(guard.last_good[0], np.zeros(7))


def test_guard_is_independent_of_the_other_layers():
    """The guard's module imports nothing from the motion core (no shared helpers for the check itself)."""
    src = Path(__file__).resolve().parents[2] / "runtime" / "motion" / "guard.py"
    tree = ast.parse(src.read_text())
    imported = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.ImportFrom):
            imported.add(node.module or "")
        elif isinstance(node, ast.Import):
            imported.update(a.name for a in node.names)
    assert not any(m.startswith("runtime.motion") for m in imported), imported
    assert imported <= {"__future__", "math", "numpy", "runtime.contracts"}
