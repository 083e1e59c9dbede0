"""DAgger's relabelling on simulated time: the learned policy drives, the scripted expert labels what it sees.

Behaviour cloning from the expert's own episodes only ever shows the states the expert visits; a learned policy
drifts off them, and nothing in its data says how to come back (the compounding error of imitation learning). DAgger
(Ross, Gordon & Bagnell, 2011) trains on the states the *learner* reaches instead, labelled by the expert: here the
scripted expert (sim_mocks/scripted_expert.py) plans from the simulator's privileged state, so it can label any state
the learned policy gets into.

`ExpertLabelClient` wraps the learner's policy client: every request is answered by the learner (that chunk is what
the runtime executes), and the expert plans from the same observation (its SimState at the frame's ``t_obs``,
WorldStateHistory) once per request, exactly as often as when it drives, so its phase machine steps as it does in
its own episodes. The expert's chunk goes to ``sink(t_obs, actions)``: the episode collector
(runtime/sim_time/episode_writer.py), which records at each policy step the expert's row for that step instead of
the action the runtime applied. Both chunks are in the policy's action format (the action frame through the believed
hand-eye calibration, the gripper), so the labels are what cogact-train reads from a demonstration.
"""

from __future__ import annotations

from typing import Any, Callable

import numpy as np

from runtime.contracts import ActionChunk, Observation

#: receives (t_obs, the expert's 16 x 7 chunk for that observation)
LabelSink = Callable[[float, np.ndarray], None]


class ExpertLabelClient:
    """A policy client: the learner's chunk for the runtime, the expert's for ``sink`` (the module docstring)."""

    def __init__(self, learner: Any, expert: Any, sink: LabelSink) -> None:
        self._learner = learner
        self._expert = expert
        self._sink = sink
        self.labelled = 0

    @property
    def timeout(self) -> float | None:
        return getattr(self._learner, "timeout", None)

    def meta(self) -> dict[str, Any]:
        return {**self._learner.meta(), "labels": "scripted expert (DAgger)"}

    def close(self) -> None:
        self._learner.close()

    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk:
        chunk = self._learner.infer(obs, timeout)
        actions, _ = self._expert.predict_at(obs.image, obs.instruction, None, obs.t_obs)
        self._sink(float(obs.t_obs), np.asarray(actions, dtype=np.float32))
        self.labelled += 1
        return chunk
