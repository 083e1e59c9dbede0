"""The real lerobot's side of tests/test_lerobot_dataset.py; runs under .venv-lerobot/bin/python (never imported
into the project's environment) and prints one JSON object on its last line.

    check.py [--read ROOT --frames-out FILE.npz] [--make ROOT]

--read: loads ROOT with LeRobotDataset(repo_id, root=ROOT, video_backend="pyav") offline and reports what it reads:
the info totals, the tasks, every frame's action / state / task / indices, the stats, and (in FILE.npz) every
camera frame as H x W x 3 uint8 (lerobot's float [0, 1] C x H x W, scaled back).
--make: writes a dataset with lerobot's own writer (LeRobotDataset.create, add_frame, save_episode, finalize),
with column names unlike the project's: `ee_delta` (6: a position delta and an axis-angle rotation), `grip`
(closed: 1 = closed, and an effort), `observation.state`, and the camera `observation.images.top` in lerobot's
default codec (AV1); it reports the values it wrote.
"""

from __future__ import annotations

import argparse
import json
import logging
import os
import sys
from pathlib import Path

os.environ.setdefault("HF_HUB_OFFLINE", "1")  # local folders only: nothing is fetched
os.environ.setdefault("HF_DATASETS_OFFLINE", "1")
sys.path.insert(0, str(Path(__file__).resolve().parent))

import video_reader_shim  # noqa: E402  (before lerobot: torchvision 0.29 has no VideoReader)
import numpy as np  # noqa: E402
from lerobot.datasets.lerobot_dataset import LeRobotDataset  # noqa: E402

video_reader_shim.install()  # (it installs itself on import; named here so the import is plainly used)


def _lists(obj):
    if isinstance(obj, dict):
        return {k: _lists(v) for k, v in obj.items()}
    return np.asarray(obj).tolist()


def read(root: Path, frames_out: Path) -> dict:
    ds = LeRobotDataset("cogact/test", root=root, video_backend="pyav")
    cams = ds.meta.camera_keys
    out: dict = {"total_episodes": ds.meta.total_episodes, "total_frames": ds.meta.total_frames, "len": len(ds),
                 "fps": ds.meta.fps, "features": {k: {"dtype": v["dtype"], "shape": list(v["shape"])}
                                                   for k, v in ds.meta.features.items()},
                 "video_info": {k: ds.meta.features[k].get("info") for k in cams},
                 "tasks": [str(t) for t in ds.meta.tasks.index], "task_index": ds.meta.tasks["task_index"].tolist(),
                 "episodes": [{"episode_index": int(e["episode_index"]), "length": int(e["length"]),
                               "tasks": list(e["tasks"]), "from": int(e["dataset_from_index"]),
                               "to": int(e["dataset_to_index"])} for e in ds.meta.episodes],
                 "stats": _lists(ds.meta.stats), "cameras": cams, "frames": []}
    images: dict[str, list] = {k: [] for k in cams}
    for i in range(len(ds)):
        item = ds[i]
        row = {"task": item["task"], "episode_index": int(item["episode_index"]),
               "frame_index": int(item["frame_index"]), "index": int(item["index"]),
               "timestamp": float(item["timestamp"])}
        for k in ds.meta.features:
            if k not in cams and k not in row and k != "task_index":
                row[k] = item[k].numpy().tolist()
        out["frames"].append(row)
        for k in cams:
            images[k].append(np.round(item[k].numpy().transpose(1, 2, 0) * 255).astype(np.uint8))
    np.savez(frames_out, **{k: np.stack(v) for k, v in images.items() if v})
    return out


def make(root: Path) -> dict:
    features = {
        "observation.images.top": {"dtype": "video", "shape": (64, 64, 3), "names": ["height", "width", "channels"]},
        "observation.state": {"dtype": "float32", "shape": (6,), "names": [f"joint{i}" for i in range(6)]},
        "ee_delta": {"dtype": "float32", "shape": (6,), "names": ["dx", "dy", "dz", "rx", "ry", "rz"]},
        # (lerobot 0.4.4's add_frame cannot fill a (1,) float feature: the gripper shares a column with its effort)
        "grip": {"dtype": "float32", "shape": (2,), "names": ["closed", "effort"]},
    }
    ds = LeRobotDataset.create("lerobot/pick", fps=10, features=features, root=root, use_videos=True)
    rng = np.random.default_rng(7)
    written = []
    yy, xx = np.mgrid[0:64, 0:64]
    for ep, task in enumerate(["pick up the cube", "push the cube left"]):
        rows = {"ee_delta": [], "grip": [], "mean_rgb": []}
        for i in range(10):
            img = np.stack([(xx * 4 + 8 * i) % 256, (yy * 4) % 256, np.full_like(xx, 60 + 90 * ep)], -1).astype(np.uint8)
            ee = np.r_[rng.normal(0, 0.01, 3), rng.normal(0, 0.05, 3)].astype(np.float32)
            grip = np.array([float(i >= 5), rng.uniform(0, 5)], dtype=np.float32)
            ds.add_frame({"observation.images.top": img, "observation.state": rng.normal(size=6).astype(np.float32),
                          "ee_delta": ee, "grip": grip, "task": task})
            rows["ee_delta"].append(ee.tolist())
            rows["grip"].append(grip.tolist())
            rows["mean_rgb"].append(img.reshape(-1, 3).mean(0).tolist())
        ds.save_episode()
        written.append({"task": task, **rows})
    ds.finalize()
    return {"episodes": written, "codec": ds.meta.features["observation.images.top"]["info"]["video.codec"]}


def main() -> int:
    p = argparse.ArgumentParser()
    p.add_argument("--read", type=Path)
    p.add_argument("--frames-out", type=Path)
    p.add_argument("--make", type=Path)
    args = p.parse_args()
    logging.disable(logging.WARNING)
    result = {}
    if args.make:
        result["made"] = make(args.make)
    if args.read:
        result["read"] = read(args.read, args.frames_out)
    print(json.dumps(result))
    return 0


if __name__ == "__main__":
    sys.exit(main())
