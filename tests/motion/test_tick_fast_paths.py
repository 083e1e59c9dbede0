"""The control tick's shortcuts and caches (issue 15, item 3) give exactly what the computation they replace gives.

* the braking check keeps the command's TCP pose and Jacobian for the next tick's filter: at every tick of a hostile
  run they equal a fresh ``fk_and_jacobian``, and a changed joint vector is never served from the cache;
* the final guard's one-table comparison accepts exactly the commands its rules, written out one by one, accept
  (limits hit exactly, one ulp either side, NaN and inf included);
* the safety filter's "far from every limit / face" shortcuts return what the general bounds return;
* the smoother's released-joint mask cache always leaves ruckig with the newest mask;
* ``ArmKinematics.tcp_positions`` is ``fk(q)[:3, 3]`` row by row (``pose_and_tcp_positions`` adds row 0's
  ``fk_and_jacobian``), and rejects what ``fk`` rejects;
* the IK's skipped kinematics pass (a seed where its robot already stands) changes no step, and its pose errors in
  Python floats are ``pose_error``'s;
* the tick's goal, ``PoseInterpolator.write_at`` (Rodrigues in Python floats), is ``at`` to rounding;
* the stage timer's once-per-tick record keeps every stage's samples, and the mask helpers are ``any`` / ``all``.
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime.contracts import JointCommand, JointState
from runtime.motion.controller import MotionController
from runtime.motion.frames import rotvec_to_matrix
from runtime.motion.guard import FinalGuard
from runtime.motion.ik import home_configuration
from runtime.motion.safety_filter import FilterLimits, SafetyFilter
from runtime.motion.smoothing import JointSmoother
from runtime.motion.target import PoseInterpolator, pose_error
from runtime.motion.timing import StageTimer

ROBOTS = ("franka_sim", "realman_sim")


@pytest.mark.parametrize("robot", ROBOTS)
def test_reused_command_kinematics_equal_a_fresh_computation(configs, kinematics, t_base_cam, robot):
    from tests.motion.test_fuzz import Fuzzer

    cfg, kin = configs[robot], kinematics[robot]
    ctrl = MotionController(cfg, kin, t_base_cam if cfg.policy.action_frame == "camera" else None)
    rng = np.random.default_rng(7)
    fz = Fuzzer(rng)
    q, dq = home_configuration(cfg), np.zeros(7)
    ctrl.reset(JointState(q, dq, 0.0))
    steps = int(round(cfg.rates.policy_period_s / ctrl.dt))
    hits = 0
    for k in range(3000):
        t = (k + 1) * ctrl.dt
        if k % steps == 0:
            ctrl.apply_action(fz.action(), t)
            if rng.random() < 0.05:
                ctrl.brake("test brake", t=t)
        cmd = ctrl.tick(fz.state(q, dq, t), t)
        q, dq = cmd.q, cmd.dq
        sq = ctrl.smoother.q
        cached = ctrl.stop_check.kinematics_of(sq)
        if cached is not None:
            hits += 1
            T, J = kin.fk_and_jacobian(sq.copy())
            assert np.array_equal(cached[0], T) and np.array_equal(cached[1], J)
        moved = sq + 1e-12
        assert ctrl.stop_check.kinematics_of(moved) is None
    assert hits > 2000  # the cache serves most ticks (the braking check runs on every moving tick)


def test_cached_command_kinematics_do_not_follow_an_array_changed_in_place(configs, kinematics):
    cfg, kin = configs["franka_sim"], kinematics["franka_sim"]
    ctrl = MotionController(cfg, kin, np.eye(4) if cfg.policy.action_frame == "camera" else None)
    q = home_configuration(cfg)
    ctrl.reset(JointState(q, np.zeros(7), 0.0))
    ctrl.apply_action(np.array([0.02, 0.0, 0.0, 0.0, 0.0, 0.0]), 0.0)
    for k in range(20):
        cmd = ctrl.tick(JointState(q, np.zeros(7), (k + 1) * ctrl.dt), (k + 1) * ctrl.dt)
        q = cmd.q
    assert ctrl.stop_check.kinematics_of(cmd.q) is not None
    cmd.q[0] += 0.01  # a caller writing into the command it was handed
    assert ctrl.stop_check.kinematics_of(cmd.q) is None


# ------------------------------------------------------------------------------------------------ guard
def guard_rules_accept(g: FinalGuard, cmd: JointCommand, prev) -> bool:
    """The guard's rules one by one, as its docstring states them."""
    q, dq, ddq = cmd.q, cmd.dq, cmd.ddq
    ok = bool(((q >= g._q_lo) & (q <= g._q_hi)).all() and (np.abs(dq) <= g._v).all() and (np.abs(ddq) <= g._a).all())
    if ok and prev is not None:
        pq, pdq, pddq = prev
        ok = bool((np.abs(q - pq) <= g._step_q).all() and (np.abs(dq - pdq) <= g._step_dq).all()
                  and (np.abs(ddq - pddq) <= g._step_ddq).all())
    return ok


