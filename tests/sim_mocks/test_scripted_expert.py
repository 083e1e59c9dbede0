"""The scripted sim policy: chunks finite and bounded, moving the TCP toward the target in the configured frame,
and a kinematic closed loop (chunk row -> base frame -> TCP; an object follows a closed gripper) that finishes
each task kind, for both arms' scenes and all three action frames."""

from __future__ import annotations

import numpy as np
import pytest

from calibration.result_file import load_calibration
from sim_mocks.scripted_expert import (
    DWELL_STEPS, GRIPPER_TIMEOUT_S, RELEASE_CLEARANCE, RETRY_AFTER_S, STUCK_S, Phase, ScriptedPlanner, ScriptedPolicy,
)
from runtime.config.load import load_robot_config
from runtime.motion.frames import ActionFrame, project_to_so3, rotation_angle
from sim_mocks.scenes.objects import BASKET_HALF, BASKET_WALL, BLOCK_SIZE, CUP_HEIGHT, CUP_TOP_RADIUS, PLATE_RADIUS
from sim_mocks.sim_state import SimState
from sim_mocks.tasks import parse_instruction
from sim_mocks.world import SimWorld

DT = 0.2


@pytest.fixture(scope="module")
def scenes():
    out = {}
    for name in ("franka_table", "realman_table"):
        w = SimWorld(name, 0)
        out[name] = (w.tcp_pose(), w.object_poses())
        w.close()
    return out


def realman_camera_frame() -> ActionFrame:
    loaded = load_robot_config("realman_sim")
    T = load_calibration(loaded.resolve(loaded.config.calibration.file)).T_base_cam
    return ActionFrame("camera", "rpy", T)


FRAMES = {
    "base": lambda: ActionFrame("base", "rpy"),
    "camera": realman_camera_frame,
    "ee": lambda: ActionFrame("ee", "rpy"),
}


class KinematicSim:
    """TCP follows each executed row exactly; a closed gripper near the object carries it; opening drops it."""

    def __init__(self, tcp: np.ndarray, objects: dict[str, np.ndarray], frame: ActionFrame) -> None:
        self.tcp = tcp.copy()
        self.objects = {k: v.copy() for k, v in objects.items()}
        self.frame = frame
        self.held: str | None = None
        self.offset = np.eye(4)
        self.t = 100.0

    def state(self) -> SimState:
        return SimState(t=self.t, objects={k: v.copy() for k, v in self.objects.items()}, tcp=self.tcp.copy(),
                        gripper=0.0 if self.held else 1.0, q=np.zeros(7))

    def execute(self, row: np.ndarray, obj: str, support_z: float) -> None:
        dp, dR = self.frame.to_base(row[:6], r_base_tcp=self.tcp[:3, :3])
        self.tcp[:3, 3] += dp
        self.tcp[:3, :3] = project_to_so3(dR @ self.tcp[:3, :3])  # float32 rows: keep R a rotation
        if row[6] < 0.5 and self.held is None:
            if obj.endswith("_cup"):  # fingers on the rim wall, below the rim
                centre = self.objects[obj][:3, 3]
                radial = np.linalg.norm(self.tcp[:2, 3] - centre[:2])
                grips = abs(radial - CUP_TOP_RADIUS) < 0.01 and 0.0 < centre[2] + CUP_HEIGHT - self.tcp[2, 3] < 0.03
            else:
                grips = np.linalg.norm(self.objects[obj][:3, 3] + [0, 0, BLOCK_SIZE / 2] - self.tcp[:3, 3]) < 0.01
            if grips:
                self.held = obj
                self.offset = np.linalg.inv(self.tcp) @ self.objects[obj]
        elif row[6] >= 0.5 and self.held is not None:
            dropped = self.tcp @ self.offset
            dropped[2, 3] = support_z
            self.objects[self.held] = dropped
            self.held = None
        if self.held is not None:
            self.objects[self.held] = self.tcp @ self.offset
        self.t += DT


