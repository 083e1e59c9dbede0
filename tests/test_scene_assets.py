"""In-memory MJCF assets (sim_mocks/scenes/assets.py): the ChArUco board's texture is compiled from memory, never
written to disk except for the moment a compiler we do not call (franky-sim's) needs a file, in a folder of its own
that is gone afterwards."""

from __future__ import annotations

import tempfile
import xml.etree.ElementTree as ET

import cv2
import numpy as np
import pytest

from calibration.board import BoardSpec
from sim_mocks.scenes import assets

TEXTURED_BOX = """<mujoco><asset><texture name="t" type="2d" file="{name}"/><material name="m" texture="t"/></asset>
<worldbody><geom type="box" size=".1 .1 .1" material="m"/></worldbody></mujoco>"""


def _png(grey: int) -> bytes:
    return cv2.imencode(".png", np.full((4, 6, 3), grey, np.uint8))[1].tobytes()


@pytest.fixture
def empty_tmp(tmp_path, monkeypatch):
    """tempfile's folder is an empty one of the test's, so anything written there is seen."""
    folder = tmp_path / "tmp"
    folder.mkdir()
    monkeypatch.setattr(tempfile, "tempdir", str(folder))
    return folder


def test_a_registered_texture_compiles_from_memory_and_a_name_is_its_content():
    name = assets.register("test_assets_grey.png", _png(200))
    model = assets.compile_mjcf(TEXTURED_BOX.format(name=name))
    assert model.ntex == 1 and (model.tex_width[0], model.tex_height[0]) == (6, 4)
    assert assets.register(name, _png(200)) == name  # the same bytes again: fine
    assert assets.registered(name) and not assets.registered("never_registered.png")
    with pytest.raises(ValueError, match="already registered"):
        assets.register(name, _png(10))
    with pytest.raises(ValueError, match="plain file name"):
        assets.register("sub/dir.png", _png(0))
    with pytest.raises(ValueError, match="unknown_texture.png"):  # MuJoCo's own error names the missing file
        assets.compile_mjcf(TEXTURED_BOX.format(name="unknown_texture.png"))


def test_on_disk_gives_a_compiler_files_only_inside_the_with(empty_tmp):
    name = assets.register("test_assets_dark.png", _png(30))
    root = ET.fromstring(TEXTURED_BOX.format(name=name))
    texture = root.find("asset/texture")
    with assets.on_disk(root) as folder:
        path = texture.get("file")
        assert folder is not None and folder.parent == empty_tmp and path == str(folder / name)
        assert open(path, "rb").read() == _png(30)
    assert texture.get("file") == name
    assert list(empty_tmp.iterdir()) == []
    with assets.on_disk(ET.fromstring("<mujoco/>")) as folder:  # nothing registered named: no folder at all
        assert folder is None
    assert list(empty_tmp.iterdir()) == []


def test_scenes_with_the_board_leave_nothing_on_disk(empty_tmp):
    from sim_mocks.charuco_in_scene import BOARD_BODY, charuco_world
    from sim_mocks.franka_sim.scene import build_franka_scene, compile_at_start

    board = BoardSpec(5, 4, 0.03, 0.022)
    world = charuco_world("realman_table", board)
    try:
        assert world.model.ntex >= 1 and world.render().std() > 0  # the textured board is in the compiled scene
    finally:
        world.close()
    model, _ = compile_at_start(build_franka_scene("franka_table", 0, charuco_board=board))
    assert model.nbody > 0 and BOARD_BODY in [model.body(i).name for i in range(model.nbody)]
    assert list(empty_tmp.iterdir()) == []
