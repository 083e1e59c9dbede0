"""Which columns of a LeRobot dataset make CogACT's 7-D action, declared and checked before anything is read.

CogACT's action (policy/episodes.py) is [dx, dy, dz, droll, dpitch, dyaw, gripper]: a position delta (3), a
rotation delta (3), and the gripper, 1 open and 0 closed. A mapping names a source for each part:

    --action-map action[0:3]=xyz,action[3:6]=rpy,action[6]=gripper         (the default, for a 7-wide `action`)
    --action-map ee_delta[0:3]=xyz,ee_delta[3:6]=axis_angle,grip[0]=gripper@1:0
    --action-map "action[dx,dy,dz]=xyz,..."                                 (by the feature's `names`)
    --action-map mapping.yaml                                               (the same as a YAML mapping)

    # mapping.yaml
    xyz: ee_delta[0:3]
    axis_angle: ee_delta[3:6]          # or  rpy: ...
    gripper: {source: grip[0], closed: 1.0, open: 0.0}

Sources: COLUMN (the whole column), COLUMN[i], COLUMN[a:b] (Python slice, end excluded), COLUMN[name,name,...]
(positions by the feature's "names" in info.json). Targets:

* ``xyz`` (3 values): taken as they are (metres);
* ``rpy`` (3 values): the rotation delta taken as it is (the convention CogACT's episodes hold; runtime/motion/
  frames.py: R = Rz(yaw) Ry(pitch) Rx(roll));
* ``axis_angle`` (3 values): a rotation vector, turned into rpy;
* ``gripper`` (1 value), optionally ``gripper@CLOSED:OPEN``: the source's values for closed and open, mapped
  linearly onto 0 .. 1 (``gripper@1:0`` flips a 1-closed gripper; ``gripper@-1:1``, ``gripper@0:255``).

`validate(features)` checks the mapping against info.json's features: each column exists and is numeric, each
index lies inside the column, each target gets the width it needs, nothing is given twice or left out.
`apply(columns)` builds the (T, 7) actions of one episode and checks the values: no NaN or infinity, the gripper
inside its declared range. Every error names the column (and the episode and frame where the data is wrong).
"""

from __future__ import annotations

import re
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from policy.lerobot_format.schema import LeRobotFormatError

TARGETS = {"xyz": 3, "rpy": 3, "axis_angle": 3, "gripper": 1}
ROTATIONS = ("rpy", "axis_angle")
DEFAULT_SPEC = "action[0:3]=xyz,action[3:6]=rpy,action[6]=gripper"
_SOURCE = re.compile(r"^\s*(?P<col>[^\[\]=,]+?)\s*(?:\[(?P<sel>[^\]]*)\])?\s*$")
_GRIPPER = re.compile(r"^gripper(?:@(?P<closed>[-+0-9.eE]+):(?P<open>[-+0-9.eE]+))?$")


class ActionMapError(LeRobotFormatError):
    """A mapping that cannot be parsed or does not fit the dataset's columns."""


@dataclass(frozen=True)
class Source:
    column: str
    selector: str | None  # None: the whole column; "i", "a:b", or "name,name"

    def text(self) -> str:
        return self.column if self.selector is None else f"{self.column}[{self.selector}]"

    def indices(self, feature: dict[str, Any]) -> list[int]:
        shape = list(feature.get("shape") or [1])
        width = int(np.prod(shape)) if shape else 1
        if len(shape) != 1:
            raise ActionMapError(f"{self.text()}: column {self.column!r} has shape {shape}, not a vector")
        sel = self.selector
        if sel is None:
            return list(range(width))
        sel = sel.strip()
        if re.fullmatch(r"-?\d+", sel):
            i = int(sel)
            if not -width <= i < width:
                raise ActionMapError(f"{self.text()}: index {i} is outside column {self.column!r}, which is "
                                     f"{width} wide")
            return [i % width]
        if re.fullmatch(r"-?\d*:-?\d*", sel):
            a, b = sel.split(":")
            if (a and not -width <= int(a) <= width) or (b and not -width <= int(b) <= width):
                raise ActionMapError(f"{self.text()}: slice {sel} goes past column {self.column!r}, which is "
                                     f"{width} wide")
            return list(range(width))[slice(int(a) if a else None, int(b) if b else None)]
        names = feature.get("names")
        if isinstance(names, dict):  # some datasets nest them: {"motors": [...]}
            names = next(iter(names.values()), None)
        wanted = [n.strip() for n in sel.split(",")]
        if not isinstance(names, list):
            raise ActionMapError(f"{self.text()}: column {self.column!r} has no names to select {wanted} by")
        missing = [n for n in wanted if n not in names]
        if missing:
            raise ActionMapError(f"{self.text()}: column {self.column!r} has no {missing} (its names: {names})")
        return [names.index(n) for n in wanted]


