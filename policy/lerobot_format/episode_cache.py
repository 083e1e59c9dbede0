"""`cogact-train --dataset PATH`: a LeRobot dataset turned into the episode files training reads (policy/episodes.py),
so everything after loading (statistics, frame cache, the training loop) is the same as for `--episodes DIR`.

    folder = episodes_from_dataset(PATH, OUTPUT / "lerobot_episodes", action_map=None, image_key=None)

The mapping and the image key are checked against info.json before anything is decoded, then each episode's
actions against the mapping (NaN, gripper range), before its frames are decoded: a mapping that does not fit fails
in a second, naming the column. Each episode is written with save_episode_streamed, its frames decoded one at a
time (memory: one frame). The folder keeps a `source.json` (the dataset, its episode rows' size and time, the
mapping, the image key); a later run with the same source reuses the files instead of decoding again. The
conversion holds a file lock beside the folder, so processes started together (torchrun's ranks) convert once and
the others reuse it.
"""

from __future__ import annotations

import fcntl
import json
import shutil
from pathlib import Path
from typing import Callable

from policy.episodes import list_episodes, save_episode_streamed
from policy.lerobot_format.action_map import ActionMap
from policy.lerobot_format.reader import LeRobotReader
from policy.lerobot_format.schema import EPISODES_DIR, INFO, LeRobotFormatError

SOURCE = "source.json"


def _signature(reader: LeRobotReader, mapping_text: str, image_key: str | None) -> dict:
    stamp = []
    for p in [reader.root / INFO, *sorted((reader.root / EPISODES_DIR).glob("*/*.parquet"))]:
        s = p.stat()
        stamp.append([str(p.relative_to(reader.root)), s.st_size, s.st_mtime_ns])
    return {"dataset": str(reader.root.resolve()), "files": stamp, "action_map": mapping_text, "image_key": image_key,
            "episodes": reader.num_episodes}


def episodes_from_dataset(dataset: "str | Path", out: "str | Path", action_map: str | None = None,
                          image_key: str | None = None, log: Callable[[str], None] | None = None) -> Path:
    reader = LeRobotReader(dataset)
    mapping = reader.action_map(action_map)  # fails here, before any decoding, when the columns do not fit
    key = reader.image_key(image_key)
    if reader.num_episodes == 0:
        raise LeRobotFormatError(f"{reader.root}: no episodes")
    out = Path(out)
    out.parent.mkdir(parents=True, exist_ok=True)
    with open(out.with_name(f".{out.name}.lock"), "a+b") as lock:
        fcntl.flock(lock.fileno(), fcntl.LOCK_EX)
        try:
            return _convert(reader, mapping, key, out, log)
        finally:
            fcntl.flock(lock.fileno(), fcntl.LOCK_UN)


def _convert(reader: LeRobotReader, mapping: ActionMap, key: str | None, out: Path,
             log: Callable[[str], None] | None) -> Path:
    signature = _signature(reader, mapping.text(), key)
    if (out / SOURCE).is_file():
        try:
            same = json.loads((out / SOURCE).read_text()) == signature
        except (OSError, json.JSONDecodeError):
            same = False
        if same and len(list_episodes(out)) == reader.num_episodes:
            if log:
                log(f"{reader.root}: {reader.num_episodes} episodes already converted in {out}")
            return out
    if out.exists():
        shutil.rmtree(out)
    out.mkdir(parents=True)
    for i in range(reader.num_episodes):  # every episode's actions are checked before any frame is decoded
        reader.episode(i, mapping, None)
    for i in range(reader.num_episodes):
        ep = reader.episode(i, mapping, key)
        images = None if ep.frames is None else (ep.image_shape, ep.frames)
        try:
            save_episode_streamed(out, i, ep.actions, ep.instruction, images, ep.meta)
        except ValueError as e:
            raise LeRobotFormatError(f"{reader.root}: episode {ep.index}: {e}") from None
    (out / SOURCE).write_text(json.dumps(signature, indent=1))
    if log:
        log(f"{reader.root}: {reader.num_episodes} episodes ({mapping.text()}, frames from {key or 'none'}) -> {out}")
    return out
