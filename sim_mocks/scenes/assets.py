"""In-memory MJCF assets: files a scene refers to by name that exist only as bytes in this process.

MuJoCo compiles an MJCF string against a virtual file system when it is given one
(`mujoco.MjModel.from_xml_string(xml, assets={name: bytes})`): a `<texture file="NAME">` whose NAME is a key of
that dictionary is read from it, not from disk. So a generated texture (the ChArUco board of
sim_mocks/charuco_in_scene.py) never has to be written anywhere: `register(name, data)` once, refer to `name` in
the MJCF, and compile with `compile_mjcf(xml)`, which hands MuJoCo the registered assets the text names.

A compiler we do not call (franky-sim's `MujocoSimulator` compiles its own scene tree, without assets) gets them
through `on_disk(root)`: for the duration of a `with`, the assets the tree names are written into a private
temporary folder and the tree points at them there; afterwards the tree names them as before and the folder is gone.
"""

from __future__ import annotations

import contextlib
import tempfile
import xml.etree.ElementTree as ET
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING

if TYPE_CHECKING:  # mujoco is imported where a model is compiled: a process sets MUJOCO_GL before it (render worker)
    import mujoco

_REGISTERED: dict[str, bytes] = {}
FILE_ATTRIBUTES = ("file",)  # <texture file>, <hfield file>, <mesh file>: the ones our generated assets use


def register(name: str, data: bytes) -> str:
    """Make `name` resolvable by compile_mjcf / on_disk in this process; returns `name`. A name is content:
    registering it again with other bytes is an error."""
    if "/" in name or "\\" in name or not name:
        raise ValueError(f"asset name {name!r} must be a plain file name")
    known = _REGISTERED.get(name)
    if known is not None and known != data:
        raise ValueError(f"asset {name!r} is already registered with other contents")
    _REGISTERED[name] = bytes(data)
    return name


def registered(name: str) -> bool:
    """Whether `name` is registered already (so a generator can skip making its bytes again)."""
    return name in _REGISTERED


def assets_named_in(xml: str) -> dict[str, bytes]:
    """The registered assets whose names appear in `xml` (what a compile of it needs from memory)."""
    return {name: data for name, data in _REGISTERED.items() if name in xml}


def compile_mjcf(xml: str, assets: dict[str, bytes] | None = None) -> mujoco.MjModel:
    """MjModel of an MJCF string, with the registered assets it names (plus `assets`, e.g. ones received from
    another process) on MuJoCo's virtual file system."""
    import mujoco

    return mujoco.MjModel.from_xml_string(xml, assets={**assets_named_in(xml), **(assets or {})})


@contextlib.contextmanager
def on_disk(root: ET.Element) -> Iterator[Path | None]:
    """Within the `with`, every element of `root` whose file attribute names a registered asset points at a copy of
    it in a private temporary folder (yielded; None when the tree names none); on leaving, the attributes are
    restored and the folder removed."""
    uses = [(el, attr) for el in root.iter() for attr in FILE_ATTRIBUTES if el.get(attr) in _REGISTERED]
    if not uses:
        yield None
        return
    with tempfile.TemporaryDirectory(prefix="cogact_mjcf_") as folder:
        for el, attr in uses:
            name = el.get(attr)
            path = Path(folder) / name
            if not path.exists():
                path.write_bytes(_REGISTERED[name])
            el.set(attr, str(path))
        try:
            yield Path(folder)
        finally:
            for el, attr in uses:
                el.set(attr, Path(el.get(attr)).name)
