"""RobotLimits (runtime/limits.py): the arm's limits computed once, and who gets which.

- for every shipped robot YAML it holds exactly what the layers computed from the config before it existed (the
  expressions are restated here as the specification), and the config's derived-limit methods return its arrays;
- the table plane is folded into the box floor, an explicit YAML joint range replaces the vendor's;
- its arrays are read-only copies; the controller hands the margined range to the planning layers, the hard range to
  the guard;
- the command-stream check names the joint, the limit and the command.
"""

from __future__ import annotations

import numpy as np
import pytest
import yaml

from runtime.config import RobotConfig, load_robot_config
from runtime.config.load import ROBOTS_DIR
from runtime.limits import RobotLimits
from runtime.motion.controller import STOP_CHECK_BOX_MARGIN_M, MotionController
from runtime.motion.safety_filter import FilterLimits
from runtime.motion.target import TargetLimits
from runtime.vendor_limits import arm_limits

ARRAYS = ("q_min_hard", "q_max_hard", "q_min", "q_max", "v_max", "a_max", "j_max", "box_min", "box_max")
SHIPPED = sorted(p.stem for p in ROBOTS_DIR.glob("*.yaml"))


def expected(cfg) -> dict[str, np.ndarray]:
    """The limits as the layers derived them from the config before RobotLimits (the specification, restated)."""
    lim, vendor = cfg.limits, arm_limits(cfg.robot.model)
    lo = np.array(lim.q_min if lim.q_min is not None else vendor.q_min, dtype=float)
    hi = np.array(lim.q_max if lim.q_max is not None else vendor.q_max, dtype=float)
    box_min = np.array(lim.workspace.min, dtype=float)
    box_min[2] = max(box_min[2], lim.table_height_m + lim.table_clearance_m)
    m = lim.joint_margin_rad
    return {"q_min_hard": lo, "q_max_hard": hi, "q_min": lo + m, "q_max": hi - m,
            "v_max": vendor.dq_max * lim.velocity_scale, "a_max": vendor.ddq_max * lim.acceleration_scale,
            "j_max": vendor.jerk_max * lim.jerk_scale, "box_min": box_min,
            "box_max": np.array(lim.workspace.max, dtype=float)}


def variant(edit) -> RobotConfig:
    """franka_sim's YAML with ``edit(data["limits"])`` applied, validated by the schema."""
    data = yaml.safe_load((ROBOTS_DIR / "franka_sim.yaml").read_text())
    edit(data["limits"])
    return RobotConfig.model_validate(data)


@pytest.mark.parametrize("robot", SHIPPED)
def test_equals_what_the_layers_computed_for_every_shipped_yaml(robot):
    cfg = load_robot_config(robot).config
    lim = RobotLimits.from_config(cfg)
    for name, want in expected(cfg).items():
        got = getattr(lim, name)
        assert got.dtype == np.float64 and np.array_equal(got, want), name  # bit for bit
    s = cfg.limits
    assert (lim.max_tcp_speed_m_s, lim.max_step_translation_m, lim.max_step_rotation_rad, lim.max_target_lead_m,
            lim.max_target_lead_rad, lim.joint_margin_rad) == (
        s.max_tcp_speed_m_s, s.max_step_translation_m, s.max_step_rotation_rad, s.max_target_lead_m,
        s.max_target_lead_rad, s.joint_margin_rad)
    assert lim.model == cfg.robot.model and lim.dof == 7
    # the old entry points are delegations to it
    lo, hi = cfg.joint_limits()
    assert np.array_equal(lo, lim.q_min) and np.array_equal(hi, lim.q_max)
    assert np.array_equal(cfg.velocity_limits(), lim.v_max)
    assert np.array_equal(cfg.acceleration_limits(), lim.a_max)
    assert np.array_equal(cfg.jerk_limits(), lim.j_max)
    tl, fl = TargetLimits.from_config(cfg), FilterLimits.from_config(cfg, 0.002)
    for box in (tl, fl):
        assert np.array_equal(box.box_min, lim.box_min) and np.array_equal(box.box_max, lim.box_max)
    assert np.array_equal(fl.q_min, lim.q_min) and np.array_equal(fl.q_max, lim.q_max)


