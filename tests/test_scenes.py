"""MuJoCo task scenes: loading, determinism, rendering, camera ground truth, a scripted grasp, task checks."""

from __future__ import annotations

import os

os.environ.setdefault("MUJOCO_GL", "egl")

import math  # noqa: E402
import xml.etree.ElementTree as ET  # noqa: E402

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import pinocchio as pin  # noqa: E402
import pytest  # noqa: E402

from runtime.config.load import load_robot_config  # noqa: E402
from runtime.kinematics import ArmKinematics  # noqa: E402
from runtime.robots.models import arm_spec  # noqa: E402
from sim_mocks.scenes import (  # noqa: E402
    SCENES,
    add_lights,
    add_scene_camera,
    add_table,
    add_task_objects,
    build_scene_xml,
    camera_spec,
    ensure_offscreen_size,
    sample_layout,
)
from sim_mocks.scenes.frames import pose  # noqa: E402
from sim_mocks.scenes.objects import BLOCK_SIZE, CUP_HEIGHT, GAP, PLATE_THICKNESS, block_centre  # noqa: E402
from sim_mocks.tasks import (DONE, NOT_AT_TARGET, NOT_SET_DOWN, STILL_HELD, TaskChecker,  # noqa: E402
                             UnknownTaskError, parse_instruction)
from sim_mocks.world import SimWorld  # noqa: E402

SCENE_NAMES = ["realman_table", "franka_table"]
SCENE_YAML = {"realman_table": "realman_sim", "franka_table": "franka_sim"}


@pytest.fixture(scope="module", params=SCENE_NAMES)
def world(request):
    w = SimWorld(request.param, seed=0)
    yield w
    w.close()


# ------------------------------------------------------------------------------------------------ building scenes


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_scene_xml_compiles_with_all_objects_camera_and_lights(scene: str) -> None:
    model = mujoco.MjModel.from_xml_string(build_scene_xml(scene, seed=4))
    names = {model.body(i).name for i in range(model.nbody)}
    assert {o.name for o in SCENES[scene].objects} <= names
    assert model.ncam == 1 and model.nlight >= 2
    assert model.opt.timestep in (0.001, 0.002)
    assert model.vis.global_.offheight >= camera_spec(SCENES[scene].camera).height


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_layouts_are_seeded_non_overlapping_and_within_reach(scene: str) -> None:
    spec = SCENES[scene]
    radius = {o.name: o.footprint for o in spec.objects}
    assert sample_layout(spec.objects, spec.region, 7) == sample_layout(spec.objects, spec.region, 7)
    assert sample_layout(spec.objects, spec.region, 7) != sample_layout(spec.objects, spec.region, 8)
    for seed in range(40):
        layout = sample_layout(spec.objects, spec.region, seed)
        xy = {n: np.array(v[:2]) for n, v in layout.items()}
        for n, p in xy.items():
            assert spec.region.r_min - 1e-9 <= np.linalg.norm(p) <= spec.region.r_max + 1e-9
            for m, p2 in xy.items():
                if m != n:
                    assert np.linalg.norm(p - p2) >= radius[n] + radius[m] + GAP - 1e-9


def test_pieces_compose_into_a_foreign_scene_tree() -> None:
    """As in franky-sim: a host scene with its own ground and robot, our pieces appended to its worldbody."""
    scene = ET.Element("mujoco", model="host")
    worldbody = ET.SubElement(scene, "worldbody")
    ET.SubElement(worldbody, "geom", name="ground", type="plane", size="5 5 0.1")
    base = pose((0.1, -0.2, 0.75), yaw=0.3)
    add_table(worldbody, base)
    names = add_task_objects(worldbody, seed=3, base_pose=base, region=SCENES["franka_table"].region)
    add_scene_camera(worldbody, "kinect", base)
    add_lights(worldbody, base)
    ensure_offscreen_size(scene, 640, 576)
    model = mujoco.MjModel.from_xml_string(ET.tostring(scene, encoding="unicode"))
    data = mujoco.MjData(model)
    mujoco.mj_forward(model, data)
    for n in names:  # every object starts on the table top (base z = 0), in front of the base
        p_base = np.linalg.inv(base) @ np.append(data.xpos[model.body(n).id], 1.0)
        assert abs(p_base[2]) < 0.02 and p_base[0] > 0.2
    assert model.vis.global_.offheight == 576


