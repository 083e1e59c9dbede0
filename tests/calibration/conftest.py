"""Fixtures for the calibration tests (helpers in calib_sim_rig.py)."""

from __future__ import annotations

import pytest

from calib_sim_rig import make_rig


@pytest.fixture
def rig():
    """make_rig(...) whose worlds (and their renderers) are closed after the test."""
    worlds = []

    def build(*args, **kw):
        r = make_rig(*args, **kw)
        worlds.append(r.world)
        return r

    yield build
    for w in worlds:
        w.close()
