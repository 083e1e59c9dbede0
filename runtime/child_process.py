"""Starting a child process of the stack: normal scheduling from its first instruction, and dead with its parent.

Every process the stack or its tests start (simulators, the franky-sim render worker, the mock Realman controller,
policy servers, cogact-run in a test) goes through `spawn()` / `run()`, which add to subprocess.Popen:

* **SCHED_OTHER.** Every child is forked by one launcher thread of the parent that runs SCHED_OTHER (priority 0),
  whatever thread called `spawn()`: a simulator started by a thread that libfranka raised to SCHED_FIFO 99 would
  otherwise run every one of its threads at FIFO 99, above the control loop (sched(7): policy and priority are
  inherited across fork).
* **Parent-death signal.** prctl(PR_SET_PDEATHSIG, SIGKILL) (prctl(2)): the kernel kills the child when its parent
  dies, SIGKILL included. The signal is tied to the *thread* that forked, not the process; the launcher thread lives
  as long as the process, so it holds for a child spawned from any thread. It is armed by runtime/child_exec.py, the
  child's first program, which then execs the command (no Python code runs between fork and exec: a preexec_fn
  in a threaded parent can hang the child on a lock another thread held at the fork).
* **Lifeline pipe.** Each parent process keeps the write end of one pipe for its whole life (close-on-exec, so
  no child inherits it); every child gets the read end (fd number in $COGACT_LIFELINE_FD). When the parent dies,
  for any reason, the kernel closes the write end and the read end reports a hang-up. A Python entry point of the
  stack calls `watch_lifeline()` first thing: a daemon thread polls the read end and kills the process at hang-up.
* **Race at start.** If the parent dies between fork and prctl, the child would miss the signal: child_exec checks
  getppid() against the parent's pid after prctl and exits (70) if they differ.
* **Own process group** (`new_group=True`, the default): a Ctrl-C in the terminal reaches the stack's top process
  only, which then brakes the arm while its simulator still runs, and stops the simulator itself; `stop()` signals
  the child's whole group, so grandchildren in it (franky-sim's render worker) go too. The session is kept, so a
  test can still find every process it started (tests/process_guard.py).
"""

from __future__ import annotations

import ctypes
import ctypes.util
import os
import select
import signal
import subprocess
import sys
import threading
from collections.abc import Sequence

LIFELINE_ENV = "COGACT_LIFELINE_FD"
_PR_SET_PDEATHSIG = 1

_lifeline_lock = threading.Lock()
_lifeline: tuple[int, int, int] | None = None  # (pid that created it, read fd, write fd)
_prctl = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True).prctl


def _lifeline_read_fd() -> int:
    """The read end of this process's lifeline pipe (created on first use, re-created in a forked copy)."""
    global _lifeline
    with _lifeline_lock:
        if _lifeline is None or _lifeline[0] != os.getpid():
            r, w = os.pipe2(os.O_CLOEXEC)  # the write end is never inherited: only this process holds it
            _lifeline = (os.getpid(), r, w)
        return _lifeline[1]


CHILD_EXEC = os.path.join(os.path.dirname(os.path.abspath(__file__)), "child_exec.py")


class _Launcher:
    """One daemon thread, at SCHED_OTHER, that starts every child of this process.

    A child inherits the scheduling of the thread that forks it, and its parent-death signal fires when that thread
    ends: so every fork happens on this one thread, which lowers itself to SCHED_OTHER once (a thread raised to
    SCHED_FIFO by a library, or the control loop's, never forks) and lives as long as the process."""

    def __init__(self) -> None:
        import queue

        self._jobs: "queue.SimpleQueue" = queue.SimpleQueue()
        self._pid = os.getpid()
        threading.Thread(target=self._serve, name="child-launcher", daemon=True).start()

    def _serve(self) -> None:
        try:
            os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))  # this thread only (Linux: 0 = caller)
        except OSError:
            pass  # already SCHED_OTHER and not allowed to "change" it
        while True:
            args, kwargs, result = self._jobs.get()
            try:
                result.set_result(subprocess.Popen(*args, **kwargs))
            except BaseException as e:  # noqa: BLE001 - raised in the caller's thread
                result.set_exception(e)

    def popen(self, *args, **kwargs) -> subprocess.Popen:
        from concurrent.futures import Future

        result: Future = Future()
        self._jobs.put((args, kwargs, result))
        return result.result()


_launcher_lock = threading.Lock()
_launcher: _Launcher | None = None


def _the_launcher() -> _Launcher:
    global _launcher
    with _launcher_lock:
        if _launcher is None or _launcher._pid != os.getpid():  # (re)made in a forked copy of this process
            _launcher = _Launcher()
        return _launcher


def _check_executable(program: str, env: dict[str, str], cwd) -> None:
    """FileNotFoundError / PermissionError as Popen raises them, before the child exists."""
    import errno
    import shutil

    if os.sep in program:
        path = program if os.path.isabs(program) or cwd is None else os.path.join(os.fspath(cwd), program)
        if not os.path.exists(path):
            raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), program)
        if not os.access(path, os.X_OK):
            raise PermissionError(errno.EACCES, os.strerror(errno.EACCES), program)
    elif shutil.which(program, path=env.get("PATH", os.defpath)) is None:
        raise FileNotFoundError(errno.ENOENT, os.strerror(errno.ENOENT), program)


