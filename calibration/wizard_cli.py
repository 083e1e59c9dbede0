"""`cogact-calibrate`: hand-eye calibration of a robot's camera, unattended or by hand.

    cogact-calibrate --robot realman                 # move through the poses, solve, write calibration.file
    cogact-calibrate --robot my_robot.yaml --manual  # jog / free-drive the arm, Enter per sample
    cogact-calibrate --robot realman_sim             # the same through the mock controller, board on the hand
    cogact-calibrate --robot franka_sim --out c.yaml # ... through franky-sim (the libfranka protocol)
    cogact-calibrate --robot realman --board-pdf board.pdf   # print the board named in calibration.board

Before starting: mount the board (calibration.board in the robot YAML: cols x rows squares, square and marker size
as measured on the print) rigidly on the gripper, and put the arm where the camera sees the whole board.

The arm moves under the same safety as a cogact-run session, built by the same steps (runtime/app.py): the
simulator process for sim profiles, with the board mounted on the hand (--charuco-board; realman_sim: the mock
Realman controller, franka_sim: franky-sim; frames over zenoh, the vendor protocol for the arm), the zenoh session,
the camera, the driver, the e-stop sources (the zenoh key estop.zenoh_key, keys e / space on a terminal, CAN), then
a ControlSession whose motion source is the wizard (calibration/session_agent.py) instead of the policy: watchdogs,
the overrun brake, driver loss and the brake on stop are the session's. --manual commands nothing and only reads the
arm.

Exit codes (runtime/contracts/exit_codes.py):
    0    calibration written
    1    calibration failed, or the link to the robot or camera was lost (the arm was braked or stopped by its
         controller); nothing written
    2    bad command line or robot YAML; nothing was started
    3    e-stop during the calibration: the arm stopped; nothing written (a reset does not resume it)
    130  SIGINT (Ctrl-C) or SIGTERM, also when started in the background: the arm braked to a stop; nothing written
"""

from __future__ import annotations

import argparse
import json
import signal
import sys
import threading
import traceback
from contextlib import ExitStack
from pathlib import Path

from calibration.board import BoardError, BoardSpec, write_pdf, write_png
from calibration.motion_link import ReadOnlyMotion
from runtime.child_process import watch_lifeline
from runtime.contracts.devices import DriverError
from runtime.contracts.exit_codes import ExitCode
from runtime.teardown_deadline import TeardownDeadline, dump_stacks_on_sigusr1, run_then_unwind


def _parser() -> argparse.ArgumentParser:
    ap = argparse.ArgumentParser(prog="cogact-calibrate", description=__doc__.split("\n\n")[0],
                                 formatter_class=argparse.RawDescriptionHelpFormatter, epilog=__doc__)
    ap.add_argument("--robot", required=True, help="shipped robot name or path to a robot YAML")
    ap.add_argument("--manual", action="store_true", help="jog / free-drive the arm yourself, Enter per sample")
    ap.add_argument("--no-progress", action="store_true", help="no progress bar over the poses")
    ap.add_argument("--poses", type=int, default=None, help="number of poses (default: calibration.poses)")
    ap.add_argument("--out", default=None, help="calibration file to write (default: calibration.file)")
    ap.add_argument("--force", action="store_true",
                    help="replace a better existing calibration, and write even a BAD one")
    ap.add_argument("--seed", type=int, default=None, help="sim profiles: the scene seed (default: sim.seed)")
    ap.add_argument("--sim-board", default=None, metavar="JSON",
                    help="sim profiles: the board the simulator mounts on the hand, if not the one calibration.board "
                         'names, e.g. \'{"cols": 7, "rows": 5, "square_m": 0.035, "marker_m": 0.026}\'')
    ap.add_argument("--estop-listen", default=None, metavar="ENDPOINT",
                    help="the e-stop's own zenoh endpoint (default: estop.listen in the robot YAML)")
    ap.add_argument("--board-pdf", default=None, help="write the board as a PDF at true scale and exit")
    ap.add_argument("--board-png", default=None, help="write the board as a 300 dpi PNG and exit")
    return ap


def _say(msg: str) -> None:
    from tqdm import tqdm

    tqdm.write(msg)  # above the pose progress bar while it is shown; a plain line otherwise
    sys.stdout.flush()


