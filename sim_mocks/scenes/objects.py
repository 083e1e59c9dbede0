"""Graspable task objects (blocks, plates, stackable cups, a basket) and their seeded, non-overlapping layout.

Every object is a free body named after its colour and kind (`red_block`, `blue_plate`, `green_cup`, `basket`) with
a free joint `<name>_joint`. Its frame is at the object's bottom centre, z up, so a resting object sits at z = 0 on
the table (z = 0 of the base frame); `ObjectSpec.height` gives the top. A block's centre is `height / 2` above its
frame. Cups are tapered (wider at the rim) so that identical cups nest.

Layout: centres are drawn in a polar sector of the base frame (the arm's comfortable reach), largest objects first,
each at least `r_i + r_j + gap` from every other and clear of the arm's base, with a random yaw. Everything comes
from `numpy.random.default_rng(seed)`, so a seed fixes the layout.
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from sim_mocks.scenes.frames import as_pose, fmt, pos_quat_attrs, pose
from sim_mocks.scenes.table import WORLD_CONAFFINITY, WORLD_CONTYPE

COLORS: dict[str, tuple[float, float, float, float]] = {
    "red": (0.85, 0.10, 0.10, 1.0),
    "green": (0.10, 0.62, 0.20, 1.0),
    "blue": (0.12, 0.28, 0.85, 1.0),
    "yellow": (0.95, 0.80, 0.10, 1.0),
}
BASKET_RGBA = (0.55, 0.38, 0.20, 1.0)

BLOCK_SIZE = 0.04
PLATE_RADIUS, PLATE_THICKNESS = 0.07, 0.012
CUP_BOTTOM_RADIUS, CUP_TOP_RADIUS, CUP_HEIGHT, CUP_WALL = 0.022, 0.034, 0.065, 0.003
CUP_SEGMENTS = 12
BASKET_HALF, BASKET_HEIGHT, BASKET_WALL = 0.075, 0.07, 0.005
GAP = 0.015  # minimum clearance between footprints, m
SETTLE_LIFT = 0.0005  # objects are spawned this far above the table


@dataclass(frozen=True)
class ObjectSpec:
    name: str
    kind: str  # block | plate | cup | basket
    color: str  # colour word ("" for the basket)
    footprint: float  # radius of a circle containing the object's footprint, m
    height: float  # from the bottom to the top, m

    @property
    def joint(self) -> str:
        return f"{self.name}_joint"


def _rgba(spec: ObjectSpec, lighten: float = 0.0) -> str:
    rgba = np.array(BASKET_RGBA if spec.kind == "basket" else COLORS[spec.color])
    rgba[:3] = rgba[:3] + (1.0 - rgba[:3]) * lighten
    return fmt(rgba)


def block_centre(t_block: np.ndarray) -> np.ndarray:
    """A block's centre from its pose: its frame sits at the centre of the face it was made standing on (the body's
    bottom), so the centre is half a side along the block's own z axis, whichever way the block now lies."""
    return t_block[:3, 3] + t_block[:3, 2] * (BLOCK_SIZE / 2)


def block(color: str) -> ObjectSpec:
    return ObjectSpec(f"{color}_block", "block", color, BLOCK_SIZE / math.sqrt(2.0), BLOCK_SIZE)


def plate(color: str) -> ObjectSpec:
    return ObjectSpec(f"{color}_plate", "plate", color, PLATE_RADIUS, PLATE_THICKNESS)


def cup(color: str) -> ObjectSpec:
    return ObjectSpec(f"{color}_cup", "cup", color, CUP_TOP_RADIUS + CUP_WALL, CUP_HEIGHT)


def basket() -> ObjectSpec:
    return ObjectSpec("basket", "basket", "", BASKET_HALF * math.sqrt(2.0), BASKET_HEIGHT)


DEFAULT_OBJECTS: tuple[ObjectSpec, ...] = (
    *(block(c) for c in ("red", "green", "blue", "yellow")),
    plate("blue"),
    plate("yellow"),
    cup("red"),
    cup("green"),
    basket(),
)


def _geom(body: ET.Element, name: str, **attrs: str) -> None:
    ET.SubElement(body, "geom", name=name, contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, **attrs)


def _fill_block(body: ET.Element, spec: ObjectSpec) -> None:
    h = BLOCK_SIZE / 2
    _geom(body, f"{spec.name}_geom", type="box", size=fmt((h, h, h)), pos=fmt((0, 0, h)), rgba=_rgba(spec),
          density="600", condim="4", friction="1.0 0.01 0.001")


def _fill_plate(body: ET.Element, spec: ObjectSpec) -> None:
    _geom(body, f"{spec.name}_geom", type="cylinder", size=fmt((PLATE_RADIUS, PLATE_THICKNESS / 2)),
          pos=fmt((0, 0, PLATE_THICKNESS / 2)), rgba=_rgba(spec, lighten=0.35), density="2000",
          friction="0.9 0.01 0.001")


