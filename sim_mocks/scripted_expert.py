"""A scripted policy source for simulation: CogACT-format chunks planned from the simulator's object poses.

It implements the same `Policy` protocol as the model (policy/cogact_policy.py), so it is served by the same
PolicyServer (or InProcessPolicyClient) and its chunks take exactly the model's path through the runtime: ensembler,
action frame -> base frame, Cartesian target, IK, safety filter, ruckig, guard, driver. It reads privileged sim state
(sim_mocks/sim_state.py: object poses and the TCP pose in the robot base frame), never the image, so it exists only
in simulation.

Task (sim_mocks/tasks.py's parser): "put the {color} block on the {color} plate", "stack the {color} cup into the
{color} cup", "put the {color} block in the basket". Phase machine, each phase with a TCP goal and a gripper value:

    approach (above the object, open) -> descend (to the grasp point) -> close (dwell) -> lift (carry height)
    -> move (above the place point) -> lower (to the release point) -> release (dwell, open) -> retreat (up) -> done

Transitions are judged on the observed state at the observation time (t_obs); if the object is not in the hand
while carrying, the machine goes back to approach. The close / release dwells count observation time and also wait
for the measured gripper opening (SimState.gripper) to have moved and settled, so the arm never lifts before the
fingers have closed on the object, nor retreats before the hand has opened (a real hand, or franky-sim's, takes a
few tenths of a second). Descending onto the object and lowering onto the target start only once the TCP stands
still above it (SETTLED_SPEED between two observations; a wrist that has stood still there for STUCK_S without
reaching the grasp yaw descends within ROT_STUCK_TOL of it). Lowering ends when the TCP is at the release point, when
the carried object is at its release height over the target (within the task's horizontal tolerance: an arm that
trails its commands cannot always settle within POS_TOL of the TCP goal), or when the arm has stopped short of it
(an IK that cannot reach lower there) with the object a small drop above it.

Each call plans 16 steps ahead from the observed TCP pose through the remaining phases, one policy period per row:
row i is the delta [dx, dy, dz, droll, dpitch, dyaw] from the pose planned for t_obs + i dt to the next one
(translation capped at `max_step_m`, rotation at `max_step_rad` per step), then expressed in the configured action
frame (ActionFrame.from_base: camera with T_base_cam, base, or ee) and rotation convention. The gripper column
(1 = open, 0 = close) is the machine's current phase's for the whole chunk, and the planned motion ends in the
first phase whose end needs the observed state (BOUNDARY: the next phase changes the gripper, or starts from a
standing arm): the gripper changes, and the arm descends, only when the observed state commits the machine to it.
(A chunk that planned "close now, open at the next row" while the arm had not yet reached the release point,
ensembled with the previous chunk's "open" row, gave a gripper value near 0.5 at every step: the hand opened, then
closed on the block again and carried it off.)

Grasps are top-down (TCP z along -z of the base): a block across two faces, a cup by a pinch of its rim wall on
the side facing the arm; the object is released with the same hand-to-object offset over the target.
"""

from __future__ import annotations

import bisect
import enum
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from calibration.for_robot import load_t_base_cam
from runtime.config.load import load_robot_config
from runtime.contracts import ACTION_DIM, CHUNK_LENGTH
from runtime.motion.frames import ActionFrame, matrix_to_rotvec, rotvec_to_matrix
from sim_mocks.scenes.objects import BASKET_HEIGHT, CUP_HEIGHT, CUP_TOP_RADIUS, CUP_WALL, PLATE_THICKNESS, block_centre
from sim_mocks.sim_state import SimState, decode_sim_state
from sim_mocks.tasks import Task, parse_instruction

