"""cogact-run checks every input before anything starts: one message naming the file / field / option, exit 2.

The in-process cases run cogact-run's own main() with the simulator launcher, the zenoh session and the driver
replaced by tripwires, so a check that happened after start-up fails the test. The subprocess cases run the real
command and look for the absence of a traceback and of any simulator process.
"""

from __future__ import annotations

import json
import os
import re
import shutil
import sys
from pathlib import Path

import pytest
import yaml

from runtime import child_process
from runtime.cli import run as run_cli
from runtime.config.load import ROBOTS_DIR, load_robot_config
from runtime.contracts.exit_codes import ExitCode
from runtime.preflight import PreflightError, preflight

REPO = Path(__file__).resolve().parents[1]


class Started(AssertionError):
    pass


@pytest.fixture
def nothing_may_start(monkeypatch):
    """Any start of the simulator, the zenoh session or the driver fails the test."""
    import runtime.app
    import runtime.sim_launcher
    import runtime.zenoh_session

    def tripwire(what):
        def start(*_a, **_k):
            raise Started(f"{what} was started before the bad input was found")
        return start

    monkeypatch.setattr(runtime.sim_launcher, "launch_sim", tripwire("the simulator"))
    monkeypatch.setattr(runtime.zenoh_session, "open_session", tripwire("the zenoh session"))
    monkeypatch.setattr(runtime.app, "make_driver", tripwire("the driver"))


def run(capsys, *argv: str) -> tuple[int, str]:
    code = run_cli.main([*argv, "--no-status"])
    err = capsys.readouterr().err
    return int(code), err


def variant(tmp_path: Path, robot: str, **sets) -> Path:
    data = yaml.safe_load((ROBOTS_DIR / f"{robot}.yaml").read_text())
    for dotted, value in sets.items():
        *parents, leaf = dotted.split("__")
        node = data
        for p in parents:
            node = node.setdefault(p, {})
        node[leaf] = value
    path = tmp_path / f"{robot}_variant.yaml"
    path.write_text(yaml.safe_dump(data))
    return path


@pytest.fixture(scope="module")
def small_model_file(tmp_path_factory) -> Path:
    from policy.small_backbone import build_small_policy, save_small_policy

    return save_small_policy(build_small_policy(seed=0), tmp_path_factory.mktemp("small") / "small.pt")


# ------------------------------------------------------------------------------------------------ instruction
@pytest.mark.parametrize("robot", ["realman_sim", "franka_sim"])
@pytest.mark.parametrize("instruction, expected", [
    ("dance a jig", r"--instruction: sim scene '\w+': the sim scenes cannot check 'dance a jig'; they understand"),
    ("put the red block on the green plate", r"--instruction: sim scene '\w+': .*this scene has no green plate"),
    ("!!!", r"--instruction: '!!!' has no words"),
])
def test_an_instruction_the_sim_cannot_check_is_refused_before_it_starts(capsys, nothing_may_start, robot,
                                                                        instruction, expected):
    code, err = run(capsys, "--robot", robot, "--instruction", instruction)
    assert code == ExitCode.BAD_CONFIG, err
    assert re.search(expected, err), err
    assert "Traceback" not in err and len(err.strip().splitlines()) == 1


def test_a_bad_sim_task_in_the_yaml_names_the_field(tmp_path, capsys, nothing_may_start):
    path = variant(tmp_path, "franka_sim", policy__instruction="", sim__task="juggle the cups")
    code, err = run(capsys, "--robot", str(path))
    assert code == ExitCode.BAD_CONFIG
    assert f"{path}: sim.task: sim scene 'franka_table': the sim scenes cannot check 'juggle the cups'" in err


