"""`cogact-run --record DIR`: an episode log written as a stream, so a crash loses at most the last second.

Each session claims the next index XXXX in DIR and writes:

* ``log_XXXX/``: everything, as it happens (layout: runtime/record_format.py): measured states and commands (every
  control tick), Cartesian targets and executed actions (every policy step), chunks (t_obs, t_received, infer_ms,
  16 x 7 actions), camera frames the policy consumed (t, seq, PNG image; one per policy request, so at most one per
  policy period), the SafetyEvents (JSON lines), and meta.json with the session's facts and the crash marker
  (complete false until a clean close);
* ``episode_XXXX.npz`` at a clean close, in the training format of policy/episodes.py (the executed actions, one
  per policy step, each with the camera frame its newest chunk was computed from, and the instruction), so
  ``cogact-train --episodes DIR`` fine-tunes on it directly. It is built from the log on disk, one frame at a time.
* with training_format "lerobot" (``--record-format lerobot``) instead, or "both": the same rows (plus the joint
  positions last measured before each action) as one episode of a LeRobotDataset v3.0 rooted at DIR
  (policy/lerobot_format/live.py), written by the writer thread as the samples drain (the frames into an H.264
  stream), added to the dataset at a clean close; ``cogact-train --dataset DIR`` trains on it.

How it is written (bounded memory, the control thread never waits):

    control / policy threads --(state, command, target, action, chunk, frame: append to a bounded deque;
                                when it is full the sample is dropped and counted, never waited for)--> writer thread
    writer thread: every DRAIN_S takes what is queued (PNG-encodes frames), and at least every flush_period_s
                   (default 0.5 s, never above 1 s) appends it to the files, appends new SafetyEvents, and fsyncs.

Memory held: at most `queue_rows` samples and `queue_frames` raw frames queued, plus what arrived since the last
flush. Dropped samples become a SafetyEvent `record_dropped` (layer recorder) in the session's log and summary.
A write that fails (read-only or full disk, I/O error) stops the writer: it logs `record_failed` and calls the
failure handler (cogact-run: the session brakes and ends with exit 1, the summary printed); what was written stays
readable, meta.json keeps complete false, and no temp file is left.

`load_recording(path)` reads a log folder (or the newest in DIR, or a legacy log_XXXX.npz) into arrays named as
before (rec["state_q"], rec["command_q"], rec["frame_t"], ...); `rec.complete` / `rec.crashed` say whether it was
closed cleanly.
"""

from __future__ import annotations

import json
import os
import threading
import time
from collections import deque
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

import numpy as np

from policy.episodes import episode_path, next_episode_index, save_episode_streamed
from policy.normalization import ACTION_DIM
from runtime import record_format as fmt
from runtime.contracts import ActionChunk, JointCommand, JointState, SafetyAction, SafetyEvent, SafetyLog

CHUNK_SHAPE = (16, ACTION_DIM)
DRAIN_S = 0.1  # how often the writer takes what is queued
MAX_FLUSH_PERIOD_S = 1.0
PROBE_BYTES = 1 << 20  # --record must be able to take at least this much before the session starts
TRAINING_FORMATS = ("npz", "lerobot", "both")  # what a clean close adds to DIR besides the log (module docstring)


class RecordFolderError(ValueError):
    """--record names a folder that cannot be written (the message names the path and why)."""


def check_record_folder(folder: str | Path) -> Path:
    """Refuse a --record folder that cannot be created or written, or has no room, before anything starts.
    Creates the folder; writes, fsyncs and removes a probe file of PROBE_BYTES."""
    path = Path(folder)
    if path.exists() and not path.is_dir():
        raise RecordFolderError(f"--record {path}: exists and is not a folder")
    try:
        path.mkdir(parents=True, exist_ok=True)
    except OSError as e:
        raise RecordFolderError(f"--record {path}: cannot create the folder: {e.strerror or e}") from None
    probe = path / f".cogact-record-probe-{os.getpid()}"
    try:
        with open(probe, "wb") as f:
            f.write(b"\0" * PROBE_BYTES)
            f.flush()
            os.fsync(f.fileno())
    except OSError as e:
        raise RecordFolderError(f"--record {path}: cannot write there: {e.strerror or e}") from None
    finally:
        fmt.remove_quietly(probe)
    return path


