"""Writing a LeRobotDataset v3.0 (layout: schema.py) one frame at a time, one episode after another.

    writer = DatasetWriter(root, fps=10, vectors={"action": ACTION_NAMES["rpy"]}, camera=CAMERA_KEY)
    ep = writer.begin_episode("put the red block on the blue plate", meta={"robot": "realman_sim"})
    for each step: ep.add({"action": a}, image)       # rows and frames stream to disk as they come
    ep.finish()                                       # the episode joins the dataset (or ep.abort())

While an episode runs its rows go to a parquet file and its frames to an H.264 encoder (video.py), both in a
folder of its own, ``.partial/<pid>-<token>/``, outside everything a reader looks at; memory holds one row group
of rows (`rows_per_group`) and the encoder's few frames. `finish()` takes the dataset's lock (a file lock, so
several processes may record into one dataset: the episode index is given out here, in the order episodes finish),
then:

1. moves the video into ``videos/<key>/chunk-CCC/file-FFF.mp4`` and writes the rows, with their final
   episode_index / index / task_index, to ``data/chunk-CCC/file-FFF.parquet`` (files of the episode's own: the next
   file after the dataset's last one);
2. adds the task to meta/tasks.parquet if it is new;
3. rewrites meta/episodes/chunk-000/file-000.parquet with the new row: the commit point: an episode exists once
   it is listed there;
4. rewrites meta/stats.json (aggregated from every episode's row) and meta/info.json (totals, splits, features);
5. appends the episode's own facts to meta/cogact.jsonl.

Every file is written whole and renamed into place (tables.py), so a crash at any point leaves every finished
episode readable: an unfinished episode's folder is removed by the next writer (its process is gone); a crash
between 1 and 3 leaves files no episode lists, which the next episode overwrites; a crash between 3 and 4 leaves
info.json a step behind, which the next writer repairs when it opens the dataset.

Appending to a dataset this project did not write works when its features are the same and its episode rows are
in one file (LeRobot's own writer puts them in one file until it passes 100 MB).
"""

from __future__ import annotations

import fcntl
import json
import os
import secrets
import shutil
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Iterator

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from policy.lerobot_format import stats as st
from policy.lerobot_format import tables
from policy.lerobot_format.schema import (ACTION_KEY, CHUNKS_SIZE, CODEBASE_VERSION, COGACT_SIDECAR, EPISODES_DIR,
                                          EPISODES_PATH, INDEX_FEATURES, INFO, LOCK_FILE, STAT_KEYS, STATS, TASKS,
                                          LeRobotFormatError, new_info, same_features, vector_feature, video_feature)
from policy.lerobot_format.video import PRESET, VideoWriter, video_info

PARTIAL_DIR = ".partial"


@dataclass
class FinishedEpisode:
    index: int
    length: int
    task: str
    data: Path
    video: Path | None
    resized_from: tuple[int, int] | None = None

    def describe(self, root: Path) -> str:
        return f"LeRobot episode {self.index} ({self.length} frames) in {root}"


def _next_file(chunk: int, file: int, chunks_size: int) -> tuple[int, int]:
    return (chunk + 1, 0) if file + 1 >= chunks_size else (chunk, file + 1)


def _pid_alive(pid: int) -> bool:
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    except PermissionError:
        return True
    return True