# ------------------------------------------------------------------------------------------------ policy source
@pytest.mark.parametrize("robot", ["realman_sim", "franka_sim"])
def test_missing_small_model_and_empty_checkpoint_folder_before_the_sim(tmp_path, capsys, nothing_may_start, robot):
    code, err = run(capsys, "--robot", robot, "--policy", "small-model:/missing")
    assert code == ExitCode.BAD_CONFIG and "--policy small-model:/missing: small model file /missing not found" in err
    empty = tmp_path / "empty"
    empty.mkdir()
    code, err = run(capsys, "--robot", robot, "--policy", f"checkpoint:{empty}")
    assert code == ExitCode.BAD_CONFIG
    assert f"--policy checkpoint:{empty}: not a usable CogACT checkpoint: {empty}: config.json not found" in err
    assert "expected config.json, dataset_statistics.json and checkpoints/<one>.pt" in err


def test_policy_files_of_the_wrong_kind(tmp_path, capsys, nothing_may_start, small_model_file):
    junk = tmp_path / "junk.pt"
    junk.write_bytes(os.urandom(4096))
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"small-model:{junk}")
    assert code == ExitCode.BAD_CONFIG and f"{junk}: cannot be read as a torch file" in err
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"small-model:{tmp_path}")
    assert code == ExitCode.BAD_CONFIG and "it is a folder: checkpoint:DIR" in err
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"checkpoint:{small_model_file}")
    assert code == ExitCode.BAD_CONFIG and "it is a file: small-model:FILE" in err
    half = tmp_path / "half"
    half.mkdir()
    (half / "config.json").write_text(json.dumps({"vla": {"base_vlm": "prism-dinosiglip-224px+7b"}}))
    (half / "dataset_statistics.json").write_text("{not json")
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"checkpoint:{half}")
    assert code == ExitCode.BAD_CONFIG and "dataset_statistics.json: not valid JSON" in err
    code, err = run(capsys, "--robot", "franka_sim", "--policy", "small-model:")
    assert code == ExitCode.BAD_CONFIG and "needs a path to the small model file" in err


def test_unnorm_key_and_ensemble_are_checked_against_the_loaded_model(tmp_path, capsys, nothing_may_start,
                                                                      small_model_file):
    path = variant(tmp_path, "franka_sim", policy__unnorm_key="bridge_orig")
    code, err = run(capsys, "--robot", str(path), "--policy", f"small-model:{small_model_file}")
    assert code == ExitCode.BAD_CONFIG and f"{path}: policy.unnorm_key 'bridge_orig'" in err and "sim_default" in err
    # an adaptive ensemble without horizon_k takes K from the model's statistics; the scripted expert has none
    path = variant(tmp_path, "franka_sim", policy__ensemble__horizon_k=None)
    code, err = run(capsys, "--robot", str(path), "--policy", "scripted")
    assert code == ExitCode.BAD_CONFIG and "policy.ensemble.horizon_k is not set" in err


def test_scripted_policy_outside_a_sim_profile(capsys, nothing_may_start):
    code, err = run(capsys, "--robot", "franka", "--policy", "scripted", "--instruction", "wipe the table")
    assert code == ExitCode.BAD_CONFIG
    assert "--policy scripted: the scripted policy works only in a sim profile" in err


def test_a_good_small_model_is_loaded_once_and_handed_on(tmp_path, monkeypatch, small_model_file):
    """The check loads the model with the session's own loader; the session gets that model (no second load).
    A relative --policy path is relative to the working directory, not to the YAML's folder."""
    monkeypatch.chdir(small_model_file.parent)

    class Args:
        policy, instruction, duration = f"small-model:{small_model_file.name}", None, 5.0

    checked = preflight(load_robot_config("franka_sim"), Args)
    assert checked.cfg.policy.source == "small_model" and checked.cfg.policy.checkpoint == str(small_model_file)
    assert type(checked.policy).__name__ == "SmallPolicy" and checked.instruction == "put the red block on the blue plate"