def _claim_log_folder(folder: Path) -> tuple[int, Path]:
    """The next index free in both the episodes and the logs (a crashed session has a log and no episode);
    the log folder is created exclusively, so two sessions never share one."""
    logs = fmt.log_folders(folder)
    index = max([next_episode_index(folder)] + [i + 1 for i, _ in logs])
    while True:
        path = folder / f"{fmt.LOG_PREFIX}{index:04d}"
        try:
            path.mkdir()
            return index, path
        except FileExistsError:
            index += 1


@dataclass
class RecordResult:
    """What close() kept."""

    log: Path
    episode: Path | None
    complete: bool
    rows: dict[str, int]
    dropped: dict[str, int]
    error: str | None
    lerobot: str | None = None  # "LeRobot episode N (T frames) in DIR" when one was added

    def describe(self) -> str:
        kept = ", ".join(f"{v} {k}" for k, v in self.rows.items() if v)
        text = f"{self.log} ({'complete' if self.complete else 'INCOMPLETE'}: {kept or 'nothing'}"
        if sum(self.dropped.values()):
            text += "; dropped " + ", ".join(f"{v} {k}" for k, v in self.dropped.items() if v)
        text += ")"
        if self.episode is not None:
            text += f" and {self.episode}"
        if self.lerobot is not None:
            text += f" and {self.lerobot}"
        if self.error:
            text += f"; error: {self.error}"
        return text


