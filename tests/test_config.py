"""Robot YAML: shipped files load; each kind of bad file gives one clear message naming file, field and expectation."""

import sys
import types
from pathlib import Path
from typing import Union, get_args, get_origin

import numpy as np
import pytest
import yaml
from pydantic import BaseModel

from runtime import child_process
from runtime.config import ConfigError, RobotConfig, load_robot_config, shipped_robot_names
from runtime.config.load import ROBOTS_DIR
from runtime.vendor_limits import arm_limits


def test_shipped_robots_load_and_only_tighten_vendor_limits():
    assert {"franka", "franka_sim", "realman", "realman_sim"} <= set(shipped_robot_names())
    for name in shipped_robot_names():
        cfg = load_robot_config(name).config
        vendor = arm_limits(cfg.robot.model)
        lo, hi = cfg.joint_limits()
        assert np.all(lo >= vendor.q_min) and np.all(hi <= vendor.q_max) and np.all(lo < hi)
        assert np.all(cfg.velocity_limits() <= vendor.dq_max)
        assert np.all(cfg.acceleration_limits() <= vendor.ddq_max)
        assert np.all(cfg.jerk_limits() <= vendor.jerk_max)


def write_variant(tmp_path: Path, edit) -> Path:
    data = yaml.safe_load((ROBOTS_DIR / "franka_sim.yaml").read_text())
    edit(data)
    path = tmp_path / "robot.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


def _set(path: str, value):
    def edit(data):
        *parents, leaf = path.split(".")
        node = data
        for p in parents:
            node = node[int(p)] if p.isdigit() else node.setdefault(p, {})
        node[leaf] = value

    return edit


def _delete(path: str):
    def edit(data):
        *parents, leaf = path.split(".")
        node = data
        for p in parents:
            node = node[p]
        del node[leaf]

    return edit


@pytest.mark.parametrize(
    "edit, expected",
    [
        (_set("limits.velocity_scel", 0.5), r"limits\.velocity_scel: unknown key"),
        (_set("limits.velocity_scale", "fast"), r"limits\.velocity_scale: .*number"),
        (_delete("limits"), r"limits: required field is missing"),
        (_set("limits.velocity_scale", 1.5), r"limits\.velocity_scale: .*loosen the vendor limit"),
        (_set("limits.jerk_scale", 2.0), r"limits\.jerk_scale: .*loosen"),
        (_set("limits.q_max", [3.0, 1.7, 2.9, -0.2, 2.8, 4.5, 3.0]), r"limits\.q_max\[0\] = 3.0 loosens the vendor's fr3 limit 2\.7437"),
        (_set("rates.control_hz", 5000), r"rates\.control_hz: .*less than or equal to 1000"),
        (_set("driver.relative_dynamics_factor", 1.2), r"driver\.relative_dynamics_factor: .*less than or equal to 1"),
        (_set("driver.type", "kuka"), r"driver: .*(tag|discriminator).*kuka"),
        (_set("robot.model", "ur5"), r"robot\.model: .*'rm75b', 'panda' or 'fr3'"),
        (_set("policy.action_frame", "world"), r"policy\.action_frame: .*'camera', 'base' or 'ee'"),
        (_set("limits.workspace.min", [0.8, -0.4, 0.0]), r"workspace min\.x \(0\.8\) must be below max\.x"),
        (_set("cameras", []), r"cameras: .*at least 1"),
        (_set("driver.relative_dynamics_factor", 0.2), r"relative_dynamics_factor = 0.2 is below the YAML's own limit scales"),
        (_set("rates.realtime.priority", 120), r"rates\.realtime\.priority: .*less than or equal to 99"),
        (_set("rates.realtime.cpus", []), r"rates\.realtime\.cpus: .*empty list pins to no core"),
        (_set("rates.realtime.switch_interval_s", 0.05), r"rates\.realtime\.switch_interval_s: .*less than or equal to 0\.005"),
        (_set("cameras.0.crop", [400, 184, 352]), r"cameras\[0\]: crop: .*\[400, 184, 352\] must be a square .*640x576"),
        (_set("cameras.0.crop", [120, 184]), r"cameras\[0\]\.crop\[2\]: required field is missing"),
    ],
)
def test_bad_yaml_names_file_field_and_expectation(tmp_path, edit, expected):
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError, match=expected) as info:
        load_robot_config(str(path))
    assert str(path) in str(info.value)


def test_missing_file_and_unknown_name(tmp_path):
    with pytest.raises(ConfigError, match="robot YAML not found"):
        load_robot_config(str(tmp_path / "nope.yaml"))
    with pytest.raises(ConfigError, match="unknown robot 'franka_simm'.*shipped: .*franka_sim"):
        load_robot_config("franka_simm")


def test_not_yaml_and_not_a_mapping(tmp_path):
    bad = tmp_path / "bad.yaml"
    bad.write_text("limits: [unclosed\n")
    with pytest.raises(ConfigError, match="not valid YAML"):
        load_robot_config(str(bad))
    bad.write_text("- just\n- a list\n")
    with pytest.raises(ConfigError, match="expected a mapping"):
        load_robot_config(str(bad))