@pytest.fixture(scope="module")
def tiny_checkpoint(tmp_path_factory) -> Path:
    """A tiny CogACT in the released layout, with two datasets in its statistics (so unnorm_key must pick one)."""
    import torch

    from policy.small_backbone import SIM_DEFAULT_STATISTICS
    from policy.vla.checkpoint import save_checkpoint_dir
    from policy.vla.config import tiny_architecture
    from policy.vla.model import CogACT
    from policy.vla.tiny_tokenizer import build_tiny_tokenizer

    root = tmp_path_factory.mktemp("tiny_ck")
    tokenizer = build_tiny_tokenizer(root / "tokenizer_src")
    stats = {"sim_a": SIM_DEFAULT_STATISTICS["sim_default"], "sim_b": SIM_DEFAULT_STATISTICS["sim_default"]}
    torch.manual_seed(0)
    model = CogACT(tiny_architecture(vocab_size=len(tokenizer)), tokenizer, stats, model_id="tiny").eval()
    return save_checkpoint_dir(model, root / "ck")


def test_a_checkpoint_folder_is_loaded_and_its_unnorm_key_checked(tmp_path, capsys, nothing_may_start,
                                                                  tiny_checkpoint):
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"checkpoint:{tiny_checkpoint}")
    assert code == ExitCode.BAD_CONFIG and "policy.unnorm_key '': unnorm_key is required" in err
    assert "sim_a, sim_b" in err

    class Args:
        policy, instruction, duration, seed = f"checkpoint:{tiny_checkpoint}", None, None, None

    loaded = load_robot_config(str(variant(tmp_path, "franka_sim", policy__unnorm_key="sim_b")))
    checked = preflight(loaded, Args)
    assert type(checked.policy).__name__ == "CogACT" and checked.policy.model_id == "ck"

    broken = shutil.copytree(tiny_checkpoint, tmp_path / "broken")
    for pt in (broken / "checkpoints").glob("*.pt"):
        pt.unlink()
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"checkpoint:{broken}")
    assert code == ExitCode.BAD_CONFIG and "expected exactly one *.pt file, found 0" in err


def test_policy_tokenizer_names_the_released_checkpoints_missing_tokenizer(tmp_path, capsys, nothing_may_start,
                                                                          tiny_checkpoint):
    shipped_bare = shutil.copytree(tiny_checkpoint, tmp_path / "CogACT-Tiny")  # as released: no tokenizer inside
    shutil.move(shipped_bare / "tokenizer", tmp_path / "llama_tokenizer")
    code, err = run(capsys, "--robot", "franka_sim", "--policy", f"checkpoint:{shipped_bare}")
    assert code == ExitCode.BAD_CONFIG and "no tokenizer found" in err and "policy.tokenizer" in err

    class Args:
        policy, instruction, duration, seed = None, None, None, None

    path = variant(tmp_path, "franka_sim", policy__source="checkpoint", policy__checkpoint=str(shipped_bare),
                   policy__unnorm_key="sim_a", policy__tokenizer="llama_tokenizer")
    checked = preflight(load_robot_config(str(path)), Args)
    assert type(checked.policy).__name__ == "CogACT" and checked.policy.tokenizer is not None

    path = variant(tmp_path, "franka_sim", policy__source="checkpoint", policy__checkpoint=str(shipped_bare),
                   policy__unnorm_key="sim_a", policy__tokenizer="not_here")
    code, err = run(capsys, "--robot", str(path))
    assert code == ExitCode.BAD_CONFIG and "policy.tokenizer: folder" in err and "not_here not found" in err


# ------------------------------------------------------------------------------------------------ command line
@pytest.mark.parametrize("argv, expected", [
    (["--duration", "nan"], "--duration nan: expected a finite number of seconds above 0"),
    (["--duration", "-3"], "--duration -3.0: expected a finite number"),
    (["--policy", "gpu-model"], "--policy 'gpu-model': expected scripted, small-model:FILE"),
    (["--seed", "-1"], "--seed -1: expected a non-negative integer"),
])
def test_bad_command_line_values(capsys, nothing_may_start, argv, expected):
    code, err = run(capsys, "--robot", "realman_sim", *argv)
    assert code == ExitCode.BAD_CONFIG and expected in err