def test_guard_table_accepts_exactly_what_its_rules_accept():
    rng = np.random.default_rng(3)
    lo, hi = np.full(7, -2.0), np.full(7, 2.0)
    v, a, j, dt = np.full(7, 1.0), np.full(7, 10.0), np.full(7, 1000.0), 0.002
    edges = FinalGuard(lo, hi, v, a, j, dt)
    specials = [np.nan, np.inf, -np.inf]
    accepted = rejected = 0
    for _ in range(3000):
        g = FinalGuard(lo, hi, v, a, j, dt)
        prev = None
        if rng.random() < 0.9:
            prev = tuple(rng.uniform(-1, 1, 7) * s for s in (1.9, 0.9, 9.0))
            g.reset(*prev)
        base = prev if prev is not None else (np.zeros(7),) * 3
        steps = (edges._step_q, edges._step_dq, edges._step_ddq)
        arrays = [b + rng.uniform(-1.05, 1.05, 7) * s for b, s in zip(base, steps)]
        lows, highs = (edges._q_lo, -edges._v, -edges._a), (edges._q_hi, edges._v, edges._a)
        for arr, bound_lo, bound_hi in zip(arrays, lows, highs):
            i = rng.integers(0, 7)
            pick = rng.random()
            if pick < 0.2:  # a limit exactly, or one ulp either side of it
                edge = bound_hi[i] if rng.random() < 0.5 else bound_lo[i]
                arr[i] = [edge, np.nextafter(edge, np.inf), np.nextafter(edge, -np.inf)][rng.integers(0, 3)]
            elif pick < 0.25:
                arr[i] = specials[rng.integers(0, 3)]
        cmd = JointCommand(arrays[0], arrays[1], arrays[2], 0.0)
        expected = guard_rules_accept(g, cmd, prev)
        assert (g.check(cmd) is None) == expected
        accepted += expected
        rejected += not expected
    assert accepted > 300 and rejected > 300


def test_guard_converts_other_real_dtypes_and_rejects_complex():
    g = FinalGuard(np.full(7, -2.0), np.full(7, 2.0), np.full(7, 1.0), np.full(7, 10.0), np.full(7, 1000.0), 0.002)
    g.reset(np.zeros(7))
    z = np.zeros(7, dtype=np.int64)
    assert g.check(JointCommand(z, z, z, 0.0)) is None
    assert g.check(JointCommand(np.zeros(7, dtype=np.float32), np.zeros(7), np.zeros(7), 0.0)) is None
    why = g.check(JointCommand(np.zeros(7, dtype=complex), np.zeros(7), np.zeros(7), 0.0))
    assert why is not None and "command.q" in why


# ------------------------------------------------------------------------------------------------ filter
def general(f: SafetyFilter) -> SafetyFilter:
    """The same filter with both shortcuts disabled: every tick computes all its joint and TCP bounds."""
    f._d_joint_free = np.full_like(f._d_joint_free, np.inf)
    f._d_tcp_free = np.inf
    f._set_free_thresholds()
    return f


