from __future__ import annotations

import os
import subprocess
import sys
import time
from pathlib import Path

import pytest

from runtime import child_process

HERE = Path(__file__).resolve().parent
ROOT = HERE.parents[1]


class ServerProcess:
    """A policy server subprocess, stopped (SIGTERM, then kill) by the fixture's teardown."""

    def __init__(self, args: list[str]) -> None:
        self.args = args
        self.proc: subprocess.Popen | None = None

    def start(self, ready: str = "READY", timeout: float = 30.0) -> "ServerProcess":
        env = dict(os.environ, PYTHONUNBUFFERED="1")
        self.proc = child_process.spawn([sys.executable, *self.args], cwd=ROOT, stdout=subprocess.PIPE,
                                     stderr=subprocess.STDOUT, text=True, env=env)
        deadline = time.monotonic() + timeout
        lines = []
        while time.monotonic() < deadline:
            line = self.proc.stdout.readline()
            if not line:
                break
            lines.append(line)
            if ready in line:
                return self
        self.stop()
        raise RuntimeError(f"server did not start: {''.join(lines)[-2000:]}")

    def stop(self, kill: bool = False) -> None:
        """SIGTERM (a clean stop), or with kill=True SIGKILL (a crash: no goodbye on the zenoh link)."""
        if self.proc is None:
            return
        if self.proc.poll() is None and kill:
            self.proc.kill()
            self.proc.wait(timeout=10)
        child_process.stop(self.proc, 10.0)
        self.proc.stdout.close()
        self.proc = None


@pytest.fixture
def server_processes():
    started: list[ServerProcess] = []

    def launch(args: list[str], ready: str = "READY", timeout: float = 30.0) -> ServerProcess:
        s = ServerProcess(args)
        started.append(s)
        return s.start(ready, timeout)

    yield launch
    for s in started:
        s.stop()