def test_the_table_plane_raises_the_box_floor():
    below = RobotLimits.from_config(variant(lambda s: s.update(table_height_m=-0.5)))
    assert below.box_min[2] == 0.005  # franka_sim's workspace.min.z: the table is lower
    raised = RobotLimits.from_config(variant(lambda s: s.update(table_height_m=0.1, table_clearance_m=0.02)))
    assert raised.box_min[2] == 0.1 + 0.02
    assert np.array_equal(raised.box_min[:2], below.box_min[:2]) and np.array_equal(raised.box_max, below.box_max)


def test_an_explicit_yaml_range_replaces_the_vendors():
    vendor = arm_limits(load_robot_config("franka_sim").config.robot.model)
    q_min = (vendor.q_min + 0.2).tolist()
    q_max = (vendor.q_max - 0.3).tolist()
    cfg = variant(lambda s: s.update(q_min=q_min, q_max=q_max, joint_margin_rad=0.04))
    lim = RobotLimits.from_config(cfg)
    assert np.array_equal(lim.q_min_hard, q_min) and np.array_equal(lim.q_max_hard, q_max)
    assert np.array_equal(lim.q_min, np.array(q_min) + 0.04) and np.array_equal(lim.q_max, np.array(q_max) - 0.04)
    only_max = RobotLimits.from_config(variant(lambda s: s.update(q_max=q_max)))
    assert np.array_equal(only_max.q_min_hard, vendor.q_min) and np.array_equal(only_max.q_max_hard, q_max)


def test_arrays_are_read_only_copies():
    cfg = load_robot_config("realman_sim").config
    lim = RobotLimits.from_config(cfg)
    for name in ARRAYS:
        a = getattr(lim, name)
        assert not a.flags.writeable, name
        with pytest.raises(ValueError, match="read-only"):
            a[0] = 0.0
    for a in (*cfg.joint_limits(), cfg.velocity_limits()):
        assert not a.flags.writeable
    # built from arrays of the caller's: copies, so the caller cannot change them afterwards
    source = {name: np.array(getattr(lim, name)) for name in ARRAYS}
    fields = {**lim.__dict__, **source}
    copy = RobotLimits(**fields)
    source["v_max"][:] = 1e9
    assert np.array_equal(copy.v_max, lim.v_max) and not copy.v_max.flags.writeable
    with pytest.raises(AttributeError):
        lim.v_max = source["v_max"]  # frozen


@pytest.mark.parametrize("robot", ["franka_sim", "realman_sim"])
def test_the_controller_gives_the_margined_range_to_the_planners_and_the_hard_range_to_the_guard(
        configs, kinematics, t_base_cam, robot):
    cfg = configs[robot]
    ctrl = MotionController(cfg, kinematics[robot], t_base_cam if cfg.policy.action_frame == "camera" else None)
    lim = ctrl.limits
    assert np.array_equal(lim.q_min, RobotLimits.from_config(cfg).q_min)
    assert ctrl.target.limits.box_min is lim.box_min and ctrl.target.limits.box_max is lim.box_max
    f = ctrl.filter.limits
    assert f.q_min is lim.q_min and f.q_max is lim.q_max and f.box_min is lim.box_min and f.v_max is lim.v_max
    for q_min, q_max in ((ctrl.ik.q_min, ctrl.ik.q_max), (ctrl.stop_check.q_min, ctrl.stop_check.q_max)):
        assert np.array_equal(q_min, lim.q_min) and np.array_equal(q_max, lim.q_max)
    assert np.array_equal(ctrl.stop_check.box_min, lim.box_min + STOP_CHECK_BOX_MARGIN_M)
    assert np.array_equal(ctrl.stop_check.box_max, lim.box_max - STOP_CHECK_BOX_MARGIN_M)
    assert np.array_equal(ctrl.guard.q_min, lim.q_min_hard) and np.array_equal(ctrl.guard.q_max, lim.q_max_hard)
    for layer in (ctrl.smoother, ctrl.guard):
        assert np.array_equal(layer.v_max, lim.v_max) and np.array_equal(layer.a_max, lim.a_max)
        assert np.array_equal(layer.j_max, lim.j_max)