@pytest.mark.parametrize("robot", ROBOTS)
def test_filter_shortcuts_equal_the_general_bounds(configs, kinematics, robot):
    cfg, kin = configs[robot], kinematics[robot]
    dt = 1.0 / cfg.rates.control_hz
    fast = SafetyFilter(FilterLimits.from_config(cfg, dt))
    slow = general(SafetyFilter(FilterLimits.from_config(cfg, dt)))
    rng = np.random.default_rng(11)
    lo, hi = cfg.joint_limits()
    v = cfg.velocity_limits()
    home = home_configuration(cfg)
    shortcuts = 0
    for _ in range(400):
        q = np.clip(home + rng.normal(0, 0.3, 7), lo - 0.01, hi + 0.01)
        if rng.random() < 0.2:  # next to a joint limit
            i = rng.integers(0, 7)
            q[i] = (lo[i] if rng.random() < 0.5 else hi[i]) + rng.normal(0, 0.02)
        T, J = kin.fk_and_jacobian(np.clip(q, kin.q_min, kin.q_max))
        p = T[:3, 3] + (rng.normal(0, 0.05, 3) if rng.random() < 0.3 else 0.0)
        v_des = rng.normal(0, 0.5, 7) * v
        dq_now = rng.normal(0, 0.3, 7) * v if rng.random() < 0.8 else None
        a, b = fast.solve(q, v_des, p, J[:3], dq_now), slow.solve(q, v_des, p, J[:3], dq_now)
        assert np.array_equal(a.v, b.v)
        flags = ("feasible", "modified", "joint_bound_active", "workspace_active", "detail")
        assert [getattr(a, f) for f in flags] == [getattr(b, f) for f in flags]
        assert (a.released is None) == (b.released is None)
        if a.released is not None:
            assert np.array_equal(a.released, b.released)
        d_hi, d_lo = fast._box_hi - p, p - fast._box_lo
        shortcuts += bool((d_hi > fast._d_tcp_free).all() and (d_lo > fast._d_tcp_free).all())
    assert 50 < shortcuts < 400  # both paths ran


# ------------------------------------------------------------------------------------------ smoother, kinematics, timer
def test_released_joint_mask_in_ruckig_is_always_the_newest():
    from ruckig import Synchronization

    s = JointSmoother(0.002, np.full(7, 1.0), np.full(7, 5.0), np.full(7, 200.0))
    s.reset(np.zeros(7))
    masks = [None, np.eye(7, dtype=bool)[2], np.eye(7, dtype=bool)[2], None, np.arange(7) % 2 == 0,
             np.eye(7, dtype=bool)[2], np.zeros(7, dtype=bool), np.eye(7, dtype=bool)[5]]
    for m in masks:
        s.release(m)
        got = s._inp.per_dof_synchronization
        if m is None or not m.any():
            assert got is None
        else:
            assert list(got) == [Synchronization.No if f else Synchronization.Time for f in m]
        s.track_velocity(np.full(7, 0.1))
    s.brake()  # every stop synchronizes all joints again
    assert s._inp.per_dof_synchronization is None


@pytest.mark.parametrize("robot", ROBOTS)
def test_tcp_positions_are_fk_row_by_row(configs, kinematics, robot):
    kin = kinematics[robot]
    rng = np.random.default_rng(5)
    Q = rng.uniform(kin.q_min, kin.q_max, (4, 7))
    P = kin.tcp_positions(Q)
    for q, p in zip(Q, P):
        assert np.array_equal(p, kin.fk(q)[:3, 3])
    T, J, P2 = kin.pose_and_tcp_positions(Q)
    T0, J0 = kin.fk_and_jacobian(Q[0])
    assert np.array_equal(T, T0) and np.array_equal(J, J0) and np.array_equal(P2, P)
    T3, J3, P3 = kin.pose_and_tcp_positions(Q, checked=True)  # the stop check's call: the same numbers, unchecked
    assert np.array_equal(T3, T0) and np.array_equal(J3, J0) and np.array_equal(P3, P)
    Q[2, 3] = np.nan
    with pytest.raises(ValueError, match="finite"):
        kin.tcp_positions(Q)
    with pytest.raises(ValueError, match="finite"):
        kin.pose_and_tcp_positions(Q)
    with pytest.raises(ValueError, match="shape"):
        kin.tcp_positions(Q[:, :6])


def test_stage_timer_keeps_every_stage():
    tm = StageTimer(capacity=8)
    for k in range(12):
        tm.record_tick(0, 1000, 3000 + k, 6000 + k, 10000 + k)
        tm.record("stop_check", 500 + k)
    assert tm.count("tick") == tm.count("ik") == 12 and tm.count("stop_check") == 12
    assert sorted(tm.samples_us("tick")) == [(10000 + k) / 1e3 for k in range(4, 12)]
    assert set(tm.samples_us("ik")) == {1.0}
    assert sorted(tm.samples_us("filter")) == [(2000 + k) / 1e3 for k in range(4, 12)]
    assert tm.summary_us()["guard"][2] == 12
    with pytest.raises(ValueError, match="record_tick"):
        tm.record("tick", 1)
    tm.clear()
    assert tm.samples_us("tick").size == 0 and tm.count("stop_check") == 0


