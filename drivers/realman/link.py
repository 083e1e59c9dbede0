"""The TCP link to a Realman controller: framed sends, and a reader thread that matches asynchronous replies.

The controller answers most commands with one JSON message, in its own time and interleaved with unsolicited ones
(``current_trajectory_state`` when a planned motion or a gripper move finishes). The reader thread parses every
message (`wire.LineReader`) and hands it to the oldest pending request whose reply keys contain the message's key
(`commands.reply_key`: its ``command`` field, else its ``state`` field). Commands the controller never answers
(`movej_canfd`) are sent with `send` and register nothing.

A closed or broken connection marks the link dead with the reason; every later call raises `ConnectionLost` with it,
and pending requests fail at once instead of waiting for their timeout.
"""

from __future__ import annotations

import socket
import threading
import time
from collections import deque
from dataclasses import dataclass, field

from drivers.realman import wire
from drivers.realman.commands import reply_keys, reply_key, reply_ok
from drivers.realman.errors import CommandRejected, ReplyTimeout
from runtime.contracts.devices import ConnectionLost


@dataclass
class Pending:
    """One request waiting for its reply."""

    command: str
    keys: tuple[str, ...]
    t_sent: float = 0.0
    event: threading.Event = field(default_factory=threading.Event)
    reply: dict | None = None
    error: Exception | None = None

    def done(self) -> bool:
        return self.event.is_set()


@dataclass
class TrajectoryDone:
    device: int
    t: float
    msg: dict


