"""Start and stop the franka_sim simulator as a child process (tests, benchmarks, the franka_sim profile).

    with FrankaSimProcess(seed=0, zenoh_port=free_tcp_port()) as sim:
        robot = franky.Robot(sim.host, realtime_config=franky.RealtimeConfig.Ignore)

`start()` waits for the child's `READY <host>` line; `stop()` sends SIGTERM, then SIGKILL after `stop_timeout_s`.
The child is started with runtime/child_process.py (SCHED_OTHER, dies with this process, its own process group).
The child's output after READY goes to a log file (`log_path`) so a full pipe never blocks it; `stop()` removes it
(a failed start quotes its tail in the error first), so a run leaves no file behind in the temp folder.
"""

from __future__ import annotations

import os
import select
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Sequence

from runtime import child_process
from sim_mocks.franka_sim.server import DEFAULT_CAMERA_KEY, DEFAULT_INJECT_KEY, DEFAULT_STATE_KEY


class FrankaSimProcess:
    def __init__(self, seed: int = 0, zenoh_port: int | None = None, camera: bool = True, fps: float = 12.0,
                 task: str | None = None, extra_args: Sequence[str] = (), start_timeout_s: float = 120.0,
                 stop_timeout_s: float = 10.0, camera_key: str = DEFAULT_CAMERA_KEY,
                 state_key: str = DEFAULT_STATE_KEY, inject_key: str = DEFAULT_INJECT_KEY) -> None:
        self.seed, self.zenoh_port, self.camera, self.fps, self.task = seed, zenoh_port, camera, fps, task
        self.camera_key, self.state_key, self.inject_key = camera_key, state_key, inject_key
        self.extra_args = list(extra_args)
        self.start_timeout_s, self.stop_timeout_s = start_timeout_s, stop_timeout_s
        self.host: str | None = None
        self.proc: subprocess.Popen | None = None
        self.log_path = ""  # the child's stderr and stdout

    @property
    def zenoh_endpoint(self) -> str:
        if self.zenoh_port is None:
            raise RuntimeError("the simulator was started without a zenoh listen port")
        return f"tcp/127.0.0.1:{self.zenoh_port}"

    def command_line(self) -> list[str]:
        cmd = [sys.executable, "-m", "sim_mocks.franka_sim", "--seed", str(self.seed), "--fps", str(self.fps),
               "--camera-key", self.camera_key, "--state-key", self.state_key, "--inject-key", self.inject_key]
        if self.zenoh_port is not None:
            cmd += ["--zenoh-listen", self.zenoh_endpoint]
        if not self.camera:
            cmd.append("--no-camera")
        if self.task:
            cmd += ["--task", self.task]
        return cmd + self.extra_args

    def start(self) -> str:
        fd, self.log_path = tempfile.mkstemp(prefix="franka_sim_", suffix=".log")
        log = os.fdopen(fd, "wb")
        env = dict(os.environ, MUJOCO_GL=os.environ.get("MUJOCO_GL", "egl"), PYTHONUNBUFFERED="1")
        self.proc = child_process.spawn(self.command_line(), stdout=subprocess.PIPE, stderr=log, env=env)
        deadline = time.monotonic() + self.start_timeout_s
        out = b""
        try:
            while True:
                left = deadline - time.monotonic()
                if left <= 0:
                    raise TimeoutError(f"franka_sim did not print READY within {self.start_timeout_s:g} s")
                if self.proc.poll() is not None:
                    raise RuntimeError(f"franka_sim exited with {self.proc.returncode}: {self._log_tail()}")
                ready, _, _ = select.select([self.proc.stdout], [], [], min(left, 0.5))
                if not ready:
                    continue
                line = self.proc.stdout.readline()
                out += line
                if line.startswith(b"READY "):
                    self.host = line.split()[1].decode()
                    break
        except BaseException:
            self.stop()
            raise
        finally:
            log.close()
        # keep draining stdout into the log so the child never blocks on a full pipe; the sink is opened here, not
        # in the thread, so a stop() right after start() cannot be followed by the thread creating the file again
        stdout = self.proc.stdout
        sink = open(self.log_path, "ab")

        def drain() -> None:
            with sink:
                try:
                    for chunk in iter(lambda: stdout.read1(4096), b""):
                        sink.write(chunk)
                except (OSError, ValueError):  # closed by stop()
                    pass

        threading.Thread(target=drain, name="franka-sim-stdout", daemon=True).start()
        return self.host

    def _log_tail(self, n: int = 2000) -> str:
        try:
            with open(self.log_path, "rb") as f:
                return f.read()[-n:].decode(errors="replace")
        except OSError:
            return ""

    def stop(self) -> None:
        if self.proc is not None:
            child_process.stop(self.proc, self.stop_timeout_s)
            self.proc = None
        if self.log_path:
            try:
                os.unlink(self.log_path)
            except FileNotFoundError:
                pass
            self.log_path = ""

    def __enter__(self) -> "FrankaSimProcess":
        self.start()
        return self

    def __exit__(self, *exc) -> None:
        self.stop()
