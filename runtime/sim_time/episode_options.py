"""The command-line options every batch of simulated-time episodes shares (cogact-demos, cogact-eval), their range
checks, and the instruction list they run: "all" (every instruction sim_mocks/tasks.py can check in the scene) or a
";"-separated list, each one checked against the scene's objects before anything starts."""

from __future__ import annotations

import argparse


def add_episode_options(p: argparse.ArgumentParser) -> None:
    p.add_argument("--workers", type=int, default=2, help="episodes at once, in separate processes")
    p.add_argument("--max-seconds", type=float, default=45.0, help="simulated seconds an episode may take")
    p.add_argument("--latency-ms", type=float, default=50.0, help="simulated policy latency per chunk")
    p.add_argument("--image-size", type=int, default=224, help="square camera images, pixels")
    p.add_argument("--no-randomize", action="store_true", help="no lighting / camera / hand-eye variation")
    p.add_argument("--whole-frame", action="store_true",
                   help="the camera's whole frame (its centre square), not the robot YAML's cameras[0].crop: for "
                        "data and models made before the crop")


def episode_option_error(args: argparse.Namespace) -> str | None:
    """The first option (with --episodes) out of its range, as a message; None when all are fine."""
    for name, v, ok in (("--episodes", args.episodes, args.episodes >= 1), ("--workers", args.workers, args.workers >= 1),
                        ("--max-seconds", args.max_seconds, args.max_seconds > 0),
                        ("--latency-ms", args.latency_ms, args.latency_ms is None or args.latency_ms >= 0),
                        ("--image-size", args.image_size, 16 <= args.image_size <= 1024)):
        if not ok:
            return f"{name} {v} is out of range"
    return None


def all_instructions(scene: str) -> list[str]:
    """Every instruction sim_mocks/tasks.py can check in this scene, in a fixed order."""
    from sim_mocks.scenes.registry import scene_spec  # fast start: the scene registry (xml) loads after --help

    objs = scene_spec(scene).objects
    blocks = [o.color for o in objs if o.kind == "block"]
    plates = [o.color for o in objs if o.kind == "plate"]
    cups = [o.color for o in objs if o.kind == "cup"]
    out = [f"put the {b} block on the {p} plate" for b in blocks for p in plates]
    out += [f"stack the {a} cup into the {b} cup" for a in cups for b in cups if a != b]
    if any(o.kind == "basket" for o in objs):
        out += [f"put the {b} block in the basket" for b in blocks]
    return out


def select_instructions(spec: str, scene: str) -> list[str]:
    """--instructions: "all" or "A; B; ..." -> the list, each parsed against the scene's objects (ValueError naming
    the problem: none given, or one the scene's task checker cannot check)."""
    from sim_mocks.scenes.registry import scene_spec  # fast start: the scene registry (xml) loads after --help
    from sim_mocks.tasks import UnknownTaskError, parse_instruction  # fast start: likewise

    if spec.strip() == "all":
        instructions = all_instructions(scene)
    else:
        instructions = [s.strip() for s in spec.split(";") if s.strip()]
    if not instructions:
        raise ValueError("--instructions: none given")
    names = tuple(o.name for o in scene_spec(scene).objects)
    for ins in instructions:
        try:
            parse_instruction(ins, names)
        except UnknownTaskError as e:
            raise ValueError(str(e)) from None
    return instructions


# how a session may end without a fault: its task verdict (done / not done in time)
VERDICT_CODES = (0, 4)  # runtime.contracts.exit_codes.ExitCode.TASK_DONE, TASK_FAILED


def report_faults(rows: list[dict]) -> int:
    """Say, on stderr, the attempts that ended by a fault (a policy error, a safety stop: exit code other than the
    task verdict) rather than by the task check, so a broken setup is never read as a low success rate. Returns
    how many there were."""
    import sys
    from collections import Counter

    faults = [r for r in rows if r.get("exit_code", 0) not in VERDICT_CODES]
    if faults:
        print(f"WARNING: {len(faults)} of {len(rows)} attempts ended by a fault, not by the task check:",
              file=sys.stderr)
        for reason, n in Counter(r["end"] for r in faults).most_common(5):
            print(f"  {n:4d} x {reason}", file=sys.stderr)
    return len(faults)