class DatasetWriter:
    """A dataset folder to add episodes to (created with the first finished episode if it holds none)."""

    def __init__(self, root: "str | Path", fps: int, vectors: dict[str, list[str]], camera: str | None,
                 robot_type: str | None = None, video_preset: str = PRESET) -> None:
        if not isinstance(fps, (int, np.integer)) or fps < 1:
            raise LeRobotFormatError(f"fps must be a whole number >= 1, got {fps!r}")
        self.root = Path(root)
        self.fps = int(fps)
        self.vectors = {k: list(v) for k, v in vectors.items()}
        self.camera = camera
        self.robot_type = robot_type
        self.video_preset = video_preset
        self.root.mkdir(parents=True, exist_ok=True)
        self._remove_dead_partials()
        with self.lock():
            self._check_and_repair()

    # ------------------------------------------------------------------------------------------------ state
    @contextmanager
    def lock(self) -> Iterator[None]:
        with open(self.root / LOCK_FILE, "a+b") as f:
            fcntl.flock(f.fileno(), fcntl.LOCK_EX)
            try:
                yield
            finally:
                fcntl.flock(f.fileno(), fcntl.LOCK_UN)

    def _info(self) -> dict[str, Any] | None:
        p = self.root / INFO
        return tables.read_json(p) if p.exists() else None

    def _episode_rows(self) -> list[dict[str, Any]]:
        folder = self.root / EPISODES_DIR
        files = sorted(folder.glob("*/*.parquet")) if folder.is_dir() else []
        if not files:
            return []
        if len(files) > 1 or files[0] != self.root / EPISODES_PATH.format(chunk_index=0, file_index=0):
            raise LeRobotFormatError(f"{self.root}: its episode rows are in {len(files)} files "
                                     f"({', '.join(str(f.relative_to(self.root)) for f in files[:3])}); this writer "
                                     "appends to datasets that keep them in meta/episodes/chunk-000/file-000.parquet")
        rows = tables.read_table(files[0]).to_pylist()
        return sorted(rows, key=lambda r: r["episode_index"])

    def _tasks(self) -> list[str]:
        p = self.root / TASKS
        return tables.read_tasks(p) if p.exists() else []

    def _check_and_repair(self) -> None:
        """An existing dataset: same fps and vector features; info.json / stats.json a step behind the episode rows
        (a crash between the commit and their rewrite) are brought up to date."""
        info = self._info()
        if info is None:
            return
        version = str(info.get("codebase_version", ""))
        if not version.startswith("v3."):
            raise LeRobotFormatError(f"{self.root}: a LeRobot {version or 'unknown-version'} dataset; this writer "
                                     f"appends to {CODEBASE_VERSION} datasets only")
        if int(info.get("fps", 0)) != self.fps:
            raise LeRobotFormatError(f"{self.root}: the dataset is {info.get('fps')} fps, this recording {self.fps} "
                                     "fps (one dataset has one rate: record into another folder)")
        mine = self._features(None)
        theirs = {k: v for k, v in info["features"].items() if not (k == self.camera and v["dtype"] == "video")}
        mine = {k: v for k, v in mine.items() if k != self.camera}
        problems = same_features(theirs, mine)
        if self.camera is not None and self.camera not in info["features"] and info["total_episodes"]:
            problems.append(f"{self.camera!r} only in this episode")
        if problems:
            raise LeRobotFormatError(f"{self.root}: its features do not fit this recording's: " + "; ".join(problems))
        rows = self._episode_rows()
        total = int(rows[-1]["dataset_to_index"]) if rows else 0
        if info.get("total_episodes") != len(rows) or info.get("total_frames") != total:
            self._write_summary(info, rows, self._tasks())

    def _features(self, camera_shape: tuple[int, int] | None) -> dict[str, dict[str, Any]]:
        out: dict[str, dict[str, Any]] = {}
        if self.camera is not None and camera_shape is not None:
            out[self.camera] = video_feature(*camera_shape)
        for k, names in self.vectors.items():
            out[k] = vector_feature(names)
        return {**out, **{k: dict(v) for k, v in INDEX_FEATURES.items()}}

    def camera_shape(self) -> tuple[int, int] | None:
        """(H, W) of the dataset's camera stream, if it has one yet."""
        info = self._info()
        if info is None or self.camera is None or self.camera not in info["features"]:
            return None
        h, w = info["features"][self.camera]["shape"][:2]
        return int(h), int(w)

    def _remove_dead_partials(self) -> None:
        folder = self.root / PARTIAL_DIR
        for p in folder.iterdir() if folder.is_dir() else []:
            pid = p.name.split("-", 1)[0]
            if pid.isdigit() and not _pid_alive(int(pid)):
                shutil.rmtree(p, ignore_errors=True)

    # ------------------------------------------------------------------------------------------------ episodes
    def begin_episode(self, task: str, meta: dict[str, Any] | None = None,
                      rows_per_group: int = 128) -> "EpisodeWriter":
        if not isinstance(task, str) or not task.strip():
            raise LeRobotFormatError("an episode's task (the instruction) must be a non-empty string")
        return EpisodeWriter(self, task, dict(meta or {}), rows_per_group)

    def num_episodes(self) -> int:
        info = self._info()
        return int(info.get("total_episodes", 0)) if info else 0

    def write_episode(self, actions: np.ndarray, task: str, images: "np.ndarray | None",
                      meta: dict[str, Any] | None = None) -> FinishedEpisode | None:
        """A whole episode at once (e.g. policy.episodes.Episode's actions, instruction, images): streamed
        through begin_episode like a live one; only `action` (and the camera) are written."""
        if set(self.vectors) != {ACTION_KEY}:
            raise LeRobotFormatError(f"write_episode writes {ACTION_KEY!r} alone; this dataset has "
                                     f"{sorted(self.vectors)}")
        ep = self.begin_episode(task, meta)
        try:
            for t, a in enumerate(np.asarray(actions)):
                ep.add({ACTION_KEY: a}, None if images is None else images[t])
        except BaseException:
            ep.abort()
            raise
        return ep.finish()

    def _commit(self, ep: "EpisodeWriter") -> FinishedEpisode:
        with self.lock():
            info = self._info()
            rows = self._episode_rows()
            tasks = self._tasks()
            features = self._features(ep.video_shape)
            if info is None:
                info = new_info(self.fps, {k: v for k, v in features.items() if k not in INDEX_FEATURES},
                                self.robot_type)
            else:
                problems = same_features(info["features"], features)
                if problems:
                    raise LeRobotFormatError(f"{self.root}: this episode does not fit the dataset: "
                                             + "; ".join(problems))
            index = len(rows)
            start = int(rows[-1]["dataset_to_index"]) if rows else 0
            chunks_size = int(info.get("chunks_size", CHUNKS_SIZE))
            if rows:
                d_chunk, d_file = _next_file(int(rows[-1]["data/chunk_index"]), int(rows[-1]["data/file_index"]),
                                             chunks_size)
            else:
                d_chunk, d_file = 0, 0
            if ep.task not in tasks:
                tasks = tasks + [ep.task]
                tables.write_table(self.root / TASKS, tables.tasks_table(tasks))
            task_index = tasks.index(ep.task)
            row: dict[str, Any] = {
                "episode_index": index, "tasks": [ep.task], "length": ep.length,
                "data/chunk_index": d_chunk, "data/file_index": d_file,
                "dataset_from_index": start, "dataset_to_index": start + ep.length,
            }
            video_path = None
            if ep.video_shape is not None:
                key = self.camera
                if rows and f"videos/{key}/chunk_index" in rows[-1]:
                    v_chunk, v_file = _next_file(int(rows[-1][f"videos/{key}/chunk_index"]),
                                                 int(rows[-1][f"videos/{key}/file_index"]), chunks_size)
                else:
                    v_chunk, v_file = 0, 0
                video_path = self.root / info["video_path"].format(video_key=key, chunk_index=v_chunk,
                                                                   file_index=v_file)
                video_path.parent.mkdir(parents=True, exist_ok=True)
                os.replace(ep.video_file, video_path)
                tables.fsync_folder(video_path.parent)
                row.update({f"videos/{key}/chunk_index": v_chunk, f"videos/{key}/file_index": v_file,
                            f"videos/{key}/from_timestamp": 0.0,
                            f"videos/{key}/to_timestamp": ep.length / self.fps})
                if not info["features"][key].get("info"):
                    info["features"][key]["info"] = video_info(video_path)
            data_path = self.root / info["data_path"].format(chunk_index=d_chunk, file_index=d_file)
            tables.write_table(data_path, ep.final_rows(index, start, task_index))
            for feat, block in ep.stats_blocks(index, start, task_index).items():
                for s, v in block.items():
                    row[f"stats/{feat}/{s}"] = np.asarray(v).tolist()
            row["meta/episodes/chunk_index"], row["meta/episodes/file_index"] = 0, 0
            rows.append(row)
            tables.write_table(self.root / EPISODES_PATH.format(chunk_index=0, file_index=0),
                               tables.episodes_table(rows, info["features"]))
            self._write_summary(info, rows, tasks)
            self._append_sidecar({"episode_index": index, "task": ep.task, **ep.meta})
            return FinishedEpisode(index, ep.length, ep.task, data_path, video_path, ep.resized_from)

    def _write_summary(self, info: dict[str, Any], rows: list[dict[str, Any]], tasks: list[str]) -> None:
        info = dict(info)
        info["total_episodes"] = len(rows)
        info["total_frames"] = int(rows[-1]["dataset_to_index"]) if rows else 0
        info["total_tasks"] = len(tasks)
        info["splits"] = {"train": f"0:{len(rows)}"} if rows else {}
        if rows:
            blocks: dict[str, dict[str, Any]] = {}
            for feat in info["features"]:
                per_episode = []
                for r in rows:
                    if f"stats/{feat}/mean" in r and r[f"stats/{feat}/mean"] is not None:
                        per_episode.append({s: np.asarray(r[f"stats/{feat}/{s}"]) for s in STAT_KEYS
                                            if f"stats/{feat}/{s}" in r})
                if per_episode:
                    blocks[feat] = st.to_json(st.aggregate(per_episode))
            tables.write_json(self.root / STATS, blocks)
        tables.write_json(self.root / INFO, info)

    def _append_sidecar(self, record: dict[str, Any]) -> None:
        path = self.root / COGACT_SIDECAR
        with open(path, "ab") as f:
            f.write(json.dumps(record, default=_json_default).encode() + b"\n")
            f.flush()
            os.fsync(f.fileno())