def spawn(cmd: Sequence[str], *, env: dict[str, str] | None = None, new_group: bool = True,
          pass_fds: Sequence[int] = (), **popen_kwargs) -> subprocess.Popen:
    """subprocess.Popen(cmd, ...) as a child of the stack: SCHED_OTHER, parent-death signal, lifeline, own group.

    `env` defaults to os.environ; `new_group=False` keeps the child in the caller's process group (a helper that
    should be signalled together with its parent). Other keyword arguments go to Popen (no preexec_fn). The child
    is forked by this process's launcher thread (SCHED_OTHER, alive as long as the process) and first runs
    runtime/child_exec.py, which arms the parent-death signal and execs `cmd` (same pid)."""
    if {"preexec_fn", "start_new_session", "process_group"} & popen_kwargs.keys():
        raise TypeError("spawn() sets up the child itself: no preexec_fn / start_new_session / process_group")
    cmd = [os.fspath(c) for c in cmd]
    read_fd = _lifeline_read_fd()
    child_env = dict(os.environ if env is None else env)
    child_env[LIFELINE_ENV] = str(read_fd)
    _check_executable(cmd[0], child_env, popen_kwargs.get("cwd"))
    argv = [sys.executable, "-I", "-S", CHILD_EXEC, str(os.getpid()), "1", "--", *cmd]
    return _the_launcher().popen(argv, env=child_env, pass_fds=(*pass_fds, read_fd),
                                 process_group=0 if new_group else None, **popen_kwargs)


def stop(proc: subprocess.Popen, timeout_s: float = 5.0, group: bool = True) -> int | None:
    """SIGTERM the child (and, with `group`, every process in its group), SIGKILL after `timeout_s`; its exit code."""
    def signal_it(sig: int) -> None:
        try:
            if group and os.getpgid(proc.pid) == proc.pid:
                os.killpg(proc.pid, sig)
            else:
                proc.send_signal(sig)
        except (ProcessLookupError, PermissionError):
            pass

    if proc.poll() is None:
        signal_it(signal.SIGTERM)
        try:
            proc.wait(timeout_s)
        except subprocess.TimeoutExpired:
            signal_it(signal.SIGKILL)
            proc.wait(timeout_s)
    # once the leader is reaped its pid (the group id) may be reused: the group is not signalled after that; what
    # was in it started from the leader's main thread and went with it (parent-death signal)
    return proc.returncode


def run(cmd: Sequence[str], *, timeout: float, input: str | bytes | None = None, capture_output: bool = False,
        text: bool = False, check: bool = False, **kwargs) -> subprocess.CompletedProcess:
    """subprocess.run() through spawn(): on timeout the child's whole group is killed (and TimeoutExpired raised)."""
    if capture_output:
        kwargs["stdout"] = kwargs["stderr"] = subprocess.PIPE
    if input is not None:
        kwargs["stdin"] = subprocess.PIPE
    with spawn(cmd, text=text, **kwargs) as proc:
        try:
            out, err = proc.communicate(input, timeout=timeout)
        except subprocess.TimeoutExpired as e:
            stop(proc, timeout_s=2.0)
            out, err = proc.communicate()
            raise subprocess.TimeoutExpired(proc.args, timeout, out, err) from e
        except BaseException:
            stop(proc, timeout_s=2.0)
            raise
    done = subprocess.CompletedProcess(proc.args, proc.returncode, out, err)
    if check:
        done.check_returncode()
    return done


def python_module(module: str, *args: str) -> list[str]:
    """The command line that runs `python -m module args...` with this interpreter."""
    return [sys.executable, "-m", module, *args]


# ---------------------------------------------------------------------------------------------- child side
def watch_lifeline() -> bool:
    """In a child started by spawn(): die with the parent. Call first thing in a Python entry point.

    Starts a daemon thread that polls the lifeline pipe and SIGKILLs this process when the parent is gone (the
    kernel closed the pipe's only write end). The variable is removed from os.environ, so this process's own
    children get their own lifeline from spawn(). False when not started by spawn()."""
    value = os.environ.pop(LIFELINE_ENV, None)
    if value is None:
        return False
    try:
        fd = int(value)
        os.fstat(fd)
    except (ValueError, OSError):
        return False

    def wait_for_hangup() -> None:
        # poll, not read: the pipe's file description is shared with the parent and its other children, so one of
        # them setting O_NONBLOCK on it would turn a read into EAGAIN. Nobody writes: the only events are POLLHUP
        # (every write end closed: the parent is gone) and POLLNVAL (this fd was closed here: stop watching).
        poller = select.poll()
        poller.register(fd, select.POLLHUP | select.POLLERR)
        while True:
            events = [ev for _, ev in poller.poll()]
            if any(ev & select.POLLNVAL for ev in events):
                return
            if any(ev & (select.POLLHUP | select.POLLERR) for ev in events):
                break
        print(f"{os.path.basename(sys.argv[0]) or 'python'} [{os.getpid()}]: parent process is gone; exiting",
              file=sys.stderr, flush=True)
        os.kill(os.getpid(), signal.SIGKILL)

    threading.Thread(target=wait_for_hangup, name="lifeline", daemon=True).start()
    return True


def _pool_worker_setup(parent_pid: int) -> None:
    """A worker_pool() process's first step (after exec, in the worker): what spawn() does between fork and exec."""
    try:
        os.sched_setscheduler(0, os.SCHED_OTHER, os.sched_param(0))
    except OSError:
        pass
    _prctl(_PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(70)


def worker_pool(processes: int):
    """A multiprocessing Pool (spawn start method: no forked copy of a threaded parent) whose workers run
    SCHED_OTHER and die with this process (parent-death signal; a worker replaced later is set up the same way).
    For the stack's parallel jobs (simulated-time episodes: cogact-demos, cogact-bench simtime)."""
    import multiprocessing

    if threading.current_thread() is not threading.main_thread():
        raise RuntimeError("worker_pool() from the main thread only: the parent-death signal follows the forking "
                           "thread, and the pool's workers are started by this one")
    ctx = multiprocessing.get_context("spawn")
    return ctx.Pool(processes, initializer=_pool_worker_setup, initargs=(os.getpid(),))