# ------------------------------------------------------------------------------------------------- the sim world


def test_resolution_matches_the_robot_yaml(world: SimWorld) -> None:
    cam = load_robot_config(SCENE_YAML[world.scene_name]).config.cameras[0]
    assert (world.camera.width, world.camera.height) == (cam.width, cam.height)
    assert load_robot_config(SCENE_YAML[world.scene_name]).config.robot.model == world.arm.name


def test_steps_deterministically_from_a_seed(world: SimWorld) -> None:
    def rollout(seed: int) -> np.ndarray:
        world.reset(seed)
        world.set_joint_targets(np.array(world.arm.home_q) + 0.1)
        world.set_gripper(0.3)
        world.step(200)
        return world.data.qpos.copy()

    a, b, c = rollout(5), rollout(5), rollout(6)
    np.testing.assert_array_equal(a, b)
    assert not np.array_equal(a, c)
    fresh = SimWorld(world.scene_name, seed=5)
    try:
        np.testing.assert_array_equal(
            np.array([t for t in fresh.object_poses().values()]),
            np.array([t for t in (world.reset(5) or world.object_poses()).values()]))
    finally:
        fresh.close()


def test_reset_puts_the_arm_home_with_objects_resting_on_the_table(world: SimWorld) -> None:
    world.reset(2)
    np.testing.assert_allclose(world.joint_positions(), world.arm.home_q, atol=1e-6)
    assert world.gripper_opening() == pytest.approx(1.0, abs=1e-3)
    assert world.time == 0.0
    for name, t in world.object_poses().items():
        assert abs(t[2, 3]) < 2e-3, name  # bottom on the table top
        assert t[2, 2] > 0.999, name  # upright
        assert world.object_speed(name) < 1e-2, name


def test_position_control_tracks_within_a_millimetre(world: SimWorld) -> None:
    kin = ArmKinematics.from_model(world.arm.name)
    world.reset(0)
    q_goal = np.array(world.arm.home_q) + np.array([0.2, -0.1, 0.15, 0.1, -0.2, 0.1, 0.3])
    world.set_joint_targets(q_goal)
    world.step(int(1.5 / world.timestep))
    assert np.abs(world.joint_velocities()).max() < 1e-3
    err = np.linalg.norm(world.tcp_pose()[:3, 3] - kin.fk(q_goal)[:3, 3])
    assert err < 1e-3, f"steady-state TCP error {err * 1e3:.2f} mm"
    np.testing.assert_allclose(world.tcp_pose(), kin.fk(world.joint_positions()), atol=1e-9)


def test_commands_are_checked_and_clipped(world: SimWorld) -> None:
    with pytest.raises(ValueError, match="finite"):
        world.set_joint_targets([0, 0, 0, np.nan, 0, 0, 0])
    with pytest.raises(ValueError, match="shape"):
        world.set_joint_targets(np.zeros(6))
    with pytest.raises(ValueError, match="finite"):
        world.set_gripper(float("inf"))
    world.set_joint_targets(np.full(7, 100.0))
    np.testing.assert_array_equal(world.joint_targets(), world.q_max)
    world.set_gripper(3.0)
    assert world.data.ctrl[-1] == 1.0
    world.reset(0)


def test_renders_at_camera_resolution_and_224(world: SimWorld) -> None:
    img = world.render()
    assert img.shape == (world.camera.height, world.camera.width, 3) and img.dtype == np.uint8
    small = world.render(width=224, height=224)
    assert small.shape == (224, 224, 3)
    for im in (img, small):
        assert im.std() > 10 and len(np.unique(im.reshape(-1, 3), axis=0)) > 50


def test_camera_intrinsics_follow_fovy(world: SimWorld) -> None:
    k = world.camera_intrinsics(224, 224)
    fovy = math.radians(camera_spec(world.spec.camera).fovy_deg)
    assert k.fy == pytest.approx(224 / (2 * math.tan(fovy / 2))) and k.fx == k.fy
    assert (k.cx, k.cy) == (111.5, 111.5)
    native = world.camera_intrinsics()
    assert (native.width, native.height) == (world.camera.width, world.camera.height)


