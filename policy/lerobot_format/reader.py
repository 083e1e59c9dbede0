"""Reading any local LeRobotDataset v3.0 (layout: schema.py) into the project's Episode objects (policy/episodes.py),
with pyarrow and PyAV: no lerobot, no `datasets`, no pandas.

    ds = LeRobotReader(path)                        # info.json, episode rows, tasks; checks the layout version
    mapping = ds.action_map("ee[0:3]=xyz,...")      # or None: the default; checked against the columns here
    for i in range(ds.num_episodes):
        actions, instruction, frames = ds.episode(i, mapping, image_key)   # frames: one H x W x 3 uint8 at a time

Frames: a video feature is decoded from the episode's file between its from_timestamp and to_timestamp, frame t
being the one shown at from_timestamp + timestamp[t] (what LeRobot itself asks for), within half a frame period;
an image feature is the PNG / JPEG bytes of its parquet column. The instruction is the task of the episode's first
frame (an episode of several tasks is trained on with its first).
"""

from __future__ import annotations

import json
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow.compute as pc

from policy.lerobot_format import tables
from policy.lerobot_format.action_map import ActionMap, default_map
from policy.lerobot_format.schema import (COGACT_SIDECAR, EPISODES_DIR, INFO, TASKS, LeRobotFormatError,
                                          is_camera)


@dataclass
class EpisodeData:
    index: int
    actions: np.ndarray  # (T, 7) float32, CogACT's action
    instruction: str
    image_shape: tuple[int, int, int] | None
    frames: "Iterator[np.ndarray] | None"  # one image per action row, decoded as it is taken
    meta: dict[str, Any]


