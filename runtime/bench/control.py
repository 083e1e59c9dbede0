"""`cogact-bench control --robot franka_sim|realman_sim`: motion-core timing and loop deadlines.

Prints, in microseconds (median / p99):
1. per-stage time of ``MotionController.tick`` on a tracking run (kinematic loop: the measured state is the previous
   command): frames + target (per policy step), IK, filter (servo + Jacobian + QP), ruckig, braking check, guard,
   whole tick; for IK every 1, 2 and 5 ticks. IK every tick is also run, in the same run and alternating with it, on
   the motion core of ``--baseline`` (default ``BASELINE_COMMIT``, the code before the tick was optimized; its
   ``runtime/`` is taken from this checkout's git history and run in a subprocess), with the ratio per stage, next
   to the figures issue 15 recorded for that commit; the machine's load average is printed before and after;
2. the safety filter's QP alone with its constraints active, for each backend (osqp, daqp, qpsolvers:osqp,
   qpsolvers:daqp), with the ratio to osqp;
3. the placo IK step with and without the self-collision constraint;
4. the real-time loop running the controller at 500 Hz and 1 kHz for ``--seconds`` each, plain and with the
   real-time settings (runtime/motion/realtime_setup.py), alone and next to ``--loads`` CPU-bound processes:
   achieved rate, missed deadlines and overruns, start-time error p50 / p99.
Timings depend on the machine's load: compare only numbers printed by the same run.
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tarfile
import tempfile
import time
from io import BytesIO
from pathlib import Path

import numpy as np

from runtime import child_process
from runtime.bench.machine import load_average as averages
from runtime.contracts import JointState
from runtime.motion.realtime_setup import RealtimeSettings, enter_realtime, leave_realtime
from runtime.motion.rt_loop import RealTimeLoop

#: the motion core before the control tick was optimized (issue 15, item 3)
BASELINE_COMMIT = "b52179f"
#: the whole tick (IK every tick) at BASELINE_COMMIT as issue 15 recorded it, on both sim arms
BASELINE_RECORDED = "tick median 143-147 us, p99 238-247 us (franka_sim and realman_sim, IK every tick)"
#: the middles of those ranges (median, p99; us): the scale issue 15's targets (median < 100, p99 < 250) were set on
BASELINE_RECORDED_TICK_US = (145.0, 242.5)
STAGE_NAMES = ("frames", "target", "ik", "filter", "ruckig", "stop_check", "guard", "tick")


def _us(a) -> str:
    a = np.asarray(a, dtype=float)
    if a.size == 0:
        return "      -"
    return f"{np.median(a):7.1f} / {np.percentile(a, 99):7.1f}"


def _deltas(i: int) -> np.ndarray:
    return np.array([0.01 * np.cos(0.4 * i), 0.01 * np.sin(0.4 * i), 0.004 * np.cos(0.8 * i), 0.0, 0.0,
                     0.03 * np.sin(0.3 * i)])


def _controller(cfg, kin, **kw):
    from runtime.motion.controller import MotionController  # placo: loaded once the command line is read

    t_bc = None
    if cfg.policy.action_frame == "camera":
        t_bc = np.eye(4)
        t_bc[:3, :3] = [[0, -1, 0], [-1, 0, 0], [0, 0, -1]]  # looking down; any rotation serves for timing
    return MotionController(cfg, kin, t_bc, **kw)


def run_tracking(cfg, kin, ticks: int, control_hz: float | None = None, **kw):
    from runtime.motion.ik import home_configuration  # placo: loaded once the command line is read

    ctrl = _controller(cfg, kin, control_hz=control_hz, **kw)
    q = home_configuration(cfg)
    ctrl.reset(JointState(q, np.zeros(7), 0.0))
    steps = max(1, int(round(cfg.rates.policy_period_s / ctrl.dt)))
    t = 0.0
    for k in range(ticks):
        if k % steps == 0:
            ctrl.apply_action(_deltas(k // steps), t)
        t += ctrl.dt
        q = ctrl.tick(JointState(q, np.zeros(7), t), t).q
    return ctrl


def load_average() -> str:
    """The 1, 5 and 15 minute load averages and the CPU count: how busy the machine was while it measured."""
    one, five, fifteen = averages()
    return f"load average {one:.2f} / {five:.2f} / {fifteen:.2f} (1 / 5 / 15 min) on {os.cpu_count()} CPUs"


def baseline_tree(commit: str, dest: str) -> str:
    """Extract ``runtime/`` at ``commit`` from the git history of the checkout this file is in, into ``dest``;
    returns the folder to put on PYTHONPATH. Raises RuntimeError (with git's reason) if that is not possible."""
    root = Path(__file__).resolve().parents[2]
    try:
        out = child_process.run(["git", "-C", str(root), "archive", "--format=tar", commit, "runtime"],
                                capture_output=True, check=True, timeout=60)
    except (OSError, subprocess.SubprocessError) as e:
        why = getattr(e, "stderr", b"") or b""
        raise RuntimeError(f"cannot take runtime/ at {commit} from git: {why.decode().strip() or e}") from None
    with tarfile.open(fileobj=BytesIO(out.stdout)) as tar:
        if hasattr(tarfile, "data_filter"):  # Python >= 3.11.4: refuse links and paths out of dest
            tar.extractall(dest, filter="data")
        else:  # pragma: no cover - git's own archive of this repository
            tar.extractall(dest)
    return dest


#: run in a subprocess on the baseline tree: only the API every version of this module has had (it was
#: runtime/bench_control.py until the benchmarks moved into runtime/bench/)
_BASELINE_RUN = """
import json, sys
import runtime
try:
    from runtime.bench.control import run_tracking
except ImportError:
    from runtime.bench_control import run_tracking
from runtime.config.load import load_robot_config
from runtime.kinematics import ArmKinematics
assert runtime.__file__.startswith(sys.argv[1]), runtime.__file__
cfg = load_robot_config(sys.argv[2]).config
kin = ArmKinematics.from_model(cfg.robot.model)
run_tracking(cfg, kin, int(sys.argv[4]))  # warm-up, as in this process
ctrl = run_tracking(cfg, kin, int(sys.argv[3]))
json.dump({n: ctrl.timer.samples_us(n).tolist() for n in sys.argv[5:]}, sys.stdout)
"""
WARMUP_TICKS = 200


def baseline_samples(tree: str, robot: str, ticks: int) -> dict[str, np.ndarray]:
    """Stage durations (us) of one ``run_tracking`` (IK every tick) on the motion core in ``tree``."""
    env = dict(os.environ, PYTHONPATH=tree)
    args = [tree, robot, str(ticks), str(WARMUP_TICKS), *STAGE_NAMES]
    out = child_process.run([sys.executable, "-c", _BASELINE_RUN, *args],
                            cwd=tree, env=env, capture_output=True, text=True, check=True, timeout=600)
    return {n: np.asarray(v) for n, v in json.loads(out.stdout).items()}


def _ratio(new: np.ndarray, base: np.ndarray) -> str:
    """median and p99 of ``new`` over those of ``base``."""
    if new.size == 0 or base.size == 0:
        return "      -"
    return f"x{np.median(new) / np.median(base):5.2f} / x{np.percentile(new, 99) / np.percentile(base, 99):5.2f}"


def recorded_scale(now: np.ndarray, before: np.ndarray, baseline: str) -> str:
    """The whole tick's median and p99 carried over to the machine issue 15 measured the baseline on: this run's
    ratio to the same-run baseline times the recorded baseline (a machine that runs the baseline slower runs
    everything slower; the targets were set against the recorded figures)."""
    med, p99 = np.median(before), np.percentile(before, 99)
    r_med, r_p99 = np.median(now) / med, np.percentile(now, 99) / p99
    rec_med, rec_p99 = BASELINE_RECORDED_TICK_US
    return (f"on the recorded machine's scale: tick median {r_med * rec_med:.0f} us, p99 {r_p99 * rec_p99:.0f} us "
            f"(= ratio x {rec_med:g} / {rec_p99:g}; this machine ran {baseline[:8]} at {med:.0f} / {p99:.0f} us)")


def _row(ik_every: int | str, code: str, cells, note: str = "") -> None:
    print(f"   {ik_every!s:>8} {code:<8}" + "".join(f"{c:>19}" for c in cells) + (f"   {note}" if note else ""))


def _pooled(runs: dict[str, list[np.ndarray]]) -> dict[str, np.ndarray]:
    return {n: np.concatenate(v) if v else np.zeros(0) for n, v in runs.items()}


def stage_table(cfg, kin, ticks: int, baseline: str | None = BASELINE_COMMIT, rounds: int = 3,
                robot: str | None = None) -> None:
    """Section 1. With ``baseline`` (a commit), IK every tick runs ``rounds`` times on the baseline's motion core
    (``robot``: the name or absolute YAML path it loads) and on this one, alternating so that both see the same
    load; each row pools its rounds."""
    print(f"\n1. controller stages, {ticks} ticks at {cfg.rates.control_hz:.0f} Hz (median / p99, us); "
          f"{load_average()}")
    _row("ik_every", "code", STAGE_NAMES)
    base: dict[str, list[np.ndarray]] = {n: [] for n in STAGE_NAMES}
    new: dict[str, list[np.ndarray]] = {n: [] for n in STAGE_NAMES}
    qp = 0
    run_tracking(cfg, kin, WARMUP_TICKS)
    with tempfile.TemporaryDirectory(prefix="cogact-bench-baseline-") as tmp:
        tree, why_not = None, "none asked for"
        if baseline:
            try:
                tree = baseline_tree(baseline, tmp)
            except RuntimeError as e:
                why_not = str(e)
        for _ in range(rounds if tree else 1):
            if tree:
                try:
                    for n, a in baseline_samples(tree, robot or cfg.name, ticks).items():
                        base[n].append(a)
                except (subprocess.SubprocessError, ValueError) as e:
                    tree, why_not = None, f"the {baseline} run failed: {getattr(e, 'stderr', '') or e}"[-400:]
                    base = {n: [] for n in STAGE_NAMES}
            ctrl = run_tracking(cfg, kin, ticks)
            qp += ctrl.filter.qp_solves
            for n in STAGE_NAMES:
                new[n].append(ctrl.timer.samples_us(n))
    before, now = _pooled(base), _pooled(new)
    runs = len(new["tick"])
    if tree:
        _row(1, baseline[:8], [_us(before[n]) for n in STAGE_NAMES], "before (same run, in a subprocess)")
    _row(1, "now", [_us(now[n]) for n in STAGE_NAMES], f"QP ran on {100.0 * qp / (runs * ticks):.1f} % of ticks")
    if tree:
        _row(1, "ratio", [_ratio(now[n], before[n]) for n in STAGE_NAMES], "now / before (median / p99)")
        print(f"   (IK every tick: {runs} runs of {ticks} ticks on each motion core, alternating)")
        if BASELINE_COMMIT.startswith(baseline) or baseline.startswith(BASELINE_COMMIT):  # the recorded commit
            print("   " + recorded_scale(now["tick"], before["tick"], baseline))
    else:
        print(f"   (no same-run baseline: {why_not})")
    print(f"   {BASELINE_COMMIT} as recorded in issue 15: {BASELINE_RECORDED}")
    for n_ik in (2, 5):
        ctrl = run_tracking(cfg, kin, ticks, ik_every=n_ik)
        _row(n_ik, "now", [_us(ctrl.timer.samples_us(n)) for n in STAGE_NAMES],
             f"QP ran on {100.0 * ctrl.filter.qp_solves / ticks:.1f} % of ticks")
    print("   (frames/target: per policy step; ik: goal interpolation + one placo QP step (0 on skipped ticks);")
    print("    filter: servo velocity + TCP Jacobian + QP; ruckig: one update; stop_check: brake trajectory + FK)")
    print(f"   {load_average()}")


def filter_table(cfg, kin, n: int) -> None:
    from runtime.motion.ik import home_configuration  # placo: loaded once the command line is read
    from runtime.motion.safety_filter import FilterLimits, SafetyFilter  # scipy: likewise

    import warnings

    warnings.filterwarnings("ignore", module="qpsolvers")  # conversion / status warnings of the generic route
    print(f"\n2. safety-filter solve with the TCP rows active (the QP runs), {n} solves (median / p99, us)")
    q = home_configuration(cfg)
    T, J = kin.fk_and_jacobian(q)
    rng = np.random.default_rng(0)
    Jp = np.linalg.pinv(J[:3])
    # TCP velocities far above the speed cap, so the TCP rows bind and the QP runs (no clip shortcut)
    problems = []
    for _ in range(n):
        u = rng.normal(size=3)
        problems.append((Jp @ (2.0 * u / np.linalg.norm(u)) + rng.normal(size=7) * 0.1, None))
    base = None
    for solver in ("osqp", "daqp", "qpsolvers:osqp", "qpsolvers:daqp"):
        f = SafetyFilter(FilterLimits.from_config(cfg, 1.0 / cfg.rates.control_hz), solver)
        times, feasible = [], 0
        for v_des, _ in problems:
            t0 = time.perf_counter_ns()
            r = f.solve(q, v_des, T[:3, 3], J[:3])  # no rate band: the TCP rows decide
            times.append((time.perf_counter_ns() - t0) / 1e3)
            feasible += r.feasible
        med = float(np.median(times))
        base = base or med
        print(f"   {solver:<16} {_us(times)}   x{med / base:4.2f} of osqp   feasible {feasible}/{n}")


def ik_table(cfg, kin, n: int) -> None:
    from runtime.kinematics import urdf_path  # pinocchio: loaded once the command line is read
    from runtime.motion.ik import PlacoIK, home_configuration  # placo: likewise

    print(f"\n3. placo IK step, {n} solves toward a moving goal (median / p99, us)")
    q0 = home_configuration(cfg)
    T0 = kin.fk(q0)
    for sc in (False, True):
        ik = PlacoIK.from_config(cfg, urdf_path(cfg.robot.model), 1.0 / cfg.rates.control_hz, self_collision=sc)
        q = q0.copy()
        times = []
        for k in range(n):
            T = T0.copy()
            T[0, 3] += 0.03 * np.sin(k * 0.01)
            T[1, 3] += 0.03 * np.cos(k * 0.013) - 0.03
            t0 = time.perf_counter_ns()
            q = ik.solve(T, q).q
            times.append((time.perf_counter_ns() - t0) / 1e3)
        label = f"self-collision on ({len(ik.collision_pairs)} pairs)" if sc else "self-collision off"
        print(f"   {label:<32} {_us(times)}")


def _busy_processes(n: int) -> list:
    """n CPU-bound processes at normal priority: the other work (simulator, policy server) sharing the cores."""
    import sys

    return [child_process.spawn([sys.executable, "-c", "while True: pass"]) for _ in range(n)]


def host_stall_probe(seconds: float, gap_s: float = 0.0005) -> str:
    """A bare spin loop on the clock, no work: every gap > gap_s is time the thread was not running. On a VM this
    is the floor under any loop's deadline misses (the host descheduling the virtual CPU)."""
    clock = time.perf_counter
    end = clock() + seconds
    last = clock()
    gaps = []
    while last < end:
        now = clock()
        if now - last > gap_s:
            gaps.append(now - last)
        last = now
    g = np.asarray(gaps)
    lost_500 = int(sum(int(x // 0.002) for x in g))
    return (f"bare spin loop {seconds:.0f} s: {g.size} gaps > {gap_s * 1e3:.1f} ms, {int((g > 0.002).sum())} > 2 ms, "
            f"max {1e3 * g.max() if g.size else 0.0:.1f} ms, {1e3 * g.sum():.0f} ms not running "
            f"(= {100.0 * lost_500 / (seconds * 500):.2f} % of 500 Hz deadlines lost with no work at all)")


def loop_table(cfg, kin, seconds: float, loads: tuple[int, ...] = (0, 2), priority: int = 80) -> None:
    from runtime.motion.ik import home_configuration  # placo: loaded once the command line is read

    modes = {
        "plain": RealtimeSettings(priority=None, freeze_gc=False, switch_interval_s=None),
        "real-time": RealtimeSettings(priority=priority, freeze_gc=True, lock_memory=True),
    }
    print(f"\n4. real-time loop running the controller, {seconds:.1f} s per row; plain = default scheduler and GC,")
    print(f"   real-time = SCHED_FIFO {priority} + gc.freeze + mlockall + 0.5 ms GIL switch (realtime_setup.py);")
    print("   load = CPU-bound processes at normal priority on the same cores")
    print(f"   host floor: {host_stall_probe(seconds)}")
    for n_load in loads:
        busy = _busy_processes(n_load)
        try:
            for hz in (500.0, 1000.0):
                for mode, settings in modes.items():
                    ctrl = _controller(cfg, kin, control_hz=hz)
                    q = [home_configuration(cfg)]
                    ctrl.reset(JointState(q[0], np.zeros(7), time.perf_counter()))
                    steps = int(round(cfg.rates.policy_period_s * hz))

                    def tick(k: int, t: float) -> None:
                        if k % steps == 0:
                            ctrl.apply_action(_deltas(k // steps), t)
                        q[0] = ctrl.tick(JointState(q[0], np.zeros(7), t), t).q

                    loop = RealTimeLoop(hz, tick, max_consecutive_overruns=cfg.watchdog.max_consecutive_overruns,
                                        on_overruns=lambda why: ctrl.brake(why))
                    rep = enter_realtime(settings)
                    try:
                        st = loop.run(duration_s=seconds)
                    finally:
                        leave_realtime(rep)
                    refused = f"  [refused: {'; '.join(rep.refused)}]" if rep.refused else ""
                    print(f"   load {n_load} {hz:6.0f} Hz {mode:>9}: {st.summary()}{refused}")
        finally:
            for p in busy:
                p.kill()
                p.wait()


def main(argv: list[str]) -> int:
    ap = argparse.ArgumentParser(prog="cogact-bench control", description=__doc__.split("\n")[0])
    ap.add_argument("--robot", default="franka_sim", help="robot YAML name or path (franka_sim, realman_sim, ...)")
    ap.add_argument("--ticks", type=int, default=3000, help="ticks per stage-timing run")
    ap.add_argument("--seconds", type=float, default=3.0, help="seconds of real-time loop per rate")
    ap.add_argument("--skip-loop", action="store_true")
    ap.add_argument("--loads", default="0,2", help="comma-separated numbers of competing CPU-bound processes")
    ap.add_argument("--priority", type=int, default=80, help="SCHED_FIFO priority of the real-time rows")
    ap.add_argument("--baseline", default=BASELINE_COMMIT,
                    help="git commit whose motion core runs beside this one in section 1 ('' for none)")
    ap.add_argument("--rounds", type=int, default=3, help="alternating baseline / current runs in section 1")
    ap.add_argument("--stages-only", action="store_true", help="section 1 only")
    args = ap.parse_args(argv)

    from runtime.config.load import load_robot_config  # fast start: pydantic and yaml load after --help
    from runtime.kinematics import ArmKinematics  # pinocchio: loaded once the command line is read

    cfg = load_robot_config(args.robot).config
    kin = ArmKinematics.from_model(cfg.robot.model)
    print(f"cogact-bench control: {cfg.name} ({cfg.robot.model}), control {cfg.rates.control_hz:.0f} Hz")
    looks_like_path = "/" in args.robot or args.robot.endswith((".yaml", ".yml"))
    robot = str(Path(args.robot).resolve()) if looks_like_path else args.robot  # for the baseline's subprocess
    stage_table(cfg, kin, args.ticks, args.baseline or None, max(1, args.rounds), robot)
    if args.stages_only:
        return 0
    filter_table(cfg, kin, 500)
    ik_table(cfg, kin, 1000)
    if not args.skip_loop:
        loop_table(cfg, kin, args.seconds, tuple(int(x) for x in args.loads.split(",") if x), args.priority)
    return 0
