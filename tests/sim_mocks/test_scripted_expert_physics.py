"""The scripted policy closed-loop in MuJoCo physics (SimWorld): scripted chunk -> adaptive ensemble (K = 2) ->
action frame -> Cartesian target -> a damped-least-squares IK step (a stand-in for the motion core) -> joint
targets; gripper through the GripperMapper. Success is judged by the task checker from the sim's ground truth."""

from __future__ import annotations

import numpy as np
import pytest

from sim_mocks.scripted_expert import Phase, ScriptedPolicy
from runtime.config.schema import GripperMapping
from runtime.contracts import ActionChunk
from runtime.ensemble import AdaptiveEnsembler
from runtime.gripper import GripperMapper
from runtime.kinematics import ArmKinematics
from runtime.motion.frames import matrix_to_rotvec, project_to_so3
from sim_mocks.sim_state import SimState
from sim_mocks.tasks import TaskChecker
from sim_mocks.world import SimWorld
from tests.sim_mocks.test_scripted_expert import FRAMES

DT = 0.2


def dls_ik(kin: ArmKinematics, T: np.ndarray, q: np.ndarray, iters: int = 30) -> np.ndarray:
    for _ in range(iters):
        F, J = kin.fk_and_jacobian(q)
        e = np.concatenate([T[:3, 3] - F[:3, 3], matrix_to_rotvec(T[:3, :3] @ F[:3, :3].T)])
        if np.linalg.norm(e) < 1e-6:
            break
        q = np.clip(q + J.T @ np.linalg.solve(J @ J.T + 1e-4 * np.eye(6), e), kin.q_min, kin.q_max)
    return q


@pytest.mark.slow
@pytest.mark.parametrize("scene, model, frame_name, instruction", [
    ("franka_table", "fr3", "base", "put the red block on the blue plate"),
    ("realman_table", "rm75b", "camera", "stack the green cup into the red cup"),
])
def test_scripted_policy_does_the_task_in_physics(scene, model, frame_name, instruction):
    frame = FRAMES[frame_name]()
    with SimWorld(scene, 0) as world:
        def observe() -> SimState:
            return SimState(t=world.time, objects=world.object_poses(), tcp=world.tcp_pose(),
                            gripper=world.gripper_opening(), q=world.joint_positions())

        policy = ScriptedPolicy(observe, frame, period=DT)
        ensembler = AdaptiveEnsembler(2, DT)
        gripper = GripperMapper(GripperMapping(sticky_repeats=2))
        kin = ArmKinematics.from_model(model)
        checker = TaskChecker(world, instruction)
        target, q = world.tcp_pose(), world.joint_positions()
        for _ in range(150):
            t = world.time
            actions, _ = policy.predict_at(None, instruction, None, t)
            ensembler.add(ActionChunk(t_obs=t, actions=actions))
            a = ensembler.action_at(t)
            dp, dR = frame.to_base(a[:6], r_base_tcp=target[:3, :3])
            target = target.copy()
            target[:3, 3] += dp
            target[:3, :3] = project_to_so3(dR @ target[:3, :3])
            world.set_gripper(gripper.step(float(a[6])).opening)
            q = dls_ik(kin, target, q)
            world.set_joint_targets(q)
            world.step(int(round(DT / world.timestep)))
            if policy.planner.phase == Phase.DONE:
                break
        world.step(int(round(1.5 / world.timestep)))  # let it settle
        status = checker.status()
    assert policy.planner.phase == Phase.DONE
    assert status.success, status.detail