def _fill_cup(body: ET.Element, spec: ObjectSpec) -> None:
    """A bottom disk and CUP_SEGMENTS flat wall boxes leaning outwards by beta = atan((r_top - r_bottom) / h)."""
    rb, rt, h, t = CUP_BOTTOM_RADIUS, CUP_TOP_RADIUS, CUP_HEIGHT, CUP_WALL
    _geom(body, f"{spec.name}_bottom", type="cylinder", size=fmt((rb, t / 2)), pos=fmt((0, 0, t / 2)),
          rgba=_rgba(spec), density="1000", condim="4", friction="1.0 0.01 0.001")
    beta = math.atan2(rt - rb, h)
    slant = math.hypot(h - t, rt - rb)
    half_width = math.pi * (rt + t) / CUP_SEGMENTS * 1.05  # wide enough to close the wall at the rim
    r_mid = (rb + rt) / 2 + t / 2
    for k in range(CUP_SEGMENTS):
        phi = 2 * math.pi * k / CUP_SEGMENTS
        cphi, sphi, cb, sb = math.cos(phi), math.sin(phi), math.cos(beta), math.sin(beta)
        # box axes: x radial (thickness), y tangential, z along the slant; R = Rz(phi) Ry(beta)
        rz = np.array([[cphi, -sphi, 0], [sphi, cphi, 0], [0, 0, 1]])
        rot = rz @ np.array([[cb, 0, sb], [0, 1, 0], [-sb, 0, cb]])
        center = (r_mid * cphi, r_mid * sphi, t + (h - t) / 2)  # walls stand on the bottom disk
        t_geom = np.eye(4)
        t_geom[:3, :3], t_geom[:3, 3] = rot, center
        _geom(body, f"{spec.name}_wall{k}", type="box", size=fmt((t / 2, half_width, slant / 2)),
              rgba=_rgba(spec), density="1000", condim="4", friction="1.0 0.01 0.001", **pos_quat_attrs(t_geom))


def _fill_basket(body: ET.Element, spec: ObjectSpec) -> None:
    a, h, w = BASKET_HALF, BASKET_HEIGHT, BASKET_WALL
    _geom(body, f"{spec.name}_bottom", type="box", size=fmt((a, a, w / 2)), pos=fmt((0, 0, w / 2)),
          rgba=_rgba(spec), density="400")
    for k, (x, y, sx, sy) in enumerate(((a - w / 2, 0, w / 2, a), (-a + w / 2, 0, w / 2, a),
                                        (0, a - w / 2, a, w / 2), (0, -a + w / 2, a, w / 2))):
        _geom(body, f"{spec.name}_wall{k}", type="box", size=fmt((sx, sy, (h - w) / 2)),
              pos=fmt((x, y, w + (h - w) / 2)),
              rgba=_rgba(spec, lighten=0.15), density="400")


_FILLERS = {"block": _fill_block, "plate": _fill_plate, "cup": _fill_cup, "basket": _fill_basket}


@dataclass(frozen=True)
class PlacementRegion:
    """Where object centres may go, in the base frame: radius r_min..r_max from the base axis, |bearing| <= max."""

    r_min: float
    r_max: float
    bearing_max_deg: float
    base_clearance: float = 0.10  # keep footprints this far from the base axis

    def sample(self, rng: np.random.Generator) -> np.ndarray:
        r = math.sqrt(rng.uniform(self.r_min**2, self.r_max**2))  # uniform over the area
        b = math.radians(rng.uniform(-self.bearing_max_deg, self.bearing_max_deg))
        return np.array([r * math.cos(b), r * math.sin(b)])


def sample_layout(objects: tuple[ObjectSpec, ...], region: PlacementRegion, seed: int,
                  tries_per_object: int = 400, restarts: int = 100) -> dict[str, tuple[float, float, float]]:
    """{name: (x, y, yaw)} in the base frame: non-overlapping footprints, deterministic in `seed`."""
    rng = np.random.default_rng(seed)
    order = sorted(objects, key=lambda o: -o.footprint)
    for _ in range(restarts):
        placed: dict[str, tuple[float, float, float]] = {}
        centers: list[tuple[np.ndarray, float]] = []
        for obj in order:
            for _ in range(tries_per_object):
                xy = region.sample(rng)
                if np.linalg.norm(xy) < region.base_clearance + obj.footprint:
                    continue
                if all(np.linalg.norm(xy - c) >= obj.footprint + r + GAP for c, r in centers):
                    placed[obj.name] = (float(xy[0]), float(xy[1]), float(rng.uniform(-math.pi, math.pi)))
                    centers.append((xy, obj.footprint))
                    break
            else:
                break
        if len(placed) == len(objects):
            return placed
    raise RuntimeError(f"could not place {len(objects)} objects without overlap in {region} (seed {seed})")


def object_pose_in_base(xy_yaw: tuple[float, float, float]) -> np.ndarray:
    x, y, yaw = xy_yaw
    return pose((x, y, SETTLE_LIFT), yaw)


def add_task_objects(worldbody: ET.Element, seed: int, base_pose=None, region: PlacementRegion | None = None,
                     objects: tuple[ObjectSpec, ...] = DEFAULT_OBJECTS) -> list[str]:
    """Add the free task objects, laid out from `seed`, to `worldbody`; return their body names.

    `base_pose`: the robot base in the world (4x4 or translation). `region`: where centres go (base frame).
    """
    region = region or PlacementRegion(0.30, 0.60, 55.0)
    t_wb = as_pose(base_pose)
    layout = sample_layout(objects, region, seed)
    for obj in objects:
        t_world_obj = t_wb @ object_pose_in_base(layout[obj.name])
        body = ET.SubElement(worldbody, "body", name=obj.name, **pos_quat_attrs(t_world_obj))
        ET.SubElement(body, "freejoint", name=obj.joint)
        _FILLERS[obj.kind](body, obj)
    return [o.name for o in objects]