class EpisodeRecorder:
    """Producer side: state/command/target/action (control thread), chunk/frame (policy thread). Each call only
    appends to a bounded deque. Writer side: a thread that owns every file."""

    def __init__(
        self,
        folder: str | Path,
        instruction: str,
        meta: dict,
        *,
        dof: int = 7,
        safety_log: SafetyLog | None = None,
        flush_period_s: float = 0.5,
        queue_rows: int = 8192,
        queue_frames: int = 16,
        open_file: fmt.OpenFile = open,
        durable: bool = True,
        png_level: int = 1,
        training_format: str = "npz",
    ) -> None:
        if training_format not in TRAINING_FORMATS:
            raise ValueError(f"training_format must be one of {', '.join(TRAINING_FORMATS)}, got {training_format!r}")
        if not 0 < flush_period_s <= MAX_FLUSH_PERIOD_S:
            raise ValueError(f"flush_period_s must lie in (0, {MAX_FLUSH_PERIOD_S}] s, got {flush_period_s}")
        self.folder = Path(folder)
        self.folder.mkdir(parents=True, exist_ok=True)
        self.index, self.log_dir = _claim_log_folder(self.folder)
        self.instruction = instruction
        self.safety_log = safety_log if safety_log is not None else SafetyLog()
        self.flush_period_s = float(flush_period_s)
        self.png_level = png_level
        self._fields = fmt.stream_fields(dof, CHUNK_SHAPE)
        self._dtypes = {name: fmt.dtype_of(f) for name, f in self._fields.items()}
        self.meta: dict[str, Any] = {
            "format": fmt.FORMAT, "version": fmt.VERSION, "instruction": instruction, "index": self.index,
            "dof": dof, **meta, "started_unix": time.time(),
            "clock": {"monotonic": time.monotonic(), "unix": time.time()}, "frame_codec": "png", "flush_period_s": self.flush_period_s,
            "streams": {n: {"file": f"{n}.bin", "fields": [[a, t, list(s)] for a, t, s in f]} for n, f in self._fields.items()},
            "complete": False,
        }
        self.files = fmt.LogFiles(self.log_dir, open_file, durable)
        self.files.write_meta(self.meta)  # raises LogWriteError: the caller reports it before the session starts
        self.training_format = training_format
        self._lerobot = None  # policy/lerobot_format/live.py LiveEpisode, fed by the writer thread
        if self.training_format != "npz":
            from policy.lerobot_format.live import LiveEpisode  # pyarrow and video: only for the LeRobot format

            try:
                self._lerobot = LiveEpisode(self.folder, instruction, self.meta, dof)
            except ValueError as e:  # a dataset this session's rows do not fit (fps, features): before it starts
                raise fmt.LogWriteError(f"--record {self.folder} (LeRobot dataset): {e}") from None
            except OSError as e:
                raise fmt.LogWriteError(f"--record {self.folder} (LeRobot dataset): {e.strerror or e}") from None
        self._rows: deque = deque()
        self._frames: deque = deque()
        self._queue_rows, self._queue_frames = queue_rows, queue_frames
        self.dropped = {name: 0 for name in self._fields}
        self._dropped_reported = 0
        self.rows = {name: 0 for name in self._fields}
        self._pending: dict[str, list] = {name: [] for name in self._fields}
        self._pending_frames: list[tuple[float, int, bytes, int, int]] = []
        self._events_written = 0
        self.flush_times: deque[float] = deque(maxlen=1000)  # monotonic time of the recent flushes (diagnostics)
        self.error: str | None = None
        self._on_failure: Callable[[str], None] | None = None
        self._closing = threading.Event()
        self._closed = False
        self._result: RecordResult | None = None
        self._thread = threading.Thread(target=self._run, name="recorder-writer", daemon=True)
        self._thread.start()

    # ---------------------------------------------------------------------------------------------- producers
    def _put(self, name: str, row: tuple) -> None:
        if self.error is not None or self._closed:
            return
        if len(self._rows) >= self._queue_rows:
            self.dropped[name] += 1
            return
        self._rows.append((name, row))

    def state(self, s: JointState) -> None:
        self._put("state", (s.t, s.q.copy(), s.dq.copy()))

    def command(self, cmd: JointCommand) -> None:
        self._put("command", (cmd.t, cmd.q.copy(), cmd.dq.copy(), cmd.ddq.copy()))

    def target(self, t: float, pose: np.ndarray) -> None:
        self._put("target", (t, np.array(pose, dtype=float)))

    def action(self, t: float, action: np.ndarray, t_obs: float = float("nan")) -> None:
        """An executed action; t_obs is the camera time of the observation its newest chunk was computed from."""
        self._put("action", (t, np.array(action, dtype=np.float32), t_obs))

    def chunk(self, chunk: ActionChunk) -> None:
        self._put("chunk", (chunk.t_obs, chunk.t_received, chunk.infer_ms, chunk.request_id, np.asarray(chunk.actions)))

    def frame(self, t: float, seq: int, image: np.ndarray) -> None:
        """A camera frame the policy consumed (H x W x 3 uint8 RGB)."""
        if self.error is not None or self._closed:
            return
        if len(self._frames) >= self._queue_frames:
            self.dropped["frame"] += 1
            return
        self._frames.append((t, seq, image))

    def on_failure(self, handler: Callable[[str], None]) -> None:
        """Call `handler(reason)` when writing fails (at once if it already has)."""
        self._on_failure = handler
        if self.error is not None:
            handler(self.error)

    # ---------------------------------------------------------------------------------------------- writer
    def _run(self) -> None:
        next_flush = time.monotonic() + self.flush_period_s
        while self.error is None:
            closing = self._closing.wait(min(DRAIN_S, max(0.0, next_flush - time.monotonic())))
            try:
                self._drain()
                if closing or time.monotonic() >= next_flush:
                    self._flush()
                    next_flush = time.monotonic() + self.flush_period_s
            except Exception as e:  # noqa: BLE001 - a disk error, or a bug: either way the writer stops and says so
                self._fail(str(e) if isinstance(e, OSError) else f"{type(e).__name__}: {e}")
            if closing:
                break
        self.files.close()

    def _drain(self) -> None:
        live = self._lerobot
        while self._rows:
            name, row = self._rows.popleft()
            if name == "chunk" and row[4].shape != CHUNK_SHAPE:
                self.dropped[name] += 1
                continue
            self._pending[name].append(row)
            if live is not None and name == "state":  # the LeRobot episode, as it drains
                live.state(row[0], row[1])
            elif live is not None and name == "action":
                live.action(*row)
        while self._frames:
            t, seq, image = self._frames.popleft()
            image = np.asarray(image)
            if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
                self.dropped["frame"] += 1
                continue
            self._pending_frames.append((t, seq, fmt.encode_png(image, self.png_level), image.shape[0], image.shape[1]))
            if live is not None:
                live.frame(t, seq, image)

    def _flush(self) -> None:
        files = self.files
        for name, rows in self._pending.items():  # the small streams first: a filling disk takes them before frames
            if rows and name != "frame":
                files.append(f"{name}.bin", np.array(rows, dtype=self._dtypes[name]).tobytes())
                self.rows[name] += len(rows)
                rows.clear()
        if self._pending_frames:  # the PNG bytes, then their index records
            offset = files.size(fmt.FRAME_DATA)
            index = []
            for t, seq, png, h, w in self._pending_frames:
                files.append(fmt.FRAME_DATA, png)
                index.append((t, seq, offset, len(png), h, w))
                offset += len(png)
            self._pending_frames.clear()
            files.append("frame.bin", np.array(index, dtype=self._dtypes["frame"]).tobytes())
            self.rows["frame"] += len(index)
        total_dropped = sum(self.dropped.values())
        if total_dropped > self._dropped_reported:
            detail = ", ".join(f"{k} {v}" for k, v in self.dropped.items() if v)
            self.safety_log.add(SafetyEvent("record_dropped", f"the recorder's disk writer fell behind: {total_dropped - self._dropped_reported} "
                                            f"more samples dropped (in all: {detail})", time.monotonic(), SafetyAction.REJECT, "recorder"))
            self._dropped_reported = total_dropped
        events = self.safety_log.events[self._events_written:]
        if events:
            files.append(fmt.EVENTS, b"".join(json.dumps(event_dict(e)).encode() + b"\n" for e in events))
            self._events_written += len(events)
        files.sync()
        if self._lerobot is not None:
            self._lerobot.flush()
        self.flush_times.append(time.monotonic())

    def _fail(self, reason: str) -> None:
        self.error = f"recording to {self.log_dir} failed: {reason}"
        self._rows.clear()
        self._frames.clear()
        self.safety_log.add(SafetyEvent("record_failed", self.error, time.monotonic(), SafetyAction.BRAKE, "recorder"))
        handler = self._on_failure
        if handler is not None:
            handler(self.error)

    # ---------------------------------------------------------------------------------------------- close
    def close(self, timeout_s: float = 30.0) -> RecordResult:
        """Write what is queued, mark the log complete, build the training episode. Never raises for a disk error:
        the result says what was kept and why the rest was not. Idempotent."""
        if self._result is not None:
            return self._result
        self._closed = True
        self._closing.set()
        self._thread.join(timeout_s)
        if self._thread.is_alive() and self.error is None:
            self.error = f"recording to {self.log_dir}: the writer did not finish within {timeout_s:g} s"
        complete, episode, lerobot = False, None, None
        if self.error is None:
            self.meta.update(complete=True, closed_unix=time.time(), rows=dict(self.rows), dropped=dict(self.dropped))
            try:
                self.files.write_meta(self.meta)
                complete = True
                if self.training_format != "lerobot":
                    episode = self._write_episode()
                if self._lerobot is not None:
                    finished, self._lerobot = self._lerobot.finish(), None
                    lerobot = None if finished is None else finished.describe(self.folder)
            except (OSError, ValueError) as e:  # the log is complete; the training episode could not be written
                self.error = f"recording to {self.log_dir} failed: {e}"
        if self._lerobot is not None:  # the writer failed or was cut off: the dataset stays as it was
            self._lerobot.abort()
            self._lerobot = None
        self._result = RecordResult(self.log_dir, episode, complete, dict(self.rows), dict(self.dropped), self.error,
                                    lerobot)
        return self._result

    def _write_episode(self) -> Path | None:
        """episode_XXXX.npz from the log on disk; each action's image is the frame its newest chunk was computed
        from (the newest recorded frame at or before its t_obs), read and decoded one at a time."""
        rec = load_recording(self.log_dir)
        actions = rec["action"].copy()
        if len(actions) == 0:
            return None
        actions[:, 6] = np.clip(actions[:, 6], 0.0, 1.0)
        images = None
        ft, shapes = rec["frame_t"], set(zip(rec["frame_height"].tolist(), rec["frame_width"].tolist()))
        if len(ft) and len(shapes) == 1:
            order = np.argsort(ft, kind="stable")
            t_obs = rec["action_t_obs"]
            t_obs = np.where(np.isfinite(t_obs), t_obs, rec["action_t"])
            pick = order[np.clip(np.searchsorted(ft[order], t_obs + 1e-9, side="right") - 1, 0, len(ft) - 1)]
            h, w = shapes.pop()
            images = ((h, w, 3), (rec.frame_image(int(i)) for i in pick))
        meta = {k: v for k, v in self.meta.items() if k not in ("streams", "format", "version")}
        try:
            return save_episode_streamed(self.folder, self.index, actions, self.instruction, images, meta)
        except OSError as e:
            raise fmt.LogWriteError(f"writing {episode_path(self.folder, self.index)}: {e.strerror or e}") from None


