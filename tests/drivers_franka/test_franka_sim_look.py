"""franky-sim's scene wears the in-process scene's look (sim_mocks/franka_sim/inprocess_look.py): its FR3 is drawn
with our model's geoms where our model has them, its floor in our floor's colour, and the camera sees what the
in-process scene shows at the same joint angles; franky-sim's physics is unchanged."""

from __future__ import annotations

import xml.etree.ElementTree as ET

import cv2
import mujoco
import numpy as np
from franky_sim.mujoco_simulator import MujocoSimulator

from runtime.sim_time.camera import crop_render_plan
from sim_mocks.franka_sim.inprocess_look import LOOK_PREFIX, wear_inprocess_look
from sim_mocks.franka_sim.scene import ROBOT_PREFIX, build_franka_scene, compile_at_start
from sim_mocks.scenes.assets import compile_mjcf
from sim_mocks.world import SimWorld

Q = np.array([0.3, -0.3, 0.1, -2.2, 0.05, 2.0, 0.9])
FINGER = 0.03  # m, each finger's opening
CROP = (120, 184, 352)  # runtime/robots/franka_sim.yaml cameras[0].crop
SIZE = 128  # px, the shipped model's image


def _franky_model(q=Q, finger=FINGER) -> tuple[mujoco.MjModel, mujoco.MjData]:
    model, data = compile_at_start(build_franka_scene("franka_table", 0, initial_q=q))
    for joint in ("finger_joint1", "finger_joint2"):
        data.qpos[model.jnt_qposadr[model.joint(ROBOT_PREFIX + joint).id]] = finger
    mujoco.mj_kinematics(model, data)
    mujoco.mj_camlight(model, data)
    return model, data


def _inprocess_world(q=Q, finger=FINGER) -> SimWorld:
    world = SimWorld("franka_table", 0)
    m, d = world.model, world.data
    for i, v in enumerate(q, start=1):
        d.qpos[m.jnt_qposadr[m.joint(f"joint{i}").id]] = v
    for joint in ("finger_joint1", "finger_joint2"):
        d.qpos[m.jnt_qposadr[m.joint(joint).id]] = finger
    mujoco.mj_kinematics(m, d)
    mujoco.mj_camlight(m, d)
    return world


def test_every_geom_of_our_arm_is_drawn_where_our_arm_has_it_and_franky_sims_meshes_are_gone():
    model, data = _franky_model()
    world = _inprocess_world()
    m, d = world.model, world.data
    ours = [g for g in range(m.ngeom) if m.body(m.geom_bodyid[g]).name in
            ("base", *(f"link{i}" for i in range(1, 8)), "hand", "left_finger", "right_finger")]
    assert len(ours) >= 15
    for g in ours:
        name = m.geom(g).name
        look = model.geom(LOOK_PREFIX + name).id
        assert np.allclose(data.geom_xpos[look], d.geom_xpos[g], atol=1e-9), name
        assert np.allclose(data.geom_xmat[look], d.geom_xmat[g], atol=1e-9), name
        assert model.geom_type[look] == m.geom_type[g] and np.allclose(model.geom_size[look], m.geom_size[g])
        assert model.geom_contype[look] == 0 and model.geom_conaffinity[look] == 0  # drawn, never touched
    drawn = [model.geom(g).name for g in range(model.ngeom)
             if model.geom_group[g] <= 2 and model.body(model.geom_bodyid[g]).name.startswith(ROBOT_PREFIX)]
    assert drawn and all(n.startswith(LOOK_PREFIX) for n in drawn)  # no franky-sim mesh is drawn any more


def test_the_look_changes_no_mass_inertia_or_contact_of_franky_sims_arm():
    sim = MujocoSimulator()
    sim.add_robot(initial_q=tuple(Q), position=(0.0, 0.0, 0.75))
    plain = compile_mjcf(ET.tostring(sim.scene, encoding="unicode"))
    wear_inprocess_look(sim.scene, ROBOT_PREFIX)
    dressed = compile_mjcf(ET.tostring(sim.scene, encoding="unicode"))
    assert dressed.nbody == plain.nbody and dressed.nv == plain.nv and dressed.nu == plain.nu
    assert np.array_equal(dressed.body_mass, plain.body_mass)
    assert np.array_equal(dressed.body_inertia, plain.body_inertia)
    assert np.array_equal(dressed.body_ipos, plain.body_ipos)

    def touching(model):
        return sorted((model.geom(g).name, model.geom_type[g]) for g in range(model.ngeom)
                      if model.geom_contype[g] or model.geom_conaffinity[g])

    assert touching(dressed) == touching(plain)


def test_the_policy_sees_the_in_process_scene_at_the_same_joint_angles():
    """franky-sim's 640 x 576 frame, cropped to the profile's workspace square and taken to 128 px, against the
    in-process scene rendered as SimTimeCamera renders it for a 128-px policy (runtime/sim_time/camera.py)."""
    model, data = _franky_model()
    world = _inprocess_world()
    camera = world.camera_name
    left, top, side = CROP
    with mujoco.Renderer(model, 576, 640) as r:
        r.update_scene(data, camera=camera)
        square = r.render()[top:top + side, left:left + side]
    franky = cv2.resize(square, (SIZE, SIZE), interpolation=cv2.INTER_AREA).astype(int)
    w, h, (bx, by, bs) = crop_render_plan(640, 576, CROP, SIZE)
    with mujoco.Renderer(world.model, h, w) as r:
        r.update_scene(world.data, camera=camera)
        inprocess = r.render()[by:by + bs, bx:bx + bs].astype(int)
    world.close()
    # the arm, floor, shadows and objects agree; what differs is resampling and the objects' settling (the
    # in-process world drops them for 0.3 s at reset, this scene is at its first compile). franky-sim's own meshes
    # and checker floor, without shadows, were 19 grey levels off on average at full size
    diff = np.abs(franky - inprocess)
    assert diff.mean() < 3.0
    assert (diff.sum(axis=2) > 90).mean() < 0.03