def run_task(scene, frame_name, instruction, support_height, steps=200):
    tcp, objects = scene
    frame = FRAMES[frame_name]()
    sim = KinematicSim(tcp, objects, frame)
    policy = ScriptedPolicy(sim.state, frame, period=DT)
    task = policy._task(instruction, sim.state())
    for _ in range(steps):
        chunk, _ = policy.predict_at(None, instruction, None, sim.t)
        assert chunk.shape == (16, 7) and np.isfinite(chunk).all()
        for row in chunk:
            dp, dR = frame.to_base(row[:6], r_base_tcp=sim.tcp[:3, :3])
            assert np.linalg.norm(dp) <= 0.025 + 1e-6 and rotation_angle(dR) <= 0.15 + 1e-6  # float32 chunk
            assert row[6] in (0.0, 1.0)
        sim.execute(chunk[0], task.obj, objects[task.target][2, 3] + support_height)
        if policy.planner.phase == Phase.DONE:
            break
    return sim, task, policy


@pytest.mark.parametrize("scene_name, frame_name", [("franka_table", "base"), ("realman_table", "camera"),
                                                    ("franka_table", "ee")])
def test_first_chunk_moves_toward_the_block_in_the_right_frame(scenes, scene_name, frame_name):
    tcp, objects = scenes[scene_name]
    frame = FRAMES[frame_name]()
    state = SimState(t=5.0, objects=objects, tcp=tcp, gripper=1.0, q=np.zeros(7))
    chunk, _ = ScriptedPolicy(lambda: state, frame).predict_at(None, "put the red block on the blue plate", None, 5.0)
    p, R = tcp[:3, 3].copy(), tcp[:3, :3].copy()
    start = np.linalg.norm(objects["red_block"][:2, 3] - p[:2])
    grasp_point = objects["red_block"][:3, 3] + [0, 0, BLOCK_SIZE / 2]
    for row in chunk:
        dp, dR = frame.to_base(row[:6], r_base_tcp=R)
        p, R = p + dp, dR @ R
    # 16 steps of up to 2.5 cm: at least 10 cm closer, or there; never below the grasp point
    assert np.linalg.norm(objects["red_block"][:2, 3] - p[:2]) < start - min(start, 0.1) + 1e-3
    assert p[2] >= grasp_point[2] - 1e-3
    # the gripper changes only on an observed phase change: open in every row of an approach chunk
    assert np.all(chunk[:, 6] == 1.0)


@pytest.mark.parametrize("scene_name, frame_name", [("franka_table", "base"), ("realman_table", "camera")])
def test_block_on_plate_closed_loop(scenes, scene_name, frame_name):
    from sim_mocks.scenes.objects import PLATE_THICKNESS

    sim, task, policy = run_task(scenes[scene_name], frame_name, "put the red block on the blue plate",
                                 PLATE_THICKNESS)
    assert policy.planner.phase == Phase.DONE
    off = sim.objects[task.obj][:2, 3] - sim.objects[task.target][:2, 3]
    assert np.linalg.norm(off) < PLATE_RADIUS - 0.02 and sim.held is None


def test_block_in_basket_closed_loop_in_the_ee_frame(scenes):
    sim, task, policy = run_task(scenes["franka_table"], "ee", "put the green block in the basket", 0.005)
    assert policy.planner.phase == Phase.DONE
    local = np.linalg.inv(sim.objects[task.target]) @ np.append(sim.objects[task.obj][:3, 3], 1.0)
    assert max(abs(local[0]), abs(local[1])) < BASKET_HALF - BASKET_WALL


@pytest.mark.parametrize("scene_name, frame_name", [("franka_table", "base"), ("realman_table", "camera")])
def test_cup_into_cup_closed_loop(scenes, scene_name, frame_name):
    sim, task, policy = run_task(scenes[scene_name], frame_name, "stack the red cup into the green cup", 0.01)
    assert policy.planner.phase == Phase.DONE
    assert np.linalg.norm(sim.objects[task.obj][:2, 3] - sim.objects[task.target][:2, 3]) < 0.01