SCRIPTED_UNNORM_KEY = "sim_scripted"
APPROACH_HEIGHT = 0.10  # m above the grasp point / release point
CARRY_CLEARANCE = 0.06  # m: carry height above the higher of grasp and release (the RM75-B's reach shrinks with z)
CUP_GRASP_BELOW_RIM = 0.02  # fingers this far below a cup's rim
RELEASE_CLEARANCE = {"block_on_plate": 0.012, "block_in_basket": 0.03, "cup_in_cup": 0.03}
POS_TOL, ROT_TOL = 0.008, 0.05  # m, rad: a goal counts as reached
HELD_DISTANCE = 0.045  # m: object this far from where the fingers should hold it = not held
DWELL_STEPS = 3  # policy steps to close / open the gripper (at least; see GRIPPER_* for the measured opening)
# lowering also ends when the carried object's bottom is within POS_TOL above its release height and this close
# (horizontally) to its release spot; half the margin the task's success check leaves
RELEASE_XY_TOL = {"block_on_plate": 0.03, "block_in_basket": 0.03, "cup_in_cup": POS_TOL}
# ... or when the arm has stood still for STUCK_S in the lowering with the object at most this far above its release
# height (the RM75-B's IK cannot reach the table near its base: it stops a few centimetres short)
RELEASE_MAX_DROP = {"block_on_plate": 0.04, "block_in_basket": 0.05, "cup_in_cup": 0.01}
STUCK_S = 1.0  # the TCP has stood still this long: the runtime cannot take it closer (IK / joint limits)
ROT_STUCK_TOL = 0.2  # rad: above the object, a stuck wrist descends with this much yaw error (the fingers square it)
GRIPPER_MOVED = 0.05  # normalized opening: the fingers moved this much since the dwell began (or are this near
GRIPPER_SETTLED = 0.02  # the commanded opening), and changed less than this since the previous observation
GRIPPER_TIMEOUT_S = 3.0  # a dwell waits at most this long for the measured opening (a gripper that does not report)
# descend onto the object / lower onto the target only from a standing start above it: an arm that trails its
# commands (franky-sim below real time, the RM75-B's controller) otherwise carries the approach's speed into the
# descent and sweeps the fingers into the object's side
SETTLED_SPEED = 0.03  # m/s: the TCP moved less than this between two observations


def release_spot(task: Task, target: np.ndarray) -> np.ndarray:
    """Where the carried object's bottom centre goes: RELEASE_CLEARANCE above its support on the target (pose 4x4)."""
    support = {"block_on_plate": PLATE_THICKNESS, "block_in_basket": BASKET_HEIGHT, "cup_in_cup": 0.0}[task.kind]
    return target[:3, 3] + np.array([0.0, 0.0, support + RELEASE_CLEARANCE[task.kind]])


class Phase(enum.IntEnum):
    APPROACH = 0
    DESCEND = 1
    CLOSE = 2
    LIFT = 3
    MOVE = 4
    LOWER = 5
    RELEASE = 6
    RETREAT = 7
    DONE = 8


GRIPPER = {Phase.APPROACH: 1.0, Phase.DESCEND: 1.0, Phase.CLOSE: 0.0, Phase.LIFT: 0.0, Phase.MOVE: 0.0,
           Phase.LOWER: 0.0, Phase.RELEASE: 1.0, Phase.RETREAT: 1.0, Phase.DONE: 1.0}
DWELL = (Phase.CLOSE, Phase.RELEASE)
# Phases whose end only the observed state can commit to (a standing arm, or the next phase changes the gripper):
# a chunk's plan never goes past them, and approaches their goal geometrically (HOLD_GAIN of the remaining distance
# and rotation per row, capped as usual). The runtime starts executing a chunk at the row of its arrival time
# (runtime/ensemble/alignment.py: row 1 once the latency exceeds half a period), so a plan that made the last
# correction in row 0 and then stood still would never get it executed.
BOUNDARY = (Phase.APPROACH, Phase.DESCEND, Phase.MOVE, Phase.LOWER)
HOLD_GAIN = 0.5
CARRYING = (Phase.LIFT, Phase.MOVE, Phase.LOWER)


