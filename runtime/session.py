"""One cogact-run session's loop: the control tick, the policy step inside it, watchdogs, e-stop, stopping.

    control tick k (cfg.rates.control_hz, RealTimeLoop):
        e-stop latch -> MotionController.estop / reset_estop           (within one tick of being seen)
        driver.read_state()                                             (ConnectionLost: the link is gone -> end)
        every policy period: policy step (below)
        MotionController.tick(state, t) -> JointCommand -> driver.command()
    policy step (cfg.rates.policy_period_s, 5 Hz):
        the newest chunk's age decides: fresh -> ensembler.action_at(t) -> apply_action(delta), gripper mapping;
        older than watchdog.action_stale_s -> the worker's verdict action_stale; older than watchdog.brake_after_s
        -> action_timeout. The camera's staleness is judged the same way (a frozen camera makes chunks from old
        frames).

What is done about a problem is the reaction table's (runtime/motion/reactions.py): the session logs what it finds
itself (the driver's faults, which end the loop; a non-finite ensembled action, dropped) as verdicts, and carries out
the verdicts found outside the controller - the action watchdog's (hold, then brake) and the loop's overruns (brake) -
with ``carry_out``.

A motion source other than the policy (SessionParts.agent, e.g. the calibration wizard, calibration/session_agent.py)
takes the policy step's place: agent.start() before the loop, agent.step(now, state, motion) every tick before the
motion tick (it may apply_action; it runs in the control thread and must not block), agent.finished() -> (reason,
ExitCode) or None ends the session, agent.abort(reason) when a stop is requested, agent.stop(reason) after the
loop. Everything else (e-stop, watchdogs, driver loss, braking, the driver's stop) is the same as for a policy run.

Stopping (end of task, --duration, Ctrl-C / SIGTERM, quit key): brake along the jerk-limited profile, keep ticking
until the arm is still, then the driver's own stop, then disconnect. The loop never waits for the model.
"""

from __future__ import annotations

import threading
from dataclasses import dataclass, field

import numpy as np

from runtime.contracts import JointState, SafetyAction
from runtime.contracts.clock import Clock
from runtime.contracts.devices import ConnectionLost, DriverError
from runtime.contracts.exit_codes import ExitCode
from runtime.estop import EStopLatch
from runtime.monotonic_clock import MONOTONIC
from runtime.motion.controller import Mode
from runtime.motion.reactions import Verdict, carry_out, stronger
from runtime.motion.realtime_setup import RealtimeSettings, enter_realtime, leave_realtime
from runtime.motion.rt_loop import RealTimeLoop
from runtime.policy_worker import PolicyState, PolicyStatus
from runtime.status_line import RunFigures, StatusPrinter

STILL_RAD_S = 1e-3  # joint speed below which the arm counts as stopped
MAX_BRAKE_S = 3.0
STEP_GRACE = 0.25  # a policy step without a fresh chunk waits this fraction of a period more for one


@dataclass(frozen=True)
class ChunkLatency:
    """When the newest chunk's observation was taken, arrived, was first acted on, and its first command left."""

    t_obs: float
    t_received: float
    t_step: float
    t_command: float

    @property
    def obs_to_command_s(self) -> float:
        return self.t_command - self.t_obs


@dataclass
class SessionOutcome:
    code: ExitCode
    reason: str
    elapsed_s: float
    task_success: bool | None = None
    figures: RunFigures = field(default_factory=RunFigures)
    loop_summary: str = ""


