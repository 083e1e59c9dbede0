"""Arm kinematics on pinocchio, from the URDFs shipped in runtime/robots/models/ (shared by IK, safety, calibration).

The URDF (written by runtime/robots/models/generate.py) holds 9 joints: the arm's `joint1`..`joint7` (revolute) and
the gripper's `finger_joint1` / `finger_joint2` (prismatic; finger_joint2 carries a <mimic> of finger_joint1).
`ArmKinematics` locks both finger joints at 0 (`pin.buildReducedModel`): the TCP and every arm frame are independent
of the finger travel. A placo IK built on the same URDF locks them the same way (e.g. joint masks / fixed joints on
the names in `GRIPPER_JOINT_NAMES`); mimic joints are ignored by pinocchio's default URDF parser, so they load as two
ordinary prismatic joints.

Frames: the pinocchio world is the robot base frame (`base` link; the table top is z = 0). `fk(q)` is T_base_tcp.
`jacobian(q)` is the TCP's 6x7 Jacobian in LOCAL_WORLD_ALIGNED: the TCP point's velocity and the angular velocity,
both in base axes, rows (vx, vy, vz, wx, wy, wz):  [v; w] = J(q) dq.
"""

from __future__ import annotations

import math
from pathlib import Path

import numpy as np
import pinocchio as pin

from runtime.robots.models import ARM_JOINT_NAMES, GRIPPER_JOINT_NAMES, mjcf_path, urdf_path

__all__ = ["ArmKinematics", "urdf_path", "mjcf_path", "ARM_JOINT_NAMES", "GRIPPER_JOINT_NAMES"]

_sum = np.add.reduce  # ndarray.sum() minus numpy's Python-level wrapper (same pairwise summation, same result)


