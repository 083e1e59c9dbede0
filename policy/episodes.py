"""A small on-disk episode format for fine-tuning data (written by `cogact-run --record`, read by cogact-train).

A dataset is a folder of files episode_0000.npz, episode_0001.npz, ... (numpy .npz, no pickles), each holding:

    actions      (T, 7) float32   required. Row t is the action taken after observation t, in the POLICY's
                                  action frame, unnormalized: [dx, dy, dz (m), droll, dpitch, dyaw (rad), gripper]
                                  with gripper 1 = open, 0 = closed.
    instruction  0-d unicode str  required. The language instruction of the episode.
    images       (T, H, W, 3) uint8, optional. RGB observation t (any H, W; the model resizes).
    cognition    (T, D) float32,  optional. Precomputed cognition features of observation t (e.g. from the
                                  full model on a GPU box), so the action module can be trained on a CPU.
    meta         0-d unicode str, optional. A JSON object with free-form facts (robot, action_period_s, frame).

A training example is (observation t, chunk of actions t .. t+15); chunks past the end are padded with zero motion
and the last gripper value (policy.normalization.chunk_at).
"""

from __future__ import annotations

import json
import re
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Iterator

import numpy as np

from policy.normalization import ACTION_DIM, GRIPPER_INDEX

EPISODE_PATTERN = re.compile(r"^episode_(\d{4,})\.npz$")


@dataclass
class Episode:
    actions: np.ndarray
    instruction: str
    images: np.ndarray | None = None
    cognition: np.ndarray | None = None
    meta: dict[str, Any] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self.actions = np.asarray(self.actions, dtype=np.float32)
        a = self.actions
        if a.ndim != 2 or a.shape[1] != ACTION_DIM or len(a) == 0:
            raise ValueError(f"episode actions must be (T >= 1, {ACTION_DIM}), got {a.shape}")
        if not np.isfinite(a).all():
            raise ValueError("episode actions contain non-finite values")
        g = a[:, GRIPPER_INDEX]
        if g.min() < 0.0 or g.max() > 1.0:
            raise ValueError(f"gripper column must lie in [0, 1] (1 open, 0 closed), got {g.min()} .. {g.max()}")
        if not isinstance(self.instruction, str) or not self.instruction.strip():
            raise ValueError("episode instruction must be a non-empty string")
        t = len(a)
        if self.images is not None:
            im = np.asarray(self.images)
            if im.dtype != np.uint8 or im.ndim != 4 or im.shape[-1] != 3 or len(im) != t:
                raise ValueError(f"images must be ({t}, H, W, 3) uint8, got {im.shape} {im.dtype}")
            self.images = im
        if self.cognition is not None:
            c = np.asarray(self.cognition, dtype=np.float32)
            if c.ndim != 2 or len(c) != t or not np.isfinite(c).all():
                raise ValueError(f"cognition must be ({t}, D) finite float, got {c.shape}")
            self.cognition = c

    def __len__(self) -> int:
        return len(self.actions)


def episode_path(folder: "str | Path", index: int) -> Path:
    return Path(folder) / f"episode_{index:04d}.npz"


def save_episode(folder: "str | Path", index: int, episode: Episode, compress: bool = True) -> Path:
    """Write one episode as episode_{index:04d}.npz (atomically: a temp file, then rename)."""
    path = episode_path(folder, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    arrays: dict[str, np.ndarray] = {"actions": episode.actions, "instruction": np.array(episode.instruction)}
    if episode.images is not None:
        arrays["images"] = episode.images
    if episode.cognition is not None:
        arrays["cognition"] = episode.cognition
    if episode.meta:
        arrays["meta"] = np.array(json.dumps(episode.meta))
    tmp = path.with_name(path.name + ".tmp.npz")
    try:
        (np.savez_compressed if compress else np.savez)(tmp, **arrays)
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)  # a full disk or an interrupt leaves no partial file behind
        raise
    return path


ImageStream = tuple[tuple[int, int, int], Iterable[np.ndarray]]  # (H, W, 3) and one image per action row