# ------------------------------------------------------------------------------------------------ calibration
def test_calibration_file_problems_are_found_before_the_sim(tmp_path, capsys, nothing_may_start):
    (tmp_path / "cal.yaml").write_bytes(bytes(range(256)))
    path = variant(tmp_path, "realman_sim", calibration__file="cal.yaml")
    code, err = run(capsys, "--robot", str(path))
    assert code == ExitCode.BAD_CONFIG and f"{tmp_path / 'cal.yaml'}: not a text file" in err
    path = variant(tmp_path, "realman_sim", calibration__file="missing.yaml")
    code, err = run(capsys, "--robot", str(path))
    assert code == ExitCode.BAD_CONFIG and "missing.yaml not found" in err and "cogact-calibrate" in err
    good = yaml.safe_load((ROBOTS_DIR / "calibrations" / "realman_sim.yaml").read_text())
    good["T_base_cam"][0][3] = float("nan")
    (tmp_path / "nan.yaml").write_text(yaml.safe_dump(good))
    path = variant(tmp_path, "realman_sim", calibration__file="nan.yaml")
    code, err = run(capsys, "--robot", str(path))
    assert code == ExitCode.BAD_CONFIG and "T_base_cam: contains non-finite values" in err


def test_preflight_error_is_a_config_error():
    from runtime.config import ConfigError

    assert issubclass(PreflightError, ConfigError)


# ------------------------------------------------------------------------------------------------ the real command
def _processes_mentioning(text: str) -> list[str]:
    out = child_process.run(["ps", "-eo", "pid,args"], capture_output=True, text=True, timeout=30).stdout
    return [line for line in out.splitlines() if text in line and "pytest" not in line]


@pytest.mark.parametrize("argv, expected", [
    (["--robot", "realman_sim", "--instruction", "dance a jig {tag}"], "the sim scenes cannot check 'dance a jig"),
    (["--robot", "{binary}"], "not a text file"),
])
def test_cogact_run_prints_one_line_and_starts_nothing(tmp_path, argv, expected):
    binary = tmp_path / "robot.yaml"
    binary.write_bytes(bytes(range(256)))
    tag = f"tag{os.getpid()}x{tmp_path.name}"  # in a simulator's --task, if one were started
    argv = [a.replace("{binary}", str(binary)).replace("{tag}", tag) for a in argv]
    env = {**os.environ, "PYTHONPATH": str(REPO)}
    proc = child_process.run([sys.executable, "-m", "runtime.cli.run", *argv, "--no-status"], capture_output=True,
                            text=True, timeout=120, env=env, cwd=REPO)
    assert proc.returncode == ExitCode.BAD_CONFIG, proc.stderr
    assert expected in proc.stderr and "Traceback" not in proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1, proc.stderr
    assert "starting simulator" not in proc.stderr
    assert _processes_mentioning(tag) == []


def test_cogact_serve_scripted_with_a_bad_robot_yaml_is_a_bad_configuration(tmp_path, capsys):
    from policy.serve_cli import main as serve_main
    from runtime.zenoh_session import free_tcp_port

    binary = tmp_path / "robot.yaml"
    binary.write_bytes(bytes(range(256)))
    code = serve_main(["--scripted", str(binary), "--listen", f"tcp/127.0.0.1:{free_tcp_port()}"])
    err = capsys.readouterr().err
    assert code == 2 and f"cogact-serve: {binary}: not a text file" in err and "Traceback" not in err


def test_precision_on_the_command_line_overrides_the_yaml_and_a_bad_one_is_refused(capsys, nothing_may_start):
    from types import SimpleNamespace

    from runtime.config import load_robot_config

    loaded = load_robot_config("realman_sim")
    args = SimpleNamespace(policy="scripted", precision="bf16", duration=None, seed=None, instruction=None)
    assert preflight(loaded, args).cfg.policy.precision == "bf16"
    args.precision = None
    assert preflight(loaded, args).cfg.policy.precision == loaded.config.policy.precision
    with pytest.raises(SystemExit):
        run_cli.main(["--robot", "realman_sim", "--precision", "half", "--no-status"])
    assert "--precision" in capsys.readouterr().err
