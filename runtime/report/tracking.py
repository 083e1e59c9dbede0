"""Tracking error: how far the measured arm was from what the controller commanded.

At every measured state (time t_s, positions q_meas) inside the command stream's time span:

    q_cmd(t_s)  = linear interpolation of the command stream (command_t, command_q) at t_s
    e_j(t_s)    = q_cmd_j(t_s) - q_meas_j(t_s)                      (rad, per joint)
    e_max(t_s)  = max_j |e_j(t_s)|                                  (the worst joint at that instant)
    e_tcp(t_s)  = || p(q_cmd(t_s)) - p(q_meas(t_s)) ||  * 1000      (mm; p = TCP position by forward kinematics,
                                                                     runtime/kinematics.py)

The error therefore includes the arm's response lag (a command is reached some ticks after it is sent).
Forward kinematics runs on at most `max_fk_samples` evenly strided states (a long log), said in the picture.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np

from runtime.recorder import Recording
from runtime.report.common import Figure, maximum, median, p99, pyplot, save

MAX_FK_SAMPLES = 20000


@dataclass(frozen=True)
class TrackingError:
    t: np.ndarray  # (n,) state times (s, runtime clock)
    joint_error: np.ndarray  # (n, dof) q_cmd - q_meas (rad)
    tcp_t: np.ndarray  # (m,) times of the TCP errors (every `tcp_stride`-th state)
    tcp_error_mm: np.ndarray | None  # (m,) || p(q_cmd) - p(q_meas) || in mm; None without kinematics
    tcp_stride: int
    tcp_note: str = ""

    @property
    def max_joint_error(self) -> np.ndarray:
        """e_max(t) = max_j |e_j(t)| (rad)."""
        return np.abs(self.joint_error).max(axis=1)

    def figures(self) -> list[Figure]:
        e = np.degrees(self.max_joint_error)
        out = [Figure("joint tracking error (worst joint), median", median(e), "deg"),
               Figure("joint tracking error (worst joint), p99", p99(e), "deg"),
               Figure("joint tracking error (worst joint), max", maximum(e), "deg")]
        if self.tcp_error_mm is not None:
            out += [Figure("TCP position tracking error, median", median(self.tcp_error_mm), "mm"),
                    Figure("TCP position tracking error, p99", p99(self.tcp_error_mm), "mm"),
                    Figure("TCP position tracking error, max", maximum(self.tcp_error_mm), "mm")]
        return out


def _sorted_stream(t: np.ndarray, q: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    ok = np.isfinite(t) & np.all(np.isfinite(q), axis=1)
    t, q = t[ok], q[ok]
    order = np.argsort(t, kind="stable")
    return t[order], q[order]


def interpolate_command(command_t: np.ndarray, command_q: np.ndarray, t: np.ndarray) -> np.ndarray:
    """q_cmd(t): per joint linear interpolation of the command stream at times t (inside its span)."""
    ct, cq = _sorted_stream(np.asarray(command_t, float), np.asarray(command_q, float))
    return np.stack([np.interp(t, ct, cq[:, j]) for j in range(cq.shape[1])], axis=1)


def tracking_error(rec: Recording, model: str | None, tcp_frame: str = "tcp",
                   max_fk_samples: int = MAX_FK_SAMPLES) -> TrackingError | None:
    """The errors above; None when the recording has no state or no command inside the other's span."""
    st, sq = _sorted_stream(rec.arrays.get("state_t", np.zeros(0)), rec.arrays.get("state_q", np.zeros((0, 0))))
    ct, cq = _sorted_stream(rec.arrays.get("command_t", np.zeros(0)), rec.arrays.get("command_q", np.zeros((0, 0))))
    if len(st) == 0 or len(ct) == 0 or sq.shape[1] != cq.shape[1]:
        return None
    inside = (st >= ct[0]) & (st <= ct[-1])
    if not inside.any():
        return None
    t, q_meas = st[inside], sq[inside]
    q_cmd = interpolate_command(ct, cq, t)
    err = q_cmd - q_meas
    stride = max(1, int(np.ceil(len(t) / max_fk_samples)))
    tcp_t, tcp, note = t[::stride], None, ""
    if model is not None:
        try:
            from runtime.kinematics import ArmKinematics  # pinocchio: only to replay the TCP

            kin = ArmKinematics.from_model(model, tcp_frame)
            if kin.dof != q_meas.shape[1]:
                raise ValueError(f"the {model} model has {kin.dof} joints, the recording {q_meas.shape[1]}")
            tcp = np.array([np.linalg.norm(kin.fk(a)[:3, 3] - kin.fk(b)[:3, 3])
                            for a, b in zip(q_cmd[::stride], q_meas[::stride])]) * 1000.0
            note = f"forward kinematics of {model} ({tcp_frame})" + (f", every {stride}th state" if stride > 1 else "")
        except (KeyError, ValueError, FileNotFoundError, RuntimeError) as e:
            note = f"no TCP error: {e}"
    else:
        note = "no TCP error: the recording names no arm model"
    return TrackingError(t, err, tcp_t, tcp, stride, note)


def plot_tracking(err: TrackingError, path: Path, t0: float, incomplete: bool = False) -> Path:
    """tracking_error.png: per-joint error (deg) over time; TCP position error (mm) over time."""
    plt = pyplot()
    fig, (ax1, ax2) = plt.subplots(2, 1, figsize=(12, 7), sharex=True, layout="constrained")
    t = err.t - t0
    for j in range(err.joint_error.shape[1]):
        ax1.plot(t, np.degrees(err.joint_error[:, j]), lw=0.8, label=f"joint {j + 1}")
    ax1.axhline(0, color="k", lw=0.5)
    ax1.set_ylabel("q_cmd - q_meas (deg)")
    ax1.legend(ncol=7, fontsize=8, loc="upper right")
    e = np.degrees(err.max_joint_error)
    ax1.set_title(f"joint error: worst joint median {median(e):.3g} deg, p99 {p99(e):.3g} deg, max {maximum(e):.3g} deg",
                  fontsize=9)
    if err.tcp_error_mm is not None:
        ax2.plot(err.tcp_t - t0, err.tcp_error_mm, lw=0.8, color="tab:purple")
        ax2.set_title(f"TCP position error ({err.tcp_note}): median {median(err.tcp_error_mm):.3g} mm, "
                      f"p99 {p99(err.tcp_error_mm):.3g} mm, max {maximum(err.tcp_error_mm):.3g} mm", fontsize=9)
    else:
        ax2.text(0.5, 0.5, err.tcp_note, ha="center", va="center", transform=ax2.transAxes)
    ax2.set_ylabel("|p(q_cmd) - p(q_meas)| (mm)")
    ax2.set_xlabel("time since the first recorded sample (s)")
    for ax in (ax1, ax2):
        ax.grid(alpha=0.3)
    return save(fig, path, "Tracking error: commanded vs measured", incomplete)