def _project(world: SimWorld, p_base: np.ndarray, width: int, height: int) -> np.ndarray:
    k = world.camera_intrinsics(width, height)
    t_cam_base = np.linalg.inv(world.camera_pose_in_base())
    p = t_cam_base[:3, :3] @ p_base + t_cam_base[:3, 3]
    assert p[2] > 0, "point behind the camera"
    return np.array([k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy])


@pytest.mark.parametrize("size", [None, (224, 224)])
def test_camera_pose_projects_objects_onto_their_pixels(world: SimWorld, size) -> None:
    """Project each block's top-face centre with the ground-truth pose and intrinsics; the segmentation render must
    show that block's geom at (or within 2 px of) the projected pixel."""
    world.reset(0)
    w, h = size or (world.camera.width, world.camera.height)
    renderer = mujoco.Renderer(world.model, height=h, width=w)
    renderer.enable_segmentation_rendering()
    renderer.update_scene(world.data, camera=world.camera_name)
    seg = renderer.render()[:, :, 0]
    renderer.close()
    poses = world.object_poses()
    for name in (n for n in world.object_names if n.endswith("_block")):
        top = poses[name][:3, 3] + poses[name][:3, 2] * BLOCK_SIZE
        u, v = _project(world, top, w, h)
        assert 0 <= u < w and 0 <= v < h, f"{name} projects outside the image at ({u:.0f}, {v:.0f})"
        geom = world.model.geom(f"{name}_geom").id
        ui, vi = int(round(u)), int(round(v))
        patch = seg[max(vi - 2, 0):vi + 3, max(ui - 2, 0):ui + 3]
        assert (patch == geom).any(), f"{name}: projected pixel ({u:.1f}, {v:.1f}) does not show the block"


def test_camera_can_be_moved_and_reports_its_true_pose(world: SimWorld) -> None:
    original = world.camera_pose_in_base()
    r = original[:3, :3]
    assert np.allclose(r.T @ r, np.eye(3), atol=1e-9) and np.linalg.det(r) > 0
    # OpenCV z looks towards the workspace, y points down in the world
    to_workspace = np.array([0.35, 0.0, 0.0]) - original[:3, 3]
    assert r[:, 2] @ to_workspace > 0.8 * np.linalg.norm(to_workspace)
    assert r[2, 1] < 0
    moved = original.copy()
    moved[:3, 3] += [0.05, -0.03, 0.02]
    world.set_camera_pose_in_base(moved)
    np.testing.assert_allclose(world.camera_pose_in_base(), moved, atol=1e-9)
    world.set_camera_pose_in_base(original)


# ------------------------------------------------------------------------------------------------ scripted grasp


def _yaw(psi: float) -> np.ndarray:
    c, s = math.cos(psi), math.sin(psi)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def drive_tcp(world: SimWorld, kin: ArmKinematics, p_goal, r_goal, duration: float, tick: float = 0.01) -> None:
    """Damped least squares on the commanded configuration: dq = J^T (J J^T + lambda^2 I)^-1 e, with the error e
    (position, axis-angle) capped per tick so the TCP moves at most 0.4 m/s and 4 rad/s."""
    n = max(1, int(round(tick / world.timestep)))
    q = world.joint_targets()
    for _ in range(int(duration / tick)):
        t = kin.fk(q)
        dp = np.asarray(p_goal) - t[:3, 3]
        dr = pin.log3(r_goal @ t[:3, :3].T)
        dp *= min(1.0, 0.004 / max(np.linalg.norm(dp), 1e-12))
        dr *= min(1.0, 0.04 / max(np.linalg.norm(dr), 1e-12))
        j = kin.jacobian(q)
        q = q + j.T @ np.linalg.solve(j @ j.T + 1e-4 * np.eye(6), np.r_[dp, dr])
        q = np.clip(q, kin.q_min + 0.02, kin.q_max - 0.02)
        world.set_joint_targets(q)
        world.step(n)


def grasp_orientation(world: SimWorld, t_obj: np.ndarray) -> np.ndarray:
    """Tool z down, fingers across two faces of the block, picking the block yaw (mod 90 deg) nearest the tool's."""
    tool = world.tcp_pose()
    tool_yaw = math.atan2(tool[1, 0], tool[0, 0])
    block_yaw = math.atan2(t_obj[1, 0], t_obj[0, 0])
    d = (block_yaw - tool_yaw + math.pi / 4) % (math.pi / 2) - math.pi / 4
    return _yaw(tool_yaw + d) @ np.diag([1.0, -1.0, -1.0])


