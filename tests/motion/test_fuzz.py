"""FUZZ: 10,000 control ticks of hostile input on both arms; the command stream must stay inside every limit.

Per policy step (every cfg.rates.policy_period_s) the fuzzer sends one of: a plausible delta, a huge delta, NaN or inf
entries, a wrong shape, or a run of deltas that push the target far outside the workspace; between steps it
sometimes passes a stale or non-finite joint state, or calls hold / brake / e-stop (+ reset). From the recorded
command stream it checks: finite, inside the joint range (and how deep into the margin), velocity, acceleration and
jerk (finite differences and the command's own dq / ddq), and the TCP inside the workspace box; and that every
rejected input shows up as a SafetyEvent.

Two variants per arm: the kinematic loop (the measured state is the previous command; 10,000 ticks) and the MuJoCo
arm through the in-process driver (physics at the command period, 10,000 ticks; the TCP is measured in the
simulation).
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime.contracts import JointState, SafetyAction
from runtime.limits import RobotLimits
from runtime.motion.controller import MotionController, Mode
from runtime.motion.ik import home_configuration

from_scene = {"franka_sim": "franka_table", "realman_sim": "realman_table"}
TICKS = 10_000
MUJOCO_TICKS = TICKS  # about 5 s per arm: physics at the command period costs about as much as the controller
MEASURED_TOL_M = 0.010
TOL = 1e-3  # relative, for rounding in the finite differences


class Fuzzer:
    def __init__(self, rng: np.random.Generator) -> None:
        self.rng = rng
        self.push = None  # a direction pushed for several steps
        self.push_left = 0
        self.bad_actions = 0
        self.bad_states = 0

    def action(self):
        r = self.rng.random()
        if self.push_left > 0:
            self.push_left -= 1
            return self.push
        if r < 0.40:
            return np.concatenate([self.rng.normal(0, 0.01, 3), self.rng.normal(0, 0.05, 3)])
        if r < 0.55:
            return self.rng.normal(0, 5.0, 6)  # huge
        if r < 0.70:
            d = self.rng.normal(0, 0.01, 6)
            d[self.rng.integers(0, 6)] = self.rng.choice([np.nan, np.inf, -np.inf])
            self.bad_actions += 1
            return d
        if r < 0.75:
            self.bad_actions += 1
            return np.zeros(int(self.rng.choice([0, 3, 7])))
        # push out of the workspace for a while (along a random direction, plus a wrist twist)
        self.push = np.concatenate([self.rng.normal(0, 1, 3), self.rng.normal(0, 0.2, 3)])
        self.push[:3] *= 0.06 / np.linalg.norm(self.push[:3])
        self.push_left = int(self.rng.integers(3, 10))
        return self.push

    def state(self, q, dq, t):
        r = self.rng.random()
        if r < 0.002:
            self.bad_states += 1
            return JointState(q, dq, t - 0.5)  # stale
        if r < 0.003:
            self.bad_states += 1
            bad = q.copy()
            bad[self.rng.integers(0, 7)] = np.nan
            return JointState(bad, dq, t)
        return JointState(q, dq, t)


def run_fuzz(cfg, kin, t_base_cam, physics: bool, seed: int, ticks: int = TICKS):
    ctrl = MotionController(cfg, kin, t_base_cam if cfg.policy.action_frame == "camera" else None)
    dt = ctrl.dt
    steps_per_action = int(round(cfg.rates.policy_period_s / dt))
    rng = np.random.default_rng(seed)
    fz = Fuzzer(rng)
    if physics:
        from drivers.mujoco_inprocess import MujocoInProcessDriver
        from sim_mocks.world import SimWorld

        world = SimWorld(from_scene[cfg.name], seed)
        drv = MujocoInProcessDriver(world, dt)
        drv.connect()
        s = drv.read_state()
    else:
        s = JointState(home_configuration(cfg), np.zeros(7), 0.0)
    ctrl.reset(s)
    q, dq, t = s.q, s.dq, s.t
    cmds = np.zeros((ticks, 3, 7))
    tcp = np.zeros((ticks, 3))
    estopped = False
    for k in range(ticks):
        t = drv.time if physics else (k + 1) * dt
        if k % steps_per_action == 0 or rng.random() < 0.01:  # the policy step, plus stray calls of a buggy caller
            ctrl.apply_action(fz.action(), t)
            u = rng.random()
            if u < 0.03:
                ctrl.hold("fuzz hold", t)
            elif u < 0.05:
                ctrl.brake("fuzz brake", t=t)
            elif u < 0.06 and not estopped:
                ctrl.estop("fuzz e-stop", t)
                estopped = True
        if estopped and ctrl.status.mode is Mode.STOPPED and rng.random() < 0.05:
            ctrl.reset_estop()
            estopped = False
        if physics:
            s = drv.read_state()
            cmd = ctrl.tick(fz.state(s.q, s.dq, s.t), t)
            drv.command(cmd)
            tcp[k] = world.tcp_pose()[:3, 3]
        else:
            cmd = ctrl.tick(fz.state(q, dq, t), t)
            q, dq = cmd.q, cmd.dq
            tcp[k] = kin.fk(cmd.q)[:3, 3]
        cmds[k] = (cmd.q, cmd.dq, cmd.ddq)
    return ctrl, fz, cmds, tcp


def check_stream(cfg, ctrl, cmds, tcp, kin=None, measured_tol_m: float = 0.0):
    """``tcp``: the TCP per tick (FK of the command, or measured in MuJoCo). With ``kin``, the commanded TCP is
    checked with zero tolerance as well and ``tcp`` (measured) within ``measured_tol_m``."""
    q, dq, ddq = cmds[:, 0], cmds[:, 1], cmds[:, 2]
    dt = ctrl.dt
    lim = RobotLimits.from_config(cfg)
    # finite, the hard range exactly, dq / ddq and the finite-difference jerk within TOL
    bad = lim.command_violations(q, dq, ddq, dt, abs_tol=0.0, rel_tol=TOL, jerk_rel_tol=TOL)
    assert not bad, bad
    intrusion = max(float(np.max(lim.q_min - q)), float(np.max(q - lim.q_max)), 0.0)
    assert intrusion < 0.5 * lim.joint_margin_rad, f"{intrusion:.4f} rad into the margin"
    assert np.all(np.abs(np.diff(q, axis=0)) / dt <= lim.v_max * (1 + TOL)), "finite-difference velocity"
    assert np.all(np.abs(np.diff(dq, axis=0)) / dt <= lim.a_max * (1 + TOL)), "finite-difference acceleration"
    blo, bhi = lim.box_min, lim.box_max
    if kin is not None:
        p_cmd = np.array([kin.fk(qk)[:3, 3] for qk in q])
        out_cmd = np.maximum(blo - p_cmd, p_cmd - bhi).max()
        assert out_cmd <= 0.0, f"commanded TCP {out_cmd * 1e3:.2f} mm outside the workspace box"
    out = np.maximum(blo - tcp, tcp - bhi).max()
    assert out <= measured_tol_m, f"TCP {out * 1e3:.2f} mm outside the workspace box"


def check_events(ctrl, fz):
    ev = ctrl.events.events
    rejected = [e for e in ev if e.kind in ("non_finite_action", "bad_action_shape", "action_while_stopped")]
    assert all(e.action is SafetyAction.REJECT for e in rejected)
    # every bad action was rejected with an event (some more were dropped for arriving while the arm stopped)
    assert sum(e.kind in ("non_finite_action", "bad_action_shape") for e in ev) + sum(
        e.kind == "action_while_stopped" for e in ev) >= fz.bad_actions
    assert sum(e.kind in ("stale_joint_state", "non_finite_state") for e in ev) == fz.bad_states
    assert fz.bad_actions >= 5 and fz.bad_states >= 3
    counts = ctrl.events.counts()
    assert counts.get("delta_capped", 0) > 0
    # the pushes out of the workspace were stopped at the lead bound or the box
    assert counts.get("target_workspace", 0) + counts.get("target_table_plane", 0) + counts.get("target_lead", 0) > 0


@pytest.mark.parametrize("robot", ["franka_sim", "realman_sim"])
def test_fuzz_kinematic(configs, kinematics, t_base_cam, robot):
    ctrl, fz, cmds, tcp = run_fuzz(configs[robot], kinematics[robot], t_base_cam, physics=False, seed=1)
    check_stream(configs[robot], ctrl, cmds, tcp)
    check_events(ctrl, fz)
    assert ctrl.guard.violations == 0


@pytest.mark.parametrize("robot", ["franka_sim", "realman_sim"])
def test_fuzz_mujoco(configs, kinematics, t_base_cam, robot):
    ctrl, fz, cmds, tcp = run_fuzz(configs[robot], kinematics[robot], t_base_cam, physics=True, seed=2,
                                   ticks=MUJOCO_TICKS)
    # commands: zero tolerance. Measured: the simulated servos lag the command when a joint saturates its torque in
    # the fuzzer's violent motions (seen: RM75 joint 2 lagging 0.14 rad, the TCP 9 mm off the command); the
    # controller cannot command that error away, so the measured TCP gets the servo-lag tolerance.
    check_stream(configs[robot], ctrl, cmds, tcp, kin=kinematics[robot], measured_tol_m=MEASURED_TOL_M)
    check_events(ctrl, fz)