@dataclass(frozen=True)
class Part:
    target: str  # xyz | rpy | axis_angle | gripper
    source: Source
    closed: float = 0.0  # gripper only: the source's values for closed and open
    open: float = 1.0

    def text(self) -> str:
        target = self.target
        if self.target == "gripper" and (self.closed, self.open) != (0.0, 1.0):
            target = f"gripper@{self.closed:g}:{self.open:g}"
        return f"{self.source.text()}={target}"


def _source(text: str) -> Source:
    # a comma inside [...] belongs to a names selector; the caller split the spec on the other commas
    m = _SOURCE.match(text)
    if not m or not m.group("col").strip():
        raise ActionMapError(f"{text.strip()!r}: not COLUMN, COLUMN[i], COLUMN[a:b] or COLUMN[name,...]")
    return Source(m.group("col").strip(), m.group("sel"))


def _split_entries(spec: str) -> list[str]:
    out, depth, cur = [], 0, ""
    for ch in spec:
        if ch == "[":
            depth += 1
        elif ch == "]":
            depth -= 1
        if ch == "," and depth == 0:
            out.append(cur)
            cur = ""
        else:
            cur += ch
    out.append(cur)
    return [e.strip() for e in out if e.strip()]


def _gripper_part(source: Source, target: str) -> Part:
    m = _GRIPPER.match(target.replace(" ", ""))
    if not m:
        raise ActionMapError(f"{target!r}: a gripper target is `gripper` or `gripper@CLOSED:OPEN`")
    if m.group("closed") is None:
        return Part("gripper", source)
    closed, open_ = float(m.group("closed")), float(m.group("open"))
    if closed == open_ or not np.isfinite([closed, open_]).all():
        raise ActionMapError(f"{target!r}: closed and open must be two different numbers")
    return Part("gripper", source, closed, open_)


