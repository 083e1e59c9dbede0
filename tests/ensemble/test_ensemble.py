"""Ensembles against hand-computed values, time alignment with latency, late and missing chunks."""

from __future__ import annotations

import math

import numpy as np
import pytest

from runtime.config.schema import EnsembleConfig
from runtime.contracts import ActionChunk
from runtime.ensemble import (
    AdaptiveEnsembler,
    ChunkingEnsembler,
    InvalidChunk,
    NewestChunkEnsembler,
    TemporalEnsembler,
    build_ensembler,
    resolve_horizon,
    row_index,
)

DT = 0.2


def chunk(t_obs: float, fill=None, rid: int = 0) -> ActionChunk:
    """Row i, column c = 100 * id + 10 * i + c so that every entry names its chunk and row."""
    a = np.zeros((16, 7)) if fill is None else np.array(fill, dtype=float)
    if fill is None:
        a = np.array([[100 * rid + 10 * i + c + 1 for c in range(7)] for i in range(16)], dtype=float)
    return ActionChunk(t_obs=t_obs, actions=a, request_id=rid)


def test_row_index_rounds_to_the_nearest_step():
    assert row_index(1.0, 1.0, DT) == 0
    assert row_index(1.09, 1.0, DT) == 0
    assert row_index(1.11, 1.0, DT) == 1
    assert row_index(1.0 + 3 * DT, 1.0, DT) == 3
    assert row_index(0.9, 1.0, DT) == 0  # -0.5 rounds up to 0 (half-way goes forward)
    assert row_index(0.85, 1.0, DT) == -1


def test_reference_row_rule_with_chunks_every_step():
    """n chunks arriving every step: the j-th oldest contributes row n-1-j (the reference's deque rule)."""
    ens = AdaptiveEnsembler(horizon_k=7, period=DT, alpha=0.1)
    t0 = 10.0
    for n in range(1, 10):
        t = t0 + (n - 1) * DT
        ens.add(chunk(t, rid=n))
        ens.action_at(t)
        rows = ens.last_rows
        held = min(n, 7)
        assert len(rows) == held
        for j, r in enumerate(rows):
            assert r.index == held - 1 - j
        assert rows[-1].chunk.request_id == n  # the reference is the newest chunk's row 0


def test_adaptive_weights_hand_computed():
    """Two chunks whose rows for t are a = e1 (newest, reference) and b = e1 + e2 (older)."""
    ens = AdaptiveEnsembler(horizon_k=2, period=DT, alpha=0.1)
    old = np.zeros((16, 7))
    old[1] = [1, 1, 0, 0, 0, 0, 0]
    new = np.zeros((16, 7))
    new[0] = [1, 0, 0, 0, 0, 0, 0]
    ens.add(ActionChunk(t_obs=0.0, actions=old))
    ens.add(ActionChunk(t_obs=DT, actions=new))
    out = ens.action_at(DT)
    cos = 1 / math.sqrt(2)
    w_new, w_old = math.exp(0.1 * 1.0), math.exp(0.1 * cos)
    s = w_new + w_old
    expect = (w_new * new[0] + w_old * old[1]) / s
    np.testing.assert_allclose(out, expect, rtol=0, atol=1e-6)  # atol covers the 1e-7 in the cosine
    assert abs(out[1] - w_old / s) < 1e-6


def test_adaptive_opposite_prediction_weighs_less():
    ens = AdaptiveEnsembler(horizon_k=3, period=DT, alpha=2.0)
    a = np.tile([1.0, 0, 0, 0, 0, 0, 1], (16, 1))
    ens.add(ActionChunk(t_obs=0.0, actions=-a))
    ens.add(ActionChunk(t_obs=DT, actions=a))
    out = ens.action_at(DT)
    w_same, w_opp = math.exp(2.0), math.exp(-2.0)
    np.testing.assert_allclose(out[0], (w_same - w_opp) / (w_same + w_opp), atol=1e-6)


def test_history_shorter_than_k_uses_what_it_has():
    ens = AdaptiveEnsembler(horizon_k=7, period=DT)
    assert ens.action_at(0.0) is None
    c = chunk(0.0, rid=1)
    ens.add(c)
    np.testing.assert_allclose(ens.action_at(0.0), c.actions[0])  # one chunk: weight 1


def test_latency_shifts_the_row():
    """A chunk observed at t_obs but arriving 0.45 s later is used from its row 2 at the next step."""
    ens = NewestChunkEnsembler(DT)
    c = chunk(5.0, rid=3)
    ens.add(c)
    np.testing.assert_allclose(ens.action_at(5.0 + 0.45), c.actions[2])
    np.testing.assert_allclose(ens.action_at(5.0 + 0.6), c.actions[3])
    assert ens.action_at(5.0 + 16 * DT) is None  # past the chunk's end
    assert ens.action_at(4.5) is None  # before its observation


