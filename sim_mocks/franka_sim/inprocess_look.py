"""franky-sim's scene drawn the way the in-process franka_table scene is drawn, so the policy sees one world.

Every demonstration the shipped model learned from was rendered in SimWorld's franka_table scene: our FR3 model
(runtime/robots/models/fr3/arm.xml: cylinders and capsules, a white body, a dark hand and fingers), a grey floor and
a shadow-casting key light. franky-sim simulates its own FR3 (the vendor's meshes: white links with black joint
rings, an off-white hand) over a blue checker ground, and this project rendered it without shadows. The images
differed (arm, floor, shadows) while the camera, table, objects and lights were already the same pieces, and in real
time the model drove the arm off the workspace. `wear_inprocess_look` closes that gap; physics is left alone:

- franky-sim's visual geoms (its class "visual": group 2, contype = conaffinity = 0) move to group 5, which no
  renderer or viewer draws by default (MuJoCo's geomgroup flags: 0-2 on). They stay in the model: link0 has no
  <inertial> of its own, so its mass (2.8 kg) comes from its visual meshes.
- Our model's geoms are added to the same bodies, visual only (contype = conaffinity = 0, density 0), with our
  materials. The two models share franka_description's link frames (link0-7 and hand coincide), and the fingers'
  origins are the same; franky-sim turns its right finger body half a turn about z (quat "0 0 0 1", its slide axis
  +y in that frame is the hand's -y, our right finger's axis), so the right finger's geoms go in through that turn.
- The ground plane (world z = 0, where our floor is) gets our floor's colour and drawn size instead of the checker.
- The key light casts shadows, as in the in-process scene, at a cost a 2-core machine can pay beside the simulator
  and the policy: a 512 shadow map without multisampling. Rendered at 640 x 576 and taken to the policy's 128 px
  crop, that frame differs from the in-process render (1024 map, 2x MSAA at 233 x 209) by 1.70 grey levels on
  average, the 1024 / 2x render by 1.68, while it costs 34 ms of CPU per frame instead of 92 (llvmpipe on EGL;
  no shadows: 15 ms but 8.8 grey levels off).

Collision meshes, fingertip pads, inertias, joints and actuators are franky-sim's own and unchanged.
"""

from __future__ import annotations

import copy
import xml.etree.ElementTree as ET

from runtime.robots.models import mjcf_path
from sim_mocks.scenes.lights import set_headlight
from sim_mocks.scenes.table import FLOOR_RGBA, FLOOR_SIZE

LOOK_PREFIX = "look_"  # names of the added geoms and materials, so they never clash with franky-sim's
VISUAL_CLASS = "visual"  # franky-sim's fr3.xml default class of its visual meshes
HIDDEN_GROUP = "5"  # where they go: not drawn (mjvOption.geomgroup[5] is 0 by default)
GROUND_GEOM = "ground"  # franky-sim's ground plane
SHADOW_MAP = 512  # px, see the module doc

# our body -> (franky-sim body without its robot prefix, quat of our body in franky-sim's, MuJoCo w x y z)
BODY_PAIRS: dict[str, tuple[str, str | None]] = {
    "base": ("fr3_link0", None),
    **{f"link{i}": (f"fr3_link{i}", None) for i in range(1, 8)},
    "hand": ("hand", None),
    "left_finger": ("left_finger", None),
    "right_finger": ("right_finger", "0 0 0 1"),  # half a turn about z: franky-sim's body is turned by it
}
_GEOM_SHAPE_ATTRIBUTES = ("type", "size", "fromto", "pos", "quat", "euler", "axisangle", "zaxis", "material", "rgba")


def wear_inprocess_look(scene: ET.Element, robot_prefix: str, model: str = "fr3") -> list[str]:
    """Edit franky-sim's scene tree (before it is compiled) to look like the in-process scene; returns the names of
    the geoms added. `robot_prefix`: franky-sim's name prefix of the robot's bodies (robot0_)."""
    ours = ET.parse(mjcf_path(model)).getroot()
    bodies = {b.get("name"): b for b in scene.iter("body")}
    _add_materials(scene, ours)
    added: list[str] = []
    for our_name, (their_name, quat) in BODY_PAIRS.items():
        our_body = ours.find(f".//body[@name='{our_name}']")
        their_body = bodies.get(robot_prefix + their_name)
        if our_body is None or their_body is None:
            missing = our_name if our_body is None else robot_prefix + their_name
            raise KeyError(f"wear_inprocess_look: no body {missing!r} in {'our' if our_body is None else 'franky-sim'}"
                           " model")
        for geom in their_body.findall("geom"):
            if geom.get("class") == VISUAL_CLASS:
                geom.set("group", HIDDEN_GROUP)
        holder = their_body if quat is None else ET.SubElement(their_body, "frame", quat=quat)
        for geom in our_body.findall("geom"):
            added.append(_add_visual_geom(holder, geom))
    ground = scene.find(f".//geom[@name='{GROUND_GEOM}']")
    if ground is not None:
        ground.attrib.pop("material", None)
        ground.set("rgba", FLOOR_RGBA)
        ground.set("size", FLOOR_SIZE)
    set_headlight(scene, shadowsize=SHADOW_MAP, offsamples=0)
    return added


def _add_materials(scene: ET.Element, ours: ET.Element) -> None:
    asset = scene.find("asset")
    if asset is None:
        asset = ET.SubElement(scene, "asset")
    for material in ours.findall("asset/material"):
        m = copy.deepcopy(material)
        m.set("name", LOOK_PREFIX + material.get("name"))
        asset.append(m)


def _add_visual_geom(parent: ET.Element, geom: ET.Element) -> str:
    name = LOOK_PREFIX + geom.get("name", f"geom{len(parent)}")
    g = ET.SubElement(parent, "geom", name=name, contype="0", conaffinity="0", group="2", density="0")
    for key in _GEOM_SHAPE_ATTRIBUTES:
        value = geom.get(key)
        if value is not None:
            g.set(key, LOOK_PREFIX + value if key == "material" else value)
    return name
