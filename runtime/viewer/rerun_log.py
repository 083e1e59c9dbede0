"""The run as rerun entities, and where they go: a viewer (spawned here, or running at a URL) and/or an .rrd file.

Timeline ``session_time``: seconds since the viewer started, on the runtime's monotonic clock (runtime/monotonic_clock.py);
each sample is stamped with its own time (a state with its measurement time, a chunk with the time it reached the
runtime, a frame with its camera time, a SafetyEvent with the time it was raised).

Entities (base frame, metres, z up):

    world                           ViewCoordinates RIGHT_HAND_Z_UP, static; world/base: the base axes, static
    world/tcp/measured              Points3D: FK of the measured joints (50 Hz)
    world/tcp/commanded             Points3D: FK of the commanded joints (50 Hz)
    world/target                    Points3D + Arrows3D (its x, y, z axes, 5 cm): the Cartesian target the
                                    session set from the ensembled action (every policy step)
    world/chunks                    LineStrips3D + Points3D: each chunk's 16 predicted TCP positions
                                    (runtime/viewer/chunk_path.py), from the measured TCP at its observation time
    camera/image                    EncodedImage (JPEG): the frames the policy consumed (at most one per period)
    joints/q{i}/measured, /commanded   Scalars, rad (50 Hz)
    joints/q{i}/lower, /upper          Scalars: the enforced joint range (RobotConfig.joint_limits), logged at the
                                       first and the last state so that each plots as a flat line across the run
    policy/gripper                  Scalars: the ensembled gripper action (every policy step)
    policy/latency_ms               Scalars: t_received - t_obs of each chunk; policy/infer_ms: the model's time
    events                          TextLog: each SafetyEvent, its level from what the layer did
                                    (clamp INFO, reject / hold WARN, brake ERROR, estop CRITICAL)

FK here runs on the viewer thread's own ArmKinematics (pinocchio data is not shared between threads). The joints
and TCP rows go out in batches of BATCH_S (a live viewer shows them up to 0.2 s late): row by row they cost the viewer
thread ~0.4 ms each, four times what a batched row costs, and that thread shares the CPU and the GIL with the
control loop.
"""

from __future__ import annotations

import importlib.util
import math
import os
import socket
import sys
import time
import uuid
from pathlib import Path
from typing import TYPE_CHECKING, Any
from urllib.parse import urlparse

import numpy as np

from runtime.contracts import ActionChunk, SafetyAction, SafetyEvent
from runtime.motion.frames import ActionFrame
from runtime.viewer.chunk_path import StateHistory, chunk_path

if TYPE_CHECKING:
    import rerun as rr

    from runtime.kinematics import ArmKinematics

#: `--view` without a URL: spawn a local viewer (or use the one already listening on its port)
SPAWN = "spawn"
VIEWER_PORT = 9876
TIMELINE = "session_time"
AXIS_LEN_M = 0.05
VIEWER_START_S = 10.0
FLUSH_TIMEOUT_S = 10.0
MAX_WAITING_CHUNKS = 8
BATCH_S = 0.2  # joints and TCP go out in batches this long (one send_columns per entity: a quarter of the CPU)

LEVELS = {SafetyAction.CLAMP: "INFO", SafetyAction.REJECT: "WARN", SafetyAction.HOLD: "WARN",
          SafetyAction.BRAKE: "ERROR", SafetyAction.ESTOP: "CRITICAL"}
RGB = [[230, 60, 60], [60, 200, 60], [60, 110, 240]]
SERIES_COLORS = {"measured": [40, 120, 240], "commanded": [240, 150, 30], "lower": [200, 40, 40], "upper": [200, 40, 40]}


class ViewerError(RuntimeError):
    """--view / --view-save cannot be honoured (the message says why and what to do instead)."""