def test_late_chunk_is_inserted_in_time_order_and_too_old_is_dropped():
    ens = AdaptiveEnsembler(horizon_k=2, period=DT, alpha=0.0)  # alpha 0: plain mean, easy to hand-compute
    c1, c2, c3 = chunk(0.0, rid=1), chunk(DT, rid=2), chunk(2 * DT, rid=3)
    ens.add(c1)
    ens.add(c3)
    assert ens.add(c2)  # late, but newer than c1: replaces c1 in the window of 2
    t = 2 * DT
    np.testing.assert_allclose(ens.action_at(t), (c2.actions[1] + c3.actions[0]) / 2)
    assert not ens.add(chunk(-DT, rid=9))  # older than the full window: dropped
    np.testing.assert_allclose(ens.action_at(t), (c2.actions[1] + c3.actions[0]) / 2)


def test_missing_chunk_leaves_a_gap_the_older_rows_fill():
    ens = AdaptiveEnsembler(horizon_k=3, period=DT, alpha=0.0)
    c0, c2 = chunk(0.0, rid=1), chunk(2 * DT, rid=3)  # the chunk for t = DT never arrived
    ens.add(c0)
    np.testing.assert_allclose(ens.action_at(DT), c0.actions[1])
    ens.add(c2)
    np.testing.assert_allclose(ens.action_at(2 * DT), (c0.actions[2] + c2.actions[0]) / 2)


def test_temporal_weights_hand_computed():
    ens = TemporalEnsembler(horizon_k=16, period=DT, m=0.5)
    cs = [chunk(i * DT, rid=i + 1) for i in range(3)]
    for c in cs:
        ens.add(c)
    t = 2 * DT
    w = np.exp(-0.5 * np.arange(3))
    w /= w.sum()
    expect = w[0] * cs[0].actions[2] + w[1] * cs[1].actions[1] + w[2] * cs[2].actions[0]
    np.testing.assert_allclose(ens.action_at(t), expect)


def test_chunking_executes_first_n_then_switches():
    ens = ChunkingEnsembler(execute_n=2, period=DT)
    cs = [chunk(i * DT, rid=i + 1) for i in range(5)]
    used = []
    for i, c in enumerate(cs):
        ens.add(c)
        out = ens.action_at(i * DT)
        used.append(int(round(out[0])) - 1)  # 100 * rid + 10 * row
    # step 0: chunk 1 row 0; step 1: chunk 1 row 1; step 2: chunk 3 row 0; step 3: chunk 3 row 1; step 4: chunk 5
    assert used == [100, 110, 300, 310, 500]


def test_chunking_keeps_the_active_chunk_when_no_new_one_comes():
    ens = ChunkingEnsembler(execute_n=2, period=DT)
    c = chunk(0.0, rid=1)
    ens.add(c)
    for i in range(4):
        np.testing.assert_allclose(ens.action_at(i * DT), c.actions[i])


def test_invalid_chunks_are_refused_with_a_reason():
    ens = AdaptiveEnsembler(horizon_k=2, period=DT)
    with pytest.raises(InvalidChunk, match="16x7"):
        ens.add(ActionChunk(t_obs=0.0, actions=np.zeros((15, 7))))
    bad = np.zeros((16, 7))
    bad[3, 4] = np.nan
    with pytest.raises(InvalidChunk, match="row 3, column 4"):
        ens.add(ActionChunk(t_obs=0.0, actions=bad))
    with pytest.raises(InvalidChunk, match="t_obs"):
        ens.add(ActionChunk(t_obs=float("inf"), actions=np.zeros((16, 7))))
    assert ens.action_at(0.0) is None


def test_factory_kinds_and_derived_k():
    stats = {"action": {"std": [0.1, 0.1, 0.1, 0.1, 0.1, 0.1, 0.5]}}
    assert resolve_horizon(EnsembleConfig(), stats) == 2  # K = 0.2 / 0.1
    assert resolve_horizon(EnsembleConfig(horizon_k=5), stats) == 5
    with pytest.raises(ValueError, match="horizon_k"):
        resolve_horizon(EnsembleConfig(), None)
    assert isinstance(build_ensembler(EnsembleConfig(kind="temporal"), DT), TemporalEnsembler)
    assert isinstance(build_ensembler(EnsembleConfig(kind="chunking", execute_n=3), DT), ChunkingEnsembler)
    assert isinstance(build_ensembler(EnsembleConfig(kind="none"), DT), NewestChunkEnsembler)
    e = build_ensembler(EnsembleConfig(kind="adaptive", alpha=0.3), DT, stats)
    assert isinstance(e, AdaptiveEnsembler) and e.horizon_k == 2 and e.alpha == 0.3
