"""Start the mock Realman controller as a separate process and wait for its READY line (tests, bench, sim profiles).

`start_mock_controller()` runs ``python -m sim_mocks.realman_controller --port 0 ...`` (any free TCP port), reads
``READY tcp=<port> udp=<port> push_src=<port>`` from its stdout and returns a handle; `MockControllerProcess.stop()`
(SIGCONT, then SIGTERM, then SIGKILL after a grace period) always cleans up. Loopback only. Started with
runtime/child_process.py (SCHED_OTHER, dies with this process, its own process group).
"""

from __future__ import annotations

import os
import select
import signal
import socket
import subprocess
import sys
import time
from collections.abc import Sequence
from dataclasses import dataclass

from runtime import child_process
from runtime.config.schema import RealmanDriver


def free_udp_port(host: str = "127.0.0.1") -> int:
    """A UDP port that was free a moment ago."""
    with socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as s:
        s.bind((host, 0))
        return int(s.getsockname()[1])


@dataclass
class MockControllerProcess:
    proc: subprocess.Popen
    tcp_port: int
    udp_port: int
    push_source_port: int = 0  # the UDP port the mock sends its push from

    def driver_config(self, **overrides):
        """A `schema.RealmanDriver` pointing at this mock (udp_port: where the driver listens for the push)."""
        base = dict(type="realman", host="127.0.0.1", port=self.tcp_port, udp_ip="127.0.0.1",
                    udp_port=self.udp_port, push_source_port=self.push_source_port,
                    command_period_s=0.01, connect_timeout_s=3.0, reply_timeout_s=0.5)
        base.update(overrides)
        return RealmanDriver(**base)

    def stop(self, grace_s: float = 5.0) -> None:
        if self.proc.poll() is None:
            try:
                os.kill(self.proc.pid, signal.SIGCONT)  # a test may have frozen it
            except ProcessLookupError:
                pass
        child_process.stop(self.proc, grace_s)
        for f in (self.proc.stdout, self.proc.stderr):
            if f is not None:
                f.close()


def start_mock_controller(extra_args: Sequence[str] = (), udp_port: int | None = None, port: int = 0,
                          ready_timeout_s: float = 60.0) -> MockControllerProcess:
    udp_port = udp_port or free_udp_port()
    cmd = [sys.executable, "-m", "sim_mocks.realman_controller", "--port", str(port), "--udp-port", str(udp_port),
           *extra_args]
    env = {**os.environ, "MUJOCO_GL": os.environ.get("MUJOCO_GL", "egl")}
    proc = child_process.spawn(cmd, stdout=subprocess.PIPE, stderr=subprocess.PIPE, env=env)
    handle = MockControllerProcess(proc, 0, udp_port)
    deadline = time.monotonic() + ready_timeout_s
    line = b""
    while time.monotonic() < deadline and proc.poll() is None:
        ready, _, _ = select.select([proc.stdout], [], [], 0.2)
        if not ready:
            continue
        line = proc.stdout.readline()
        if line.startswith(b"READY"):
            fields = dict(kv.split("=") for kv in line.decode().split()[1:])
            handle.tcp_port, handle.udp_port = int(fields["tcp"]), int(fields["udp"])
            handle.push_source_port = int(fields["push_src"])
            return handle
        if not line:
            break
    err = proc.stderr.read().decode(errors="replace") if proc.poll() is not None else "(still running, no READY)"
    handle.stop()
    raise RuntimeError(f"mock Realman controller did not become ready within {ready_timeout_s:.0f} s: "
                       f"{line!r} {err.strip()[-2000:]}")


def start_for_robot_config(cfg, zenoh_endpoint: str | None = None, free_ports: bool = True,
                           camera_hz: float = 15.0) -> tuple[MockControllerProcess, object]:
    """Start the mock for a realman sim profile (`RobotConfig` with driver.type "realman" and a `sim` section).

    Uses the profile's scene, seed and task, the first camera's key (`source`) and size, at min(fps, camera_hz).
    With `free_ports` the controller and the push get free ports instead of the YAML's (so parallel runs do not
    collide); the returned driver config points at them. `zenoh_endpoint` (e.g. tcp/127.0.0.1:7450) is where the
    mock's zenoh session listens for the runtime's camera and sim-state subscribers; None = no zenoh side.
    Returns (process handle, the driver config to connect with)."""
    drv = cfg.driver
    if getattr(drv, "type", None) != "realman" or cfg.sim is None:
        raise ValueError(f"robot config {cfg.name!r} is not a Realman sim profile (driver.type realman + sim section)")
    args = ["--scene", cfg.sim.scene, "--seed", str(cfg.sim.seed), "--task", cfg.sim.task]
    if zenoh_endpoint:
        cam = cfg.cameras[0]
        args += ["--zenoh-listen", zenoh_endpoint, "--camera-key", cam.source or "cogact/sim/realman/camera",
                 "--camera-size", f"{cam.width}x{cam.height}", "--camera-hz", str(min(cam.fps, camera_hz))]
    udp = free_udp_port() if free_ports else drv.udp_port
    handle = start_mock_controller(args, udp_port=udp, port=0 if free_ports else drv.port)
    return handle, drv.model_copy(update={"port": handle.tcp_port, "udp_port": handle.udp_port,
                                          "push_source_port": handle.push_source_port})