def test_dropped_object_sends_the_machine_back_to_approach(scenes):
    tcp, objects = scenes["franka_table"]
    frame = ActionFrame("base", "rpy")
    sim = KinematicSim(tcp, objects, frame)
    policy = ScriptedPolicy(sim.state, frame)
    for _ in range(200):
        chunk, _ = policy.predict_at(None, "put the red block on the blue plate", None, sim.t)
        sim.execute(chunk[0], "red_block", 0.0)
        if policy.planner.phase == Phase.MOVE:
            break
    assert policy.planner.phase == Phase.MOVE and sim.held == "red_block"
    sim.held = None  # the block slips out and falls to the table
    sim.objects["red_block"][2, 3] = 0.0
    policy.predict_at(None, "put the red block on the blue plate", None, sim.t)
    assert policy.planner.phase == Phase.APPROACH


def test_unknown_instruction_is_a_clear_error(scenes):
    tcp, objects = scenes["franka_table"]
    state = SimState(t=0.0, objects=objects, tcp=tcp, gripper=1.0, q=np.zeros(7))
    with pytest.raises(ValueError, match="cannot check"):
        ScriptedPolicy(lambda: state, ActionFrame()).predict_at(None, "dance", None, 0.0)


def test_sim_verdict_of_failure_sends_a_finished_machine_back_to_approach(scenes):
    """The scripted expert is closed-loop on the outcome: DONE but the simulator says "not on the plate" -> retry."""
    from dataclasses import replace

    tcp, objects = scenes["franka_table"]
    frame = ActionFrame("base", "rpy")
    sim = KinematicSim(tcp, objects, frame)
    policy = ScriptedPolicy(sim.state, frame)
    instruction = "put the red block on the blue plate"
    planner = policy.planner
    planner.update(parse_instruction(instruction, tuple(sorted(objects))), sim.state(), sim.t)
    planner._enter(Phase.DONE, sim.t)
    ok = replace(sim.state(), extra={"success": {instruction: True}})
    bad = replace(sim.state(), extra={"success": {instruction: False}})
    task = parse_instruction(instruction, tuple(sorted(objects)))
    assert planner.update(task, ok, sim.t + 10) == Phase.DONE  # success: stays done
    assert planner.update(task, bad, sim.t + 0.5 * RETRY_AFTER_S) == Phase.DONE  # verdict may still be settling
    assert planner.update(task, bad, sim.t + RETRY_AFTER_S + 0.1) == Phase.APPROACH and planner.retries == 1


# ---------------------------------------------------------------------------------------------------------------
# The phase machine's observed-state rules, on synthetic states: the red block on the blue plate in franka_table,
# chunks planned in the base frame (a row's first three numbers are the base-frame translation).

BLOCK_TASK = "put the red block on the blue plate"
OBS = 0.25  # s between synthetic observations (exact in binary, so the 1 s / 3 s thresholds are hit exactly)


def pose(p, R) -> np.ndarray:
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, p
    return T