def test_cli_exits_nonzero_before_connecting(tmp_path):
    path = write_variant(tmp_path, _set("limits.velocity_scale", 3.0))
    proc = child_process.run(
        [sys.executable, "-m", "runtime.cli.run", "--robot", str(path), "--instruction", "x", "--duration", "1"],
        capture_output=True, text=True, timeout=60,
    )
    assert proc.returncode == 2
    assert "limits.velocity_scale" in proc.stderr and "loosen" in proc.stderr


# ------------------------------------------------------------------------------------------------ protections stay on
INF, NAN = float("inf"), float("nan")
FR3 = arm_limits("fr3")


def _joint_range(i: int, lo: float, hi: float):
    def edit(data):
        q_min, q_max = [float(v) for v in FR3.q_min], [float(v) for v in FR3.q_max]
        q_min[i], q_max[i] = lo, hi
        data["limits"]["q_min"], data["limits"]["q_max"] = q_min, q_max

    return edit


def _both(*edits):
    def edit(data):
        for e in edits:
            e(data)

    return edit


@pytest.mark.parametrize(
    "edit, expected",
    [
        # non-finite where a limit, a plane, a box or a timeout is meant
        (_set("limits.table_height_m", -INF), r"limits\.table_height_m: Input should be a finite number"),
        (_set("limits.workspace.max", [0.75, 0.4, INF]), r"limits\.workspace\.max\[2\]: Input should be a finite number"),
        (_set("limits.workspace.min", [NAN, -0.4, 0.0]), r"limits\.workspace\.min\[0\]: Input should be a finite number"),
        (_set("limits.max_tcp_speed_m_s", NAN), r"limits\.max_tcp_speed_m_s: Input should be a finite number"),
        (_set("motion.following_error_rad", INF), r"motion\.following_error_rad: Input should be a finite number"),
        (_set("watchdog.brake_after_s", INF), r"watchdog\.brake_after_s: Input should be a finite number"),
        (_set("watchdog.camera_stale_s", NAN), r"watchdog\.camera_stale_s: Input should be a finite number"),
        (_set("calibration.max_age_hours", INF), r"calibration\.max_age_hours: Input should be a finite number"),
        (_set("policy.ensemble.alpha", INF), r"policy\.ensemble\.alpha: Input should be a finite number"),
        (_set("policy.ensemble.alpha", NAN), r"policy\.ensemble\.alpha: Input should be a finite number"),
        (_set("policy.ensemble.temporal_m", NAN), r"policy\.ensemble\.temporal_m: Input should be a finite number"),
        (_set("policy.request_timeout_s", INF), r"policy\.request_timeout_s: Input should be a finite number"),
        (_set("rates.policy_period_s", NAN), r"rates\.policy_period_s: Input should be a finite number"),
        (_set("limits.q_min", [-INF] * 7), r"limits\.q_min\[0\]: Input should be a finite number"),
        # an ensemble weight that favours disagreement, or overflows exp()
        (_set("policy.ensemble.alpha", -1.0), r"policy\.ensemble\.alpha: .*greater than or equal to 0"),
        (_set("policy.ensemble.alpha", 1000.0), r"policy\.ensemble\.alpha: .*less than or equal to 100"),
        # ranges that are empty
        (_joint_range(0, 1.0, 0.5), r"limits\.q_min\[0\] / limits\.q_max\[0\]: joint 1 range is empty"),
        (_joint_range(3, -1.0, -0.95), r"limits\.q_min\[3\] / limits\.q_max\[3\]: joint 4 range is empty.*joint_margin_rad = 0\.05"),
        (_set("limits.table_height_m", 0.7), r"table_height_m \+ table_clearance_m \(0\.71 m\) must be below limits\.workspace\.max\.z"),
        (_set("gripper.closed_opening", 1.0), r"gripper: closed_opening \(1\.0\) must be below open_opening"),
        (_set("gripper.hysteresis", 0.5), r"gripper: threshold - hysteresis .* the gripper could never close"),
        (_both(_set("gripper.threshold", 0.9), _set("gripper.hysteresis", 0.2)), r"gripper: threshold \+ hysteresis .* could never open"),
        # watchdogs that fire only after the one they escalate to, never, or on every tick
        (_set("watchdog.action_stale_s", 1.5), r"watchdog: action_stale_s \(1\.5\) must be below brake_after_s \(1\.2\)"),
        (_set("watchdog.action_stale_s", 1.2), r"watchdog: action_stale_s \(1\.2\) must be below brake_after_s"),
        (_set("watchdog.camera_stale_s", 2.0), r"watchdog: camera_stale_s \(2\.0\) must be below brake_after_s"),
        (_set("watchdog.driver_silence_s", 5.0), r"watchdog\.driver_silence_s: .*less than or equal to 1"),
        (_set("watchdog.driver_silence_s", 0.006), r"watchdog\.driver_silence_s \(0\.006\) must exceed two control periods \(0\.008 s"),
        (_set("watchdog.max_consecutive_overruns", 1000), r"watchdog\.max_consecutive_overruns \(1000\) .* for 4 s, not below watchdog\.brake_after_s"),
        (_set("watchdog.action_stale_s", 0.15), r"watchdog\.action_stale_s \(0\.15\) must exceed rates\.policy_period_s \(0\.2\)"),
        (_set("estop.can_id", -1), r"estop\.can_id: .*greater than or equal to 0"),
        (_set("sim.seed", -4), r"sim\.seed: .*greater than or equal to 0"),
        (_set("robot.home_q", [0.0, 0.0, 0.0, 0.0, 0.0, 1.5, 0.0]), r"robot\.home_q\[3\] = 0\.0 rad lies outside joint 4's range"),
        (_set("cameras.0.intrinsics", {"fx": 500.0, "fy": 500.0, "cx": 700.0, "cy": 288.0}),
         r"cameras\[0\]: intrinsics: principal point \(700\.0, 288\.0\) must lie inside the 640x576 image"),
    ],
)
def test_values_that_turn_a_protection_off_are_refused(tmp_path, edit, expected):
    path = write_variant(tmp_path, edit)
    with pytest.raises(ConfigError, match=expected) as info:
        load_robot_config(str(path))
    assert str(path) in str(info.value)