@pytest.mark.parametrize("robot", ROBOTS)
def test_ik_seeded_where_it_stands_equals_a_fresh_kinematics_pass(configs, robot):
    """PlacoIK skips the kinematics pass when the seed is where its robot stands: the steps are those of an IK that
    always recomputes them."""
    from runtime.kinematics import urdf_path
    from runtime.motion.ik import PlacoIK

    cfg = configs[robot]
    fast, full = (PlacoIK.from_config(cfg, urdf_path(cfg.robot.model), 0.002) for _ in range(2))
    q = home_configuration(cfg)
    T = fast.robot.get_T_world_frame(fast.tcp_frame).copy()
    rng = np.random.default_rng(2)
    skipped = 0
    for k in range(300):
        goal = T.copy()
        goal[:3, 3] += 0.05 * np.sin(0.02 * k + np.arange(3))
        seed = q if rng.random() < 0.8 else q + rng.normal(0, 1e-3, 7)  # mostly the last result, bit for bit
        skipped += bool(np.array_equal(seed, fast.q))
        full.set_q(seed)
        a, b = fast.solve(goal, seed), full.solve(goal, seed)
        assert np.array_equal(a.q, b.q)
        report = ("position_error_m", "rotation_error_rad", "flags")
        assert [getattr(a, f) for f in report] == [getattr(b, f) for f in report]
        q = a.q
    assert skipped > 150


def test_vector_helpers_are_any_and_all():
    from runtime.motion.vec import all_true, any_true

    rng = np.random.default_rng(0)
    for shape in [(), (1,), (3,), (7,), (3, 7), (0,), (2, 0)]:
        for _ in range(100):
            m = rng.random(shape) < rng.random()
            assert any_true(m) == bool(m.any()) and all_true(m) == bool(m.all())
    M = rng.random((6, 7)) > 0.5
    for view in (M[::2], M[:, 1:4], M.T):
        assert any_true(view) == bool(view.any()) and all_true(view) == bool(view.all())


def test_the_ticks_goal_is_the_interpolated_pose():
    rng = np.random.default_rng(11)
    ip = PoseInterpolator()
    for _ in range(300):
        R0 = rotvec_to_matrix(rng.normal(size=3))
        R1 = rotvec_to_matrix(rng.normal(size=3) * 10.0 ** rng.uniform(-7, 0.45))  # below and above the Taylor cut
        ip.start(rng.normal(size=3), R0, rng.normal(size=3), R1, 1.0, 0.2)
        for t in (0.9, 1.0, 1.07, 1.2 - 1e-12, 1.2, 1.5):
            T = np.full((4, 4), 7.0)
            ip.write_at(t, T)
            p, R = ip.at(t)
            assert np.allclose(T[:3, :3], R, rtol=0, atol=1e-14) and np.allclose(T[:3, 3], p, rtol=0, atol=1e-14)
            assert (T[3] == 7.0).all()  # the last row is the caller's


@pytest.mark.parametrize("robot", ROBOTS)
def test_the_ik_pose_errors_are_pose_error(configs, robot):
    from runtime.kinematics import urdf_path
    from runtime.motion.ik import PlacoIK

    cfg = configs[robot]
    ik = PlacoIK.from_config(cfg, urdf_path(cfg.robot.model), 0.01)
    q0 = home_configuration(cfg)
    rng = np.random.default_rng(3)
    for _ in range(20):
        T_goal = ik.robot.get_T_world_frame(ik.tcp_frame).copy()
        T_goal[:3, 3] += rng.normal(size=3) * 0.05
        T_goal[:3, :3] = T_goal[:3, :3] @ rotvec_to_matrix(rng.normal(size=3) * 0.3)
        res = ik.solve(T_goal, q0)
        T = ik.robot.get_T_world_frame(ik.tcp_frame)
        ep, er = pose_error(T[:3, 3], T[:3, :3], T_goal[:3, 3], T_goal[:3, :3])
        assert abs(res.position_error_m - ep) < 1e-12 and abs(res.rotation_error_rad - er) < 1e-9
        assert res.flags == tuple(n for n in ("unreachable", "at_joint_limit", "speed_limited", "near_singular")
                                  if getattr(res, n))