class Expert:
    """A ScriptedPlanner fed hand-made SimStates; `observe` plans a chunk (which advances the machine) per call."""

    def __init__(self, scenes) -> None:
        tcp, objects = scenes["franka_table"]
        self.objects = {k: v.copy() for k, v in objects.items()}
        self.planner = ScriptedPlanner(ActionFrame("base", "rpy"), period=DT)
        self.task = parse_instruction(BLOCK_TASK, tuple(sorted(objects)))
        self.t = 100.0
        self.grasp_p, self.grasp_R = self.planner.grasp_pose(self.task, self.state(tcp))

    def state(self, tcp, gripper=1.0) -> SimState:
        return SimState(t=self.t, objects={k: v.copy() for k, v in self.objects.items()}, tcp=tcp.copy(),
                        gripper=gripper, q=np.zeros(7))

    def observe(self, tcp, gripper=1.0, dt=OBS) -> np.ndarray:
        self.t += dt
        return self.planner.plan(self.task, self.state(tcp, gripper), self.t)

    def carry(self, tcp) -> None:
        """The block in the hand as it was grasped: its bottom BLOCK_SIZE / 2 below the TCP."""
        self.objects["red_block"][:3, 3] = tcp[:3, 3] - [0.0, 0.0, BLOCK_SIZE / 2]

    def closed_on_the_block(self, gripper=1.0) -> np.ndarray:
        """Drive the machine through DESCEND into CLOSE at the grasp point; returns the TCP pose there."""
        at = pose(self.grasp_p, self.grasp_R)
        self.observe(at, gripper)
        self.planner._enter(Phase.DESCEND, self.t)
        self.observe(at, gripper)
        assert self.planner.phase == Phase.CLOSE
        return at

    def release_spot(self) -> np.ndarray:
        from sim_mocks.scenes.objects import PLATE_THICKNESS

        return self.objects["blue_plate"][:3, 3] + [0.0, 0.0, PLATE_THICKNESS + RELEASE_CLEARANCE["block_on_plate"]]

    def lowering(self, obj_at) -> np.ndarray:
        """In LOWER with the block (carried) at `obj_at`; returns the TCP pose holding it there."""
        self.closed_on_the_block(gripper=float("nan"))
        tcp = pose(np.asarray(obj_at, float) + [0.0, 0.0, BLOCK_SIZE / 2], self.grasp_R)
        self.carry(tcp)
        self.planner._enter(Phase.LOWER, self.t)
        return tcp


def still(chunk) -> bool:
    return bool(np.allclose(chunk[:, :6], 0.0, atol=1e-12))


def test_gripper_column_is_the_current_phase_across_a_planned_phase_change(scenes):
    """CLOSE -> LIFT inside one chunk: the dwell rows stand still, the lift rows rise, the column stays 0 (closed)."""
    ex = Expert(scenes)
    ex.closed_on_the_block(gripper=float("nan"))  # a gripper that reports no opening does not hold the dwell
    chunk = ex.observe(pose(ex.grasp_p, ex.grasp_R), float("nan"), dt=0.0)
    assert ex.planner.phase == Phase.CLOSE
    assert still(chunk[:3]) and (chunk[3:6, 2] > 0.0).all()  # the dwell, then the planned lift
    assert (chunk[:, 6] == 0.0).all()


def test_gripper_column_changes_only_on_an_observed_release(scenes):
    """Lowering 1.5 cm above the release point: the plan gets there but the whole chunk stays closed (no "open from
    the row that arrives"); only the observation at the release point opens it, for all 16 rows."""
    ex = Expert(scenes)
    spot = ex.release_spot()
    tcp = ex.lowering(spot + [0.0, 0.0, 0.015])
    chunk = ex.observe(tcp)
    assert ex.planner.phase == Phase.LOWER
    assert (chunk[:, 6] == 0.0).all()
    assert chunk[:, 2].sum() == pytest.approx(-0.015, abs=1e-6) and (chunk[:, 2] <= 0.0).all()
    tcp = pose(tcp[:3, 3] + chunk[:, :3].sum(axis=0), tcp[:3, :3])
    ex.carry(tcp)
    chunk = ex.observe(tcp)
    assert ex.planner.phase == Phase.RELEASE
    assert (chunk[:, 6] == 1.0).all()


def test_close_dwell_waits_for_the_measured_opening_to_move_and_settle(scenes):
    ex = Expert(scenes)
    at = ex.closed_on_the_block(gripper=1.0)
    t_close = ex.t
    # past the dwell time, but the fingers have not moved / are still closing: stand still, stay closed
    for g in (1.0, 0.6, 0.35):
        chunk = ex.observe(at, g, dt=DWELL_STEPS * DT if g == 1.0 else OBS)
        assert ex.planner.phase == Phase.CLOSE and still(chunk) and (chunk[:, 6] == 0.0).all(), g
    assert ex.t - t_close < 3.0
    chunk = ex.observe(at, 0.34)  # moved, and changed < 0.02 since the previous observation: lift
    assert ex.planner.phase == Phase.LIFT
    assert chunk[0, 2] == pytest.approx(0.025) and (chunk[:, 6] == 0.0).all()