def _log(msg: str) -> None:
    print(f"cogact-calibrate: {msg}", file=sys.stderr, flush=True)


def _fail(msg: str, code: int = 1) -> int:
    _log(msg)
    return int(code)


def _sim_board(args, spec: BoardSpec) -> BoardSpec:
    if not args.sim_board:
        return spec
    try:
        d = {"dictionary": spec.dictionary, **json.loads(args.sim_board)}
        return BoardSpec.from_dict(d)
    except (ValueError, TypeError, KeyError, BoardError) as e:
        raise BoardError(f"--sim-board {args.sim_board!r}: {e}") from None


class _StartupInterrupted(Exception):
    pass


def _interrupt_startup(signum, _frame) -> None:
    raise _StartupInterrupted(signal.Signals(signum).name)


def main(argv: list[str] | None = None) -> int:
    watch_lifeline()  # when a test or a supervisor started this process: die with it
    dump_stacks_on_sigusr1()
    args = _parser().parse_args(argv)
    from runtime.config.load import ConfigError, load_robot_config  # fast start: pydantic loads after --help

    try:
        loaded = load_robot_config(args.robot)
    except ConfigError as e:
        return _fail(str(e), ExitCode.BAD_CONFIG)
    cfg = loaded.config
    try:
        spec = BoardSpec.from_config(cfg.calibration.board)
        sim_board = _sim_board(args, spec)
    except BoardError as e:
        return _fail(f"{loaded.path}: calibration.board: {e}", ExitCode.BAD_CONFIG)
    if args.board_pdf or args.board_png:
        for path, writer in ((args.board_pdf, write_pdf), (args.board_png, write_png)):
            if path:
                writer(path, spec)
                print(f"wrote {path}: {spec.describe()} (print at 100 % scale)")
        return 0
    if args.poses is not None and not 3 <= args.poses <= 100:
        return _fail(f"--poses {args.poses}: must be between 3 and 100 (12-20 recommended)", ExitCode.BAD_CONFIG)
    out = Path(args.out) if args.out else (loaded.resolve(cfg.calibration.file) if cfg.calibration.file else None)
    if out is None:
        return _fail(f"{loaded.path}: calibration.file is empty: pass --out FILE", ExitCode.BAD_CONFIG)

    # placo, pinocchio and zenoh: loaded once the YAML and the board are checked
    from runtime.app import LaunchError
    from runtime.sim_launcher import SimLaunchError  # zenoh: loaded once the YAML and the board are checked

    main_thread = threading.current_thread() is threading.main_thread()
    if main_thread:  # installed explicitly: a background start leaves SIGINT ignored
        old = {s: signal.signal(s, _interrupt_startup) for s in (signal.SIGINT, signal.SIGTERM)}
    def body(stack: ExitStack) -> int:
        try:
            return _calibrate(loaded, cfg, args, out, sim_board, stack)
        except (LaunchError, DriverError, SimLaunchError) as e:
            return _fail(f"error: {e}; nothing written")
        except (_StartupInterrupted, KeyboardInterrupt) as e:
            return _fail(f"interrupted ({e or 'SIGINT'}) while nothing was commanded; nothing written",
                         ExitCode.INTERRUPTED)

    try:  # the stack unwinds under a deadline: a teardown that hangs is reported and ends (runtime/teardown_deadline.py)
        return run_then_unwind(body, ExitCode.RUNTIME_ERROR, TeardownDeadline(log=_log))
    finally:
        if main_thread:
            for s, h in old.items():
                signal.signal(s, h)


