"""The ground floor: the contracts every part of the stack shares, importing nothing of the project.

    data.py        what crosses a boundary: CameraFrame, Observation, ActionChunk (16 x 7), JointState, JointCommand,
                   SafetyAction, SafetyEvent, SafetyLog
    devices.py     the interfaces every adapter implements: RobotDriver, Camera, Gripper, and their errors
    policy.py      Policy (the model) and PolicyClient (how the runtime reaches it)
    clock.py       Clock: the monotonic clock or simulated time
    exit_codes.py  how a session ends, as its process exit code

Drivers, policy, calibration, sim_mocks and the runtime's parts build on these; the application layer on top
(runtime/app.py, runtime/stack.py, the command lines) composes them. tests/test_layers.py keeps the stairs running
one way (docs/architecture.md, "Layers"). The data types are importable from the package itself
(``from runtime.contracts import JointState``); the others from their module.
"""

from runtime.contracts.data import (ACTION_DIM, CHUNK_LENGTH, ActionChunk, CameraFrame, JointCommand, JointState,
                                    Observation, SafetyAction, SafetyEvent, SafetyLog)

__all__ = ["ACTION_DIM", "CHUNK_LENGTH", "ActionChunk", "CameraFrame", "JointCommand", "JointState", "Observation",
           "SafetyAction", "SafetyEvent", "SafetyLog"]
