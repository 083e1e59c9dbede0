from __future__ import annotations

from runtime.config.schema import GripperMapping
from runtime.gripper import GripperMapper


def states(mapper: GripperMapper, values):
    return [mapper.step(v).is_open for v in values]


def test_threshold_and_opening_mapping():
    m = GripperMapper(GripperMapping(threshold=0.5, open_opening=0.9, closed_opening=0.1))
    d = m.step(0.7)
    assert d.is_open and d.opening == 0.9 and not d.changed
    d = m.step(0.2)
    assert not d.is_open and d.opening == 0.1 and d.changed


def test_hysteresis_band_keeps_the_state():
    m = GripperMapper(GripperMapping(threshold=0.5, hysteresis=0.2))
    # open; 0.35 is inside the band (>= 0.3): stays open; 0.25 closes; 0.65 inside band: stays closed; 0.75 opens
    assert states(m, [1.0, 0.35, 0.25, 0.65, 0.75]) == [True, True, False, False, True]


def test_sticky_repeats_hold_a_change():
    m = GripperMapper(GripperMapping(sticky_repeats=2))
    out = []
    for v in [1, 0, 1, 1, 1, 0]:
        d = m.step(v)
        out.append((d.is_open, d.held_by_sticky))
    # close at step 1, held closed for 2 more steps despite 1s, opens at step 4, then held at step 5
    assert out == [(True, False), (False, False), (False, True), (False, True), (True, False), (True, True)]


def test_non_finite_is_ignored():
    m = GripperMapper()
    m.step(0.0)
    d = m.step(float("nan"))
    assert not d.is_open and d.ignored_non_finite
    fresh = GripperMapper()
    assert fresh.step(float("nan")).is_open
