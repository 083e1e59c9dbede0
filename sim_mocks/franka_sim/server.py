"""The franka_sim profile's simulator: franky-sim's MuJoCo FR3 in the franka_table scene, on loopback.

What leaves this process, and how:
- the arm and gripper: the libfranka network protocol (TCP 1337 / 1338 + UDP state at 1 kHz) served by franky-sim
  on a loopback address (127.0.0.1, or the next free 127.x.y.z), so the runtime drives it with franky exactly as it
  drives a real FR3;
- the scene camera (Kinect-like, right of the arm): 640 x 576 RGB frames over zenoh on `camera_key` with
  drivers.cameras.network.FramePublisher (the runtime reads them with NetworkCamera), rendered in a child process
  (render_worker.py) at `fps` from joint snapshots taken in the simulator's post-step callback;
- privileged sim state (object poses, TCP pose, gripper, q, task success) on `state_key` with SimStatePublisher;
- with `charuco_board` (--charuco-board), the calibration board rigid on the hand, facing the camera at home
  (scene.py), in the physics and in the render worker's scene alike: what cogact-calibrate --robot franka_sim
  calibrates against;
- fault injection for tests: a zenoh queryable on `inject_key`; `get(f"{inject_key}?error=joint_reflex")` arms a
  fault (`&manual=1`: recovery is refused) and replies with JSON {"armed": [...], "manual": bool}; it fires at
  the next tick with a running motion (see faults.py); `?clear=1` drops armed / active faults (the operator fixed
  the robot).

Every snapshot time is taken with time.monotonic() in the simulator loop, so frame and state ages are the age of the
physics state they show.
"""

from __future__ import annotations

import json
import logging
import os
import threading
import time
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from urllib.parse import parse_qs

os.environ.setdefault("MUJOCO_GL", "egl")

import mujoco  # noqa: E402
import numpy as np  # noqa: E402
import zenoh  # noqa: E402
from franky_sim import SimulationServer  # noqa: E402

from calibration.board import BoardSpec  # noqa: E402
from drivers.cameras.network import FramePublisher  # noqa: E402
from runtime.contracts.devices import CameraIntrinsics  # noqa: E402
from runtime.zenoh_session import open_session  # noqa: E402
from sim_mocks.franka_sim.faults import FaultInjectingRobotServer  # noqa: E402
from sim_mocks.franka_sim.faults import Fault  # noqa: E402
from sim_mocks.franka_sim.render_worker import CameraProcess  # noqa: E402
from sim_mocks.franka_sim.scene import FINGER_BODIES, HAND_MAX_WIDTH, build_franka_scene, tcp_in_world  # noqa: E402
from sim_mocks.scene_state import MjSceneState  # noqa: E402
from sim_mocks.scenes.assets import on_disk  # noqa: E402
from sim_mocks.scenes.camera import camera_spec, intrinsics_matrix  # noqa: E402
from sim_mocks.scenes.frames import invert  # noqa: E402
from sim_mocks.sim_state import SimStatePublisher  # noqa: E402
from sim_mocks.tasks import TaskChecker, UnknownTaskError  # noqa: E402

log = logging.getLogger(__name__)

DEFAULT_CAMERA_KEY = "cogact/sim/franka/camera"
DEFAULT_STATE_KEY = "cogact/sim/franka/state"
DEFAULT_INJECT_KEY = "cogact/sim/franka/inject"
CAMERA_SERIAL = "franka-sim-kinect"


class _FaultSimulationServer(SimulationServer):
    """franky-sim's SimulationServer with fault-injecting robot servers."""

    def init(self) -> None:
        for robot in self.sim.robots:
            rs = FaultInjectingRobotServer(robot, self._remaining_hostname_candidates)
            rs.init()
            self.robot_servers.append(rs)
        self.sim.start()


