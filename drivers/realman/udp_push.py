"""Receiver for the controller's UDP state push (`realtime_arm_joint_state`, configured by `set_realtime_push`).

The controller sends one JSON object per datagram every `cycle` x 5 ms to ip:port. Datagrams carry no timestamp, so
each is stamped with this machine's `time.monotonic()` on arrival. The receiver keeps only the newest sample; when a
push carries no ``joint_speed`` the velocity is the finite difference of the last two positions.

Who may push: UDP has no connection, so anyone who can reach ip:port can send a datagram that looks like the arm's
state. The receiver takes the state only from the controller's address (`expect_source`: driver.host) and one
source port: `driver.push_source_port`, or when that is 0 the port of the first push from the controller's address
(the controller sends from one socket; the vendor documents no fixed source port). Then:
- a datagram from any other address or port that parses as a state push is a second stream claiming the arm's
  state: a fault (`fault`), never taken as the state;
- a push from the controller whose joints moved further than the arm can since the previous one (max joint speed
  times the gap plus PLAUSIBLE_SLACK_S, plus PLAUSIBLE_MARGIN_RAD) contradicts the stream (a forged datagram with
  the controller's source): a fault too.
After a fault the receiver keeps no newer sample; the driver raises `PushStreamFault` from every `read_state()`.
Datagrams that do not parse are counted (`bad`) and dropped whoever sent them.
"""

from __future__ import annotations

import errno
import json
import socket
import threading
import time
from collections import deque
from dataclasses import dataclass

import numpy as np

from drivers.realman.commands import PushReport, parse_push
from drivers.realman.errors import ProtocolError
from runtime.contracts.devices import DriverError

#: how much later than their gap two pushes may be stamped (a receiver thread that was not scheduled reads a burst)
PLAUSIBLE_SLACK_S = 0.05
PLAUSIBLE_MARGIN_RAD = 0.01


@dataclass(frozen=True)
class PushSample:
    report: PushReport
    q: np.ndarray  # rad
    dq: np.ndarray  # rad/s
    t: float  # monotonic arrival time
    seq: int


class PushReceiver:
    """Binds ip:port (UDP) and keeps the newest `PushSample` from a background thread."""

    def __init__(self, ip: str, port: int, max_joint_speed: np.ndarray | None = None) -> None:
        self.ip, self.port = ip, int(port)
        self.max_joint_speed = None if max_joint_speed is None else np.asarray(max_joint_speed, dtype=float)
        self._source_ip: str | None = None  # None: accept any sender (a receiver not told who the controller is)
        self._source_port = 0
        self.fault: str | None = None
        self.foreign = 0  # datagrams from another sender
        self._sock: socket.socket | None = None
        self._thread: threading.Thread | None = None
        self._stop = threading.Event()
        self._cond = threading.Condition()
        self._latest: PushSample | None = None
        self.received = 0
        self.arrivals: deque[float] = deque(maxlen=20000)  # monotonic arrival times, for timing diagnostics
        self.bad = 0
        self.last_bad = ""

    def expect_source(self, ip: str, port: int = 0) -> None:
        """Take the state only from ip (the controller) and `port` (0: the port of its first push, then fixed)."""
        self._source_ip, self._source_port = ip, int(port)

    @property
    def source(self) -> tuple[str | None, int]:
        return self._source_ip, self._source_port

    def _set_fault(self, why: str) -> None:
        with self._cond:
            if self.fault is None:
                self.fault = why
            self._cond.notify_all()

    def start(self) -> None:
        s = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)
        try:
            s.bind((self.ip, self.port))
        except OSError as e:
            s.close()
            if e.errno == errno.EADDRINUSE:
                raise DriverError(
                    f"UDP port {self.ip}:{self.port} for the Realman state push is already in use "
                    f"(another driver running? set driver.udp_port)") from None
            raise DriverError(f"cannot bind the Realman state push socket {self.ip}:{self.port}: {e}") from None
        s.settimeout(0.05)
        self.port = int(s.getsockname()[1])
        self._sock = s
        self._stop.clear()
        self._thread = threading.Thread(target=self._run, name=f"realman-push:{self.port}", daemon=True)
        self._thread.start()

    def _run(self) -> None:
        assert self._sock is not None
        while not self._stop.is_set():
            try:
                data, (src_ip, src_port) = self._sock.recvfrom(65536)[:2]
            except socket.timeout:
                continue
            except OSError:
                break
            t = time.monotonic()
            try:
                msg = json.loads(data.decode("utf-8").strip())
                if not isinstance(msg, dict):
                    raise ProtocolError("push datagram is not a JSON object")
                report = parse_push(msg)
            except (UnicodeDecodeError, json.JSONDecodeError, ProtocolError, ValueError) as e:
                self.bad += 1
                self.last_bad = f"from {src_ip}:{src_port}: {str(e)[:200]}"
                continue
            if self.fault is not None:
                continue
            if not self._from_controller(src_ip, int(src_port)):
                continue
            q = np.asarray(report.q)
            prev = self._latest
            if prev is not None and not self._plausible(prev, q, t):
                continue
            if report.dq is not None:
                dq = np.asarray(report.dq)
            elif prev is not None and t > prev.t:
                dq = (q - prev.q) / (t - prev.t)
            else:
                dq = np.zeros_like(q)
            with self._cond:
                self.received += 1
                self.arrivals.append(t)
                self._latest = PushSample(report, q, dq, t, self.received)
                self._cond.notify_all()

    def _from_controller(self, ip: str, port: int) -> bool:
        if self._source_ip is None:
            return True
        if ip == self._source_ip and self._source_port == 0:
            self._source_port = port  # the controller's push socket, from now on the only one
        if ip == self._source_ip and port == self._source_port:
            return True
        self.foreign += 1
        self._set_fault(f"a state push came from {ip}:{port}, but the controller pushes from "
                        f"{self._source_ip}:{self._source_port or '?'}: a second stream claims the arm's state "
                        f"(another sender on this port, or a forgery); not trusted")
        return False

    def _plausible(self, prev: PushSample, q: np.ndarray, t: float) -> bool:
        if self.max_joint_speed is None or q.shape != prev.q.shape:
            return True
        allowed = self.max_joint_speed * (max(0.0, t - prev.t) + PLAUSIBLE_SLACK_S) + PLAUSIBLE_MARGIN_RAD
        jump = np.abs(q - prev.q)
        if np.all(jump <= allowed):
            return True
        i = int(np.argmax(jump / allowed))
        self._set_fault(f"the state push contradicts itself: joint {i + 1} moved {np.degrees(jump[i]):.1f} deg in "
                        f"{1000 * (t - prev.t):.0f} ms, more than the arm can ({np.degrees(allowed[i]):.1f} deg); "
                        f"not trusted")
        return False

    def latest(self) -> PushSample | None:
        return self._latest

    def wait_newer(self, seq: int, timeout: float) -> PushSample | None:
        """The first sample with a sequence number above `seq`, waiting up to `timeout` s (None on timeout)."""
        deadline = time.monotonic() + timeout
        with self._cond:
            while self._latest is None or self._latest.seq <= seq:
                if self.fault is not None:
                    return None
                left = deadline - time.monotonic()
                if left <= 0:
                    return None
                self._cond.wait(left)
            return self._latest

    def close(self) -> None:
        self._stop.set()
        if self._thread is not None:
            self._thread.join(timeout=1.0)
            self._thread = None
        if self._sock is not None:
            self._sock.close()
            self._sock = None
