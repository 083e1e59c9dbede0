"""Cartesian target: caps, composition from the previous target, lead bound, workspace and table clamp, slerp."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from runtime.contracts import SafetyAction
from runtime.motion.frames import rotation_angle, rotvec_to_matrix, rpy_to_matrix
from runtime.motion.target import CartesianTarget, PoseInterpolator, TargetLimits, cap_delta


@pytest.fixture(scope="module")
def limits(configs):
    return TargetLimits.from_config(configs["franka_sim"])


def make(limits):
    events = []
    t = CartesianTarget(limits, lambda v: events.append((v.kind, v.detail, v.reaction)))
    t.reset(np.array([0.4, 0.0, 0.3]), np.eye(3))
    return t, events


def test_caps_keep_direction(limits):
    dp, dR, note = cap_delta(np.array([0.3, 0.4, 0.0]), rotvec_to_matrix([0, 0, 0.9]), 0.05, 0.3)
    assert np.allclose(dp, [0.03, 0.04, 0.0])
    assert rotation_angle(dR) == pytest.approx(0.3)
    assert np.allclose(dR, rotvec_to_matrix([0, 0, 0.3]))
    assert "translation" in note and "rotation" in note


def test_accumulates_from_previous_target_not_measured(limits):
    t, ev = make(limits)
    meas_p = np.array([0.39, 0.0, 0.3])  # lagging measurement
    for _ in range(3):
        t.step(np.array([0.01, 0, 0]), np.eye(3), meas_p, np.eye(3))
    assert np.allclose(t.p, [0.43, 0.0, 0.3])
    assert ev == []


def test_lead_bound_pulls_back(limits):
    t, ev = make(limits)
    meas = np.array([0.4, 0.0, 0.3])
    for _ in range(5):
        t.step(np.array([0.05, 0, 0]), np.eye(3), meas, np.eye(3))
    assert np.linalg.norm(t.p - meas) == pytest.approx(limits.max_lead_m)
    assert any(k == "target_lead" and a is SafetyAction.CLAMP for k, _, a in ev)


def test_rotation_lead_bound(limits):
    t, ev = make(limits)
    for _ in range(5):
        t.step(np.zeros(3), rotvec_to_matrix([0, 0, 0.3]), t.p.copy(), np.eye(3))
    assert rotation_angle(t.R) == pytest.approx(limits.max_lead_rad)
    assert any(k == "target_lead_rotation" for k, _, _ in ev)


def test_workspace_and_table(limits):
    t, ev = make(limits)
    t.reset(np.array([0.74, 0.39, 0.02]), np.eye(3))
    meas = t.p.copy()
    t.step(np.array([0.05, 0.05, 0.0]), np.eye(3), meas, np.eye(3))
    assert np.all(t.p <= limits.box_max) and any(k == "target_workspace" for k, _, _ in ev)
    ev.clear()
    t.step(np.array([0.0, 0.0, -0.05]), np.eye(3), t.p.copy(), np.eye(3))
    assert t.p[2] == pytest.approx(limits.box_min[2])
    assert limits.box_min[2] >= 0.0 + 0.01  # table plane 0 + clearance 0.01 raised the floor
    assert [k for k, _, _ in ev] == ["target_table_plane"]


@given(st.lists(st.tuples(*[st.floats(-1.0, 1.0)] * 6), min_size=1, max_size=30))
@settings(max_examples=60)
def test_target_always_in_box_and_near_measured(limits, deltas):
    t, _ = make(limits)
    meas_p, meas_R = t.p.copy(), np.eye(3)
    for d in deltas:
        d = np.array(d)
        t.step(d[:3], rpy_to_matrix(*d[3:]), meas_p, meas_R)
        assert np.all(t.p >= limits.box_min - 1e-12) and np.all(t.p <= limits.box_max + 1e-12)
        assert np.linalg.norm(t.p - meas_p) <= limits.max_lead_m + 1e-9
        assert rotation_angle(t.R @ meas_R.T) <= limits.max_lead_rad + 1e-9


def test_interpolator():
    it = PoseInterpolator()
    R0, R1 = np.eye(3), rotvec_to_matrix([0, 0, 1.0])
    it.start(np.zeros(3), R0, np.array([0.1, 0, 0]), R1, 10.0, 0.2)
    p, R = it.at(10.1)
    assert np.allclose(p, [0.05, 0, 0])
    assert np.allclose(R, rotvec_to_matrix([0, 0, 0.5]))
    assert np.allclose(it.at(9.0)[0], 0.0)
    assert np.allclose(it.at(11.0)[0], [0.1, 0, 0]) and np.allclose(it.at(11.0)[1], R1)
    assert it.done(10.2001) and not it.done(10.19)