def pick(world: SimWorld, name: str, lift: float = 0.15) -> np.ndarray:
    kin = ArmKinematics.from_model(world.arm.name)
    t_obj = world.object_poses()[name]
    centre = block_centre(t_obj)
    r = grasp_orientation(world, t_obj)
    world.set_gripper(1.0)
    drive_tcp(world, kin, centre + [0, 0, 0.12], r, 1.5)
    drive_tcp(world, kin, centre, r, 1.0)
    world.set_gripper(0.0)
    world.step(int(0.6 / world.timestep))
    drive_tcp(world, kin, centre + [0, 0, lift], r, 1.5)
    return t_obj


def test_scripted_grasp_lifts_a_block(world: SimWorld) -> None:
    world.reset(0)
    before = pick(world, "red_block")
    world.step(int(0.5 / world.timestep))
    after = world.object_poses()["red_block"]
    assert after[2, 3] - before[2, 3] > 0.12, "the block was not lifted"
    assert all(world.contacts_between(f, "red_block") > 0 for f in world.finger_bodies)
    # the fingers stopped on the block: the opening equals the block width
    assert world.gripper_width() == pytest.approx(BLOCK_SIZE, abs=2e-3)
    assert np.linalg.norm(block_centre(after) - world.tcp_pose()[:3, 3]) < 0.01


# ----------------------------------------------------------------------------------------------------------- tasks


def test_instructions_parse_to_scene_objects() -> None:
    names = tuple(o.name for o in SCENES["realman_table"].objects)
    t = parse_instruction("Put the red block on the blue plate.", names)
    assert (t.kind, t.obj, t.target) == ("block_on_plate", "red_block", "blue_plate")
    t = parse_instruction("stack the red cup into the green cup", names)
    assert (t.kind, t.obj, t.target) == ("cup_in_cup", "red_cup", "green_cup")
    t = parse_instruction("stack the red cup in the cup", names)  # the only other cup
    assert t.target == "green_cup"
    t = parse_instruction("put the yellow block in the basket", names)
    assert (t.kind, t.obj, t.target) == ("block_in_basket", "yellow_block", "basket")
    with pytest.raises(UnknownTaskError, match="which plate"):
        parse_instruction("put the red block on the plate", names)
    with pytest.raises(UnknownTaskError, match="no red plate"):
        parse_instruction("put the red block on the red plate", names)
    with pytest.raises(UnknownTaskError, match="cannot check"):
        parse_instruction("stack the cup into the bowl", names)
    with pytest.raises(UnknownTaskError, match="itself"):
        parse_instruction("stack the red cup into the red cup", names)


def _settle(world: SimWorld, seconds: float = 0.6) -> None:
    world.step(int(seconds / world.timestep))


def test_block_on_plate_success_and_failure(world: SimWorld) -> None:
    world.reset(1)
    checker = TaskChecker(world, "put the red block on the blue plate")
    status = checker.status()
    assert not status.success and "from the centre" in status.detail and status.why == NOT_AT_TARGET
    plate = world.object_poses()["blue_plate"]
    over_plate = plate.copy()
    over_plate[:3, 3] += plate[:3, 2] * 0.06  # over its centre, in the air: at the target, not set down
    world.set_object_pose("red_block", over_plate)
    assert checker.status().why == NOT_SET_DOWN, checker.status().detail
    on_plate = plate.copy()
    on_plate[:3, 3] += plate[:3, 2] * (PLATE_THICKNESS + 0.002)
    world.set_object_pose("red_block", on_plate)
    _settle(world)
    assert checker.success(), checker.status().detail


