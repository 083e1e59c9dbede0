"""What a CogACT openpi client sends and gets back, translated to and from the policy server's own wire format.

An openpi request is one observation dict (openpi-client's `infer(obs)`, msgpack: policy/transport/openpi_msgpack.py):

    image         H x W x 3 uint8 RGB array under the first of IMAGE_KEYS present, in this order:
                  "observation/image" (openpi's LIBERO examples), "image", "observation/exterior_image_1_left"
                  (openpi's DROID examples). It is the one camera the model sees; wrist images, state and every
                  other key are ignored.
    "prompt"      str: the instruction (openpi's name for it)
    "unnorm_key"  optional str: the dataset statistics to unnormalize with (needed when the checkpoint has several)
    "cfg_scale", "ddim_steps"   optional: the sampler settings of this request (policy/sampler_options.py)

It becomes a wire request (policy/transport/wire.py: `check_image` and `encode_request`, the checks a zenoh client's
request passes) and is answered by PolicyServer's own handler, which decodes and checks it again. Its reply becomes

    {"actions": (16, 7) float32 in the policy's action frame (rows a_t .. a_t+15; columns dx, dy, dz, droll, dpitch,
                dyaw, gripper with 1 open, 0 closed), "model_id": str,
     "server_timing": {"infer_ms": time in the model, "server_ms": time from receipt to reply}}

or, for any failure, an error text "STATUS: reason" (Status names of wire.py, e.g. "BAD_REQUEST: bad request: ...").
The metadata sent on connect is the server's meta (model_id, action_frame, unnorm_keys, chunk_shape, sampler,
statistics, ...) plus the openpi-specific fields of `openpi_metadata`.
"""

from __future__ import annotations

from collections.abc import Mapping
from typing import Any

import numpy as np

from policy.transport.openpi_msgpack import packb
from policy.transport.wire import MAX_SIDE, Status, check_image, decode_reply, encode_request
from runtime.contracts import ACTION_DIM, CHUNK_LENGTH

IMAGE_KEYS = ("observation/image", "image", "observation/exterior_image_1_left")
PROMPT_KEY = "prompt"
SAMPLER_KEYS = ("cfg_scale", "ddim_steps")
ACTION_COLUMNS = ("dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper")
#: one message at most: the largest image the wire accepts (MAX_SIDE x MAX_SIDE x 3) and 16 MiB for the rest (a
#: wrist image, the state), which openpi clients send along and the model ignores
MAX_REQUEST_BYTES = 3 * MAX_SIDE * MAX_SIDE + 16 * 2**20


def _scalar(value: Any) -> Any:
    return value.item() if isinstance(value, np.generic) else value


def request_from_obs(obs: Any, request_id: int) -> bytes:
    """The wire request for one openpi observation; ValueError says what is missing or wrong."""
    if not isinstance(obs, Mapping):
        raise ValueError(f"the observation must be a map of names to values, got {type(obs).__name__}")
    key = next((k for k in IMAGE_KEYS if k in obs), None)
    if key is None:
        raise ValueError(f"no image: send an H x W x 3 uint8 RGB array under one of {', '.join(IMAGE_KEYS)}")
    prompt = obs.get(PROMPT_KEY)
    if not isinstance(prompt, str):
        raise ValueError(f"{PROMPT_KEY!r} must be the instruction as a string, got "
                         f"{'nothing' if prompt is None else type(prompt).__name__}")
    unnorm_key = _scalar(obs.get("unnorm_key"))
    if unnorm_key is not None and not isinstance(unnorm_key, str):
        raise ValueError(f"'unnorm_key' must be a string, got {type(unnorm_key).__name__}")
    if not isinstance(obs[key], np.ndarray):
        raise ValueError(f"{key}: image must be an H x W x 3 uint8 RGB array, got {type(obs[key]).__name__}")
    try:
        image = check_image(obs[key])
    except ValueError as e:
        raise ValueError(f"{key}: {e}") from None
    options = {k: _scalar(obs[k]) for k in SAMPLER_KEYS if k in obs}
    if not all(isinstance(v, (int, float)) for v in options.values()):
        raise ValueError(f"{', '.join(SAMPLER_KEYS)} must be numbers, got {options}")
    return encode_request(request_id, image, prompt, unnorm_key or None, options=options or None)


def error_text(status: Status, error: str) -> str:
    """An error reply (a websocket text message, which openpi-client raises as RuntimeError)."""
    return f"{status.name}: {error}"


def reply_message(wire_reply: bytes) -> bytes | str:
    """The openpi reply for one wire reply of PolicyServer: msgpack bytes for OK, error text otherwise."""
    rep = decode_reply(wire_reply)
    if rep.status != Status.OK:
        return error_text(rep.status, rep.error)
    return packb({"actions": rep.actions, "model_id": rep.model_id,
                  "server_timing": {"infer_ms": rep.infer_ms, "server_ms": rep.server_ms}})


def model_image_size(policy: Any) -> int | None:
    """The side of the square image the model computes on (any image is resized to it); None when unknown."""
    for path in (("config", "image_size"), ("arch", "dino", "image_size")):
        node = policy
        for name in path:
            node = getattr(node, name, None)
        if isinstance(node, int):
            return node
    return None


def openpi_metadata(meta: Mapping[str, Any], policy: Any, max_request_bytes: int) -> dict[str, Any]:
    """The dict sent to every openpi client on connect: the server's meta plus how to talk to this model."""
    return {
        **meta,
        "protocol": "openpi-websocket-msgpack",
        "chunk_length": CHUNK_LENGTH,
        "action_dim": ACTION_DIM,
        "action_columns": list(ACTION_COLUMNS),
        "action_space": "end-effector deltas per step (m, rad) in action_frame, gripper absolute (1 open, 0 closed)",
        "image_keys": list(IMAGE_KEYS),
        "image_size": model_image_size(policy),
        "prompt_key": PROMPT_KEY,
        "max_request_bytes": max_request_bytes,
    }
