"""The reaction table (runtime/motion/reactions.py) and the stage timing wrappers (runtime/motion/timing.py).

* every event a hostile controller run logs carries its kind's reaction and layer from the table;
* a verdict of a kind the table lacks is refused when it is made;
* ``stronger`` orders reactions mildest to strongest (a watchdog escalates, never steps back);
* ``carry_out`` gives the controller the command the table names (HOLD, BRAKE, ESTOP; nothing for CLAMP / REJECT);
* the ``with`` wrappers time the stages as the StageTimer wants: laps tile a run, a skipped stage takes no time, a
  policy step that is rejected (or an exception) leaves no sample.
"""

from __future__ import annotations

import numpy as np
import pytest

from runtime.contracts import JointState, SafetyAction
from runtime.motion import timing
from runtime.motion.controller import MotionController
from runtime.motion.ik import home_configuration
from runtime.motion.reactions import REACTIONS, Verdict, carry_out, stronger
from runtime.motion.timing import StageTimer


def test_every_logged_event_follows_the_table(configs, kinematics, t_base_cam):
    cfg = configs["realman_sim"]
    c = MotionController(cfg, kinematics["realman_sim"], t_base_cam if cfg.policy.action_frame == "camera" else None)
    q = home_configuration(cfg)
    c.reset(JointState(q, np.zeros(7), 0.0))
    rng = np.random.default_rng(3)
    t = 0.0
    for k in range(600):
        t += c.dt
        if k % 20 == 0:
            d = rng.normal(0.0, 0.2, 6)  # far over the step caps and the lead bound, out of the workspace
            if k % 60 == 0:
                d[2] = np.nan
            c.apply_action(d if k % 100 else np.zeros(3), t)
        if k == 300:
            c.brake("test brake", t=t)
        bad = k in (150, 151)  # a stale state: the watchdog brakes
        q = c.tick(JointState(q, np.zeros(7), t - (1.0 if bad else 0.0)), t).q
    seen = {e.kind for e in c.events.events}
    assert {"non_finite_action", "bad_action_shape", "delta_capped", "stale_joint_state", "brake"} <= seen, seen
    for e in c.events.events:
        rule = REACTIONS[e.kind]
        assert (e.action, e.layer) == (rule.reaction, rule.layer), e


def test_a_kind_without_a_reaction_is_refused():
    with pytest.raises(KeyError, match="no reaction"):
        Verdict("made_up_problem", "nobody said what to do")
    v = Verdict("filter_infeasible", "bounds contradict")
    assert (v.reaction, v.layer) == (SafetyAction.BRAKE, "filter")
    e = v.event(1.5)
    assert (e.kind, e.detail, e.t, e.action, e.layer) == ("filter_infeasible", "bounds contradict", 1.5,
                                                          SafetyAction.BRAKE, "filter")


def test_reactions_escalate_only():
    assert stronger(SafetyAction.HOLD, None) and stronger(SafetyAction.BRAKE, SafetyAction.HOLD)
    assert not stronger(SafetyAction.HOLD, SafetyAction.HOLD)
    assert not stronger(SafetyAction.HOLD, SafetyAction.BRAKE)
    assert stronger(SafetyAction.ESTOP, SafetyAction.BRAKE) and not stronger(SafetyAction.CLAMP, SafetyAction.REJECT)


class Commands:
    """A stand-in for MotionController's commands: records what it was asked."""

    def __init__(self) -> None:
        self.calls: list[tuple] = []

    def hold(self, reason, t=None):
        self.calls.append(("hold", reason, t))

    def brake(self, reason, t=None):
        self.calls.append(("brake", reason, t))

    def estop(self, reason, t=None):
        self.calls.append(("estop", reason, t))


@pytest.mark.parametrize("kind, command", [("action_stale", "hold"), ("action_timeout", "brake"),
                                           ("loop_overrun", "brake"), ("guard_hold", "estop"),
                                           ("non_finite_action", None), ("target_lead", None)])
def test_carry_out_gives_the_tables_command(kind, command):
    m = Commands()
    carry_out(m, kind, "why", 2.0)
    assert m.calls == ([] if command is None else [(command, "why", 2.0)])


class SteppedClock:
    """perf_counter_ns for the timer: every read is 1 ns after the last one; `work(ns)` is a stage's own time.
    A test of what the laps add up to must not hang on the machine's scheduling (a preempted read was 22 us)."""

    def __init__(self) -> None:
        self.ns = 0

    def __call__(self) -> int:
        self.ns += 1
        return self.ns

    def work(self, ns: int) -> None:
        self.ns += ns


def test_laps_tile_the_tick_and_a_skipped_stage_takes_no_time(monkeypatch):
    clock = SteppedClock()
    monkeypatch.setattr(timing, "perf_counter_ns", clock)
    tm = StageTimer(capacity=8)
    laps = tm.tick_laps()
    with laps:
        with laps.ik:
            clock.work(5000)
        laps.filter.skip()
        with laps.ruckig:
            clock.work(7000)
    assert tm.count("tick") == 1
    ik, fi, ru, gu, tick = (float(tm.samples_us(s)[0]) for s in ("ik", "filter", "ruckig", "guard", "tick"))
    # each stage is its work and the one read that ends it; the skipped filter is that read alone
    assert (ik, fi, ru, gu) == pytest.approx((5.001, 0.001, 7.001, 0.001), abs=1e-9)
    assert ik + fi + ru + gu == pytest.approx(tick, abs=1e-9)
    with pytest.raises(ZeroDivisionError), laps:
        1 / 0
    assert tm.count("tick") == 1  # a tick that raised is not recorded


def test_a_step_without_its_last_stage_is_not_recorded():
    tm = StageTimer(capacity=8)
    step, timed = tm.step_laps(), tm.timed("stop_check")
    with step:
        pass  # rejected before its stages
    assert tm.count("frames") == tm.count("target") == 0
    with step:
        with step.frames:
            pass
        with step.target:
            pass
    assert tm.count("frames") == tm.count("target") == 1
    with timed:
        pass
    assert tm.count("stop_check") == 1
    with pytest.raises(ValueError, match="tick_laps"):
        tm.timed("ik")


def test_a_rejected_action_is_not_timed(configs, kinematics, t_base_cam):
    cfg = configs["franka_sim"]
    c = MotionController(cfg, kinematics["franka_sim"], t_base_cam if cfg.policy.action_frame == "camera" else None)
    c.reset(JointState(home_configuration(cfg), np.zeros(7), 0.0))
    c.apply_action(np.full(6, np.nan), 0.0)
    assert c.timer.count("frames") == 0
    c.apply_action(np.zeros(6), 0.0)
    assert c.timer.count("frames") == c.timer.count("target") == 1
