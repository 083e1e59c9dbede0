"""A policy's training statistics reach the runtime through meta, in process and over zenoh, so that an adaptive
ensemble without policy.ensemble.horizon_k (the shipped realman / franka profiles) gets K = C / std from them."""

from __future__ import annotations

import json

import numpy as np
import pytest

from policy.statistics import ensemble_window, motion_std
from policy.transport.client import InProcessPolicyClient, ZenohPolicyClient
from policy.transport.server import PolicyServer
from policy.transport.statistics_meta import statistics_block, statistics_meta
from runtime.config.schema import EnsembleConfig
from runtime.ensemble.factory import resolve_horizon
from runtime.zenoh_session import free_tcp_port, open_session

STATS = {"sim_default": {"action": {"std": np.array([0.01, 0.02, 0.01, 0.05, 0.05, 0.05, 0.4], np.float32),
                                    "q01": [-1.0] * 7, "q99": [1.0] * 7, "mask": [True] * 6 + [False]}}}


class StatsPolicy:
    model_id = "stats-only"
    unnorm_keys = ("sim_default",)
    statistics = STATS

    def predict_action(self, image, instruction, unnorm_key=None):
        return np.zeros((16, 7), np.float32), None


def test_statistics_are_plain_json_and_pick_the_only_or_named_dataset():
    meta = {"statistics": statistics_meta(StatsPolicy())}
    json.dumps(meta)  # numpy arrays became lists
    assert statistics_block(meta, None) == statistics_block(meta, "sim_default")
    assert statistics_block(meta, "bridge_orig") is None
    assert statistics_block({"statistics": {"a": {}, "b": {}}}, None) is None  # several datasets: a key is needed
    assert statistics_meta(object()) == {}


def test_in_process_meta_sizes_the_adaptive_window():
    block = statistics_block(InProcessPolicyClient(StatsPolicy()).meta(), None)
    k = resolve_horizon(EnsembleConfig(kind="adaptive"), block)
    assert k == min(ensemble_window(motion_std(STATS["sim_default"]), 0.2), 16)


@pytest.mark.slow
def test_served_meta_carries_the_statistics():
    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    session = open_session(listen=[endpoint], connect=[])
    server = PolicyServer(StatsPolicy(), session)
    client = ZenohPolicyClient(connect=[endpoint], timeout=5.0)
    try:
        block = statistics_block(client.meta(), "sim_default")
        assert np.allclose(block["action"]["std"], STATS["sim_default"]["action"]["std"])
    finally:
        client.close()
        server.close()
        session.close()