def stream(lim: RobotLimits, n: int = 20) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """n commands well inside every limit (a slow move from the middle of the range)."""
    mid = 0.5 * (lim.q_min + lim.q_max)
    s = np.linspace(0.0, 1.0, n)[:, None]
    return mid + 0.01 * s, np.tile(0.1 * lim.v_max, (n, 1)), np.tile(0.1 * lim.a_max, (n, 1))


def test_the_command_check_names_the_joint_the_limit_and_the_command():
    lim = RobotLimits.from_config(load_robot_config("franka_sim").config)
    q, dq, ddq = stream(lim)
    assert lim.command_violations(q, dq, ddq, dt=0.004) == []

    q[7, 2] = lim.q_max_hard[2] + 0.01
    (why,) = lim.command_violations(q, dq, ddq)
    assert why.startswith("joint 3 range:") and "at command 7" in why and f"{lim.q_max_hard[2]:.5f}" in why
    q, dq, ddq = stream(lim)
    dq[4, 4] = -1.5 * lim.v_max[4]
    (why,) = lim.command_violations(q, dq, ddq)
    assert why.startswith("joint 5 velocity:") and "at command 4" in why and "1.5000 x" in why
    assert f"{lim.v_max[4]:.5f} rad/s" in why
    q, dq, ddq = stream(lim)
    ddq[9, 0] = 1.2 * lim.a_max[0]
    (why,) = lim.command_violations(q, dq, ddq)
    assert why.startswith("joint 1 acceleration:") and f"{lim.a_max[0]:.5f} rad/s^2" in why
    # the jerk only with the command period: ddq[9] jumps by 1.1 a_max within one tick of 0.1 ms
    jerk = lim.command_violations(q, dq, ddq, dt=1e-4)
    assert len(jerk) == 2 and jerk[1].startswith("joint 1 jerk:") and "from command 8 to 9" in jerk[1]
    assert f"{lim.j_max[0]:.3f} rad/s^3" in jerk[1]
    q, dq, ddq = stream(lim)
    dq[3, 6] = np.nan
    (why,) = lim.command_violations(q, dq, ddq)
    assert why.startswith("non-finite command: dq of joint 7 is nan at command 3")


def test_the_command_check_tolerances_are_the_callers():
    lim = RobotLimits.from_config(load_robot_config("realman_sim").config)
    q, dq, ddq = stream(lim)
    q[0, 1] = lim.q_min_hard[1] - 0.5e-9  # inside the default 1e-9
    dq[1, 2] = lim.v_max[2] * (1 + 0.5e-6)  # inside the default relative 1e-6
    assert lim.command_violations(q, dq, ddq) == []
    strict = lim.command_violations(q, dq, ddq, abs_tol=0.0, rel_tol=0.0)
    assert [w.split(":")[0] for w in strict] == ["joint 2 range", "joint 3 velocity"]
    q, dq, ddq = stream(lim)
    ddq[5:] += 1.04 * lim.j_max * 0.001  # one step of 1.04 j_max at dt = 1 ms
    assert lim.command_violations(q, dq, ddq, dt=0.001) == []  # within the default 5 %
    assert lim.command_violations(q, dq, ddq, dt=0.001, jerk_rel_tol=0.01)[0].startswith("joint 1 jerk")


def test_an_empty_stream_has_no_violations():
    lim = RobotLimits.from_config(load_robot_config("franka_sim").config)
    assert lim.command_violations(np.array([]), np.array([]), np.array([]), dt=0.004) == []
