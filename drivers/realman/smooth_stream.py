"""Streaming a smooth joint excursion with movej_canfd at the command period (absolute deadlines), recording what was
sent and measured: shared by the Realman HIL tests and drivers/bench/realman.py."""

from __future__ import annotations

import math
import time
from dataclasses import dataclass, field

import numpy as np

from runtime.contracts import JointCommand


def smooth_offsets(t: float, duration: float, amplitude: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """A smooth excursion (0 at t=0 and t=duration, zero velocity at both ends): a * sin^2(pi t / T) * (+-1)."""
    s = math.pi * min(max(t, 0.0), duration) / duration
    pos = amplitude * math.sin(s) ** 2
    vel = amplitude * 2 * math.sin(s) * math.cos(s) * math.pi / duration
    return pos, vel


@dataclass
class StreamResult:
    q_cmd: list[np.ndarray] = field(default_factory=list)
    q_meas: list[np.ndarray] = field(default_factory=list)
    t_send: list[float] = field(default_factory=list)

    def tracking_error(self, lag_ticks: int = 0) -> np.ndarray:
        """|q_meas[k] - q_cmd[k - lag]| per tick, max over joints (rad)."""
        c, m = np.array(self.q_cmd), np.array(self.q_meas)
        if lag_ticks:
            c, m = c[:-lag_ticks], m[lag_ticks:]
        return np.max(np.abs(m - c), axis=1)

    def periods(self) -> np.ndarray:
        return np.diff(np.array(self.t_send))


def stream_trajectory(driver, q0: np.ndarray, amplitude: np.ndarray, duration: float,
                      on_tick=None) -> StreamResult:
    """Send q0 + smooth_offsets(t) every driver.command_period with absolute deadlines; read the state each tick."""
    period = driver.command_period
    n = int(round(duration / period))
    res = StreamResult()
    t0 = time.perf_counter()
    for k in range(n + 1):
        due = t0 + k * period
        while (left := due - time.perf_counter()) > 0:
            time.sleep(left if left > 0.0015 else 0)
        st = driver.read_state()
        off, vel = smooth_offsets(k * period, duration, amplitude)
        q = q0 + off
        driver.command(JointCommand(q=q, dq=vel, ddq=np.zeros(7), t=time.monotonic()))
        res.t_send.append(time.perf_counter())
        res.q_cmd.append(q)
        res.q_meas.append(st.q)
        if on_tick is not None:
            on_tick(k)
    return res
