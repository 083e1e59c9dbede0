"""`cogact-report RECORDING [--out DIR] [--robot NAME_OR_PATH]`: the pictures of a recorded session.

RECORDING: a `cogact-run --record DIR` folder (its newest log), one log_XXXX folder, or a legacy log_XXXX.npz.
Writes tracking_error.png, joint_positions.png, joint_speeds.png, policy_timing.png, ensemble_weights.png,
safety_events.png and report.md (the index with the summary figures) into --out (default <log folder>/report/),
and prints the summary. Exit 0: written (an incomplete log too, with a warning); 1: the output folder cannot be
written; 2: RECORDING is not a recording, or a bad command line.
"""

from __future__ import annotations

import argparse
import sys


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="cogact-report", description="Pictures of a recorded cogact-run session: tracking error, joint positions and "
                                "speeds against their limits, policy latency and chunk age, ensemble weights, "
                                "safety events; report.md lists them with the summary figures.",
                                formatter_class=argparse.RawDescriptionHelpFormatter,
                                epilog="RECORDING: a --record folder (its newest log_XXXX), a log_XXXX folder or a "
                                       "legacy log_XXXX.npz.\nexit codes: 0 written, 1 output not writable, "
                                       "2 not a recording / bad arguments")
    p.add_argument("recording", metavar="RECORDING", help="what cogact-run --record wrote")
    p.add_argument("--out", metavar="DIR", default=None, help="where to write the pictures (default <log>/report/)")
    p.add_argument("--robot", metavar="NAME_OR_PATH", default=None,
                   help="robot YAML for the limits and ensemble settings when meta.json records none "
                        "(default: the robot meta.json names)")
    return p


def main(argv: list[str] | None = None) -> int:
    args = _parser().parse_args(argv)
    from runtime.report.builder import NotARecording, build_report  # torch (runtime.recorder): loaded after --help

    try:
        report = build_report(args.recording, args.out, args.robot)
    except NotARecording as e:
        print(f"cogact-report: {e}", file=sys.stderr)
        return 2
    except OSError as e:
        where = e.filename if e.filename else args.out
        print(f"cogact-report: cannot write the report to {where}: {e.strerror or e}", file=sys.stderr)
        return 1
    for line in report.summary_lines():
        print(line, file=sys.stderr if line.startswith("warning: ") else sys.stdout)
    return 0


if __name__ == "__main__":
    sys.exit(main())