def test_close_dwell_times_out_for_a_gripper_that_never_moves(scenes):
    ex = Expert(scenes)
    at = ex.closed_on_the_block(gripper=1.0)
    t_close = ex.t
    while ex.t + OBS < t_close + GRIPPER_TIMEOUT_S:
        assert still(ex.observe(at, 1.0)) and ex.planner.phase == Phase.CLOSE
    ex.observe(at, 1.0)
    assert ex.t - t_close == GRIPPER_TIMEOUT_S and ex.planner.phase == Phase.LIFT


def test_release_dwell_waits_for_the_hand_to_open_before_retreating(scenes):
    ex = Expert(scenes)
    tcp = ex.lowering(ex.release_spot())
    ex.observe(tcp, 0.0)
    assert ex.planner.phase == Phase.RELEASE
    for g in (0.0, 0.0, 0.0, 0.5, 0.9):  # past the dwell time with the hand still shut, then opening
        chunk = ex.observe(tcp, g)
        assert ex.planner.phase == Phase.RELEASE and still(chunk) and (chunk[:, 6] == 1.0).all(), g
    chunk = ex.observe(tcp, 0.91)
    assert ex.planner.phase == Phase.RETREAT
    assert chunk[0, 2] == pytest.approx(0.025) and (chunk[:, 6] == 1.0).all()


def test_descends_onto_the_block_only_from_a_standing_arm(scenes):
    ex = Expert(scenes)
    above = ex.grasp_p + [0.0, 0.0, 0.10]
    chunk = ex.observe(pose(above, ex.grasp_R))  # no previous observation: speed unknown
    assert ex.planner.phase == Phase.APPROACH and still(chunk)
    ex.observe(pose(above + [0.02, 0.0, 0.0], ex.grasp_R))
    chunk = ex.observe(pose(above, ex.grasp_R))  # at the goal, but moving 8 cm/s
    assert ex.planner.phase == Phase.APPROACH and still(chunk)
    chunk = ex.observe(pose(above + [0.001, 0.0, 0.0], ex.grasp_R))  # 4 mm/s: standing
    assert ex.planner.phase == Phase.DESCEND and (chunk[:, 2] < 0.0).all()


def test_lowers_onto_the_plate_only_from_a_standing_arm(scenes):
    ex = Expert(scenes)
    ex.closed_on_the_block(gripper=float("nan"))
    ex.planner._enter(Phase.MOVE, ex.t)
    probe = pose(ex.grasp_p + [0.0, 0.0, 0.1], ex.grasp_R)
    ex.carry(probe)
    g = ex.planner.goals(ex.task, ex.state(probe))
    above = ex.planner.phase_goal(Phase.MOVE, g, probe[:3, 3])  # over the release point at carry height
    for p in (above + [0.0, 0.03, 0.0], above):  # arriving at 12 cm/s
        tcp = pose(p, ex.grasp_R)
        ex.carry(tcp)
        chunk = ex.observe(tcp)
        assert ex.planner.phase == Phase.MOVE and (np.abs(chunk[:, 2]) < 1e-9).all()
    chunk = ex.observe(tcp)
    assert ex.planner.phase == Phase.LOWER and (chunk[:, 2] < 0.0).all() and (chunk[:, 6] == 0.0).all()


def test_releases_at_the_objects_release_height_over_the_plate(scenes):
    """Within 3 cm sideways of its release spot, the block at its release height opens the hand where it is (the TCP
    is 2 cm from its release goal); higher, or further sideways, keeps lowering."""
    for offset, released in (([0.0, 0.02, 0.02], False), ([0.04, 0.0, 0.0], False), ([0.0, 0.02, 0.0], True),
                             ([0.02, 0.0, -0.005], True)):
        ex = Expert(scenes)
        tcp = ex.lowering(ex.release_spot() + offset)
        ex.observe(tcp)
        assert ex.planner.phase == (Phase.RELEASE if released else Phase.LOWER), offset
        if released:
            assert np.allclose(ex.planner._release_p, tcp[:3, 3])  # opens where it is, retreats straight up