def event_dict(e: SafetyEvent) -> dict:
    return {**asdict(e), "action": e.action.value}


# ------------------------------------------------------------------------------------------------------ reading
@dataclass
class Recording:
    """A log loaded back: every stream as arrays (rec["state_q"], ...), events as dicts, and whether it was closed
    cleanly (`complete`; a killed, crashed or disk-failed session has complete False: `crashed`)."""

    meta: dict
    instruction: str
    arrays: dict[str, np.ndarray]
    events: list[dict]
    complete: bool = True
    path: Path | None = None
    torn_bytes: dict[str, int] = field(default_factory=dict)

    @property
    def crashed(self) -> bool:
        return not self.complete

    def __getitem__(self, key: str) -> np.ndarray:
        if key == "frame_image" and key not in self.arrays:
            self.arrays[key] = np.stack([self.frame_image(i) for i in range(len(self.arrays["frame_t"]))]) \
                if len(self.arrays.get("frame_t", ())) else np.zeros((0, 0, 0, 3), np.uint8)
        return self.arrays[key]

    def frame_image(self, i: int) -> np.ndarray:
        """Frame i as an H x W x 3 uint8 RGB image (decoded from the log on demand)."""
        off, n = int(self.arrays["frame_offset"][i]), int(self.arrays["frame_nbytes"][i])
        with open(self.path / fmt.FRAME_DATA, "rb") as f:
            f.seek(off)
            return fmt.decode_png(f.read(n))


