"""A spy on an EpisodeCollector's expert labels, for the DAgger and DART episode tests."""

from __future__ import annotations

import numpy as np

from runtime.sim_time.episode_writer import EpisodeCollector


def spy_on_expert_chunks(col: EpisodeCollector) -> dict[float, np.ndarray]:
    """Wrap ``col.expert_chunk`` so every labelling chunk is still taken and also kept, by t_obs, in the returned
    dict (a copy: the collector's own rows stay as the caller hands them)."""
    chunks: dict[float, np.ndarray] = {}
    take = col.expert_chunk

    def spy(t_obs: float, actions: np.ndarray) -> None:
        chunks[t_obs] = actions.copy()
        take(t_obs, actions)

    col.expert_chunk = spy
    return chunks