def top_down(yaw: float) -> np.ndarray:
    """TCP orientation with z along -z_base and x at `yaw` in the table plane: columns x, y = z cross x, z."""
    x = np.array([np.cos(yaw), np.sin(yaw), 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return np.column_stack([x, np.cross(z, x), z])


def tcp_yaw(R: np.ndarray) -> float:
    return float(np.arctan2(R[1, 0], R[0, 0]))


def grasp_yaw(current: float, object_yaw: float, symmetry: float) -> float:
    """Of object_yaw + k * symmetry, the one closest to the current TCP yaw (least wrist rotation)."""
    k = np.round((current - object_yaw) / symmetry)
    return float(object_yaw + k * symmetry)


@dataclass(frozen=True)
class Goals:
    grasp: np.ndarray  # TCP position at the grasp
    grasp_R: np.ndarray
    release: np.ndarray  # TCP position at the release
    carry_z: float


RETRY_AFTER_S = 2.0  # after DONE, wait this long for the sim's verdict before trying again


def judged_failed(state: SimState) -> bool:
    """The sim publishes its task verdict (extra["success"] = {instruction: bool}); absent means unknown."""
    verdict = state.extra.get("success") if state.extra else None
    return bool(verdict) and not all(verdict.values())


class ScriptedPlanner:
    """The phase machine and the 16-step planner (no I/O; see the module docstring)."""

    def __init__(self, frame: ActionFrame, period: float = 0.2, max_step_m: float = 0.025,
                 max_step_rad: float = 0.15) -> None:
        self.frame = frame
        self.period = float(period)
        self.max_step_m = float(max_step_m)
        self.max_step_rad = float(max_step_rad)
        self.phase = Phase.APPROACH
        self._t_phase = float("nan")
        self._task: Task | None = None
        self._forget_grasp()
        self.retries = 0  # times the sim's verdict sent the machine back to APPROACH
        self._g_start = float("nan")  # measured gripper opening when the current phase began
        self._g_prev = float("nan")  # ... at the previous observation
        self._gripper_ready = True  # in a dwell: the measured opening has moved and settled
        self._p_prev: tuple[float, np.ndarray] | None = None  # (t_obs, TCP position) at the previous observation
        self._still_since = float("nan")  # t_obs since which the TCP has stood still (NaN: it is moving)

    def _forget_grasp(self) -> None:
        # set when the gripper closes: TCP pose then and the grasp point in the object's frame; when it opens:
        # the release point
        self._grasp_R: np.ndarray | None = None
        self._grasp_p: np.ndarray | None = None
        self._grasp_local: np.ndarray | None = None
        self._release_p: np.ndarray | None = None

    def reset(self) -> None:
        self.phase, self._t_phase, self._task = Phase.APPROACH, float("nan"), None
        self._forget_grasp()
        self._g_start = self._g_prev = float("nan")
        self._gripper_ready = True
        self._p_prev = None
        self._still_since = float("nan")

    # ---------------------------------------------------------------------------------------------- geometry
    def grasp_pose(self, task: Task, state: SimState) -> tuple[np.ndarray, np.ndarray]:
        """(TCP position, TCP orientation) to grasp the object as it lies now.

        Block: its centre, fingers across two faces (yaw = the block's yaw + k 90 deg, the one nearest the TCP's).
        Cup: a pinch of the rim wall on the side facing the arm, one finger inside the cup, one outside, closing
        radially (a 6.8 cm rim does not fit between the open fingers of either gripper)."""
        obj = state.objects[task.obj]
        current = tcp_yaw(state.tcp[:3, :3])
        if task.kind == "cup_in_cup":
            centre = obj[:3, 3]
            toward_base = -centre[:2] / max(1e-9, float(np.linalg.norm(centre[:2])))
            rim = CUP_TOP_RADIUS + CUP_WALL / 2
            p = centre + np.array([*(rim * toward_base), CUP_HEIGHT - CUP_GRASP_BELOW_RIM])
            # fingers close along the TCP's y axis: y radial, so x (the yaw) is tangential; pi-symmetric
            tangent_yaw = float(np.arctan2(toward_base[1], toward_base[0])) - np.pi / 2
            return p, top_down(grasp_yaw(current, tangent_yaw, np.pi))
        p = block_centre(obj)
        return p, top_down(grasp_yaw(current, float(np.arctan2(obj[1, 0], obj[0, 0])), np.pi / 2))

    def goals(self, task: Task, state: SimState) -> Goals:
        obj, target = state.objects[task.obj], state.objects[task.target]
        if self._grasp_p is not None and self._grasp_R is not None and self.phase >= Phase.CLOSE:
            grasp, grasp_R = self._grasp_p, self._grasp_R  # where the hand closed; the object now moves with it
        else:
            grasp, grasp_R = self.grasp_pose(task, state)
        # release: the object's bottom `clearance` above its support on the target. While carrying it is closed on
        # the observed object (TCP + (release spot - object)), so a slip or a tilt in the hand is corrected; once
        # the gripper opens the point is frozen.
        spot = release_spot(task, target)
        if self._release_p is not None and self.phase >= Phase.RELEASE:
            release = self._release_p
        elif self._grasp_local is not None and self.phase in CARRYING:
            release = state.tcp[:3, 3] + (spot - obj[:3, 3])
        else:
            release = spot + (grasp - obj[:3, 3])
        carry_z = max(grasp[2], release[2]) + CARRY_CLEARANCE
        return Goals(grasp=np.asarray(grasp, float), grasp_R=grasp_R, release=np.asarray(release, float),
                     carry_z=float(carry_z))

    def phase_goal(self, phase: Phase, g: Goals, p_now: np.ndarray) -> np.ndarray:
        up = np.array([0.0, 0.0, APPROACH_HEIGHT])
        if phase == Phase.APPROACH:
            return g.grasp + up
        if phase in (Phase.DESCEND, Phase.CLOSE):
            return g.grasp
        if phase == Phase.LIFT:
            return np.array([g.grasp[0], g.grasp[1], g.carry_z])
        if phase == Phase.MOVE:
            return np.array([g.release[0], g.release[1], g.carry_z])
        if phase in (Phase.LOWER, Phase.RELEASE):
            return g.release
        if phase == Phase.RETREAT:
            return g.release + up
        return p_now  # DONE: stay

    # ---------------------------------------------------------------------------------------------- machine
    def _enter(self, phase: Phase, t: float, gripper: float = float("nan")) -> None:
        self.phase, self._t_phase, self._g_start = phase, t, gripper

    def _gripper_settled(self, phase: Phase, g: float, t_obs: float) -> bool:
        """In a dwell: has the measured opening `g` done what the phase commands (moved from where it was when the
        phase began, or is at the commanded opening, and stopped changing)? A gripper that reports no opening (NaN),
        or a dwell past GRIPPER_TIMEOUT_S, does not hold the machine."""
        if not (np.isfinite(g) and np.isfinite(self._g_start) and np.isfinite(self._g_prev)):
            return True
        if t_obs - self._t_phase >= GRIPPER_TIMEOUT_S:
            return True
        wanted = GRIPPER[phase]
        moved = (g - self._g_start) * (1.0 if wanted > 0.5 else -1.0) >= GRIPPER_MOVED
        there = abs(g - wanted) < GRIPPER_MOVED
        return (moved or there) and abs(g - self._g_prev) < GRIPPER_SETTLED

    def _tcp_settled(self, p: np.ndarray, t_obs: float) -> bool:
        """Has the observed TCP (nearly) stopped since the previous observation?"""
        if self._p_prev is None or not t_obs > self._p_prev[0]:
            return False
        return float(np.linalg.norm(p - self._p_prev[1])) < SETTLED_SPEED * (t_obs - self._p_prev[0])

    def _at_release_height(self, task: Task, state: SimState, stuck: bool = False) -> bool:
        """Carried object at its release spot over the target: centre within RELEASE_XY_TOL of the spot
        horizontally, bottom at most POS_TOL (an arm that is `stuck`: RELEASE_MAX_DROP) above the release height."""
        obj, target = state.objects[task.obj], state.objects[task.target]
        spot = release_spot(task, target)
        off = obj[:3, 3] - spot
        above = RELEASE_MAX_DROP[task.kind] if stuck else POS_TOL
        return float(off[2]) < above and float(np.hypot(off[0], off[1])) < RELEASE_XY_TOL[task.kind]

    def update(self, task: Task, state: SimState, t_obs: float) -> Phase:
        """Advance the phase machine on the observed state; returns the phase the plan starts from."""
        if self._task is None or self._task != task:
            self._task = task
            self._enter(Phase.APPROACH, t_obs)
        if self._t_phase != self._t_phase:
            self._t_phase = t_obs
        g_now = float(state.gripper)
        try:
            return self._update(task, state, t_obs, g_now)
        finally:
            self._gripper_ready = self.phase not in DWELL or self._gripper_settled(self.phase, g_now, t_obs)
            self._g_prev = g_now
            self._p_prev = (t_obs, state.tcp[:3, 3].astype(float).copy())

    def _update(self, task: Task, state: SimState, t_obs: float, g_now: float) -> Phase:
        p, R = state.tcp[:3, 3], state.tcp[:3, :3]
        settled = self._tcp_settled(p, t_obs)
        if not settled:
            self._still_since = float("nan")
        elif not np.isfinite(self._still_since):
            self._still_since = t_obs
        stuck = settled and t_obs - self._still_since >= STUCK_S
        for _ in range(len(Phase)):  # several transitions may be due at once
            g = self.goals(task, state)
            goal = self.phase_goal(self.phase, g, p)
            dist = float(np.linalg.norm(goal - p))
            rot = float(np.linalg.norm(matrix_to_rotvec(g.grasp_R @ R.T)))
            ph = self.phase
            if ph in CARRYING and not self._held(task, state):
                self._forget_grasp()
                self._enter(Phase.APPROACH, t_obs)
                continue
            if ph == Phase.APPROACH and dist < 2 * POS_TOL and settled and (
                    rot < ROT_TOL or (stuck and rot < ROT_STUCK_TOL)):
                self._enter(Phase.DESCEND, t_obs)
            elif ph == Phase.DESCEND and dist < POS_TOL:
                obj = state.objects[task.obj]
                self._grasp_R, self._grasp_p = g.grasp_R, g.grasp.copy()
                self._grasp_local = (np.linalg.inv(obj) @ np.append(g.grasp, 1.0))[:3]
                self._enter(Phase.CLOSE, t_obs, g_now)
            elif (ph in DWELL and t_obs - self._t_phase >= (DWELL_STEPS - 0.5) * self.period
                  and self._gripper_settled(ph, g_now, t_obs)):
                self._enter(Phase(ph + 1), t_obs)
            elif ph == Phase.LIFT and abs(p[2] - g.carry_z) < 2 * POS_TOL:
                self._enter(Phase.MOVE, t_obs)
            elif ph == Phase.MOVE and dist < 2 * POS_TOL and settled:
                self._enter(Phase.LOWER, t_obs)
            elif ph == Phase.LOWER and (dist < POS_TOL or self._at_release_height(task, state, stuck=stuck)):
                self._release_p = p.copy() if dist >= POS_TOL else g.release.copy()  # opens where it is
                self._enter(Phase.RELEASE, t_obs, g_now)
            elif ph == Phase.RETREAT and dist < 2 * POS_TOL:
                self._enter(Phase.DONE, t_obs)
            elif ph == Phase.DONE and judged_failed(state) and t_obs - self._t_phase >= RETRY_AFTER_S:
                # the simulator says the object did not end up where the task wants it: start over
                self._forget_grasp()
                self._enter(Phase.APPROACH, t_obs)
                self.retries += 1
            else:
                break
        return self.phase

    def _held(self, task: Task, state: SimState) -> bool:
        """Is the object where the fingers closed on it (its grasp point, in its own frame, near the TCP)?"""
        if self._grasp_local is None:
            return False
        held_at = state.objects[task.obj] @ np.append(self._grasp_local, 1.0)
        return float(np.linalg.norm(held_at[:3] - state.tcp[:3, 3])) < HELD_DISTANCE

    # ---------------------------------------------------------------------------------------------- plan
    def plan(self, task: Task, state: SimState, t_obs: float) -> np.ndarray:
        """(16, 7) actions in the configured frame for rows t_obs, t_obs + dt, ..."""
        phase = self.update(task, state, t_obs)
        g = self.goals(task, state)
        p = state.tcp[:3, 3].astype(float).copy()
        R = state.tcp[:3, :3].astype(float).copy()
        dwell_left = DWELL_STEPS - int(round((t_obs - self._t_phase) / self.period)) if phase in DWELL else 0
        gripper = GRIPPER[phase]  # the whole chunk: only an observed transition changes it (module docstring)
        hold = phase in DWELL and not self._gripper_ready  # still waiting for the measured gripper: stand still
        out = np.zeros((CHUNK_LENGTH, ACTION_DIM))
        for i in range(CHUNK_LENGTH):
            if phase in DWELL:  # dwelling, or holding still for the measured gripper
                dp, dR = np.zeros(3), np.eye(3)
                dwell_left -= 1
            else:
                goal = self.phase_goal(phase, g, p)
                d = goal - p
                n = float(np.linalg.norm(d))
                w = matrix_to_rotvec(g.grasp_R @ R.T)
                a = float(np.linalg.norm(w))
                if phase in BOUNDARY:  # a geometric final approach: see BOUNDARY
                    n_step, a_step = min(self.max_step_m, HOLD_GAIN * n), min(self.max_step_rad, HOLD_GAIN * a)
                else:
                    n_step, a_step = min(self.max_step_m, n), min(self.max_step_rad, a)
                dp = d * (n_step / n) if n > 0 else np.zeros(3)
                dR = rotvec_to_matrix(w * (a_step / a)) if a > 0 else np.eye(3)
            out[i, :6] = self.frame.from_base(dp, dR, r_base_tcp=R)
            out[i, 6] = gripper
            p, R = p + dp, dR @ R
            # advance the planned phase when this step reaches its goal (never past a BOUNDARY phase's end)
            if hold or phase in BOUNDARY or phase == Phase.DONE:
                continue
            if phase in DWELL:
                if dwell_left <= 0:
                    phase = Phase(phase + 1)
            elif np.linalg.norm(self.phase_goal(phase, g, p) - p) < 1e-6:
                phase = Phase(phase + 1)
                if phase in DWELL:
                    dwell_left = DWELL_STEPS
        return out


class ScriptedPolicy:
    """Policy protocol around ScriptedPlanner; `state_source()` returns the newest SimState, and, when the source
    has `at(t)`, the state nearest the observation time is used (predict_at)."""

    unnorm_keys = (SCRIPTED_UNNORM_KEY,)

    def __init__(self, state_source: Any, frame: ActionFrame, period: float = 0.2,
                 model_id: str = "scripted-sim", max_step_m: float = 0.025, max_step_rad: float = 0.15,
                 on_close: Callable[[], None] | None = None) -> None:
        self._latest: Callable[[], SimState | None] = state_source if callable(state_source) else state_source.latest
        self._at: Callable[[float], SimState | None] | None = getattr(state_source, "at", None)
        self.planner = ScriptedPlanner(frame, period, max_step_m, max_step_rad)
        self.model_id = model_id
        self.action_frame = frame.frame
        self._lock = threading.Lock()
        self._tasks: dict[tuple[str, tuple[str, ...]], Task] = {}
        self._on_close = on_close

    def _task(self, instruction: str, state: SimState) -> Task:
        key = (instruction, tuple(sorted(state.objects)))
        if key not in self._tasks:
            self._tasks[key] = parse_instruction(instruction, key[1])
        return self._tasks[key]

    def predict_at(self, image: Any, instruction: str, unnorm_key: str | None, t_obs: float
                   ) -> tuple[np.ndarray, None]:
        if unnorm_key not in (None, SCRIPTED_UNNORM_KEY):
            raise ValueError(f"the scripted policy has only unnorm_key {SCRIPTED_UNNORM_KEY!r}, got {unnorm_key!r}")
        state = self._at(t_obs) if self._at is not None else self._latest()
        if state is None:
            raise RuntimeError("no sim state received yet (is the sim process publishing its state?)")
        with self._lock:
            actions = self.planner.plan(self._task(instruction, state), state, t_obs)
        return actions.astype(np.float32), None

    def predict(self, image: Any, instruction: str, unnorm_key: str | None = None) -> tuple[np.ndarray, None]:
        return self.predict_at(image, instruction, unnorm_key, time.monotonic())

    def close(self) -> None:
        if self._on_close is not None:
            self._on_close()
            self._on_close = None


class SimStateHistory:
    """Subscribes to the sim state and keeps the last `seconds` of it, so a chunk is planned from the state at
    its observation time (not the newer one at the time the request arrives)."""

    def __init__(self, session: Any, key: str, seconds: float = 2.0) -> None:
        self._t: deque[float] = deque()
        self._states: deque[SimState] = deque()
        self.seconds = seconds
        self._lock = threading.Lock()
        self._sub = session.declare_subscriber(key, self._on_sample)

    def _on_sample(self, sample: Any) -> None:
        try:
            s = decode_sim_state(sample.payload.to_bytes(), time.monotonic())
        except (ValueError, KeyError):
            return
        with self._lock:
            self._t.append(s.t)
            self._states.append(s)
            while self._t and self._t[0] < s.t - self.seconds:
                self._t.popleft()
                self._states.popleft()

    def latest(self) -> SimState | None:
        with self._lock:
            return self._states[-1] if self._states else None

    def at(self, t: float) -> SimState | None:
        with self._lock:
            if not self._states:
                return None
            ts = list(self._t)
            i = bisect.bisect_left(ts, t)
            if i == 0:
                return self._states[0]
            if i >= len(ts):
                return self._states[-1]
            return self._states[i] if ts[i] - t < t - ts[i - 1] else self._states[i - 1]

    def close(self) -> None:
        self._sub.undeclare()


def default_sim_state_key(camera_key: str) -> str:
    """cogact/sim/franka/camera -> cogact/sim/franka/state."""
    return camera_key.rsplit("/", 1)[0] + "/state" if "/" in camera_key else f"{camera_key}/state"


def scripted_policy_for_robot(robot: str, session: Any, sim_state_key: str | None = None) -> ScriptedPolicy:
    """The scripted source for a sim robot YAML: its action frame, rotation convention, T_base_cam and period.
    Raises HandEyeSetupError (a ValueError) when the YAML's calibration cannot serve its action frame."""
    loaded = load_robot_config(robot)
    cfg = loaded.config
    # the age and camera-serial warnings are for a real rig; a sim camera has no serial
    t_base_cam = load_t_base_cam(loaded, cfg, "", lambda _warning: None)
    frame = ActionFrame(cfg.policy.action_frame, cfg.policy.rotation, t_base_cam)
    key = sim_state_key or default_sim_state_key(cfg.cameras[0].source or f"cogact/sim/{cfg.name}/camera")
    history = SimStateHistory(session, key)
    return ScriptedPolicy(history, frame, cfg.rates.policy_period_s, model_id=f"scripted-sim:{cfg.name}",
                          on_close=history.close)
