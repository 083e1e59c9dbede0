"""The parquet and JSON files of a dataset's meta/ folder, and the column types of its data files (pyarrow only:
no pandas, no `datasets`), each written whole and atomically (a temp file in the same folder, fsync, rename).

* meta/tasks.parquet: what pandas writes for a DataFrame indexed by the task text with one column task_index (the
  index is the column `__index_level_0__`, named in the schema's `pandas` metadata), so LeRobot's
  `pd.read_parquet` gets the task texts back as its index;
* meta/episodes/...parquet: one row per episode, the column types LeRobot's writer uses (int64 indices, a list of
  task strings, float64 timestamps, per-episode statistics as (nested) lists: float64, int64 for the min / max of
  integer features and for count).
"""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

import numpy as np
import pyarrow as pa
import pyarrow.parquet as pq

from policy.lerobot_format.schema import STAT_KEYS, LeRobotFormatError, hf_features_metadata

_ARROW = {"float32": pa.float32(), "float64": pa.float64(), "int64": pa.int64(), "int32": pa.int32(),
          "int16": pa.int16(), "int8": pa.int8(), "uint8": pa.uint8(), "bool": pa.bool_(), "string": pa.string()}


# ---------------------------------------------------------------------------------------------------- files
def fsync_folder(folder: Path) -> None:
    fd = os.open(folder, os.O_RDONLY)
    try:
        os.fsync(fd)
    finally:
        os.close(fd)


def replace_synced(tmp: Path, path: Path) -> None:
    """Rename a finished temp file over `path` so a crash leaves one or the other, never a mix."""
    with open(tmp, "rb+") as f:
        os.fsync(f.fileno())
    os.replace(tmp, path)
    fsync_folder(path.parent)


