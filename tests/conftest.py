"""Test-wide settings: offscreen MuJoCo rendering through EGL (no display here or in CI), no Triton beside it
(policy/no_triton.py), hypothesis without deadlines, randomness or an example database (below), and no process
outlives the test that started it.

The guard: a process started during a test (a descendant of pytest, or an orphan of one: tests/process_guard.py)
that is still alive LEFTOVER_GRACE_S after the test's teardown fails the test, and is killed so the next test is not
starved by it. A process started by a module- or session-scoped fixture is checked the same way when that scope
ends (the session-wide check at the end sees every scope). And no thread of pytest itself may be left real-time by
a test (connecting franky used to leave the main thread at SCHED_FIFO 99, and every later child inherited it).
"""

import os

import pytest
from hypothesis import settings as hypothesis_settings

os.environ.setdefault("MUJOCO_GL", "egl")

# property tests check properties, not speed: no per-example deadline (hypothesis' 200 ms default failed them on a
# machine busy with other work), the same examples on every run (a suite that does not depend on luck), and no
# example database written into the checkout (.hypothesis/: a test run leaves nothing behind)
hypothesis_settings.register_profile("cogact", deadline=None, derandomize=True, database=None)
hypothesis_settings.load_profile("cogact")

from policy.no_triton import keep_triton_out_of_this_process  # noqa: E402
from tests import process_guard  # noqa: E402

# everything this pytest starts inherits the mark: how the guard tells our orphans from the machine's other processes
os.environ[process_guard.MARK_ENV] = process_guard.mark()

# this process renders with EGL (llvmpipe) and trains torch models: Triton's LLVM must stay out (policy/no_triton.py)
keep_triton_out_of_this_process()

LEFTOVER_GRACE_S = 3.0


def _leftovers(before: set, what: str) -> str:
    """'' or what was left: processes started since `before` still alive after the grace (they are killed)."""
    left = process_guard.wait_gone(process_guard.started_since(before), LEFTOVER_GRACE_S)
    if not left:
        return ""
    process_guard.kill_all(left)
    listing = "\n".join(f"  pid {p.pid} (parent {p.ppid}): {p.cmdline[:200]}" for p in left)
    return f"{len(left)} process(es) started during {what} outlived it by {LEFTOVER_GRACE_S:g} s (now killed):\n{listing}"


def _realtime_threads(what: str) -> str:
    """'' or which of pytest's threads are real-time (each is put back to SCHED_OTHER)."""
    from runtime.thread_scheduling import thread_scheduling

    rt = [t for t in thread_scheduling() if t.realtime]
    for t in rt:  # so that later tests and their children are not affected
        try:
            os.sched_setscheduler(t.tid, os.SCHED_OTHER, os.sched_param(0))
        except OSError:
            pass
    return f"{what} left pytest's threads real-time: " + "; ".join(t.describe() for t in rt) if rt else ""


def _fail_if(*problems: str) -> None:
    text = "\n".join(p for p in problems if p)
    if text:
        pytest.fail(text, pytrace=False)


@pytest.fixture(scope="session", autouse=True)
def no_process_outlives_the_session():
    before = process_guard.snapshot()
    yield
    _fail_if(_leftovers(before, "the test session"))


@pytest.fixture(autouse=True)
def no_process_outlives_its_test(request):
    before = process_guard.snapshot()
    yield
    _fail_if(_leftovers(before, request.node.nodeid), _realtime_threads(request.node.nodeid))
