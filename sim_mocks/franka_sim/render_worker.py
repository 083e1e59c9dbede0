"""The scene camera, rendered in a child process so the simulator's 1 kHz loop never waits for OpenGL.

Software rendering (MUJOCO_GL=egl on a CPU) of a 640 x 576 frame takes tens of milliseconds and holds the GIL for
part of it; inside the simulator process that stalls the libfranka state stream. So the simulator sends a joint
snapshot (qpos and its capture time) down one pipe, this worker compiles the same MJCF, poses its own MjData
(mj_kinematics + mj_camlight are all a render needs) and sends the RGB image back on another pipe. One request
is in flight at a time (`CameraProcess.busy`), so frames never queue up behind a slow renderer.

The worker is `python -m sim_mocks.franka_sim.render_worker --requests FD --replies FD`, started with
runtime/child_process.py (SCHED_OTHER, dies with the simulator, in the simulator's process group); the two pipes
carry multiprocessing Connection messages: first (xml, assets, camera, width, height) (assets: the in-memory files
the MJCF names, sim_mocks/scenes/assets.py), then (t_capture, qpos) requests and
None to stop; replies ("ready" | "frame", t_capture, image).
"""

from __future__ import annotations

import argparse
import logging
import os
import signal
import subprocess
import sys
import threading
import time
from multiprocessing.connection import Connection

import numpy as np

from runtime import child_process
from sim_mocks.scenes.assets import assets_named_in, compile_mjcf

log = logging.getLogger(__name__)


def _worker(requests: Connection, replies: Connection) -> None:
    os.environ.setdefault("MUJOCO_GL", "egl")
    import mujoco

    xml, assets, camera, width, height = requests.recv()
    model = compile_mjcf(xml, assets)
    data = mujoco.MjData(model)
    renderer = mujoco.Renderer(model, height=height, width=width)
    replies.send(("ready", None, None))
    try:
        while True:
            msg = requests.recv()
            if msg is None:
                break
            t_capture, qpos = msg
            data.qpos[:] = qpos
            mujoco.mj_kinematics(model, data)
            mujoco.mj_camlight(model, data)
            renderer.update_scene(data, camera=camera)
            replies.send(("frame", t_capture, renderer.render().copy()))
    except (EOFError, BrokenPipeError, KeyboardInterrupt):  # the simulator is gone or stopping
        pass
    finally:
        renderer.close()


def main(argv: list[str] | None = None) -> int:
    child_process.watch_lifeline()
    # a SIGTERM / Ctrl-C to the simulator's process group is for the simulator: it closes this worker (None on the
    # request pipe) when it stops; a dead simulator takes it along (parent-death signal, lifeline)
    signal.signal(signal.SIGTERM, signal.SIG_IGN)
    signal.signal(signal.SIGINT, signal.SIG_IGN)
    p = argparse.ArgumentParser(prog="python -m sim_mocks.franka_sim.render_worker")
    p.add_argument("--requests", type=int, required=True, help="fd of the request pipe's read end")
    p.add_argument("--replies", type=int, required=True, help="fd of the reply pipe's write end")
    args = p.parse_args(argv)
    _worker(Connection(args.requests, writable=False), Connection(args.replies, readable=False))
    return 0


class CameraProcess:
    """A render child process; `request()` from the sim loop, `frames()` results from a publisher thread."""

    def __init__(self, xml: str, camera: str, width: int, height: int, start_timeout_s: float = 60.0) -> None:
        req_r, req_w = os.pipe()
        rep_r, rep_w = os.pipe()
        try:
            self._proc = child_process.spawn(
                child_process.python_module("sim_mocks.franka_sim.render_worker", "--requests", str(req_r),
                                            "--replies", str(rep_w)),
                pass_fds=(req_r, rep_w), new_group=False, stdin=subprocess.DEVNULL)
        finally:
            os.close(req_r)  # the child's ends: only the child holds them now
            os.close(rep_w)
        self._req_send = Connection(req_w, readable=False)
        self._rep_recv = Connection(rep_r, writable=False)
        self._req_send.send((xml, assets_named_in(xml), camera, int(width), int(height)))
        self._start_timeout_s = start_timeout_s
        self.busy = threading.Event()
        self.busy.set()  # until the worker says it is ready
        self._closed = False
        self._dead = threading.Event()  # its reply pipe reached EOF

    def wait_ready(self) -> None:
        if not self._rep_recv.poll(self._start_timeout_s):
            raise RuntimeError("camera render process did not start")
        kind, _, _ = self._rep_recv.recv()
        if kind != "ready":
            raise RuntimeError(f"camera render process sent {kind!r} instead of 'ready'")
        self.busy.clear()

    def request(self, t_capture: float, qpos: np.ndarray) -> bool:
        """Ask for a frame of the scene at qpos (taken at monotonic t_capture); False while one is in flight."""
        if self.busy.is_set() or self._closed or self._dead.is_set():
            return False
        self.busy.set()
        try:
            self._req_send.send((t_capture, np.array(qpos, dtype=float)))
        except OSError:  # the worker is gone (BrokenPipeError): never an exception in the simulator's loop
            self._worker_gone()
            return False
        return True

    def _worker_gone(self) -> None:
        if not self._dead.is_set():
            self._dead.set()
            if not self._closed:
                code = self._proc.poll()
                log.error("camera render process ended (exit code %s): no more camera frames", code)

    def next_frame(self, timeout: float) -> tuple[float, np.ndarray] | None:
        """The next rendered (t_capture, image), or None after `timeout` s."""
        if self._dead.is_set():  # the worker is gone: wait out the timeout instead of spinning on a closed pipe
            time.sleep(timeout)
            return None
        if self._closed or not self._rep_recv.poll(timeout):
            return None
        try:
            kind, t_capture, image = self._rep_recv.recv()
        except (EOFError, OSError):
            self._worker_gone()
            return None
        self.busy.clear()
        return (t_capture, image) if kind == "frame" else None

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            self._req_send.send(None)
        except (BrokenPipeError, OSError):
            pass
        try:
            self._proc.wait(timeout=5.0)
        except subprocess.TimeoutExpired:
            child_process.stop(self._proc, 2.0, group=False)
        self._req_send.close()
        self._rep_recv.close()


if __name__ == "__main__":
    sys.exit(main())
