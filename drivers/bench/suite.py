"""`cogact-bench drivers`: the Realman driver against the mock controller, then franky against franky-sim.

Each part lives next to its driver (drivers/bench/realman.py, drivers/bench/franka.py); `--only realman|franka`
runs one of them, and any other option is handed to both.
"""

from __future__ import annotations

import argparse
import importlib


def main(argv: list[str]) -> int:
    p = argparse.ArgumentParser(prog="cogact-bench drivers")
    p.add_argument("--only", choices=["realman", "franka"], default=None)
    args, rest = p.parse_known_args(argv)
    code = 0
    for name in ("realman", "franka"):
        if args.only not in (None, name):
            continue
        print(f"== {name} ==", flush=True)
        module = importlib.import_module(f"drivers.bench_{name}")
        code = max(code, int(module.main(rest) or 0))
    return code
