"""The gripper channel, apart from the arm's joint commands.

Per policy step the session maps the model's gripper value to an opening (`GripperMapper`, mapping.py: hysteresis,
sticky repeats, the gripper's range) and, when it changes, posts it to the channel: a `GripperCommander`
(commander.py, its own thread: some vendors' gripper calls block) over the `Gripper` (runtime/contracts/devices.py) - the CAN
gripper, or the one the arm's controller drives (`RobotDriver.gripper`); `NoGripper` for an arm without one. On
simulated time runtime/sim_time/session.py's `InlineGripper` sends in the control thread instead (deterministic).
"""

from runtime.gripper.commander import GripperCommander, NoGripper, gripper_channel
from runtime.gripper.mapping import GripperDecision, GripperMapper

__all__ = ["GripperCommander", "GripperDecision", "GripperMapper", "NoGripper", "gripper_channel"]
