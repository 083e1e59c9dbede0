"""`cogact-bench SUITE [options]`: benchmark commands that print medians, p99 and ratios against a baseline.

Each suite lives in the bench folder of the package it measures (runtime/bench/, policy/bench/, drivers/bench/) or
in its bench.py (calibration/, sim_mocks/), and exposes `main(argv) -> int`; each prints its figures beside a
baseline measured in the same run, with the ratio. The machine's load is printed before and after every suite
(runtime/bench/machine.py).
"""

from __future__ import annotations

import importlib
import sys

from runtime.bench.machine import machine_line

SUITES: dict[str, tuple[str, str]] = {
    "control": ("runtime.bench.control", "motion core per-stage timing and loop deadline misses"),
    "policy": ("policy.bench.suite", "DiT-S/B/L chunk latency vs the reference sampler, small backbone end-to-end"),
    "runtime": ("runtime.bench.runtime_suite", "zenoh round trip, observation-to-command latency, deadline misses"),
    "drivers": ("drivers.bench.suite", "Realman command period/jitter against the mock, franky streaming latency"),
    "calibration": ("calibration.bench", "hand-eye error versus number of poses and image noise"),
    "sim": ("sim_mocks.bench", "MuJoCo scene step and render cost, kinematics wrapper cost"),
    "simtime": ("runtime.bench.simtime", "simulated-time session speed-up over real time, alone and in parallel"),
    "train": ("policy.bench.train", "small-model training samples/s, fp32 against bf16 autocast, same run"),
}


def _usage() -> str:
    lines = ["usage: cogact-bench SUITE [options]", "", "suites:"]
    lines += [f"  {name:<12} {desc}" for name, (_, desc) in SUITES.items()]
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    argv = list(sys.argv[1:] if argv is None else argv)
    if not argv or argv[0] in ("-h", "--help"):
        print(_usage())
        return 0 if argv else 2
    name, rest = argv[0], argv[1:]
    if name not in SUITES:
        print(f"cogact-bench: unknown suite {name!r}\n\n{_usage()}", file=sys.stderr)
        return 2
    module_name = SUITES[name][0]
    try:
        module = importlib.import_module(module_name)
    except ModuleNotFoundError as e:
        if e.name == module_name:
            print(f"cogact-bench {name}: not built yet ({module_name})", file=sys.stderr)
            return 3
        raise
    print(machine_line(f"before cogact-bench {name}"), flush=True)
    try:
        return int(module.main(rest) or 0)
    finally:
        print(machine_line(f"after cogact-bench {name}"), flush=True)


if __name__ == "__main__":
    sys.exit(main())