class ArmKinematics:
    """Forward kinematics and Jacobians of one 7-DoF arm (gripper joints locked). Not thread-safe: one per thread."""

    def __init__(self, urdf: str | Path, tcp_frame: str = "tcp", model_name: str | None = None) -> None:
        full = pin.buildModelFromUrdf(str(urdf))
        lock = [full.getJointId(n) for n in GRIPPER_JOINT_NAMES if full.existJointName(n)]
        self.model: pin.Model = pin.buildReducedModel(full, lock, pin.neutral(full)) if lock else full
        missing = [n for n in ARM_JOINT_NAMES if not self.model.existJointName(n)]
        if missing or self.model.nq != len(ARM_JOINT_NAMES):
            raise ValueError(f"{urdf}: expected arm joints {ARM_JOINT_NAMES} (+ gripper), missing {missing}, "
                             f"nq after locking the gripper = {self.model.nq}")
        self.data: pin.Data = self.model.createData()
        self._nq = int(self.model.nq)
        self._shape = (self._nq,)
        self.name = model_name or full.name
        self.tcp_frame = tcp_frame
        self._tcp_id = self.frame_id(tcp_frame)
        self.joint_names: tuple[str, ...] = tuple(self.model.names[1:])
        self.q_min: np.ndarray = self.model.lowerPositionLimit.copy()
        self.q_max: np.ndarray = self.model.upperPositionLimit.copy()
        self.dq_max: np.ndarray = self.model.velocityLimit.copy()
        for a in (self.q_min, self.q_max, self.dq_max):
            a.setflags(write=False)
        self._frame_ids: dict[str, int] = {tcp_frame: self._tcp_id}

    @classmethod
    def from_model(cls, model: str, tcp_frame: str = "tcp") -> "ArmKinematics":
        """Kinematics of a shipped arm model (rm75b, fr3, panda)."""
        return cls(urdf_path(model), tcp_frame=tcp_frame, model_name=model)

    @property
    def dof(self) -> int:
        return self._nq

    def frame_id(self, frame: str) -> int:
        if not self.model.existFrame(frame):
            names = sorted({f.name for f in self.model.frames})
            raise KeyError(f"frame {frame!r} not in the {self.name} model; frames: {names}")
        return int(self.model.getFrameId(frame))

    def _check(self, q) -> np.ndarray:
        q = np.asarray(q, dtype=float)
        if q.shape != self._shape:
            raise ValueError(f"q must have shape ({self.dof},), got {q.shape}")
        if not math.isfinite(_sum(q)):  # NaN or +-inf anywhere makes the sum non-finite (cheaper than isfinite().all())
            raise ValueError(f"q must be finite, got {q}")
        return q

    def fk(self, q) -> np.ndarray:
        """T_base_tcp (4x4) at joint positions q (rad)."""
        q = self._check(q)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, self._tcp_id).homogeneous

    def fk_frame(self, q, frame: str) -> np.ndarray:
        """T_base_frame (4x4) of any frame of the model (e.g. flange, hand, link4)."""
        q = self._check(q)
        fid = self._frame_ids.get(frame)
        if fid is None:
            fid = self._frame_ids[frame] = self.frame_id(frame)
        pin.forwardKinematics(self.model, self.data, q)
        return pin.updateFramePlacement(self.model, self.data, fid).homogeneous

    def jacobian(self, q) -> np.ndarray:
        """6x7 TCP Jacobian, LOCAL_WORLD_ALIGNED: rows vx vy vz wx wy wz in base axes."""
        q = self._check(q)
        return pin.computeFrameJacobian(self.model, self.data, q, self._tcp_id, pin.LOCAL_WORLD_ALIGNED)

    def fk_and_jacobian(self, q) -> tuple[np.ndarray, np.ndarray]:
        """Both at once (one kinematics pass): (T_base_tcp 4x4, 6x7 Jacobian as in `jacobian`)."""
        q = self._check(q)
        jac = pin.computeFrameJacobian(self.model, self.data, q, self._tcp_id, pin.LOCAL_WORLD_ALIGNED)
        # computeFrameJacobian ran forwardKinematics and placed the frame's parent joint; place the frame itself
        return pin.updateFramePlacement(self.model, self.data, self._tcp_id).homogeneous, jac

    def tcp_positions(self, Q) -> np.ndarray:
        """TCP positions (m x 3, base frame) of the m configurations in the rows of Q (m x 7): ``fk(Q[i])[:3, 3]``,
        with Q checked once (shape, finite) rather than row by row."""
        Q = self._check_rows(Q)
        P = np.empty((Q.shape[0], 3))
        self._place_tcps(Q, P, 0)
        return P

    def pose_and_tcp_positions(self, Q, checked: bool = False) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """``(T, J, P)``: ``fk_and_jacobian(Q[0])`` and ``tcp_positions(Q)``, with one check of Q and one kinematics
        pass per row (a path of configurations of which the first also needs its Jacobian). ``checked``: the caller
        has itself established that Q is an (m >= 1, 7) float64 array of finite numbers (the stop check's joint-range
        test, which no NaN passes, comes first), so the check is not repeated."""
        if not checked:
            Q = self._check_rows(Q)
            if Q.shape[0] == 0:
                raise ValueError("Q needs at least one row")
        jac = pin.computeFrameJacobian(self.model, self.data, Q[0], self._tcp_id, pin.LOCAL_WORLD_ALIGNED)
        T = pin.updateFramePlacement(self.model, self.data, self._tcp_id).homogeneous
        P = np.empty((Q.shape[0], 3))
        P[0] = T[:3, 3]
        self._place_tcps(Q, P, 1)
        return T, jac, P

    def _check_rows(self, Q) -> np.ndarray:
        """Q as an (m, 7) float array of finite numbers (ValueError otherwise)."""
        Q = np.asarray(Q, dtype=float)
        if Q.ndim != 2 or Q.shape[1] != self._nq:
            raise ValueError(f"Q must have shape (m, {self.dof}), got {Q.shape}")
        if not math.isfinite(_sum(Q, axis=None)):
            raise ValueError(f"Q must be finite, got {Q}")
        return Q

    def _place_tcps(self, Q: np.ndarray, P: np.ndarray, start: int) -> None:
        """P[i] = the TCP position of Q[i] for i >= start (Q already checked)."""
        model, data, fid = self.model, self.data, self._tcp_id
        fk, place = pin.forwardKinematics, pin.updateFramePlacement
        for i in range(start, Q.shape[0]):
            fk(model, data, Q[i])
            P[i] = place(model, data, fid).translation

    def within_limits(self, q, tol: float = 0.0) -> bool:
        q = self._check(q)
        return bool(np.all(q >= self.q_min - tol) and np.all(q <= self.q_max + tol))