def test_releases_when_the_arm_stands_still_short_of_the_plate(scenes):
    """The arm stops 3 cm short (an IK that cannot reach lower): after STUCK_S standing the hand opens; 5 cm short
    it keeps waiting."""
    for drop, released in ((0.03, True), (0.05, False)):
        ex = Expert(scenes)
        tcp = ex.lowering(ex.release_spot() + [0.0, 0.0, drop])
        ex.observe(tcp)  # arrived (moving since the previous observation)
        ex.observe(tcp)  # standing from here
        t_still = ex.t
        while ex.t + OBS < t_still + STUCK_S:
            ex.observe(tcp)
            assert ex.planner.phase == Phase.LOWER, (drop, ex.t - t_still)
        ex.observe(tcp)
        assert ex.t - t_still == STUCK_S
        assert ex.planner.phase == (Phase.RELEASE if released else Phase.LOWER), drop
        if released:
            assert np.allclose(ex.planner._release_p, tcp[:3, 3])  # opens where it stopped
        else:
            for _ in range(4):
                ex.observe(tcp)
            assert ex.planner.phase == Phase.LOWER


def test_approach_plan_closes_half_the_remaining_gap_per_row(scenes):
    """Near a goal whose end is observed, row i moves 2^-(i+1) of the gap (position and yaw), so a chunk executed
    from row 1 still carries half the correction; far from it the rows are capped at max_step_m."""
    from runtime.motion.frames import matrix_to_rotvec

    ex = Expert(scenes)
    above = ex.grasp_p + [0.0, 0.0, 0.10]
    gap = np.array([0.012, -0.016, 0.0])  # 2 cm
    yaw_gap = 0.04
    c, s = np.cos(-yaw_gap), np.sin(-yaw_gap)
    R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ ex.grasp_R
    chunk = ex.observe(pose(above - gap, R))
    assert ex.planner.phase == Phase.APPROACH
    frame = ActionFrame("base", "rpy")
    for i, row in enumerate(chunk):
        dp, dR = frame.to_base(row[:6])
        assert np.allclose(dp, gap * 0.5 ** (i + 1), atol=1e-9), i
        assert np.allclose(matrix_to_rotvec(dR), [0.0, 0.0, yaw_gap * 0.5 ** (i + 1)], atol=1e-9), i
        R = dR @ R
    assert np.allclose(chunk[1:, :3].sum(axis=0), gap / 2, atol=1e-6)  # what a chunk started at row 1 executes
    assert rotation_angle(ex.grasp_R @ R.T) < 1e-5

    far = Expert(scenes)
    chunk = far.observe(pose(above - [0.2, 0.0, 0.0], far.grasp_R))
    steps = np.linalg.norm(chunk[:, :3], axis=1)
    assert np.allclose(steps[:6], 0.025)  # capped while half the gap is more than a step
    assert np.allclose(steps[7:], 0.5 * steps[6:-1])  # then halving


def test_stuck_wrist_descends_within_the_stuck_yaw_tolerance(scenes):
    """Above the block with the wrist 0.1 rad off the grasp yaw (more than ROT_TOL), standing still: it descends
    after STUCK_S; 0.3 rad off (more than ROT_STUCK_TOL) it never does."""
    for yaw_err, descends in ((0.1, True), (0.3, False)):
        ex = Expert(scenes)
        c, s = np.cos(yaw_err), np.sin(yaw_err)
        R = np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]]) @ ex.grasp_R
        tcp = pose(ex.grasp_p + [0.0, 0.0, 0.10], R)
        ex.observe(tcp)
        ex.observe(tcp)  # standing from here
        t_still = ex.t
        while ex.t + OBS < t_still + STUCK_S:
            ex.observe(tcp)
            assert ex.planner.phase == Phase.APPROACH, (yaw_err, ex.t - t_still)
        chunk = ex.observe(tcp)
        assert ex.t - t_still == STUCK_S
        assert ex.planner.phase == (Phase.DESCEND if descends else Phase.APPROACH), yaw_err
        if descends:
            assert chunk[0, 2] < 0.0
        else:
            for _ in range(4):
                ex.observe(tcp)
            assert ex.planner.phase == Phase.APPROACH