def _json_default(v: Any) -> Any:
    if isinstance(v, np.ndarray):
        return v.tolist()
    if isinstance(v, np.generic):
        return v.item()
    if isinstance(v, Path):
        return str(v)
    raise TypeError(f"{type(v).__name__} is not JSON")


class EpisodeWriter:
    """One episode being written (DatasetWriter.begin_episode). `add` per frame; then `finish` or `abort`."""

    def __init__(self, dataset: DatasetWriter, task: str, meta: dict[str, Any], rows_per_group: int) -> None:
        self.dataset = dataset
        self.task = task
        self.meta = meta
        self.rows_per_group = max(1, int(rows_per_group))
        self.folder = dataset.root / PARTIAL_DIR / f"{os.getpid()}-{secrets.token_hex(4)}"
        self.folder.mkdir(parents=True)
        self._features = dataset._features(None)
        self._schema = tables.data_schema(self._features)
        self._parquet: pq.ParquetWriter | None = None
        self._pending: dict[str, list] = {f.name: [] for f in self._schema}
        self._stats = {k: st.VectorStats(len(names)) for k, names in dataset.vectors.items()}
        self._stats["timestamp"] = st.VectorStats(1)
        self._stats["frame_index"] = st.VectorStats(1, integer=True)
        self._image_stats = st.ImageStats()
        self._video: VideoWriter | None = None
        self.video_shape: tuple[int, int] | None = None
        self.resized_from: tuple[int, int] | None = None
        self._target_shape = dataset.camera_shape()
        self.length = 0
        self._done = False

    @property
    def data_file(self) -> Path:
        return self.folder / "data.parquet"

    @property
    def video_file(self) -> Path:
        return self.folder / "video.mp4"

    def add(self, values: dict[str, np.ndarray], image: np.ndarray | None = None) -> None:
        """One frame: a value for each vector feature and, with a camera, the H x W x 3 uint8 RGB image."""
        if self._done:
            raise LeRobotFormatError("the episode is already finished")
        for k, names in self.dataset.vectors.items():
            if k not in values:
                raise LeRobotFormatError(f"frame {self.length}: no value for {k!r}")
            v = np.asarray(values[k], dtype=np.float32).reshape(-1)
            if v.shape != (len(names),):
                raise LeRobotFormatError(f"frame {self.length}: {k!r} has {v.size} values, the feature {len(names)}")
            self._pending[k].append(v)
            self._stats[k].add(v)
        if self.dataset.camera is not None:
            if image is None:
                raise LeRobotFormatError(f"frame {self.length}: no camera image")
            self._add_image(np.asarray(image))
        i = self.length
        ts = np.float32(i / self.dataset.fps)
        for k, v in (("timestamp", ts), ("frame_index", i), ("episode_index", 0), ("index", i), ("task_index", 0)):
            self._pending[k].append(v)
        self._stats["timestamp"].add(float(ts))
        self._stats["frame_index"].add(i)
        self.length += 1
        if len(self._pending["frame_index"]) >= self.rows_per_group:
            self.flush()

    def _add_image(self, image: np.ndarray) -> None:
        if image.dtype != np.uint8 or image.ndim != 3 or image.shape[2] != 3:
            raise LeRobotFormatError(f"frame {self.length}: the image is {image.shape} {image.dtype}, "
                                     "not H x W x 3 uint8")
        if self._video is None:
            h, w = self._target_shape or image.shape[:2]
            self.video_shape = (int(h), int(w))
            self._video = VideoWriter(self.video_file, self.dataset.fps, h, w, preset=self.dataset.video_preset)
        if image.shape[:2] != self.video_shape:
            import cv2

            if self.resized_from is None:
                self.resized_from = (int(image.shape[0]), int(image.shape[1]))
                self.meta["resized_from"] = list(self.resized_from)
            image = cv2.resize(image, (self.video_shape[1], self.video_shape[0]), interpolation=cv2.INTER_AREA)
        self._video.add(image)
        self._image_stats.add(image)

    def flush(self) -> None:
        """Hand the rows held so far to the episode's parquet file (one row group)."""
        if not self._pending["frame_index"]:
            return
        table = tables.rows_table(self._schema, self._pending)
        if self._parquet is None:
            self._parquet = pq.ParquetWriter(self.data_file, self._schema, compression="snappy")
        self._parquet.write_table(table)
        for v in self._pending.values():
            v.clear()

    def final_rows(self, episode_index: int, start: int, task_index: int) -> pa.Table:
        table = pq.read_table(self.data_file, schema=self._schema)
        n = table.num_rows
        for name, values in (("episode_index", np.full(n, episode_index)), ("task_index", np.full(n, task_index)),
                             ("index", start + np.arange(n))):
            table = table.set_column(table.schema.get_field_index(name), name, pa.array(values, pa.int64()))
        return table.replace_schema_metadata(self._schema.metadata)

    def stats_blocks(self, episode_index: int, start: int, task_index: int) -> dict[str, dict[str, np.ndarray]]:
        blocks: dict[str, dict[str, np.ndarray]] = {}
        if self.video_shape is not None:
            blocks[self.dataset.camera] = self._image_stats.block()
        for k in self.dataset.vectors:
            blocks[k] = self._stats[k].block()
        blocks["timestamp"] = self._stats["timestamp"].block()
        frame = self._stats["frame_index"].block()
        blocks["frame_index"] = frame
        blocks["episode_index"] = st.constant(episode_index, self.length)
        blocks["index"] = st.shifted(frame, start)
        blocks["task_index"] = st.constant(task_index, self.length)
        return blocks

    def finish(self) -> FinishedEpisode | None:
        """Close the files and add the episode to the dataset (None, and nothing added, for an empty episode)."""
        if self._done:
            raise LeRobotFormatError("the episode is already finished")
        if self.length == 0:
            self.abort()
            return None
        try:
            self.flush()
            if self._parquet is not None:
                self._parquet.close()
                self._parquet = None
            if self._video is not None:
                self._video.close()
            finished = self.dataset._commit(self)
        except BaseException:
            self.abort()
            raise
        self._done = True
        self._remove_folder()
        return finished

    def abort(self) -> None:
        """Drop the episode: its files go, the dataset is as it was."""
        self._done = True
        if self._parquet is not None:
            try:
                self._parquet.close()
            except Exception:  # noqa: BLE001 - a full disk: the file is removed below anyway
                pass
            self._parquet = None
        if self._video is not None:
            self._video.abort()
        self._remove_folder()

    def _remove_folder(self) -> None:
        shutil.rmtree(self.folder, ignore_errors=True)
        try:
            self.folder.parent.rmdir()  # .partial/ itself, once no episode is being written
        except OSError:
            pass