def test_a_block_lying_on_another_face_is_on_the_plate_too(world: SimWorld) -> None:
    # a cube has no up: dropped onto the plate, it may come to rest on a side face (seen in the learned model's
    # attempts), and then it lies on the plate as much as standing on its bottom face does
    world.reset(1)
    checker = TaskChecker(world, "put the red block on the blue plate")
    plate = world.object_poses()["blue_plate"]
    on_side = plate.copy()
    on_side[:3, :3] = plate[:3, :3] @ np.array([[1.0, 0, 0], [0, 0, -1], [0, 1, 0]])  # a quarter turn about x
    # the block's frame is at its bottom face's centre: on its side, that point is half a side up and to the side
    on_side[:3, 3] += plate[:3, 2] * (PLATE_THICKNESS + BLOCK_SIZE / 2 + 0.002) + on_side[:3, 2] * (-BLOCK_SIZE / 2)
    world.set_object_pose("red_block", on_side)
    _settle(world)
    pose = world.object_poses()["red_block"]
    assert abs(pose[2, 2]) < 0.05, pose  # still on its side: the old upright test would fail it
    assert checker.success(), checker.status().detail
    in_air = on_side.copy()
    in_air[:3, 3] += plate[:3, 2] * 0.06
    world.set_object_pose("red_block", in_air)
    assert checker.status().why == NOT_SET_DOWN, checker.status().detail
    tilted = plate.copy()  # balanced on an edge in the air, 45 deg from every face: not lying flat
    c, s = np.cos(np.pi / 4), np.sin(np.pi / 4)
    tilted[:3, :3] = plate[:3, :3] @ np.array([[1.0, 0, 0], [0, c, -s], [0, s, c]])
    tilted[:3, 3] += plate[:3, 2] * (PLATE_THICKNESS + 0.01)
    world.set_object_pose("red_block", tilted)
    status = checker.status()
    assert status.why == NOT_SET_DOWN and "45 deg from lying flat" in status.detail, status.detail


def test_block_held_over_the_plate_is_not_success(world: SimWorld) -> None:
    world.reset(0)
    pick(world, "red_block", lift=0.05)
    kin = ArmKinematics.from_model(world.arm.name)
    plate = world.object_poses()["blue_plate"][:3, 3]
    r = world.tcp_pose()[:3, :3]
    drive_tcp(world, kin, plate + [0, 0, 0.05], r, 1.5)
    drive_tcp(world, kin, plate + [0, 0, PLATE_THICKNESS + BLOCK_SIZE / 2 + 0.001], r, 1.0)
    _settle(world, 0.3)
    status = TaskChecker(world, "put the red block on the blue plate").status()
    assert not status.success and "held" in status.detail and status.why == STILL_HELD
    world.set_gripper(1.0)
    _settle(world, 0.5)
    drive_tcp(world, kin, plate + [0, 0, 0.15], r, 1.0)
    _settle(world, 0.3)
    status = TaskChecker(world, "put the red block on the blue plate").status()
    assert status.success and status.why == DONE, status.detail


def test_cup_into_cup_and_block_in_basket(world: SimWorld) -> None:
    world.reset(3)
    checker = TaskChecker(world, "stack the red cup into the green cup")
    assert not checker.success()
    outer = world.object_poses()["green_cup"]
    above = outer.copy()
    above[:3, 3] += [0.0, 0.0, CUP_HEIGHT * 0.9]
    world.set_object_pose("red_cup", above)
    _settle(world, 1.0)
    assert checker.success(), checker.status().detail
    inner = world.object_poses()["red_cup"]
    assert 0.0 < inner[2, 3] - outer[2, 3] < CUP_HEIGHT  # nested, not standing on the rim

    basket = TaskChecker(world, "put the blue block in the basket")
    assert not basket.success()
    drop = world.object_poses()["basket"].copy()
    drop[:3, 3] += [0.01, -0.02, 0.03]
    world.set_object_pose("blue_block", drop)
    _settle(world)
    assert basket.success(), basket.status().detail


def test_scene_pieces_compose_into_franky_sim() -> None:
    franky_sim = pytest.importorskip("franky_sim.mujoco_simulator")
    from sim_mocks.scene_state import MjSceneState
    from sim_mocks.scenes import add_scene_pieces

    base = (0.0, 0.0, 0.75)
    sim = franky_sim.MujocoSimulator()
    sim.add_robot(position=base)
    names = add_scene_pieces(sim.scene, "franka_table", 0, base_pose=base, floor=False)
    model = mujoco.MjModel.from_xml_string(ET.tostring(sim.scene, encoding="unicode"))
    data = mujoco.MjData(model)
    state = MjSceneState(model, data, pose(base), SCENES["franka_table"].objects,
                         ("robot0_left_finger", "robot0_right_finger"))
    assert list(state.object_names) == names
    mujoco.mj_forward(model, data)
    for _ in range(300):
        mujoco.mj_step(model, data)
    for name, t in state.object_poses().items():
        assert abs(t[2, 3]) < 2e-3 and t[2, 2] > 0.999, name  # resting upright on the table top
    status = TaskChecker(state, "put the red block on the blue plate").status()
    assert not status.success and "red_block" in status.detail


