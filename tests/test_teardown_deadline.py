"""runtime/teardown_deadline.py: a teardown that hangs ends the process with the run's exit code and every thread's
stack on stderr (also when the hang holds the GIL); a teardown that finishes leaves nothing armed behind."""

from __future__ import annotations

import sys
import textwrap
import time
from pathlib import Path

import pytest

from runtime import child_process
from runtime.teardown_deadline import TeardownDeadline, run_then_unwind

REPO = Path(__file__).resolve().parents[1]


def _run(script: str, timeout: float = 60.0) -> tuple[int, str, float]:
    t0 = time.monotonic()
    r = child_process.run([sys.executable, "-c", textwrap.dedent(script)], cwd=REPO, capture_output=True, text=True,
                          timeout=timeout, env={"PYTHONPATH": str(REPO), "PATH": "/usr/bin:/bin"})
    return r.returncode, r.stdout + r.stderr, time.monotonic() - t0


def test_a_teardown_that_blocks_exits_with_the_runs_code_and_shows_where():
    code, out, took = _run("""
        import threading
        from runtime.teardown_deadline import TeardownDeadline, run_then_unwind

        def hangs_in_teardown():
            threading.Event().wait()  # a join that never ends

        def body(stack):
            stack.callback(hangs_in_teardown)
            return 3

        run_then_unwind(body, 1, TeardownDeadline(1.0))
        print("unreachable")
    """)
    assert code == 3, out
    assert "teardown did not finish within 1 s" in out and "exiting with code 3" in out, out
    assert "in hangs_in_teardown" in out, out  # the stack names the blocked call
    assert "unreachable" not in out
    assert took < 30, took


def test_a_teardown_that_holds_the_gil_is_ended_by_the_c_backstop():
    # a C call made with the GIL held (ctypes.PyDLL does not release it, as a pybind11 function that forgets to):
    # no Python thread runs, the deadline's own thread included; faulthandler's C thread ends it with code 1
    code, out, took = _run("""
        import ctypes
        from runtime.teardown_deadline import TeardownDeadline, run_then_unwind

        def body(stack):
            stack.callback(lambda: ctypes.PyDLL(None).sleep(600))
            return 0

        run_then_unwind(body, 0, TeardownDeadline(1.0))
    """)
    assert code == 1, out
    assert "Timeout" in out and "Thread" in out, out  # faulthandler's dump of every thread
    assert took < 30, took


def test_a_teardown_that_finishes_leaves_nothing_armed():
    code, out, _ = _run("""
        import threading, time
        from runtime.teardown_deadline import TeardownDeadline, run_then_unwind

        unwound = []
        def body(stack):
            stack.callback(lambda: unwound.append(True))
            return 2

        got = run_then_unwind(body, 1, TeardownDeadline(0.5))
        time.sleep(6.5)  # past the deadline and the C backstop: neither may fire now
        names = [t.name for t in threading.enumerate()]
        print("got", got, "unwound", unwound, "threads", names)
    """)
    assert code == 0, out
    assert "got 2 unwound [True] threads ['MainThread']" in out, out
    assert "teardown did not finish" not in out and "Timeout" not in out, out


def test_an_exception_in_the_body_propagates_after_the_unwinding():
    unwound = []

    def body(stack):
        stack.callback(lambda: unwound.append(True))
        raise RuntimeError("a bug")

    deadline = TeardownDeadline(60.0)
    with pytest.raises(RuntimeError, match="a bug"):
        run_then_unwind(body, 1, deadline)
    assert unwound == [True]
    assert deadline._done.is_set()  # disarmed: the process lives on