@dataclass(frozen=True)
class ActionMap:
    parts: tuple[Part, ...]

    # ---------------------------------------------------------------------------------------------- parsing
    @staticmethod
    def parse(spec: str) -> "ActionMap":
        """`COL[..]=TARGET,...`, or the path of a YAML file (module docstring)."""
        if spec is None or not str(spec).strip():
            raise ActionMapError("the action map is empty")
        text = str(spec).strip()
        if text.endswith((".yaml", ".yml")) or (("=" not in text) and Path(text).is_file()):
            return ActionMap.from_yaml(Path(text))
        parts = []
        for entry in _split_entries(text):
            if "=" not in entry:
                raise ActionMapError(f"{entry!r}: an entry is SOURCE=TARGET (e.g. action[0:3]=xyz)")
            src, target = (s.strip() for s in entry.rsplit("=", 1))
            source = _source(src)
            if target.startswith("gripper"):
                parts.append(_gripper_part(source, target))
            elif target in TARGETS:
                parts.append(Part(target, source))
            else:
                raise ActionMapError(f"{entry!r}: unknown target {target!r} (xyz, rpy, axis_angle, gripper)")
        return ActionMap(tuple(parts)).checked()

    @staticmethod
    def from_yaml(path: Path) -> "ActionMap":
        import yaml

        try:
            doc = yaml.safe_load(Path(path).read_text())
        except FileNotFoundError:
            raise ActionMapError(f"--action-map {path}: no such file") from None
        except (OSError, yaml.YAMLError) as e:
            raise ActionMapError(f"--action-map {path}: not readable YAML ({e})") from None
        if not isinstance(doc, dict):
            raise ActionMapError(f"--action-map {path}: a mapping of target: source, e.g. `xyz: action[0:3]`")
        parts = []
        for target, value in doc.items():
            target = str(target)
            if target not in TARGETS:
                raise ActionMapError(f"--action-map {path}: unknown target {target!r} (xyz, rpy, axis_angle, gripper)")
            if target == "gripper" and isinstance(value, dict):
                if "source" not in value:
                    raise ActionMapError(f"--action-map {path}: gripper needs `source:`")
                extra = set(value) - {"source", "closed", "open"}
                if extra:
                    raise ActionMapError(f"--action-map {path}: gripper takes source, closed, open; "
                                         f"not {sorted(extra)}")
                closed, open_ = float(value.get("closed", 0.0)), float(value.get("open", 1.0))
                parts.append(_gripper_part(_source(str(value["source"])), f"gripper@{closed!r}:{open_!r}"
                                           if (closed, open_) != (0.0, 1.0) else "gripper"))
            elif isinstance(value, str):
                parts.append(Part(target, _source(value)))
            else:
                raise ActionMapError(f"--action-map {path}: {target}: a source like `action[0:3]`, got {value!r}")
        return ActionMap(tuple(parts)).checked()

    def checked(self) -> "ActionMap":
        targets = [p.target for p in self.parts]
        dup = sorted({t for t in targets if targets.count(t) > 1})
        if dup:
            raise ActionMapError(f"the action map gives {', '.join(dup)} more than once")
        rot = [t for t in targets if t in ROTATIONS]
        if len(rot) > 1:
            raise ActionMapError("the action map gives the rotation twice (rpy and axis_angle): give one")
        missing = [t for t in ("xyz", "gripper") if t not in targets]
        if not rot:
            missing.insert(1 if "xyz" in missing else 0, "rotation (rpy or axis_angle)")
        if missing:
            raise ActionMapError(f"the action map gives no {', '.join(missing)}: CogACT's action is xyz (3), a "
                                 "rotation (3: rpy or axis_angle) and the gripper (1)")
        return self

    def text(self) -> str:
        order = {"xyz": 0, "rpy": 1, "axis_angle": 1, "gripper": 2}
        return ",".join(p.text() for p in sorted(self.parts, key=lambda p: order[p.target]))

    @property
    def columns(self) -> list[str]:
        return sorted({p.source.column for p in self.parts})

    # ---------------------------------------------------------------------------------------------- checking
    def validate(self, features: dict[str, dict[str, Any]]) -> dict[str, list[int]]:
        """Check against info.json's features; returns each part's column positions (by target)."""
        out = {}
        numeric = ("float16", "float32", "float64", "int8", "int16", "int32", "int64", "uint8", "bool")
        for p in self.parts:
            col = p.source.column
            if col not in features:
                have = sorted(k for k, f in features.items() if f.get("dtype") in numeric)
                raise ActionMapError(f"{p.text()}: the dataset has no column {col!r} (its numeric columns: "
                                     f"{', '.join(have)})")
            f = features[col]
            if f.get("dtype") not in numeric:
                raise ActionMapError(f"{p.text()}: column {col!r} is {f.get('dtype')}, not numbers")
            idx = p.source.indices(f)
            need = TARGETS[p.target]
            if len(idx) != need:
                raise ActionMapError(f"{p.text()}: {p.source.text()} gives {len(idx)} value"
                                     f"{'s' if len(idx) != 1 else ''}; {p.target} needs {need}")
            out[p.target] = idx
        return out

    def apply(self, columns: dict[str, np.ndarray], features: dict[str, dict[str, Any]],
              where: str = "") -> np.ndarray:
        """(T, 7) CogACT actions from one episode's columns ({name: (T,) or (T, n)}); ValueError naming the column,
        the episode (`where`) and the first bad frame."""
        positions = self.validate(features)
        t = None
        out: dict[str, np.ndarray] = {}
        for p in self.parts:
            raw = np.asarray(columns[p.source.column], dtype=np.float64)
            raw = raw.reshape(len(raw), -1)
            if t is None:
                t = len(raw)
            values = raw[:, positions[p.target]]
            bad = ~np.isfinite(values)
            if bad.any():
                frame = int(np.argwhere(bad)[0][0])
                raise ActionMapError(f"{p.source.text()} ({p.target}){where}: NaN or infinite at frame {frame} "
                                     f"({values[frame].tolist()})")
            if p.target == "gripper":
                g = (values[:, 0] - p.closed) / (p.open - p.closed)
                off = (g < -1e-6) | (g > 1 + 1e-6)
                if off.any():
                    frame = int(np.argmax(off))
                    lo, hi = sorted((p.closed, p.open))
                    raise ActionMapError(
                        f"{p.source.text()} (gripper){where}: {values[frame, 0]:g} at frame {frame} lies outside "
                        f"{lo:g} .. {hi:g} (values {values[:, 0].min():g} .. {values[:, 0].max():g}); declare the "
                        f"gripper's range: {p.source.text()}=gripper@CLOSED:OPEN (e.g. gripper@-1:1, gripper@1:0)")
                values = np.clip(g, 0.0, 1.0)[:, None] + 0.0  # (+ 0.0: no -0.0)
            elif p.target == "axis_angle":
                from scipy.spatial.transform import Rotation

                values = Rotation.from_rotvec(values).as_euler("xyz")  # extrinsic x-y-z: R = Rz Ry Rx
            out["rotation" if p.target in ROTATIONS else p.target] = values
        return np.concatenate([out["xyz"], out["rotation"], out["gripper"]], axis=1).astype(np.float32)


def default_map(features: dict[str, dict[str, Any]]) -> ActionMap:
    """The default: a 7-wide `action` column as xyz, rpy, gripper; anything else needs a declared mapping."""
    f = features.get("action")
    if f is None or list(f.get("shape") or []) != [7]:
        what = "no `action` column" if f is None else f"an `action` column of shape {list(f.get('shape') or [])}"
        vectors = ", ".join(f"{k} {list(v.get('shape') or [])}" for k, v in features.items()
                            if v.get("dtype") not in ("video", "image", "string") and k not in
                            ("timestamp", "frame_index", "episode_index", "index", "task_index"))
        raise ActionMapError(f"the dataset has {what}, not 7 wide: declare which columns give xyz, the rotation and "
                             f"the gripper with --action-map (e.g. {DEFAULT_SPEC}); its columns: {vectors}")
    return ActionMap.parse(DEFAULT_SPEC)