class LeRobotReader:
    def __init__(self, root: "str | Path") -> None:
        self.root = Path(root)
        if not self.root.is_dir():
            raise LeRobotFormatError(f"--dataset {self.root}: no such folder")
        if not (self.root / INFO).is_file():
            raise LeRobotFormatError(f"{self.root}: not a LeRobot dataset (no {INFO})")
        self.info: dict[str, Any] = tables.read_json(self.root / INFO)
        version = str(self.info.get("codebase_version", ""))
        if not version.startswith("v3."):
            hint = " (convert it with lerobot's lerobot/datasets/v30/convert_dataset_v21_to_v30.py)" \
                if version.startswith("v2") else ""
            raise LeRobotFormatError(f"{self.root}: a LeRobot {version or 'unversioned'} dataset; this reader takes "
                                     f"v3.0{hint}")
        for k in ("fps", "features", "data_path"):
            if k not in self.info:
                raise LeRobotFormatError(f"{self.root / INFO}: no {k!r}")
        self.features: dict[str, dict[str, Any]] = self.info["features"]
        self.fps = float(self.info["fps"])
        files = sorted((self.root / EPISODES_DIR).glob("*/*.parquet"))
        if not files:
            raise LeRobotFormatError(f"{self.root}: no episode rows ({EPISODES_DIR}/chunk-*/file-*.parquet)")
        rows: list[dict[str, Any]] = []
        for f in files:
            table = tables.read_table(f)
            keep = [c for c in table.column_names if not c.startswith("stats/")]
            rows += table.select(keep).to_pylist()
        self.episodes = sorted(rows, key=lambda r: int(r["episode_index"]))
        self.tasks = tables.read_tasks(self.root / TASKS)
        self.sidecar = self._read_sidecar()

    @property
    def num_episodes(self) -> int:
        return len(self.episodes)

    def _read_sidecar(self) -> dict[int, dict[str, Any]]:
        path = self.root / COGACT_SIDECAR
        out: dict[int, dict[str, Any]] = {}
        if not path.exists():
            return out
        for line in path.read_bytes().split(b"\n"):
            try:
                rec = json.loads(line)
            except (UnicodeDecodeError, json.JSONDecodeError):
                continue  # empty, or torn by a crash mid-write
            if isinstance(rec, dict) and isinstance(rec.get("episode_index"), int):
                out[rec["episode_index"]] = rec  # the last line of an index wins (a retried commit)
        return out

    def camera_keys(self) -> list[str]:
        return [k for k, f in self.features.items() if is_camera(f)]

    def image_key(self, key: str | None) -> str | None:
        """--image-key, checked; default: the first video / image feature (None when there is none)."""
        cams = self.camera_keys()
        if key is None:
            return cams[0] if cams else None
        if key not in self.features:
            raise LeRobotFormatError(f"--image-key {key}: the dataset has no such feature (its cameras: "
                                     f"{', '.join(cams) or 'none'})")
        if key not in cams:
            raise LeRobotFormatError(f"--image-key {key}: a {self.features[key].get('dtype')} feature, not a video "
                                     f"or image (its cameras: {', '.join(cams) or 'none'})")
        return key

    def action_map(self, spec: str | None) -> ActionMap:
        mapping = default_map(self.features) if spec is None else ActionMap.parse(spec)
        mapping.validate(self.features)
        return mapping

    # ------------------------------------------------------------------------------------------------ episodes
    def _rows(self, ep: dict[str, Any], columns: list[str]) -> dict[str, np.ndarray]:
        path = self.root / self.info["data_path"].format(chunk_index=int(ep["data/chunk_index"]),
                                                          file_index=int(ep["data/file_index"]))
        index = int(ep["episode_index"])
        want = sorted(set(columns) | {"frame_index", "timestamp", "task_index", "episode_index"})
        table = tables.read_table(path, columns=want, filters=[("episode_index", "=", index)])
        if table.num_rows == 0:
            raise LeRobotFormatError(f"{path}: no rows of episode {index}")
        table = table.take(pc.sort_indices(table, sort_keys=[("frame_index", "ascending")]))
        out = {}
        for c in want:
            col = table.column(c)
            if c in self.features and self.features[c].get("dtype") == "image":
                out[c] = col.to_pylist()
            else:
                out[c] = np.asarray(col.to_pylist())
        return out

    def episode(self, i: int, mapping: ActionMap, image_key: str | None) -> EpisodeData:
        """Episode at position i: its (T, 7) actions (mapped and checked), instruction, and frames to decode."""
        ep = self.episodes[i]
        index = int(ep["episode_index"])
        cols = mapping.columns + ([image_key] if image_key and self.features[image_key]["dtype"] == "image" else [])
        rows = self._rows(ep, cols)
        actions = mapping.apply(rows, self.features, where=f" in episode {index}")
        task_index = int(rows["task_index"][0])
        if not 0 <= task_index < len(self.tasks):
            raise LeRobotFormatError(f"{self.root}: episode {index} has task_index {task_index}, the dataset "
                                     f"{len(self.tasks)} tasks")
        instruction = self.tasks[task_index]
        meta: dict[str, Any] = {"source": "lerobot", "dataset": str(self.root.resolve()), "episode_index": index,
                                "fps": self.fps, "action_period_s": 1.0 / self.fps, "action_map": mapping.text(),
                                "image_key": image_key, "robot_type": self.info.get("robot_type")}
        own = {k: v for k, v in self.sidecar.get(index, {}).items() if k not in ("episode_index", "task")}
        meta.update(own)
        shape, frames = None, None
        if image_key is not None:
            f = self.features[image_key]
            h, w = (int(x) for x in list(f["shape"])[:2])
            if list(f.get("names") or [])[:1] == ["channels"] or list(f.get("names") or [])[:1] == ["channel"]:
                h, w = (int(x) for x in list(f["shape"])[1:3])  # a (C, H, W) declaration
            shape = (h, w, 3)
            if f["dtype"] == "video":
                frames = self._video_frames(ep, image_key, rows["timestamp"])
            else:
                frames = self._image_frames(rows[image_key], image_key, index)
        return EpisodeData(index, actions, instruction, shape, frames, meta)

    def _video_frames(self, ep: dict[str, Any], key: str, timestamps: np.ndarray) -> Iterator[np.ndarray]:
        from policy.lerobot_format.video import frames_at  # video decoding: only for video frames

        if self.info.get("video_path") is None:
            raise LeRobotFormatError(f"{self.root / INFO}: {key} is a video feature but video_path is null")
        try:
            chunk, file = int(ep[f"videos/{key}/chunk_index"]), int(ep[f"videos/{key}/file_index"])
            start = float(ep[f"videos/{key}/from_timestamp"])
        except (KeyError, TypeError):
            raise LeRobotFormatError(f"{self.root}: episode {ep['episode_index']} has no videos/{key}/... "
                                     "entries") from None
        path = self.root / self.info["video_path"].format(video_key=key, chunk_index=chunk, file_index=file)
        if not path.is_file():
            raise LeRobotFormatError(f"{path}: missing (episode {ep['episode_index']}, {key})")
        times = [start + float(t) for t in timestamps]
        return frames_at(path, times, tolerance_s=0.5 / self.fps)

    @staticmethod
    def _image_frames(cells: list, key: str, index: int) -> Iterator[np.ndarray]:
        import cv2

        for t, cell in enumerate(cells):
            data = cell.get("bytes") if isinstance(cell, dict) else None
            if not data:
                raise LeRobotFormatError(f"{key}: episode {index} frame {t} has no image bytes")
            bgr = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_COLOR)
            if bgr is None:
                raise LeRobotFormatError(f"{key}: episode {index} frame {t} is not a decodable image")
            yield np.ascontiguousarray(bgr[:, :, ::-1])