def test_rendering_while_another_thread_steps(world: SimWorld) -> None:
    """The mock controllers step from one thread while a camera renders from another."""
    import threading

    world.reset(0)
    stop = threading.Event()
    steps = []

    def physics() -> None:
        while not stop.is_set():
            world.set_joint_targets(np.array(world.arm.home_q) + 0.2 * math.sin(world.time))
            world.step(5)
            steps.append(world.time)

    images = []

    def camera() -> None:  # a camera thread that did not create the world (GL contexts are per thread)
        images.extend(world.render(width=224, height=224) for _ in range(2))

    t = threading.Thread(target=physics)
    t.start()
    try:
        cam = threading.Thread(target=camera)
        cam.start()
        images.append(world.render(width=224, height=224))
        cam.join()
    finally:
        stop.set()
        t.join()
    assert len(steps) > 0 and len(images) == 3 and all(im.shape == (224, 224, 3) for im in images)


def test_every_layout_is_in_view(world: SimWorld) -> None:
    for seed in range(10):
        world.reset(seed)
        k = world.camera_intrinsics()
        for name, t in world.object_poses().items():
            u, v = _project(world, t[:3, 3], k.width, k.height)
            assert 20 < u < k.width - 20 and 20 < v < k.height - 20, (seed, name, u, v)
    world.reset(0)


def _solve_down_grasp(kin: ArmKinematics, q: np.ndarray, p: np.ndarray, yaw: float) -> float:
    """Position error (m) of damped least squares towards a tool-down pose, best over the four grasp yaws."""
    best = np.inf
    for k in range(4):
        r = _yaw(yaw + k * math.pi / 2) @ np.diag([1.0, -1.0, -1.0])
        qk = q.copy()
        for _ in range(150):
            t = kin.fk(qk)
            e = np.r_[p - t[:3, 3], pin.log3(r @ t[:3, :3].T)]
            if np.linalg.norm(e) < 1e-5:
                break
            j = kin.jacobian(qk)
            qk = np.clip(qk + j.T @ np.linalg.solve(j @ j.T + 1e-4 * np.eye(6), e), kin.q_min + 0.02, kin.q_max - 0.02)
        best = min(best, float(np.linalg.norm(e[:3])) + (0.0 if np.linalg.norm(e[3:]) < 0.02 else np.inf))
    return best


@pytest.mark.parametrize("scene", SCENE_NAMES)
def test_objects_are_placed_within_a_downward_grasp_reach(scene: str) -> None:
    """Each block / cup can be grasped from above at table height and carried at 0.14 m; plates and the basket
    can be reached from above at 0.12 m."""
    spec = SCENES[scene]
    kin = ArmKinematics.from_model(spec.arm_model)
    home = np.array(arm_spec(spec.arm_model).home_q)
    kinds = {o.name: o.kind for o in spec.objects}
    for seed in range(3):
        for name, (x, y, yaw) in sample_layout(spec.objects, spec.region, seed).items():
            heights = (0.02, 0.14) if kinds[name] in ("block", "cup") else (0.12,)
            for z in heights:
                err = _solve_down_grasp(kin, home, np.array([x, y, z]), yaw)
                assert err < 2e-3, f"seed {seed}: {name} at ({x:.3f}, {y:.3f}, {z}) is out of reach ({err:.4f} m)"


def test_customize_edits_the_scene_before_compiling() -> None:
    def add_marker(root: ET.Element) -> None:
        hand = root.find(".//body[@name='hand']")
        ET.SubElement(hand, "site", name="marker", pos="0 0 0.2", size="0.01")

    with SimWorld("realman_table", seed=0, customize=add_marker) as w:
        site = w.model.site("marker").id
        mujoco.mj_kinematics(w.model, w.data)
        tcp = w.tcp_pose()
        marker = np.linalg.inv(w.base_pose_in_world) @ np.append(w.data.site_xpos[site], 1.0)
        # 0.2 m along the hand's z from the flange = 0.05 m beyond the 0.15 m TCP
        np.testing.assert_allclose(marker[:3], tcp[:3, 3] + tcp[:3, 2] * 0.05, atol=1e-9)