# ------------------------------------------------------------------------------------------------------ checks
def check_view_options(view: str | None, save: str | None, sim_time: bool = False) -> None:
    """Refuse, before anything starts, a --view / --view-save that cannot work: rerun-sdk missing, --sim-time,
    a file that cannot be written, no display to spawn a viewer on, a URL that is not rerun's."""
    if view is None and save is None:
        return
    if importlib.util.find_spec("rerun") is None:
        raise ViewerError("--view / --view-save need rerun-sdk: pip install -e '.[view]'")
    if sim_time:
        raise ViewerError("--view / --view-save are not available with --sim-time (they stream a cogact-run session)")
    if save is not None:
        path = Path(save)
        if path.is_dir():
            raise ViewerError(f"--view-save {path}: is a folder; name the .rrd file to write")
        parent = path.parent if str(path.parent) else Path(".")
        if not parent.is_dir():
            raise ViewerError(f"--view-save {path}: the folder {parent} does not exist")
        if not os.access(parent, os.W_OK) or (path.exists() and not os.access(path, os.W_OK)):
            raise ViewerError(f"--view-save {path}: cannot write there")
    if view == SPAWN:
        if sys.platform.startswith("linux") and not (os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY")):
            raise ViewerError("--view: no display to open the rerun viewer on (DISPLAY / WAYLAND_DISPLAY unset); "
                              "use --view-save FILE.rrd and open it with `rerun FILE.rrd`, or run `rerun` on a "
                              "machine with a display and pass --view rerun+http://HOST:9876/proxy")
    elif view is not None:
        url = urlparse(view)
        if url.scheme not in ("rerun+http", "rerun+https") or not url.hostname:
            raise ViewerError(f"--view {view}: expected a rerun viewer URL such as rerun+http://127.0.0.1:9876/proxy")


def _listening(host: str, port: int, timeout_s: float) -> bool:
    try:
        with socket.create_connection((host, port), timeout=timeout_s):
            return True
    except OSError:
        return False


def open_recording(view: str | None, save: str | None, name: str) -> tuple["rr.RecordingStream", str]:
    """A RecordingStream sending to the viewer (`view`: SPAWN or a URL) and/or the file `save`; and a line saying
    where. A viewer that does not answer, or a file that cannot be opened, raises ViewerError."""
    import rerun as rr

    rec = rr.RecordingStream("cogact-run", recording_id=uuid.uuid4())
    sinks: list[Any] = []
    where: list[str] = []
    if view is not None:
        url = f"rerun+http://127.0.0.1:{VIEWER_PORT}/proxy" if view == SPAWN else view
        parsed = urlparse(url)
        host, port = parsed.hostname or "127.0.0.1", parsed.port or VIEWER_PORT
        if view == SPAWN and not _listening(host, port, 0.5):
            try:
                rr.spawn(port=port, connect=False, hide_welcome_screen=True, recording=rec)
            except Exception as e:  # noqa: BLE001 - the binary missing, or it would not start
                raise ViewerError(f"--view: could not start the rerun viewer: {e}; use --view-save FILE.rrd") from None
        deadline = time.monotonic() + (VIEWER_START_S if view == SPAWN else 2.0)
        while not _listening(host, port, 0.5):
            if time.monotonic() > deadline:
                what = "the rerun viewer did not start" if view == SPAWN else "no rerun viewer answers"
                raise ViewerError(f"--view: {what} at {host}:{port}; use --view-save FILE.rrd and open it with "
                                  "`rerun FILE.rrd`")
            time.sleep(0.2)
        sinks.append(rr.GrpcSink(url))
        where.append(f"viewer {url}")
    if save is not None:
        try:
            sinks.append(rr.FileSink(str(save)))
        except Exception as e:  # noqa: BLE001 - the file could not be created
            raise ViewerError(f"--view-save {save}: {e}") from None
        where.append(f"file {save}")
    rec.set_sinks(*sinks)
    rec.send_recording_name(name)
    return rec, " and ".join(where)


# ------------------------------------------------------------------------------------------------------ the sink
class RerunSink:
    """runtime.viewer.queue.ViewerSink writing the entities of the module docstring to a RecordingStream.
    Called from the viewer thread only (and close() after that thread ended)."""

    def __init__(
        self,
        rec: "rr.RecordingStream",
        kinematics: "ArmKinematics",
        frame: ActionFrame,
        q_lower: np.ndarray,
        q_upper: np.ndarray,
        t0: float,
        *,
        jpeg_quality: int = 75,
    ) -> None:
        import rerun as rr

        self.rr = rr
        self.rec = rec
        self.kin = kinematics
        self.action_frame = frame
        self.q_lower = np.asarray(q_lower, dtype=float)
        self.q_upper = np.asarray(q_upper, dtype=float)
        self.t0 = float(t0)
        self.jpeg_quality = int(jpeg_quality)
        self.history = StateHistory()
        self.skipped: dict[str, int] = {"chunk_no_state": 0, "chunk_invalid": 0, "frame_invalid": 0}
        self._t_first_state: float | None = None
        self._t_last_state: float | None = None
        self._limits_closed = False
        self._waiting_chunks: list[ActionChunk] = []
        self._batch: dict[str, tuple[list[float], list[np.ndarray]]] = {"measured": ([], []), "commanded": ([], [])}
        names = list(kinematics.joint_names)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        rec.log("world/base", rr.Arrows3D(vectors=np.eye(3) * 0.1, colors=RGB), static=True)
        for series in ("measured", "commanded"):  # the style once; the positions come by the batch
            rec.log(f"world/tcp/{series}", rr.Points3D.from_fields(radii=[0.006], colors=[SERIES_COLORS[series]]),
                    static=True)
        for i in range(len(self.q_lower)):
            for series, color in SERIES_COLORS.items():
                label = f"{names[i] if i < len(names) else f'q{i}'} {series}"
                rec.log(f"joints/q{i}/{series}", rr.SeriesLines(colors=[color], names=[label],
                                                               widths=[1.0 if series in ("lower", "upper") else 1.5]),
                        static=True)

    def _time(self, t: float) -> None:
        self.rec.set_time(TIMELINE, duration=float(t) - self.t0)

    def _tcp(self, q: np.ndarray) -> np.ndarray:
        return self.kin.fk(q)

    def _limits(self) -> None:
        """The enforced joint range, at the time already set."""
        rr = self.rr
        for i, (lo, hi) in enumerate(zip(self.q_lower, self.q_upper)):
            self.rec.log(f"joints/q{i}/lower", rr.Scalars(float(lo)))
            self.rec.log(f"joints/q{i}/upper", rr.Scalars(float(hi)))

    def _joints(self, t: float, q: np.ndarray, series: str) -> bool:
        """Batch a row of joints/q{i}/<series> and world/tcp/<series>; sent once the batch spans BATCH_S.
        False (counted) for joints that are not finite."""
        if q.shape != self.q_lower.shape or not np.all(np.isfinite(q)):
            self.skipped[f"{series}_invalid"] = self.skipped.get(f"{series}_invalid", 0) + 1
            return False
        times, rows = self._batch[series]
        times.append(float(t))
        rows.append(q)
        if times[-1] - times[0] >= BATCH_S:
            self._send_joints(series)
        return True

    def _send_joints(self, series: str) -> None:
        """One send_columns per entity for the batched rows: FK of each row for world/tcp/<series>
        (ArmKinematics.tcp_positions), each joint's column for joints/q{i}/<series>."""
        rr = self.rr
        times, rows = self._batch[series]
        if not times:
            return
        Q = np.array(rows)
        index = [rr.TimeColumn(TIMELINE, duration=np.array(times) - self.t0)]
        positions = self.kin.tcp_positions(Q)
        self.rec.send_columns(f"world/tcp/{series}", indexes=index,
                              columns=rr.Points3D.columns(positions=positions).partition([1] * len(Q)))
        for i in range(Q.shape[1]):
            self.rec.send_columns(f"joints/q{i}/{series}", indexes=index, columns=rr.Scalars.columns(scalars=Q[:, i]))
        times.clear()
        rows.clear()

    def state(self, t: float, q: np.ndarray) -> None:
        """Measured joints: joints/q{i}/measured and world/tcp/measured = FK(q); kept for the chunks' start pose."""
        if not self._joints(t, q, "measured"):
            return
        self.history.add(t, q)
        if self._t_first_state is None:
            self._t_first_state = t
            self._time(t)
            self._limits()
        self._t_last_state = t
        while self._waiting_chunks and self._waiting_chunks[0].t_obs <= t:  # their start pose is known now
            self._draw_chunk(self._waiting_chunks.pop(0))

    def command(self, t: float, q: np.ndarray) -> None:
        """Commanded joints: joints/q{i}/commanded and world/tcp/commanded = FK(q)."""
        self._joints(t, q, "commanded")

    def target(self, t: float, pose: np.ndarray) -> None:
        """The Cartesian target (4x4 in the base frame): its position and its axes (the columns of R)."""
        rr = self.rr
        self._time(t)
        T = np.asarray(pose, dtype=float)
        p, R = T[:3, 3], T[:3, :3]
        self.rec.log("world/target", rr.Points3D([p], radii=[0.008], colors=[[250, 220, 40]]),
                     rr.Arrows3D(origins=[p, p, p], vectors=(R * AXIS_LEN_M).T, colors=RGB))

    def action(self, t: float, action: np.ndarray, t_obs: float) -> None:
        """The ensembled action of a policy step: its gripper value (the motion is in world/target)."""
        if len(action) > 6 and math.isfinite(float(action[6])):
            self._time(t)
            self.rec.log("policy/gripper", self.rr.Scalars(float(action[6])))

    def chunk(self, chunk: ActionChunk) -> None:
        """The chunk's 16 deltas as a path (chunk_path) from FK of the measured joints at its t_obs
        (StateHistory.at). A chunk whose t_obs is newer than the newest state (the policy starts before the control
        loop's first tick) waits for a state at or after t_obs (at most MAX_WAITING_CHUNKS wait; at close the rest
        are drawn from the newest state). A malformed chunk, or one with no state at all, is skipped and counted."""
        self._waiting_chunks.append(chunk)
        if self.history.newest_t >= chunk.t_obs and len(self._waiting_chunks) == 1:
            self._draw_chunk(self._waiting_chunks.pop(0))
        elif len(self._waiting_chunks) > MAX_WAITING_CHUNKS:  # the states stopped coming: draw with what there is
            self._draw_chunk(self._waiting_chunks.pop(0))

    def _draw_chunk(self, chunk: ActionChunk) -> None:
        rr = self.rr
        q0 = self.history.at(chunk.t_obs)
        if q0 is None:
            self.skipped["chunk_no_state"] += 1
            return
        T0 = self._tcp(q0)
        try:
            path = chunk_path(chunk.actions, T0[:3, 3], T0[:3, :3], self.action_frame)
        except ValueError:
            self.skipped["chunk_invalid"] += 1
            return
        t = chunk.t_received if math.isfinite(chunk.t_received) else chunk.t_obs
        self._time(t)
        self.rec.log("world/chunks", rr.LineStrips3D([path], radii=[0.002], colors=[[170, 80, 230]]),
                     rr.Points3D(path, radii=[0.004], colors=[[170, 80, 230]]))
        if math.isfinite(chunk.t_received):
            self.rec.log("policy/latency_ms", rr.Scalars((chunk.t_received - chunk.t_obs) * 1e3))
        if math.isfinite(chunk.infer_ms):
            self.rec.log("policy/infer_ms", rr.Scalars(float(chunk.infer_ms)))

    def frame(self, t: float, seq: int, image: np.ndarray) -> None:
        """A consumed camera frame (H x W x 3 uint8 RGB), JPEG-compressed."""
        img = np.asarray(image)
        if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
            self.skipped["frame_invalid"] += 1
            return
        self._time(t)
        self.rec.log("camera/image", self.rr.Image(img).compress(jpeg_quality=self.jpeg_quality))

    def event(self, event: SafetyEvent) -> None:
        """A SafetyEvent as a TextLog line on the timeline."""
        self._time(event.t)
        text = f"{event.kind} [{event.layer or '-'} / {event.action.value}]: {event.detail}"
        self.rec.log("events", self.rr.TextLog(text, level=LEVELS.get(event.action, "INFO")))

    def close(self) -> None:
        """Chunks still waiting for a newer state are drawn from the newest one, the batched joints sent; the joint
        limits again at the last state (flat lines across the run), then flush and disconnect."""
        while self._waiting_chunks:
            self._draw_chunk(self._waiting_chunks.pop(0))
        for series in self._batch:
            self._send_joints(series)
        if self._t_last_state is not None and self._t_last_state != self._t_first_state and not self._limits_closed:
            self._limits_closed = True
            self._time(self._t_last_state)
            self._limits()
        self.rec.flush(timeout_sec=FLUSH_TIMEOUT_S)
        self.rec.disconnect()