def write_bytes(path: Path, data: bytes) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        tmp.write_bytes(data)
        replace_synced(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def write_json(path: Path, obj: Any) -> None:
    write_bytes(path, json.dumps(obj, indent=4, ensure_ascii=False).encode())


def write_table(path: Path, table: pa.Table) -> None:
    path.parent.mkdir(parents=True, exist_ok=True)
    tmp = path.with_name(f".{path.name}.tmp-{os.getpid()}")
    try:
        pq.write_table(table, tmp, compression="snappy")
        replace_synced(tmp, path)
    except BaseException:
        tmp.unlink(missing_ok=True)
        raise


def read_json(path: Path) -> Any:
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise LeRobotFormatError(f"{path}: missing") from None
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise LeRobotFormatError(f"{path}: not readable JSON ({e})") from None


def read_table(path: Path, **kwargs: Any) -> pa.Table:
    try:
        return pq.read_table(path, **kwargs)
    except FileNotFoundError:
        raise LeRobotFormatError(f"{path}: missing") from None
    except (OSError, pa.ArrowException) as e:
        raise LeRobotFormatError(f"{path}: not a readable parquet file ({e})") from None


# ---------------------------------------------------------------------------------------------------- data rows
def arrow_type(feature: dict[str, Any]) -> pa.DataType:
    dtype = feature["dtype"]
    if dtype not in _ARROW:
        raise LeRobotFormatError(f"feature dtype {dtype!r} is not written by this project")
    shape = list(feature["shape"])
    return _ARROW[dtype] if shape == [1] else pa.list_(_ARROW[dtype], int(shape[0]))


def data_schema(features: dict[str, dict[str, Any]]) -> pa.Schema:
    """The data files' columns: every feature but the videos, in the features' order."""
    cols = [pa.field(k, arrow_type(f)) for k, f in features.items() if f["dtype"] != "video"]
    return pa.schema(cols, metadata={b"huggingface": hf_features_metadata(features)})


def rows_table(schema: pa.Schema, columns: dict[str, list]) -> pa.Table:
    arrays = []
    for field in schema:
        values = columns[field.name]
        if pa.types.is_fixed_size_list(field.type):
            flat = np.asarray(values, dtype=field.type.value_type.to_pandas_dtype()).reshape(-1)
            arrays.append(pa.FixedSizeListArray.from_arrays(pa.array(flat, type=field.type.value_type),
                                                            field.type.list_size))
        else:
            arrays.append(pa.array(np.asarray(values, dtype=field.type.to_pandas_dtype()), type=field.type))
    return pa.Table.from_arrays(arrays, schema=schema)


# ---------------------------------------------------------------------------------------------------- tasks
def tasks_table(tasks: list[str]) -> pa.Table:
    meta = {"index_columns": ["__index_level_0__"],
            "column_indexes": [{"name": None, "field_name": None, "pandas_type": "unicode", "numpy_type": "object",
                                "metadata": {"encoding": "UTF-8"}}],
            "columns": [{"name": "task_index", "field_name": "task_index", "pandas_type": "int64",
                         "numpy_type": "int64", "metadata": None},
                        {"name": None, "field_name": "__index_level_0__", "pandas_type": "unicode",
                         "numpy_type": "object", "metadata": None}],
            "attributes": {}, "creator": {"library": "pyarrow", "version": pa.__version__}, "pandas_version": "2.2.0"}
    schema = pa.schema([pa.field("task_index", pa.int64()), pa.field("__index_level_0__", pa.string())],
                       metadata={b"pandas": json.dumps(meta).encode()})
    return pa.Table.from_arrays([pa.array(range(len(tasks)), pa.int64()), pa.array(tasks, pa.string())], schema=schema)


def read_tasks(path: Path) -> list[str]:
    """The task texts, position = task_index (the index column as pandas metadata names it, else `task`, else the
    one string column)."""
    table = read_table(path)
    names = table.column_names
    key = None
    meta = (table.schema.metadata or {}).get(b"pandas")
    if meta:
        idx = [c for c in json.loads(meta).get("index_columns", []) if isinstance(c, str)]
        key = idx[0] if idx and idx[0] in names else None
    if key is None:
        strings = [n for n in names if pa.types.is_string(table.schema.field(n).type)
                   or pa.types.is_large_string(table.schema.field(n).type)]
        key = "task" if "task" in names else (strings[0] if len(strings) == 1 else None)
    if key is None or "task_index" not in names:
        raise LeRobotFormatError(f"{path}: no task_index and task text columns (has {names})")
    texts = [str(t) for t in table.column(key).to_pylist()]
    order = table.column("task_index").to_pylist()
    out = [""] * len(texts)
    for i, t in zip(order, texts):
        if not 0 <= int(i) < len(texts):
            raise LeRobotFormatError(f"{path}: task_index {i} out of range 0 .. {len(texts) - 1}")
        out[int(i)] = t
    return out


# ---------------------------------------------------------------------------------------------------- episodes
def _nested_list(depth: int, leaf: pa.DataType) -> pa.DataType:
    t = leaf
    for _ in range(depth):
        t = pa.list_(t)
    return t


def episodes_table(rows: list[dict[str, Any]], features: dict[str, dict[str, Any]]) -> pa.Table:
    """meta/episodes rows -> a table with LeRobot's column types (the `stats/...` columns typed per feature)."""
    fields = [pa.field("episode_index", pa.int64()), pa.field("tasks", pa.list_(pa.string())),
              pa.field("length", pa.int64()), pa.field("data/chunk_index", pa.int64()),
              pa.field("data/file_index", pa.int64()), pa.field("dataset_from_index", pa.int64()),
              pa.field("dataset_to_index", pa.int64())]
    for k, f in features.items():
        if f["dtype"] == "video":
            fields += [pa.field(f"videos/{k}/chunk_index", pa.int64()), pa.field(f"videos/{k}/file_index", pa.int64()),
                       pa.field(f"videos/{k}/from_timestamp", pa.float64()),
                       pa.field(f"videos/{k}/to_timestamp", pa.float64())]
    for k, f in features.items():
        camera = f["dtype"] in ("video", "image")
        integer = f["dtype"].startswith("int")
        for s in STAT_KEYS:
            if s == "count":
                t = pa.list_(pa.int64())
            else:
                t = _nested_list(3 if camera else 1, pa.int64() if integer and s in ("min", "max") else pa.float64())
            fields.append(pa.field(f"stats/{k}/{s}", t))
    fields += [pa.field("meta/episodes/chunk_index", pa.int64()), pa.field("meta/episodes/file_index", pa.int64())]
    schema = pa.schema(fields)
    missing = [f.name for f in schema if any(f.name not in r for r in rows)]
    if missing:
        raise LeRobotFormatError(f"episode rows lack {missing[:5]}")
    extra = sorted({k for r in rows for k in r} - set(schema.names))
    if extra:  # columns another writer added: rewriting the file without them would lose them
        raise LeRobotFormatError(f"the dataset's episode rows have columns this writer does not keep: {extra[:5]}")
    return pa.Table.from_pylist([{f.name: r[f.name] for f in schema} for r in rows], schema=schema)