def load_recording(path: str | Path) -> Recording:
    """Load a log_XXXX folder, or the newest log in a recording folder (a legacy log_XXXX.npz too)."""
    p = Path(path)
    if p.is_dir() and not (p / fmt.META).exists():
        logs = fmt.log_folders(p)
        if not logs:
            raise FileNotFoundError(f"{p}: no log_XXXX recordings")
        p = logs[-1][1]
    if p.suffix == ".npz":
        return _load_legacy(p)
    meta = fmt.read_meta(p)
    arrays: dict[str, np.ndarray] = {}
    torn: dict[str, int] = {}
    for name, spec in meta.get("streams", {}).items():
        records, torn[name] = fmt.read_stream(p, name, spec["fields"])
        for field_name in records.dtype.names:
            arrays[field_name] = np.ascontiguousarray(records[field_name])
    if "frame_t" in arrays:  # frames whose bytes did not reach the disk (killed mid-flush) are not offered
        data_size = (p / fmt.FRAME_DATA).stat().st_size if (p / fmt.FRAME_DATA).exists() else 0
        keep = arrays["frame_offset"] + arrays["frame_nbytes"] <= data_size
        for k in [k for k in arrays if k.startswith("frame_")]:
            arrays[k] = arrays[k][keep]
    return Recording(meta=meta, instruction=str(meta.get("instruction", "")), arrays=arrays, events=fmt.read_events(p),
                     complete=bool(meta.get("complete", False)), path=p, torn_bytes=torn)


def _load_legacy(p: Path) -> Recording:
    with np.load(p, allow_pickle=False) as z:
        arrays = {k: z[k] for k in z.files}
    return Recording(meta=json.loads(str(arrays.pop("meta"))), instruction=str(arrays.pop("instruction")),
                     events=json.loads(str(arrays.pop("events"))), arrays=arrays, complete=True, path=p)