class FrankaSimServer:
    """Build, start and run the franka_sim simulator. `start()` returns the robot's loopback address."""

    def __init__(self, seed: int = 0, scene: str = "franka_table", zenoh_listen: Sequence[str] = (),
                 zenoh_connect: Sequence[str] = (), camera_key: str = DEFAULT_CAMERA_KEY,
                 state_key: str = DEFAULT_STATE_KEY, inject_key: str = DEFAULT_INJECT_KEY, fps: float = 12.0,
                 state_hz: float = 30.0, host: str | None = None, task: str | None = None,
                 camera: bool = True, realtime: float = 1.0, charuco_board: BoardSpec | None = None) -> None:
        if not 0 < fps <= 60:
            raise ValueError(f"fps must be in (0, 60], got {fps}")
        if not 0 < state_hz <= 500:
            raise ValueError(f"state_hz must be in (0, 500], got {state_hz}")
        self.seed, self.scene_name = int(seed), scene
        self.zenoh_listen, self.zenoh_connect = list(zenoh_listen), list(zenoh_connect)
        self.camera_key, self.state_key, self.inject_key = camera_key, state_key, inject_key
        self.frame_period, self.state_period = 1.0 / fps, 1.0 / state_hz
        self.host, self.task, self.camera_enabled, self.realtime = host, task, camera, realtime
        self.charuco_board = charuco_board  # mounted on the hand (scene.py) when given
        self.hostname: str | None = None
        self.frames_published = 0
        self.states_published = 0
        self._stop = threading.Event()
        self._threads: list[threading.Thread] = []
        self._session: zenoh.Session | None = None
        self._camera: CameraProcess | None = None
        self._state_lock = threading.Lock()
        self._state_ready = threading.Event()
        self._next_frame_t = 0.0
        self._next_state_t = 0.0
        self._server: _FaultSimulationServer | None = None

    # ------------------------------------------------------------------------------------------------- start
    def start(self) -> str:
        fs = build_franka_scene(self.scene_name, self.seed, charuco_board=self.charuco_board)
        self.franka_scene = fs
        sim = fs.sim
        kwargs = {"hostname_candidates": [self.host]} if self.host else {}
        sim.init()
        self._server = _FaultSimulationServer(sim, **kwargs)
        with on_disk(sim.scene):  # franky-sim compiles the tree itself, without in-memory assets (the board's texture)
            self._server.init()  # binds the robot (1337) and gripper (1338) ports, compiles and starts the physics
        self.robot_server: FaultInjectingRobotServer = self._server.robot_servers[0]
        self.hostname = self.robot_server.hostname
        self.model, self.data = sim.model, sim.data
        self._t_base_world = invert(fs.t_world_base)
        self._hand_qpos = np.array(fs.robot._finger_qpos_addrs)
        self._arm_qpos = np.array(fs.robot._qpos_addrs)

        # a second MjData for the state publisher, filled from snapshots
        self._state_data = mujoco.MjData(self.model)
        self._snap_qpos, self._snap_qvel = self.data.qpos.copy(), self.data.qvel.copy()
        self._snap_t, self._snap_sim_time = time.monotonic(), 0.0
        self._scene_state = MjSceneState(self.model, self._state_data, fs.t_world_base, fs.spec.objects,
                                         FINGER_BODIES)
        self._checker = None
        if self.task:
            try:
                self._checker = TaskChecker(self._scene_state, self.task)
            except UnknownTaskError as e:
                log.warning("task success will not be reported: %s", e)

        self._session = open_session(self.zenoh_listen, self.zenoh_connect)
        self._state_pub = SimStatePublisher(self._session, self.state_key)
        self._inject_q = self._session.declare_queryable(self.inject_key, self._on_inject)
        if self.camera_enabled:
            cam = camera_spec(fs.spec.camera)
            fx, fy, cx, cy = intrinsics_matrix(cam.fovy_deg, cam.width, cam.height)
            self.intrinsics = CameraIntrinsics(cam.width, cam.height, fx, fy, cx, cy)
            self._frame_pub = FramePublisher(self._session, self.camera_key, self.intrinsics, CAMERA_SERIAL)
            self._camera = CameraProcess(ET.tostring(sim.scene, encoding="unicode"), cam.name, cam.width, cam.height)
            self._camera.wait_ready()
            self._spawn(self._publish_frames, "franka-sim-frames")
        self._spawn(self._publish_states, "franka-sim-state")
        sim.register_post_step_callback(self._after_step)
        return self.hostname

    def _spawn(self, fn, name: str) -> None:
        t = threading.Thread(target=fn, name=name, daemon=True)
        t.start()
        self._threads.append(t)

    # ------------------------------------------------------------------------------------------ in the sim loop
    def _after_step(self, sim) -> None:
        now = time.monotonic()
        if self._camera is not None and now >= self._next_frame_t:
            if self._camera.request(now, self.data.qpos):
                self._next_frame_t = max(self._next_frame_t + self.frame_period, now)
        if now >= self._next_state_t:
            with self._state_lock:  # a copy of two small vectors: the loop never waits for the publisher
                self._snap_qpos[:] = self.data.qpos
                self._snap_qvel[:] = self.data.qvel
                self._snap_t = now
                self._snap_sim_time = float(self.data.time)
            self._state_ready.set()
            self._next_state_t = max(self._next_state_t + self.state_period, now)

    # ------------------------------------------------------------------------------------ publisher threads
    def _publish_frames(self) -> None:
        while not self._stop.is_set():
            got = self._camera.next_frame(timeout=0.2)
            if got is None:
                continue
            t_capture, image = got
            try:
                self._frame_pub.publish(image, t_capture)
                self.frames_published += 1
            except zenoh.ZError as e:  # session closing
                log.debug("frame not published: %s", e)

    def _publish_states(self) -> None:
        d = self._state_data
        while not self._stop.is_set():
            if not self._state_ready.wait(0.2):
                continue
            self._state_ready.clear()
            with self._state_lock:
                d.qpos[:], d.qvel[:] = self._snap_qpos, self._snap_qvel
                t_state, sim_time = self._snap_t, self._snap_sim_time
            mujoco.mj_forward(self.model, d)
            objects = self._scene_state.object_poses()
            tcp = self._t_base_world @ tcp_in_world(self.model, d)
            width = float(d.qpos[self._hand_qpos].sum())
            q = d.qpos[self._arm_qpos].copy()
            extra = {"sim_time": sim_time}
            if self._checker is not None:
                extra["success"] = {self.task: bool(self._checker.success())}
            fault = self.robot_server.active_fault
            extra["fault"] = list(fault.errors) if fault is not None else []
            try:
                self._state_pub.publish(objects, tcp, min(1.0, width / HAND_MAX_WIDTH), q, t_state, extra)
                self.states_published += 1
            except zenoh.ZError as e:
                log.debug("state not published: %s", e)

    def _on_inject(self, query: zenoh.Query) -> None:
        params = parse_qs(str(query.parameters))
        if params.get("clear", ["0"])[0] in ("1", "true", "yes"):
            self.robot_server.clear()
            query.reply(query.key_expr, json.dumps({"cleared": True}).encode())
            return
        try:
            names = tuple(n for v in params.get("error", []) for n in v.split(",") if n)
            manual = params.get("manual", ["0"])[0] in ("1", "true", "yes")
            fault = Fault(names, manual=manual)
        except ValueError as e:
            query.reply_err(json.dumps({"error": str(e)}).encode())
            return
        self.robot_server.inject(fault)
        query.reply(query.key_expr, json.dumps({"armed": list(fault.errors), "manual": fault.manual}).encode())

    # -------------------------------------------------------------------------------------------- run / stop
    #: behind schedule by more than this: drop the debt instead of bursting ticks to catch up
    MAX_LAG_S = 0.02

    def run_forever(self) -> None:
        """Run the 1 kHz loop until stop() (from another thread or a signal handler).

        Paced against absolute deadlines t_k = t_0 + k * 1 ms / realtime. franky-sim's own pacing sleeps
        "1 ms minus this tick's cost" after every tick, so each sleep's wake-up delay (tens of us) is lost for good
        and the simulation ran at 0.72-0.91x real time on a 2-core machine although a tick costs about 0.5 ms.
        realtime <= 0: as fast as possible."""
        assert self._server is not None, "call start() first"
        self._server.running = True
        period = 0.001 / self.realtime if self.realtime > 0 else 0.0
        next_t = time.monotonic()
        while self._server.running and not self._stop.is_set():
            self.tick()
            if period <= 0.0:
                continue
            next_t += period
            now = time.monotonic()
            if now < next_t:
                time.sleep(next_t - now)
            elif now - next_t > self.MAX_LAG_S:
                next_t = now

    def tick(self) -> None:
        """One 1 ms tick: franky-sim's `SimulationServer.run_once` (commands in, one physics step, state out) without
        its closing `time.sleep(1 ms - cost)`. Unpaced, that is `time.sleep(0)`, a yield: on a machine whose cores are
        all busy (the policy, the camera's renderer, the control loop) each yield hands the core to another thread for
        up to a scheduler slice: beside the learned policy on a 2-core machine franky-sim ran at 0.34-0.40x real time
        with it and 0.73-0.81x without it (the summary's `simulator at ...x real time`, runtime/sim_pace.py).
        run_forever paces the ticks itself."""
        server = self._server
        for rs in server.robot_servers:
            rs.process_commands()
        server.sim.step()
        for rs in server.robot_servers:
            rs.send_state()

    def stop(self) -> None:
        self._stop.set()
        if self._server is not None:
            self._server.running = False

    def close(self) -> None:
        self.stop()
        for t in self._threads:
            t.join(timeout=2.0)
        if self._camera is not None:
            self._camera.close()
        if self._session is not None:
            self._inject_q.undeclare()
            self._state_pub.close()
            if self.camera_enabled:
                self._frame_pub.close()
            self._session.close()
            self._session = None
        if self._server is not None:
            self._server.cleanup()
            self._server.sim.cleanup()
            self._server = None