def _float_fields(model: type[BaseModel], prefix: str = "", shown: str = ""):
    """(path for _set, the path as the error names it, a non-finite value of the right shape) for every float of
    `model` and its sections, lists and tuples of floats included."""
    for name, info in model.model_fields.items():
        yield from _floats_in(info.annotation, f"{prefix}{name}", f"{shown}{name}")


def _floats_in(ann, path: str, shown: str):
    args = [a for a in get_args(ann) if a is not type(None)]
    if ann is float:
        yield path, shown, INF
        yield path, shown, NAN
    elif get_origin(ann) in (Union, types.UnionType):
        for a in args:
            yield from _floats_in(a, path, shown)
    elif get_origin(ann) is tuple and float in args:
        yield path, f"{shown}[1]", [0.0, NAN] + [0.0] * (len(args) - 2)
    elif get_origin(ann) is list and args == [float]:
        yield path, f"{shown}[1]", [0.0, -INF] + [0.0] * 5
    elif get_origin(ann) is list and args and isinstance(args[0], type) and issubclass(args[0], BaseModel):
        yield from _float_fields(args[0], f"{path}.0.", f"{shown}[0].")
    elif isinstance(ann, type) and issubclass(ann, BaseModel):
        yield from _float_fields(ann, f"{path}.", f"{shown}.")


def _every_float_of_the_schema():
    drivers = get_args(RobotConfig.model_fields["driver"].annotation)
    out = [case for case in _float_fields(RobotConfig) if not case[0].startswith("driver.")]
    for cls in drivers:  # each driver type is its own section: write it whole, with its type
        kind = get_args(cls.model_fields["type"].annotation)[0]
        out += [(f"driver.{name}", f"driver.{name}", value, kind) for name, info in cls.model_fields.items()
                for _, _, value in _floats_in(info.annotation, name, name)]
    return [c if len(c) == 4 else (*c, None) for c in out]


EVERY_FLOAT = _every_float_of_the_schema()


def test_the_schema_walk_finds_the_floats_it_must():
    paths = {c[0] for c in EVERY_FLOAT}
    assert {"limits.table_height_m", "limits.workspace.max", "limits.q_min", "watchdog.brake_after_s",
            "policy.ensemble.alpha", "cameras.0.fps", "cameras.0.intrinsics.cx", "driver.command_period_s",
            "driver.relative_dynamics_factor", "rates.realtime.switch_interval_s"} <= paths
    assert len(EVERY_FLOAT) > 40


@pytest.mark.parametrize("path, shown, value, driver_type", EVERY_FLOAT,
                         ids=[f"{c[3] + ':' if c[3] else ''}{c[0]}={c[2]}" for c in EVERY_FLOAT])
def test_no_float_of_the_schema_accepts_infinity_or_nan(tmp_path, path, shown, value, driver_type):
    """A walk over the schema, so a float field added later is covered too: .inf / .nan is refused, field named."""
    if driver_type is not None:
        edit = _set("driver", {"type": driver_type, path.split(".", 1)[1]: value})
    else:
        edit = _set(path, value)
    file = write_variant(tmp_path, edit)
    assert ".inf" in file.read_text() or ".nan" in file.read_text()  # what a YAML writes for them
    with pytest.raises(ConfigError) as info:
        load_robot_config(str(file))
    assert f"{shown}: Input should be a finite number" in str(info.value)


@pytest.mark.parametrize("content", [bytes(range(256)) * 2, b"\xff\xfename: x", "name: caf\xe9".encode("latin-1")],
                         ids=["binary", "utf16-bom", "latin1"])
def test_a_robot_yaml_that_is_not_text_is_one_message(tmp_path, content):
    path = tmp_path / "robot.yaml"
    path.write_bytes(content)
    with pytest.raises(ConfigError, match=r"robot\.yaml: not a text file .*expected a robot YAML in UTF-8 text"):
        load_robot_config(str(path))
