"""Plain data passed between the parts of the stack.

Only numpy arrays and dataclasses cross a boundary (camera -> policy -> ensembler -> motion core -> driver); no
framework objects. Units are SI (m, rad, s); time is `time.monotonic()` seconds, never wall clock.
"""

from __future__ import annotations

import enum
from dataclasses import dataclass, field

import numpy as np

CHUNK_LENGTH = 16  # a_t .. a_{t+15}: the current action plus N = 15 future ones (CogACT paper)
ACTION_DIM = 7  # [dx, dy, dz, droll, dpitch, dyaw, gripper]; gripper 1 = open, 0 = closed


@dataclass(frozen=True)
class CameraFrame:
    """One image from a camera, stamped when it was exposed (monotonic seconds)."""

    image: np.ndarray  # H x W x 3 uint8, RGB
    t: float
    seq: int
    camera_serial: str = ""


@dataclass(frozen=True)
class Observation:
    """What the policy sees at one policy step."""

    image: np.ndarray  # H x W x 3 uint8, RGB
    t_obs: float  # monotonic time the image was taken
    instruction: str
    joint_state: "JointState | None" = None


@dataclass(frozen=True)
class ActionChunk:
    """A policy's prediction from one observation: row i is the action for time t_obs + i * action_period."""

    t_obs: float
    actions: np.ndarray  # CHUNK_LENGTH x ACTION_DIM float, unnormalized, in the policy's action frame
    model_id: str = ""
    request_id: int = 0
    infer_ms: float = float("nan")  # server-side inference time
    t_received: float = float("nan")  # monotonic time the chunk reached the runtime


@dataclass(frozen=True)
class JointState:
    """Measured arm state."""

    q: np.ndarray  # rad
    dq: np.ndarray  # rad/s
    t: float  # monotonic time of the measurement
    gripper: float = float("nan")  # normalized opening, 1 = open, 0 = closed


@dataclass(frozen=True)
class JointCommand:
    """One control tick's command to the arm. The gripper is a channel of its own (runtime/gripper/: its requests
    go through a thread to the `Gripper`, since some vendors' gripper calls block), so it is not part of it."""

    q: np.ndarray  # rad
    dq: np.ndarray  # rad/s
    ddq: np.ndarray  # rad/s^2
    t: float


class SafetyAction(str, enum.Enum):
    """What a safety layer did about a problem, from mildest to strongest."""

    CLAMP = "clamp"  # the value was changed to lie inside the limits
    REJECT = "reject"  # the input was dropped, the previous target kept
    HOLD = "hold"  # the target holds at its current value
    BRAKE = "brake"  # jerk-limited stop, then hold
    ESTOP = "estop"  # stop and stay stopped until reset


@dataclass(frozen=True)
class SafetyEvent:
    """A safety layer acted. `kind` is a stable machine name (e.g. "non_finite_action"); `detail` is for people."""

    kind: str
    detail: str
    t: float
    action: SafetyAction
    layer: str = ""  # which layer: policy_output, target, ik, filter, ruckig, guard, watchdog


@dataclass
class SafetyLog:
    """Collects SafetyEvents; counts by kind for summaries."""

    events: list[SafetyEvent] = field(default_factory=list)

    def add(self, event: SafetyEvent) -> None:
        self.events.append(event)

    def counts(self) -> dict[str, int]:
        out: dict[str, int] = {}
        for e in self.events:
            out[e.kind] = out.get(e.kind, 0) + 1
        return out

    def __len__(self) -> int:
        return len(self.events)
