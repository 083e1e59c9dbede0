"""The table the arm stands on (top surface at z = 0 of the robot base frame) and the floor under it."""

from __future__ import annotations

import xml.etree.ElementTree as ET
from dataclasses import dataclass

import numpy as np

from sim_mocks.scenes.frames import as_pose, fmt, pos_quat_attrs

# contype / conaffinity of the world's static and loose objects: they touch each other (bit 1) and the arms,
# whose geoms are contype 2 / conaffinity 1 (see runtime/robots/models/generate.py)
WORLD_CONTYPE, WORLD_CONAFFINITY = "1", "3"


@dataclass(frozen=True)
class TableSpec:
    """A box table in the base frame: top at z = 0, spanning x_range x y_range, legs down to the floor."""

    x_range: tuple[float, float] = (-0.30, 0.95)
    y_range: tuple[float, float] = (-0.75, 0.75)
    height: float = 0.75  # floor is at z = -height in the base frame
    top_thickness: float = 0.04
    leg_half: float = 0.03
    rgba: tuple[float, float, float, float] = (0.62, 0.50, 0.38, 1.0)


def add_table(worldbody: ET.Element, base_pose=None, spec: TableSpec = TableSpec(), name: str = "table") -> str:
    """Add a static table whose top is the plane z = 0 of the base frame; return the body name."""
    t_wb = as_pose(base_pose)
    body = ET.SubElement(worldbody, "body", name=name, **pos_quat_attrs(t_wb))
    (x0, x1), (y0, y1) = spec.x_range, spec.y_range
    half_top = ((x1 - x0) / 2, (y1 - y0) / 2, spec.top_thickness / 2)
    ET.SubElement(body, "geom", name=f"{name}_top", type="box", size=fmt(half_top),
                  pos=fmt(((x0 + x1) / 2, (y0 + y1) / 2, -spec.top_thickness / 2)), rgba=fmt(spec.rgba),
                  contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY, friction="0.8 0.01 0.001")
    leg_len = spec.height - spec.top_thickness
    inset = spec.leg_half + 0.02
    for k, (x, y) in enumerate(((x0 + inset, y0 + inset), (x0 + inset, y1 - inset),
                                (x1 - inset, y0 + inset), (x1 - inset, y1 - inset))):
        ET.SubElement(body, "geom", name=f"{name}_leg{k}", type="box",
                      size=fmt((spec.leg_half, spec.leg_half, leg_len / 2)),
                      pos=fmt((x, y, -spec.top_thickness - leg_len / 2)), rgba=fmt(np.array(spec.rgba) * 0.8),
                      contype="0", conaffinity="0")
    return name


FLOOR_RGBA = "0.35 0.37 0.40 1"
FLOOR_SIZE = "5 5 0.1"  # half-extents (m) as drawn: a plane collides everywhere


def add_floor(worldbody: ET.Element, base_pose=None, table: TableSpec = TableSpec(), name: str = "floor") -> str:
    """A floor plane at z = -table.height of the base frame (skip it where the host scene has its own ground)."""
    t_wb = as_pose(base_pose)
    p = t_wb[:3, :3] @ np.array([0.0, 0.0, -table.height]) + t_wb[:3, 3]
    ET.SubElement(worldbody, "geom", name=name, type="plane", size=FLOOR_SIZE, pos=fmt(p),
                  rgba=FLOOR_RGBA, contype=WORLD_CONTYPE, conaffinity=WORLD_CONAFFINITY)
    return name