def _calibrate(loaded, cfg, args, out: Path, sim_board: BoardSpec, stack: ExitStack) -> int:
    """Build the stack with runtime/app.py's steps (cogact-run's order), then run the wizard as the session's
    motion source (or, --manual, read the arm while the user moves it)."""
    # fast start: these load placo, pinocchio, zenoh and scipy.optimize (calibration.refine), which main() keeps
    # from loading until the YAML and the board are checked; runtime.app is already imported by then
    from calibration.wizard import CalibrationWizard, WizardError, WizardOptions
    from calibration.wizard_session import wizard_session  # likewise
    from runtime.app import (connect_driver, open_estop, open_transport, start_camera,  # likewise
                             start_estop_sources, start_simulator, stop_session_on_signals)
    from runtime.gripper import gripper_channel  # likewise
    from runtime.kinematics import ArmKinematics  # likewise

    options = WizardOptions(n_poses=args.poses or cfg.calibration.poses, settle_s=cfg.calibration.settle_s,
                            manual=args.manual, overwrite=args.force, progress=not args.no_progress)
    latch = None if args.manual else open_estop(cfg, loaded.resolve, args.estop_listen, stack, _log)  # first
    sim = None
    if cfg.sim is not None:
        sim = start_simulator(cfg, args.seed, ["--charuco-board", json.dumps(sim_board.to_dict())], stack, _log)
        _log(f"simulator pid {sim.proc.pid}: zenoh {sim.zenoh_endpoint}, sim state on {sim.state_key}")
    zsession = open_transport(cfg, sim, stack)
    camera, _first = start_camera(cfg, zsession, stack, _log, crop=False)  # the board may lie outside the crop
    kin = ArmKinematics.from_model(cfg.robot.model, cfg.robot.tcp_frame)
    if args.manual:
        driver = connect_driver(cfg, sim, stack, _log)
        wizard = CalibrationWizard(cfg, ReadOnlyMotion(driver), camera, kin, out, options, say=_say,
                                   input_stream=sys.stdin)
        try:
            wizard.run()
        except WizardError as e:
            return _fail(str(e))
        return 0

    def make_gripper(driver):
        gripper = gripper_channel(driver.gripper, lambda _e: None)  # the wizard never moves the gripper
        stack.callback(gripper.close)
        return gripper

    built = wizard_session(cfg, camera=camera, kinematics=kin, out_path=out, options=options, say=_say,
                           connect_driver=lambda: connect_driver(cfg, sim, stack, _log), make_gripper=make_gripper,
                           estop_latch=latch, sim=sim, zenoh=zsession)
    start_estop_sources(cfg, zsession, latch, stack, _log)
    stop_session_on_signals(built.session)
    if cfg.estop.zenoh_key:
        _log(f"e-stop: publish 'stop' on {cfg.estop.zenoh_key}; Ctrl-C or SIGTERM brakes and ends")
    outcome = built.run()
    return _report(outcome, built.agent, built.parts.motion, built.parts.driver)


def _still(driver) -> str:
    """The arm's measured joint speed after the session's stop (it ends only once the arm is still)."""
    import numpy as np

    try:
        dq = np.asarray(driver.read_state().dq, float)
    except DriverError as e:
        return f"the arm stopped (no state after the stop: {e})"
    return f"the arm stopped (joint speeds now <= {float(np.max(np.abs(dq))):.3f} rad/s)"


def _report(outcome, agent, motion, driver) -> int:
    from calibration.wizard import WizardError  # scipy.optimize (calibration.refine): loaded by _calibrate

    counts = motion.events.counts()
    _log(f"session ended: {outcome.reason} after {outcome.elapsed_s:.1f} s; control: {outcome.loop_summary}; "
         "safety events: " + (", ".join(f"{k} x{v}" for k, v in sorted(counts.items())) if counts else "none"))
    code = outcome.code
    if code == ExitCode.TASK_DONE and agent.result is not None:
        return 0
    if code == ExitCode.SAFETY_STOP:
        return _fail(f"{outcome.reason}: {_still(driver)}; no calibration written", ExitCode.SAFETY_STOP)
    if code == ExitCode.INTERRUPTED:
        return _fail(f"interrupted ({outcome.reason}): braked, {_still(driver)}; no calibration written",
                     ExitCode.INTERRUPTED)
    err = agent.error
    if err is not None and outcome.reason.startswith("calibration failed"):
        if not isinstance(err, (WizardError, DriverError)):  # a bug: show where
            traceback.print_exception(type(err), err, err.__traceback__, file=sys.stderr)
        return _fail(str(err))
    if outcome.reason.startswith("driver:"):
        return _fail(f"the link to the robot was lost ({outcome.reason}): the session stopped commanding and the "
                     "controller stops the arm; no calibration written", ExitCode.RUNTIME_ERROR)
    return _fail(f"the session ended before the calibration did ({outcome.reason}); no calibration written",
                 ExitCode.RUNTIME_ERROR)


if __name__ == "__main__":
    sys.exit(main())