class ControlSession:
    """Runs the loops over already-built parts (see runtime/app.py for how they are built)."""

    def __init__(self, parts, duration_s: float | None = None, status: StatusPrinter | None = None,
                 clock: Clock = MONOTONIC) -> None:
        self.p = parts
        self.clock = clock  # a Clock (runtime/contracts/clock.py): the monotonic one, or simulated time (runtime/sim_time)
        self._now = clock.now
        self.cfg = parts.cfg
        self.duration_s = duration_s
        self.status = status or StatusPrinter(enabled=False)
        self.latch: EStopLatch = parts.estop_latch
        self.period = float(self.cfg.rates.policy_period_s)
        self.figures = RunFigures()
        self._stop_reason: str | None = None
        self._stop_code = ExitCode.TASK_DONE
        self._stopping = False
        self._brake_started = 0.0
        self._fatal: Exception | None = None
        self._next_policy_t = 0.0
        self._t0 = 0.0
        self._stale_reaction: SafetyAction | None = None  # what the action watchdog's verdicts did in this outage
        self._estop_seen = ""  # the first e-stop of the run ("source: reason"), "" when none latched
        self._success_since: float | None = None
        self._task_success: bool | None = None
        self._last_task_check = 0.0
        self._gripper_open: bool | None = None
        self._worker_status: PolicyStatus | None = None
        self._latest_chunk = None  # the newest chunk at the last policy step
        self._last_step_t = float("-inf")
        self.latencies: list[ChunkLatency] = []
        self._measured_chunk = None
        self._lock = threading.Lock()

    # ------------------------------------------------------------------------------------------------ control
    def request_stop(self, reason: str, code: ExitCode) -> None:
        """Thread-safe: ask the loop to brake and end (signals, tests)."""
        with self._lock:
            if self._stop_reason is None:
                self._stop_reason, self._stop_code = reason, code
        if self.p.agent is not None:
            self.p.agent.abort(reason)  # never blocks: a signal handler may be calling

    def _log(self, v: Verdict) -> None:
        """A verdict the session found, in the motion log at the current time (its reaction and layer: the table)."""
        self.p.motion.events.add(v.event(self._now()))

    def _tick(self, k: int, t_k: float) -> bool:
        now = self._now()
        motion = self.p.motion
        stop, reset = self.latch.poll()
        if stop is not None and not motion.status.estop_latched:
            motion.estop(f"{stop.source}: {stop.reason}", t=now)
            if not self._estop_seen:
                self._estop_seen = f"{stop.source}: {stop.reason}"
        elif reset and motion.status.estop_latched:
            motion.reset_estop()
        if self.latch.quit_requested:
            self.request_stop("quit key", ExitCode.INTERRUPTED)
        try:
            state = self.p.driver.read_state()
        except (ConnectionLost, DriverError) as e:
            self._fatal = e
            self._log(Verdict("driver_lost", str(e)))
            return False
        if self.p.recorder is not None:
            self.p.recorder.state(state)
        stepped = False
        if not self._stopping:
            if self.p.agent is not None:
                self.p.agent.step(now, state, motion)
            elif self._policy_step_due(now):
                self._last_step_t = now
                self._next_policy_t = now + self.period
                stepped = self._policy_step(now, state)
            self._check_end(now)
        cmd = motion.tick(state, now)
        try:
            self.p.driver.command(cmd)
        except (ConnectionLost, DriverError) as e:
            self._fatal = e
            self._log(Verdict("driver_command_failed", str(e)))
            return False
        if self.p.recorder is not None:
            self.p.recorder.command(cmd)
        c = self._latest_chunk
        if stepped and c is not None and c is not self._measured_chunk:  # first command from this chunk
            self._measured_chunk = c
            self.latencies.append(ChunkLatency(c.t_obs, c.t_received, now, self._now()))
        self._update_figures(now)
        if self._stopping:
            return not self._arm_still(state, now)
        return True

    def _arm_still(self, state: JointState, now: float) -> bool:
        mode = self.p.motion.status.mode
        settled = mode in (Mode.HOLDING, Mode.STOPPED) and float(np.max(np.abs(state.dq))) < 50 * STILL_RAD_S
        return settled or now - self._brake_started > MAX_BRAKE_S

    def _check_end(self, now: float) -> None:
        if self.p.agent is not None:
            done = self.p.agent.finished()
            if done is not None:
                self.request_stop(*done)
        if self.duration_s is not None and now - self._t0 >= self.duration_s:
            failed = self.p.task_checker is not None and not self._task_success
            self.request_stop(f"duration {self.duration_s:g} s elapsed", ExitCode.TASK_FAILED if failed else ExitCode.TASK_DONE)
        if self.p.task_checker is not None and now - self._last_task_check > 0.25:
            self._last_task_check = now
            ok, detail = self.p.task_checker()
            self.figures.task = detail
            if ok:
                self._success_since = self._success_since or now
                if now - self._success_since > 0.5:  # stays done for half a second
                    self._task_success = True
                    self.request_stop("task completed", ExitCode.TASK_DONE)
            else:
                self._success_since = None
        with self._lock:
            ending = self._stop_reason
        if ending is not None and not self._stopping:
            self._stopping = True
            self._brake_started = now
            self.p.motion.brake(f"session ending: {ending}", t=now)

    # ------------------------------------------------------------------------------------------------ policy step
    def _policy_step_due(self, now: float) -> bool:
        """Phase-locked to chunk arrival: a fresh chunk is acted on at the next tick (not up to a period later),
        while steps stay at least half a period apart (one action = one period). Without a fresh chunk the step
        comes STEP_GRACE of a period late: a chunk that arrives a little after its period (jitter of the round trip
        or the model) is then still acted on at once. Without the grace the timer step wins that race, and the
        chunk waits half a period for the next step (measured: chunk -> first command p99 107 ms at 250 Hz)."""
        if now >= self._next_policy_t + STEP_GRACE * self.period:
            return True
        newest = self.p.ensembler.window.newest()
        fresh = newest is not None and newest is not self._latest_chunk
        return fresh and now - self._last_step_t >= 0.5 * self.period

    def _policy_step(self, now: float, state: JointState) -> bool:
        """One policy step; True when an action was applied. The worker's status (runtime/policy_worker.py) says
        whether chunks are fresh; it logs its verdicts itself (action_stale, action_timeout, camera_stale) into the
        motion log. A stale verdict is carried out once, and again only when it escalates (hold, then brake)."""
        motion = self.p.motion
        st = self.p.worker.status(now)
        self._worker_status = st
        stale = st.verdict
        if stale is not None:
            if stronger(stale.reaction, self._stale_reaction):
                self._stale_reaction = stale.reaction
                carry_out(motion, stale.kind, stale.detail, now)
            return False
        if st.state == PolicyState.WAITING:
            return False
        self._stale_reaction = None
        newest = self.p.ensembler.window.newest()
        action = self.p.ensembler.action_at(now)
        # the newest chunk of the rows just combined: the worker adds chunks from its thread, so a chunk can arrive
        # between the two reads, and the action (its record, its latency) must name the chunk it came from
        rows = self.p.ensembler.last_rows
        self._latest_chunk = rows[-1].chunk if rows else newest
        if action is None:
            return False
        if not np.all(np.isfinite(action)):
            self._log(Verdict("non_finite_action", f"ensembled action {action.tolist()}"))  # REJECT: dropped
            return False
        motion.apply_action(np.asarray(action[:6], dtype=float), now)
        decision = self.p.gripper_mapper.step(float(action[6]))
        if decision.changed or self._gripper_open is None:
            self._gripper_open = decision.is_open
            force = None if decision.is_open else self.cfg.gripper.grasp_force_n
            self.p.gripper.request(decision.opening, force)
        if self.p.recorder is not None:  # the image of this action is the frame its newest chunk came from
            self.p.recorder.action(now, action, float("nan") if self._latest_chunk is None else self._latest_chunk.t_obs)
            pose = np.eye(4)
            pose[:3, :3], pose[:3, 3] = motion.target.R, motion.target.p
            self.p.recorder.target(now, pose)
        return True

    def _update_figures(self, now: float) -> None:
        f = self.figures
        ws = self._worker_status
        if ws is not None:
            f.policy_hz, f.infer_ms = ws.policy_hz, ws.infer_ms_median
        f.mode = self.p.motion.status.mode.value
        if self.p.motion.status.estop_latched:
            f.mode = ("E-STOP (press r / publish reset)" if self.cfg.estop.network_reset
                      else "E-STOP (press r or CAN reset)")
        f.safety_events = len(self.p.motion.events)
        if self._loop is not None:
            st = self._loop.stats
            f.control_hz = st.achieved_hz if st.elapsed_s > 0 else 0.0
            f.deadline_misses = st.missed + st.overruns
        self.status.maybe_print(f, now - self._t0)

    # ------------------------------------------------------------------------------------------------ run
    _loop: RealTimeLoop | None = None
    realtime_summary: str = ""

    def _loop_summary(self) -> str:
        return f"{self._loop.stats.summary()}; real-time: {self.realtime_summary}"

    def run(self) -> SessionOutcome:
        p = self.p
        state = p.driver.read_state()
        p.motion.reset(state)
        self._t0 = self._now()
        self._next_policy_t = self._t0
        source = p.agent if p.agent is not None else p.worker
        source.start()
        self._loop = self.clock.make_loop(
            self.cfg.rates.control_hz,
            self._tick,
            max_consecutive_overruns=self.cfg.watchdog.max_consecutive_overruns,
            on_overruns=lambda why: carry_out(p.motion, "loop_overrun", f"control loop overruns: {why}"),
            log=p.motion.events,
        )
        rt = enter_realtime(RealtimeSettings.from_config(self.cfg))
        self.realtime_summary = rt.summary()
        try:
            self._loop.run()
        finally:
            leave_realtime(rt)
            if p.agent is not None:
                p.agent.stop(f"driver: {self._fatal}" if self._fatal is not None else self._stop_reason or "loop ended")
            else:
                p.worker.stop()
            self.status.finish()
        elapsed = self._now() - self._t0
        if self._fatal is not None:
            try:
                p.driver.stop()
            except DriverError:
                pass
            return SessionOutcome(ExitCode.RUNTIME_ERROR, f"driver: {self._fatal}", elapsed, self._task_success, self.figures, self._loop_summary())
        try:
            p.driver.stop()
        except DriverError as e:
            self._log(Verdict("driver_stop_failed", str(e)))
        code, reason = final_exit_code(self._stop_code, self._stop_reason or "loop ended", self._estop_seen,
                                       p.task_checker is not None, bool(self._task_success))
        return SessionOutcome(code, reason, elapsed, self._task_success, self.figures, self._loop_summary())


