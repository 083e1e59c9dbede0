"""Action ensembles with time alignment (see each module's docstring)."""

from runtime.ensemble.adaptive import AdaptiveEnsembler, adaptive_weights
from runtime.ensemble.alignment import AlignedRow, ChunkWindow, InvalidChunk, row_index
from runtime.ensemble.base import Ensembler
from runtime.ensemble.chunking import ChunkingEnsembler, NewestChunkEnsembler
from runtime.ensemble.factory import build_ensembler, resolve_horizon
from runtime.ensemble.temporal import TemporalEnsembler, temporal_weights

__all__ = [
    "AdaptiveEnsembler", "AlignedRow", "ChunkWindow", "ChunkingEnsembler", "Ensembler", "InvalidChunk",
    "NewestChunkEnsembler", "TemporalEnsembler", "adaptive_weights", "build_ensembler", "resolve_horizon",
    "row_index", "temporal_weights",
]
