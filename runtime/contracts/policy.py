"""What a policy is to the rest of the stack: the model (``Policy``) and the way the runtime reaches it (``PolicyClient``).

``Policy`` is the protocol the policy server and the in-process client accept: the full 7B model (policy.vla.CogACT),
the small CPU backbone (policy.small_backbone.SmallPolicy) and the scripted expert (sim_mocks/scripted_expert.py)
satisfy it.

    predict(image, instruction, unnorm_key=None) -> (actions (16, 7) unnormalized, normalized (16, 7))

``image`` is an H x W x 3 uint8 RGB array (or a PIL image); actions are in the policy's action frame
(``action_frame``, or None when the robot YAML says which frame the checkpoint was trained in), rows are
a_t .. a_{t+15}, columns [dx, dy, dz, droll, dpitch, dyaw, gripper], gripper binarized (1 open, 0 closed).

``PolicyClient`` is what the policy worker (runtime/policy_worker.py) asks for chunks: the zenoh and stream clients
(policy/transport/), the in-process one, and simulated time's latency wrapper.

    infer(obs, timeout) -> ActionChunk     one 16 x 7 chunk for the observation (raises on timeout or a bad reply)
    meta() -> dict                         the server's model id, action frame and dataset statistics
    close()
"""

from __future__ import annotations

from typing import Any, Protocol, runtime_checkable

import numpy as np

from runtime.contracts.data import ActionChunk, Observation


@runtime_checkable
class Policy(Protocol):
    model_id: str
    action_frame: str | None

    @property
    def unnorm_keys(self) -> tuple[str, ...]: ...

    def predict(self, image: Any, instruction: str, unnorm_key: str | None = None) -> tuple[np.ndarray, np.ndarray]: ...


class PolicyClient(Protocol):
    def infer(self, obs: Observation, timeout: float | None = None) -> ActionChunk: ...

    def meta(self) -> dict[str, Any]: ...

    def close(self) -> None: ...