class RealmanLink:
    def __init__(self, host: str, port: int, connect_timeout_s: float = 2.0, reply_timeout_s: float = 0.5) -> None:
        self.host, self.port = host, int(port)
        self.connect_timeout_s = connect_timeout_s
        self.reply_timeout_s = reply_timeout_s
        self._sock: socket.socket | None = None
        self._send_lock = threading.Lock()
        self._lock = threading.Lock()
        self._pending: list[Pending] = []
        self._reader: threading.Thread | None = None
        self._dead: str | None = "not connected"
        self.trajectory_events: deque[TrajectoryDone] = deque(maxlen=64)
        self._traj_cond = threading.Condition()
        self.unsolicited: deque[dict] = deque(maxlen=64)
        self.bad_lines = 0
        self.last_bad_line = ""
        self.sent = 0

    # ------------------------------------------------------------------------------------------------ lifecycle
    def open(self) -> None:
        try:
            sock = socket.create_connection((self.host, self.port), timeout=self.connect_timeout_s)
        except ConnectionRefusedError:
            raise ConnectionLost(f"Realman controller {self.host}:{self.port} refused the connection "
                                 f"(is the controller on and the port right?)") from None
        except (socket.timeout, TimeoutError):
            raise ConnectionLost(f"Realman controller {self.host}:{self.port} did not answer within "
                                 f"{self.connect_timeout_s:.1f} s (network, address?)") from None
        except OSError as e:
            raise ConnectionLost(f"cannot connect to Realman controller {self.host}:{self.port}: {e}") from None
        sock.setsockopt(socket.IPPROTO_TCP, socket.TCP_NODELAY, 1)
        sock.settimeout(None)
        self._sock = sock
        self._dead = None
        self._reader = threading.Thread(target=self._read_loop, args=(sock,), name="realman-reader", daemon=True)
        self._reader.start()

    @property
    def alive(self) -> bool:
        return self._dead is None

    @property
    def dead_reason(self) -> str | None:
        return self._dead

    def check_alive(self) -> None:
        if self._dead is not None:
            raise ConnectionLost(f"Realman controller {self.host}:{self.port}: {self._dead}")

    def _mark_dead(self, reason: str) -> None:
        with self._lock:
            if self._dead is not None:
                return
            self._dead = reason
            pending, self._pending = self._pending, []
        for p in pending:
            p.error = ConnectionLost(f"Realman controller {self.host}:{self.port}: {reason} "
                                     f"(while waiting for the reply to {p.command!r})")
            p.event.set()
        with self._traj_cond:
            self._traj_cond.notify_all()

    def close(self) -> None:
        self._mark_dead("link closed by the driver")
        sock, self._sock = self._sock, None
        if sock is not None:
            try:
                sock.shutdown(socket.SHUT_RDWR)
            except OSError:
                pass
            sock.close()
        if self._reader is not None and self._reader is not threading.current_thread():
            self._reader.join(timeout=1.0)
        self._reader = None

    # ------------------------------------------------------------------------------------------------ reading
    def _read_loop(self, sock: socket.socket) -> None:
        reader = wire.LineReader()
        while True:
            try:
                chunk = sock.recv(65536)
            except OSError as e:
                self._mark_dead(f"connection broken ({e})")
                return
            if not chunk:
                self._mark_dead("controller closed the connection")
                return
            for msg in reader.feed(chunk):
                if isinstance(msg, wire.BadLine):
                    self.bad_lines += 1
                    self.last_bad_line = f"{msg.reason}: {msg.raw[:120]!r}"
                    continue
                self._dispatch(msg)

    def _dispatch(self, msg: dict) -> None:
        key = reply_key(msg)
        if key == "current_trajectory_state":
            with self._traj_cond:
                self.trajectory_events.append(TrajectoryDone(int(msg.get("device", 0)), time.monotonic(), msg))
                self._traj_cond.notify_all()
            return
        with self._lock:
            for i, p in enumerate(self._pending):
                if key in p.keys:
                    del self._pending[i]
                    break
            else:
                p = None
        if p is None:
            self.unsolicited.append(msg)
            return
        p.reply = msg
        p.event.set()

    # ------------------------------------------------------------------------------------------------ writing
    def send(self, msg: dict) -> None:
        """Send one message that gets no reply."""
        data = wire.encode(msg)
        self.check_alive()
        with self._send_lock:
            sock = self._sock
            if sock is None:
                self.check_alive()
                raise ConnectionLost("Realman link is closed")
            try:
                sock.sendall(data)
            except OSError as e:
                self._mark_dead(f"send failed ({e})")
                self.check_alive()
        self.sent += 1

    def submit(self, msg: dict) -> Pending:
        """Send a command and return its `Pending` without waiting (see `wait`)."""
        name = str(msg["command"])
        p = Pending(name, reply_keys(name))
        with self._lock:
            self.check_alive()
            self._pending.append(p)
        p.t_sent = time.monotonic()
        try:
            self.send(msg)
        except ConnectionLost:
            self._forget(p)
            raise
        return p

    def _forget(self, p: Pending) -> None:
        with self._lock:
            if p in self._pending:
                self._pending.remove(p)

    def wait(self, p: Pending, timeout_s: float | None = None, check_ok: bool = True) -> dict:
        """The reply to `p`; raises ReplyTimeout, ConnectionLost, or CommandRejected (when `check_ok` and the
        reply reports failure)."""
        timeout = self.reply_timeout_s if timeout_s is None else timeout_s
        if not p.event.wait(max(0.0, p.t_sent + timeout - time.monotonic())):
            self._forget(p)
            if p.event.is_set():  # the reply raced the timeout
                return self.wait(p, 0.0, check_ok)
            raise ReplyTimeout(p.command, timeout)
        if p.error is not None:
            raise p.error
        assert p.reply is not None
        if check_ok and (isinstance(p.reply.get("error"), str) or not _is_query(p.command) and not reply_ok(p.reply)):
            raise CommandRejected(p.command, p.reply)
        return p.reply

    def request(self, msg: dict, timeout_s: float | None = None, check_ok: bool = True) -> dict:
        """Send a command and wait for its reply."""
        return self.wait(self.submit(msg), timeout_s, check_ok)

    def wait_trajectory_done(self, device: int, since: float, timeout_s: float) -> TrajectoryDone:
        """Wait for a ``current_trajectory_state`` of `device` that arrived after monotonic time `since`."""
        deadline = time.monotonic() + timeout_s
        with self._traj_cond:
            while True:
                for ev in self.trajectory_events:
                    if ev.device == device and ev.t >= since:
                        return ev
                self.check_alive()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise ReplyTimeout(f"current_trajectory_state(device={device})", timeout_s)
                self._traj_cond.wait(left)


def _is_query(command: str) -> bool:
    return command.startswith("get_")
