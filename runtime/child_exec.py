"""The first program every child of the stack runs (runtime/child_process.py `spawn`): it arms the parent-death
signal, checks the parent is still there, then replaces itself with the real command (execvp: same pid, same fds,
same environment). Run as `python -I -S runtime/child_exec.py PARENT_PID DEATH_SIGNAL -- CMD...`; standard library
only, so it starts in a few milliseconds.

Why a program and not Popen's preexec_fn: preexec_fn makes CPython fork() (not vfork) and run Python code in the
child of a threaded parent, where a lock another thread held at the fork (a library's thread pool, an at-fork
handler) can never be released: the child hangs before exec (seen with the video encoder's threads running).
Here the child of the fork runs no Python code of the parent at all.
"""

import ctypes
import ctypes.util
import os
import signal
import sys

PR_SET_PDEATHSIG = 1
EXIT_PARENT_GONE = 70
EXIT_CANNOT_EXEC = 127


def main(argv: list) -> None:
    parent_pid, death_signal, sep, cmd = int(argv[1]), argv[2] == "1", argv[3], argv[4:]
    if sep != "--" or not cmd:
        os.write(2, b"child_exec: usage: child_exec.py PARENT_PID 0|1 -- CMD...\n")
        os._exit(2)
    if death_signal:
        libc = ctypes.CDLL(ctypes.util.find_library("c") or "libc.so.6", use_errno=True)
        libc.prctl(PR_SET_PDEATHSIG, int(signal.SIGKILL), 0, 0, 0)
    if os.getppid() != parent_pid:  # the parent died before the signal was armed
        os._exit(EXIT_PARENT_GONE)
    try:
        os.execvp(cmd[0], cmd)
    except OSError as e:
        os.write(2, f"child_exec: cannot run {cmd[0]}: {e.strerror}\n".encode())
        os._exit(EXIT_CANNOT_EXEC)


if __name__ == "__main__":
    main(sys.argv)