def save_episode_streamed(folder: "str | Path", index: int, actions: np.ndarray, instruction: str,
                          images: ImageStream | None = None, meta: dict[str, Any] | None = None) -> Path:
    """save_episode for episodes too large to hold in memory (cogact-run --record): the images come one at a time
    and are written straight into the .npz (zip64, deflate level 1), so memory stays at one image. The file is the
    same format load_episode reads. Atomic (a temp file, then rename); a failure leaves no temp file."""
    episode = Episode(actions=actions, instruction=instruction, meta=dict(meta or {}))  # validates all but images
    path = episode_path(folder, index)
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(path.name + ".tmp.npz")
    try:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED, compresslevel=1, allowZip64=True) as zf:
            small = {"actions": episode.actions, "instruction": np.array(episode.instruction)}
            if episode.meta:
                small["meta"] = np.array(json.dumps(episode.meta))
            for key, value in small.items():
                with zf.open(key + ".npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array(f, value, allow_pickle=False)
            if images is not None:
                shape, frames = images
                if len(shape) != 3 or shape[2] != 3:
                    raise ValueError(f"images must be H x W x 3, got {shape}")
                with zf.open("images.npy", "w", force_zip64=True) as f:
                    np.lib.format.write_array_header_2_0(
                        f, {"descr": "|u1", "fortran_order": False, "shape": (len(episode), *shape)})
                    n = 0
                    for im in frames:
                        im = np.asarray(im)
                        if im.shape != tuple(shape) or im.dtype != np.uint8:
                            raise ValueError(f"image {n} is {im.shape} {im.dtype}, expected {tuple(shape)} uint8")
                        f.write(np.ascontiguousarray(im).tobytes())
                        n += 1
                    if n != len(episode):
                        raise ValueError(f"{n} images for {len(episode)} actions")
        tmp.replace(path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise
    return path


def load_episode(path: "str | Path") -> Episode:
    p = Path(path)
    with np.load(p, allow_pickle=False) as data:
        missing = [k for k in ("actions", "instruction") if k not in data.files]
        if missing:
            raise ValueError(f"{p}: missing {missing} (has {sorted(data.files)})")
        try:
            return Episode(
                actions=data["actions"],
                instruction=str(data["instruction"]),
                images=data["images"] if "images" in data.files else None,
                cognition=data["cognition"] if "cognition" in data.files else None,
                meta=json.loads(str(data["meta"])) if "meta" in data.files else {},
            )
        except ValueError as e:
            raise ValueError(f"{p}: {e}") from None


EpisodeFolders = "str | Path | Sequence[str | Path]"


def list_episodes(folder: EpisodeFolders) -> list[Path]:
    """episode_XXXX.npz files of a folder, in index order; of several folders, each folder's in turn."""
    if not isinstance(folder, (str, Path)):
        folders = list(folder)
        if not folders:
            raise FileNotFoundError("no episode folder given")
        return [p for f in folders for p in list_episodes(f)]
    f = Path(folder)
    if not f.is_dir():
        raise FileNotFoundError(f"episode folder {f} does not exist")
    found = [(int(m.group(1)), p) for p in f.iterdir() if (m := EPISODE_PATTERN.match(p.name))]
    return [p for _, p in sorted(found)]


def load_episodes(folder: EpisodeFolders) -> list[Episode]:
    paths = list_episodes(folder)
    if not paths:
        raise FileNotFoundError(f"no episode_XXXX.npz files in {folder}")
    return [load_episode(p) for p in paths]


def iter_episodes(folder: EpisodeFolders) -> Iterator[Episode]:
    for p in list_episodes(folder):
        yield load_episode(p)


def next_episode_index(folder: "str | Path") -> int:
    """The index a new recording should use (one past the highest present, 0 for an empty/missing folder)."""
    f = Path(folder)
    if not f.is_dir():
        return 0
    indices = [int(m.group(1)) for p in f.iterdir() if (m := EPISODE_PATTERN.match(p.name))]
    return max(indices) + 1 if indices else 0
