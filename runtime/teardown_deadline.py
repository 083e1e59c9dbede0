"""A deadline on a process's teardown: once cogact-run or cogact-calibrate has its exit code, the unwinding of what it
started (driver stop and disconnect, camera, zenoh, the simulator child) gets TEARDOWN_S seconds. Past it, every
thread's stack goes to stderr (faulthandler), with a line saying so, and the process exits with the code it had.

Why it is safe to leave that way: the deadline is armed only after the session's loop has ended, that is after the
brake and the driver's stop; nothing commands the arm any more. A process that exits drops its links, and the
controllers stop on that by themselves (libfranka: the FCI's communication constraints stop a motion whose client
stops answering; Realman: the arm holds once no more commands arrive on the closed socket). The simulator child
dies with its parent (runtime/child_process.py's parent-death signal and lifeline). What the run was asked to
write (a recording, a calibration file) is written before the exit code exists, so nothing is lost either.

Why it is needed: a teardown that blocks forever (a C++ library's destructor, a join on a thread that never ends)
leaves a process that never exits, a simulator that never stops and a caller that waits. One such hang was seen
under heavy load after a lost franky-sim link; the stacks this prints are what it takes to find where.

Two watchdogs: a Python thread, which logs why and exits with the run's code; and, BACKSTOP_S later, faulthandler's
C thread (dump_traceback_later), which needs no GIL and so also ends a hang inside a C++ call that holds it (a
pybind11 function that blocks without releasing the GIL stops every Python thread, the first watchdog included);
it exits with code 1. There is one such C timer per process: arming it replaces any other's.

`kill -USR1 PID` prints the same stacks at any time (`dump_stacks_on_sigusr1`).
"""

from __future__ import annotations

import faulthandler
import os
import signal
import sys
import threading
from collections.abc import Callable
from contextlib import ExitStack

TEARDOWN_S = 30.0  # a normal teardown takes 1-3 s (driver stop with a 2 s join, simulator stop 5 s at most)
BACKSTOP_S = 5.0


class TeardownDeadline:
    """`arm(code)` starts the clock; `disarm()` stops it. Past `seconds` the process exits with `code`."""

    def __init__(self, seconds: float = TEARDOWN_S, log: Callable[[str], None] | None = None) -> None:
        self.seconds = float(seconds)
        self._log = log or (lambda msg: print(msg, file=sys.stderr, flush=True))
        self._done = threading.Event()
        self._thread: threading.Thread | None = None

    def arm(self, code: int) -> None:
        if self._thread is not None:
            return
        self._thread = threading.Thread(target=self._watch, args=(int(code),), name="teardown-deadline", daemon=True)
        self._thread.start()
        try:
            faulthandler.dump_traceback_later(self.seconds + BACKSTOP_S, exit=True, file=sys.__stderr__)
        except (ValueError, AttributeError, OSError, RuntimeError):  # no stderr to write to: the thread alone
            pass

    def disarm(self) -> None:
        self._done.set()
        if self._thread is not None:
            faulthandler.cancel_dump_traceback_later()

    def _watch(self, code: int) -> None:
        if self._done.wait(self.seconds):
            return
        self._log(f"teardown did not finish within {self.seconds:.0f} s (the session had ended; nothing commands the "
                  f"arm); the threads' stacks follow; exiting with code {code}")
        try:
            sys.stderr.flush()
            faulthandler.dump_traceback(file=sys.__stderr__, all_threads=True)
            sys.__stderr__.flush()
        except (ValueError, AttributeError, OSError, RuntimeError):
            pass
        finally:
            os._exit(code)


def run_then_unwind(body: Callable[[ExitStack], int], failure_code: int,
                    deadline: TeardownDeadline | None = None) -> int:
    """body(stack) -> exit code, then the stack unwound under `deadline` (armed with body's code, or with
    failure_code when body raised; the exception then propagates once the unwinding is done)."""
    deadline = deadline or TeardownDeadline()
    code = int(failure_code)
    try:
        with ExitStack() as stack:
            try:
                code = int(body(stack))
            finally:
                deadline.arm(code)  # the stack unwinds next
    finally:
        deadline.disarm()
    return code


def dump_stacks_on_sigusr1() -> None:
    """`kill -USR1 PID` writes every thread's stack to stderr (main thread only: signal handlers are set there)."""
    if threading.current_thread() is threading.main_thread() and hasattr(signal, "SIGUSR1"):
        try:
            faulthandler.register(signal.SIGUSR1, file=sys.__stderr__, all_threads=True)
        except (ValueError, AttributeError, OSError, RuntimeError):  # no stderr with a file descriptor: no dump
            pass
