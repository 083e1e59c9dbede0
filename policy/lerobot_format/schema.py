"""The LeRobotDataset v3.0 layout, as constants and small builders (what writer.py writes and reader.py reads).

A dataset is a folder:

    meta/info.json                          codebase_version "v3.0", robot_type, fps, total_episodes, total_frames,
                                            total_tasks, chunks_size, data_files_size_in_mb, video_files_size_in_mb,
                                            data_path, video_path (the templates below), features, splits
    meta/stats.json                         {feature: {min, max, mean, std, count, q01, q10, q50, q90, q99}}
    meta/tasks.parquet                      one row per task: task_index, and the task text as the (pandas) index
    meta/episodes/chunk-CCC/file-FFF.parquet  one row per episode: episode_index, tasks, length, data/chunk_index,
                                            data/file_index, dataset_from_index, dataset_to_index,
                                            videos/<key>/{chunk_index, file_index, from_timestamp, to_timestamp},
                                            stats/<feature>/<stat>, meta/episodes/{chunk_index, file_index}
    data/chunk-CCC/file-FFF.parquet         one row per frame: the non-video features, timestamp, frame_index,
                                            episode_index, index (over the whole dataset), task_index
    videos/<key>/chunk-CCC/file-FFF.mp4     the camera stream; an episode is [from_timestamp, to_timestamp) of it

Features are {name: {"dtype", "shape", "names"}}; dtype "video" (shape [H, W, 3], names ["height", "width",
"channels"], and "info" with the codec), "image" (PNG in the parquet), or a numeric type. A feature of shape [1] is
a scalar column, of shape [n] a fixed-size list column of n values.

This project's writer puts each episode in files of its own (file index = episode index mod chunks_size, chunk
index = episode index div chunks_size): a file is only ever written whole, so an episode that did not finish
never touches one that did. Both layouts are valid v3.0; the reader takes either.

meta/cogact.jsonl (not part of LeRobot's layout; LeRobot ignores it) keeps, one JSON line per episode, the facts of
the project's own episode format that LeRobot has no place for (robot, action frame, rotation convention, ...).
"""

from __future__ import annotations

import json
from typing import Any

CODEBASE_VERSION = "v3.0"
INFO = "meta/info.json"
STATS = "meta/stats.json"
TASKS = "meta/tasks.parquet"
EPISODES_DIR = "meta/episodes"
COGACT_SIDECAR = "meta/cogact.jsonl"
DATA_PATH = "data/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
VIDEO_PATH = "videos/{video_key}/chunk-{chunk_index:03d}/file-{file_index:03d}.mp4"
EPISODES_PATH = EPISODES_DIR + "/chunk-{chunk_index:03d}/file-{file_index:03d}.parquet"
CHUNKS_SIZE = 1000
DATA_FILES_SIZE_MB = 100
VIDEO_FILES_SIZE_MB = 200
PARTIAL_SUFFIX = ".partial"  # an episode being written; never matched by the readers' *.parquet / *.mp4 globs
LOCK_FILE = ".cogact-lerobot.lock"

#: the columns every v3.0 dataset has (lerobot's DEFAULT_FEATURES)
INDEX_FEATURES: dict[str, dict[str, Any]] = {
    "timestamp": {"dtype": "float32", "shape": [1], "names": None},
    "frame_index": {"dtype": "int64", "shape": [1], "names": None},
    "episode_index": {"dtype": "int64", "shape": [1], "names": None},
    "index": {"dtype": "int64", "shape": [1], "names": None},
    "task_index": {"dtype": "int64", "shape": [1], "names": None},
}
QUANTILES = (0.01, 0.10, 0.50, 0.90, 0.99)
QUANTILE_KEYS = tuple(f"q{round(q * 100):02d}" for q in QUANTILES)
STAT_KEYS = ("min", "max", "mean", "std", "count", *QUANTILE_KEYS)

#: names of the camera and the 7-D action this project writes
CAMERA_KEY = "observation.images.cam"
STATE_KEY = "observation.state"
ACTION_KEY = "action"
ACTION_NAMES = {
    "rpy": ["dx", "dy", "dz", "droll", "dpitch", "dyaw", "gripper"],
    "axis_angle": ["dx", "dy", "dz", "rx", "ry", "rz", "gripper"],
}


class LeRobotFormatError(ValueError):
    """A dataset that does not fit (missing file or column, wrong width, another layout version, a mapping that
    does not fit its columns); the message names the file, column or episode."""


def chunk_and_file(episode_index: int, chunks_size: int = CHUNKS_SIZE) -> tuple[int, int]:
    return divmod(int(episode_index), int(chunks_size))


def video_feature(height: int, width: int) -> dict[str, Any]:
    return {"dtype": "video", "shape": [int(height), int(width), 3], "names": ["height", "width", "channels"]}


def vector_feature(names: list[str], dtype: str = "float32") -> dict[str, Any]:
    return {"dtype": dtype, "shape": [len(names)], "names": list(names)}


def is_camera(feature: dict[str, Any]) -> bool:
    return feature.get("dtype") in ("video", "image")


def new_info(fps: int, features: dict[str, dict[str, Any]], robot_type: str | None) -> dict[str, Any]:
    """meta/info.json of a dataset with no episode yet; `features` without the index columns (added here)."""
    features = {**features, **{k: dict(v) for k, v in INDEX_FEATURES.items()}}
    has_video = any(f["dtype"] == "video" for f in features.values())
    return {
        "codebase_version": CODEBASE_VERSION, "robot_type": robot_type, "total_episodes": 0, "total_frames": 0,
        "total_tasks": 0, "chunks_size": CHUNKS_SIZE, "data_files_size_in_mb": DATA_FILES_SIZE_MB,
        "video_files_size_in_mb": VIDEO_FILES_SIZE_MB, "fps": int(fps), "splits": {},
        "data_path": DATA_PATH, "video_path": VIDEO_PATH if has_video else None, "features": features,
    }


def same_features(a: dict[str, dict[str, Any]], b: dict[str, dict[str, Any]]) -> list[str]:
    """What differs between two feature dicts (dtype, shape, names; video info is ignored), as messages."""
    out = []
    for k in sorted(set(a) | set(b)):
        if k not in a or k not in b:
            out.append(f"{k!r} only in {'the dataset' if k in a else 'this episode'}")
            continue
        for part in ("dtype", "shape", "names"):
            va, vb = a[k].get(part), b[k].get(part)
            if part == "shape":
                va, vb = list(va or []), list(vb or [])
            if va != vb:
                out.append(f"{k!r} {part}: the dataset has {va}, this episode {vb}")
    return out


def hf_features_metadata(features: dict[str, dict[str, Any]]) -> bytes:
    """The parquet schema metadata `huggingface` (what the `datasets` library reads the column types from): scalar
    columns are Values, vectors fixed-length Lists, images Images; videos are not columns."""
    out: dict[str, Any] = {}
    for name, f in features.items():
        if f["dtype"] == "video":
            continue
        if f["dtype"] == "image":
            out[name] = {"_type": "Image"}
        elif list(f["shape"]) == [1]:
            out[name] = {"dtype": f["dtype"], "_type": "Value"}
        elif len(f["shape"]) == 1:
            out[name] = {"feature": {"dtype": f["dtype"], "_type": "Value"}, "length": int(f["shape"][0]),
                         "_type": "List"}
        else:
            raise LeRobotFormatError(f"feature {name!r}: shape {f['shape']} is not written by this project")
    return json.dumps({"info": {"features": out}}).encode()