def final_exit_code(stop_code: ExitCode, reason: str, estop_seen: str, has_task: bool,
                    task_success: bool) -> tuple[ExitCode, str]:
    """How a session that ended without a driver failure exits. A sim task not completed is TASK_FAILED; an e-stop
    that latched at any time during the run is SAFETY_STOP whatever became of the task (even after a reset and a
    completed task); an interrupt stays INTERRUPTED."""
    code = stop_code
    if has_task and code == ExitCode.TASK_DONE and not task_success:
        code = ExitCode.TASK_FAILED
    if estop_seen and code in (ExitCode.TASK_DONE, ExitCode.TASK_FAILED):
        code = ExitCode.SAFETY_STOP
        reason = f"{reason}; an e-stop latched during the run ({estop_seen})"
    return code, reason


def format_summary(outcome: SessionOutcome, events, worker: PolicyStatus) -> str:
    counts: dict[str, int] = {}
    for e in events:
        counts[e.kind] = counts.get(e.kind, 0) + 1
    lines = [
        f"ended: {outcome.reason} (exit {int(outcome.code)} {outcome.code.name}) after {outcome.elapsed_s:.1f} s",
        f"task: {'completed' if outcome.task_success else ('not completed' if outcome.task_success is not None or outcome.figures.task else 'n/a')}"
        + (f" ({outcome.figures.task})" if outcome.figures.task else ""),
        f"policy: {worker.chunks} chunks, {worker.policy_hz:.1f} Hz, round trip median {worker.infer_ms_median:.1f} ms "
        f"(model {worker.server_infer_ms_median:.1f} ms), failures {worker.failures}"
        + (f", last error: {worker.last_error}" if worker.last_error else ""),
        f"control: {outcome.loop_summary}",
        "safety events: " + (", ".join(f"{k} x{v}" for k, v in sorted(counts.items())) if counts else "none"),
    ]
    return "\n".join(lines)

