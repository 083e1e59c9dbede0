"""The unattended hand-eye calibration procedure (and its --manual variant).

Unattended: from the pose the arm is in (board in view), the wizard
  1. checks the board is seen at the start pose (else: stop, say why, write nothing);
  2. visits PROBE_POSES small tilts (+-12 deg about the TCP x and y axes) and solves a rough calibration from them;
  3. generates the remaining poses (calibration/poses.py: 25-40 deg tilts, small shifts, inside the YAML's workspace)
     keeping those where the rough calibration predicts the whole board in the image and facing the camera, the
     board's outline at least BOARD_TABLE_CLEARANCE_M above the table, and
     that a damped least-squares IK reaches inside the YAML's joint range (calibration/reach.py);
  4. at each pose: moves THROUGH THE RUNTIME'S MOTION STACK (MotionController: target limits, IK, safety-filter QP,
     ruckig, final guard) via a `WizardMotion` (calibration/motion_link.py): in cogact-calibrate that is the wizard
     as the motion source of a ControlSession (calibration/session_agent.py: the e-stop sources, watchdogs,
     driver-loss handling and brake on stop of cogact-run); waits for the arm to settle, takes a frame taken after
     that, detects the board, and records (TCP pose from the measured joints + FK, board pose from PnP);
     a pose the safety layer refuses (a blocking SafetyEvent) or does not reach in time is skipped with a message;
  5. returns to the start pose, solves, refines, reports and writes the calibration file.
Manual (--manual): the user jogs or free-drives the arm and presses Enter for each sample; nothing is commanded.

Motion goes as base-frame axis-angle deltas (one per policy period, below the YAML's per-step caps), exactly what
the runtime feeds the controller from a policy; the calibration is unknown yet, so the action frame is the base.
Time is the motion link's: the session's clock, monotonic (cogact-calibrate) or simulated (the tests), or for
--manual the wall clock of calibration/motion_link.py's ReadOnlyMotion.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO

import numpy as np

from calibration.board import BoardError, BoardSpec
from calibration.compute import CalibrationError, CalibrationOutcome, Sample, compute_calibration
from calibration.detect import BoardDetector
from calibration.intrinsics import IntrinsicsError, board_corners, estimate_intrinsics, resolve_intrinsics
from calibration.motion_link import WizardMotion
from calibration.poses import board_visible, generate_poses
from calibration.reach import reachability_check
from calibration.result_file import Calibration, CalibrationNotWritten, utc_now, write_calibration
from calibration.solvers import HandEyeError, mount_poses, solve_all
from calibration.transforms import make_T, pose_error, rotvec_of
from runtime.contracts import SafetyAction
from runtime.contracts.devices import Camera, CameraIntrinsics

PROBE_POSES = 4
PROBE_TILT_DEG = 12.0
#: events that refuse the motion outright: the target was clamped away from the pose, or the arm is braking / stopped
#: (every BRAKE / ESTOP / REJECT action counts too). Clamps that only slow the way there (IK best effort, filter
#: bounds, delta caps, target lead) do not: the pose is skipped if it is not reached in max_move_s, naming them.
BLOCKING_EVENTS = {"target_workspace", "target_table_plane", "filter_infeasible", "guard_violation", "guard_hold"}
BOARD_TABLE_CLEARANCE_M = 0.05  # keep the board's outline this far above the table plane
REACHED_M = 0.002
REACHED_RAD = np.deg2rad(0.3)


class WizardError(RuntimeError):
    """The calibration cannot go on; the message says why and what to do. No file was written."""


@dataclass
class WizardResult:
    outcome: CalibrationOutcome
    calibration: Calibration
    path: Path | None
    samples: list[Sample]
    skipped: list[str] = field(default_factory=list)


@dataclass
class WizardOptions:
    n_poses: int = 15
    settle_s: float = 0.5
    manual: bool = False
    max_move_s: float = 6.0
    overwrite: bool = False  # --force: replace a better calibration / write a bad one
    min_samples: int = 6
    progress: bool = False  # a progress bar over the poses (tqdm, on stderr): rate and time left


class CalibrationWizard:
    """`motion` moves and reads the arm: calibration/session_agent.py's SessionMotion (the wizard as a ControlSession's
    motion source; calibration/wizard_session.py builds it), or for --manual calibration/motion_link.py's
    ReadOnlyMotion (the user moves the arm; nothing is commanded)."""

    def __init__(
        self,
        cfg,
        motion: WizardMotion,
        camera: Camera,
        kinematics,
        out_path: str | Path | None,
        options: WizardOptions | None = None,
        say: Callable[[str], None] = print,
        input_stream: IO[str] | None = None,
        intrinsics: CameraIntrinsics | None = None,
    ) -> None:
        self.cfg = cfg
        self.camera = camera
        self.kin = kinematics
        self.out_path = Path(out_path) if out_path else None
        self.opt = options or WizardOptions(n_poses=cfg.calibration.poses, settle_s=cfg.calibration.settle_s)
        self.motion = motion
        self.say = say
        self.input = input_stream
        self.mode = cfg.calibration.mode
        try:
            self.spec = BoardSpec.from_config(cfg.calibration.board)
        except BoardError as e:
            raise WizardError(f"calibration.board: {e}") from None
        cam_cfg = cfg.cameras[0] if cfg.cameras else None
        self.intr = intrinsics or resolve_intrinsics(camera, cam_cfg)
        self.detector = self._detector(self.intr) if self.intr is not None else None
        self.samples: list[Sample] = []
        self.skipped: list[str] = []
        self.images: list[np.ndarray] = []
        self._bar = None  # the pose progress bar while an unattended run is under way

    # --------------------------------------------------------------------------------------------- detection
    def _detector(self, intr: CameraIntrinsics) -> BoardDetector:
        return BoardDetector(self.spec, intr.matrix(), np.array(intr.distortion, float))

    def _capture_and_detect(self, label: str, index: int, total: int) -> None:
        frame = self.motion.frame(self.camera, timeout=2.0)
        state = self.motion.state()
        q = np.asarray(state.q, float)
        T = self.kin.fk(q)
        if self.detector is None:  # intrinsics estimated at the end; keep the image
            self.images.append(frame.image)
            found = board_corners(frame.image, self.spec)
            ok = found is not None
            self.samples.append(Sample(q, T, None, label))  # type: ignore[arg-type]
            self.say(f"sample {index}/{total} ({label}): {'corners found' if ok else 'board NOT found'}")
            return
        det = self.detector.detect(frame.image)
        self.samples.append(Sample(q, T, det, label))
        if not det.ok:
            msg = f"sample {index}/{total} ({label}): board not detected: {det.reason}; skipped"
            self.skipped.append(msg)
            self.say(msg)
            return
        self.say(f"sample {index}/{total} ({label}): detection ok, {det.n_corners} corners, PnP RMS "
                 f"{det.rms_px:.2f} px{self._running_error()}")

    def _running_error(self) -> str:
        good = [s for s in self.samples if s.detection is not None and s.detection.ok]
        if len(good) < 3:
            return ""
        try:
            best = solve_all(mount_poses([s.T_base_tcp for s in good], self.mode),
                             [s.detection.T_cam_board for s in good])[0]
        except HandEyeError:
            return ""
        return (f"; running: {best.method} median residual {np.median(best.residual_m) * 1e3:.1f} mm / "
                f"{np.rad2deg(np.median(best.residual_rad)):.2f} deg over {len(good)} samples")

    # --------------------------------------------------------------------------------------------- motion
    def _blocking_since(self, n0: int) -> str | None:
        for e in self.motion.events_since(n0):
            if e.kind in BLOCKING_EVENTS or e.action in (SafetyAction.BRAKE, SafetyAction.ESTOP, SafetyAction.REJECT):
                return f"{e.layer or 'safety'}: {e.kind}: {e.detail}"
        return None

    def _recover(self) -> None:
        """After a refusal: let a brake finish (the controller re-anchors at the stopped pose)."""
        from runtime.motion.controller import Mode  # placo: --manual never loads the motion core

        m = self.motion
        t0 = m.now()
        while m.mode() is Mode.BRAKING and m.now() - t0 < 5.0:
            m.run_for(m.dt * 10)
        if m.mode() is Mode.STOPPED:
            raise WizardError(f"the safety layer stopped the arm ({m.reason()}); no calibration written")

    def move_to(self, T_goal: np.ndarray) -> str | None:
        """Drive the TCP to T_goal through the motion stack; None when reached and settled, else why not."""
        m = self.motion
        period = m.policy_period
        lim = self.cfg.limits
        max_t, max_r = 0.9 * lim.max_step_translation_m, 0.9 * lim.max_step_rotation_rad
        n0 = m.n_events()
        t_start = m.now()
        while True:
            now = m.now()
            if now - t_start > self.opt.max_move_s:
                kinds = sorted({e.kind for e in m.events_since(n0)} - {"delta_capped"})
                return (f"did not reach the pose in {self.opt.max_move_s:.0f} s"
                        + (f" (safety layer: {', '.join(kinds)})" if kinds else ""))
            p_t, R_t = m.target()
            dp = T_goal[:3, 3] - p_t
            w = rotvec_of(T_goal[:3, :3] @ R_t.T)
            if np.linalg.norm(dp) > 1e-5 or np.linalg.norm(w) > 1e-5:
                scale = min(1.0, max_t / max(np.linalg.norm(dp), 1e-12), max_r / max(np.linalg.norm(w), 1e-12))
                m.apply_action(np.concatenate([dp * scale, w * scale]))
            m.run_for(period)
            why = self._blocking_since(n0)
            if why is not None:
                self._recover()
                return why
            q = m.state().q
            dt_err, dr_err = pose_error(self.kin.fk(np.asarray(q)), T_goal)
            if dt_err < REACHED_M and dr_err < REACHED_RAD:
                break
        m.run_for(self.opt.settle_s)
        why = self._blocking_since(n0)
        if why is not None:
            self._recover()
        return why

    # --------------------------------------------------------------------------------------------- procedure
    def _probe_poses(self, T0: np.ndarray, reachable: Callable[[np.ndarray], bool]) -> list[np.ndarray]:
        """Small tilts about the TCP axes (x, y first, then z), the first PROBE_POSES the IK check accepts."""
        from scipy.spatial.transform import Rotation

        out = []
        for axis in ([1, 0, 0], [-1, 0, 0], [0, 1, 0], [0, -1, 0], [0, 0, 1], [0, 0, -1]):
            R = Rotation.from_rotvec(np.deg2rad(PROBE_TILT_DEG) * np.array(axis, float)).as_matrix()
            T = T0 @ make_T(R, np.zeros(3))
            if reachable(T):
                out.append(T)
            if len(out) == PROBE_POSES:
                break
        return out

    def _rough_visibility(self) -> tuple[Callable[[np.ndarray], bool] | None, np.ndarray | None]:
        good = [s for s in self.samples if s.detection is not None and s.detection.ok]
        if len(good) < 3 or self.intr is None:
            return None, None
        try:
            best = solve_all(mount_poses([s.T_base_tcp for s in good], self.mode),
                             [s.detection.T_cam_board for s in good])[0]
        except HandEyeError:
            return None, None
        corners = self.spec.corner_points()
        K = self.intr.matrix()
        size = (self.intr.width, self.intr.height)
        X, Y, mode = best.X, best.Y, self.mode

        w, h = self.spec.size_m
        outline = np.array([[0, 0, 0, 1], [w, 0, 0, 1], [w, h, 0, 1], [0, h, 0, 1]], float)
        floor = self.cfg.limits.table_height_m + BOARD_TABLE_CLEARANCE_M

        def visible(T: np.ndarray) -> bool:
            if mode == "eye_to_hand" and np.min((T @ Y @ outline.T)[2]) < floor:
                return False  # the board on the gripper would dip towards the table
            return board_visible(T, X, Y, corners, K, size, mode, margin_px=25.0, max_tilt_deg=55.0)

        pivot = Y[:3, :3] @ self.spec.center_m + Y[:3, 3] if mode == "eye_to_hand" else None
        return visible, pivot

    def _start_sample(self, total: int) -> None:
        """The first sample, at the pose the user left the arm in; without the board there, nothing can follow."""
        self._capture_and_detect("start", 1, total)
        s = self.samples[-1]
        if s.detection is None:  # intrinsics to be estimated: only the corners were looked for
            if board_corners(self.images[-1], self.spec) is None:
                raise WizardError(f"board not seen at the start pose ({self.spec.describe()}); nothing written")
            return
        det = s.detection
        if not det.ok and len(det.marker_ids) >= 4:
            raise WizardError(
                f"at the start pose the camera sees {len(det.marker_ids)} {self.spec.dictionary} markers but not "
                f"the board of calibration.board ({self.spec.describe()}): {det.reason}. Check calibration.board "
                "(cols, rows, dictionary) against the printed board; nothing written")
        if not det.ok:
            raise WizardError(f"board not seen at the start pose: {det.reason}. Move the arm so that the camera "
                              f"sees the whole board ({self.spec.describe()}) and start again; nothing written")

    def run(self) -> WizardResult:
        state = self.motion.state()
        T0 = self.kin.fk(np.asarray(state.q, float))
        self.say(f"calibrating {self.cfg.name} ({self.mode}) with {self.spec.describe()}")
        self._start_sample(self.opt.n_poses)
        if self.opt.manual:
            self._run_manual()
        else:
            self._run_unattended(T0, state)
        return self._finish()

    def start_motion(self, state) -> None:
        """The runtime's motion stack, holding the arm where `state` says it is (actions in the base frame)."""
        self.motion.begin(state)

    def _run_unattended(self, T0: np.ndarray, state) -> None:
        from tqdm import tqdm

        # the start pose is sample 1, taken already; messages go through self.say (the CLI's uses tqdm.write)
        with tqdm(total=self.opt.n_poses, initial=1, desc="hand-eye poses", unit="pose", dynamic_ncols=True,
                  disable=not self.opt.progress) as bar:
            self._bar = bar
            try:
                self._visit_all(T0, state)
            finally:
                self._bar = None

    def _visit_all(self, T0: np.ndarray, state) -> None:
        self.start_motion(state)
        n = self.opt.n_poses
        ws = self.cfg.limits.workspace
        index = 1
        lo, hi = self.cfg.joint_limits()
        reachable = reachability_check(self.kin, np.asarray(state.q, float), lo, hi)
        probes = self._probe_poses(T0, reachable)[: max(0, min(PROBE_POSES, n - 1))]
        for T in probes:
            index += 1
            self._visit(T, "probe", index, n)
        visible, pivot = self._rough_visibility()
        if visible is None:
            self.say("rough calibration from the probe poses failed; using the pose pattern without a view check")

        def accept(T: np.ndarray) -> bool:
            return (visible is None or visible(T)) and reachable(T)

        rest = generate_poses(T0, n - index, ws.min, ws.max, pivot_tcp=pivot, accept=accept)
        if len(rest) < n - index:
            self.say(f"only {len(rest)} more poses keep the board in view inside the workspace (wanted {n - index})")
        for T in rest:
            index += 1
            self._visit(T, "pose", index, n)
        why = self.move_to(T0)
        if why is not None:
            self.say(f"could not return to the start pose: {why}")

    def _visit(self, T: np.ndarray, label: str, index: int, total: int) -> None:
        why = self.move_to(T)
        if why is not None:
            msg = f"sample {index}/{total} ({label}): pose skipped: {why}"
            self.skipped.append(msg)
            self.say(msg)
        else:
            self._capture_and_detect(label, index, total)
        if self._bar is not None:
            usable = sum(1 for s in self.samples if s.detection is not None and s.detection.ok)
            self._bar.set_postfix(usable=usable, skipped=len(self.skipped), refresh=False)
            self._bar.update(1)

    def _run_manual(self) -> None:
        if self.input is None:
            raise WizardError("--manual needs an input stream (stdin)")
        n = self.opt.n_poses
        for index in range(2, n + 1):
            self.say(f"sample {index}/{n}: jog or free-drive the arm to a new pose (tilt the board 20-40 deg), "
                     "then press Enter; type q and Enter to finish")
            line = self.input.readline()
            if line == "" or line.strip().lower() in ("q", "quit"):
                break
            self._capture_and_detect("manual", index, n)

    def _finish(self) -> WizardResult:
        if self.detector is None:
            self._estimate_intrinsics_and_detect()
        usable = [s for s in self.samples if s.detection is not None and s.detection.ok]
        if len(usable) < self.opt.min_samples:
            raise WizardError(
                f"only {len(usable)} usable samples of {len(self.samples)} taken ({len(self.skipped)} skipped), "
                f"need at least {self.opt.min_samples} (12-20 recommended); no calibration written"
                + ("".join(f"\n  {s}" for s in self.skipped))
            )
        try:
            outcome = compute_calibration(usable, self.mode, self.intr.matrix(), np.array(self.intr.distortion, float),
                                          skipped=self.skipped)
        except CalibrationError as e:
            raise WizardError(f"{e}; no calibration written") from None
        rep = outcome.report
        self.say(rep.to_text())
        cal = Calibration(
            mode=self.mode, T_cam=outcome.X, created=utc_now(), camera_serial=getattr(self.camera, "serial", "") or "",
            robot=self.cfg.name, board=self.spec.to_dict(),
            intrinsics={"width": self.intr.width, "height": self.intr.height, "fx": self.intr.fx, "fy": self.intr.fy,
                        "cx": self.intr.cx, "cy": self.intr.cy, "distortion": list(self.intr.distortion)},
            method=outcome.method, errors=rep.errors_dict(), verdict=rep.verdict, n_samples=rep.n_samples,
            T_board=outcome.Y,
        )
        path = None
        if self.out_path is not None:
            if rep.verdict == "bad" and not self.opt.overwrite:
                raise WizardError("verdict BAD (" + "; ".join(rep.reasons) + "): calibration not written "
                                  "(--force writes it anyway)")
            self.motion.check()  # the session ended under us (e-stop, a signal, a lost link): write nothing
            try:
                path = write_calibration(self.out_path, cal, overwrite_worse=self.opt.overwrite,
                                         stale_after_hours=self.cfg.calibration.max_age_hours)
            except CalibrationNotWritten as e:
                raise WizardError(str(e)) from None
            self.say(f"calibration written to {path}")
        return WizardResult(outcome, cal, path, self.samples, self.skipped)

    def _estimate_intrinsics_and_detect(self) -> None:
        views = [v for v in (board_corners(im, self.spec) for im in self.images) if v is not None]
        h, w = self.images[0].shape[:2]
        try:
            self.intr, rms = estimate_intrinsics(views, (w, h))
        except IntrinsicsError as e:
            raise WizardError(f"{e}; no calibration written") from None
        self.say(f"intrinsics estimated from {len(views)} views: fx {self.intr.fx:.1f} fy {self.intr.fy:.1f} "
                 f"cx {self.intr.cx:.1f} cy {self.intr.cy:.1f} (RMS {rms:.2f} px)")
        self.detector = self._detector(self.intr)
        for k, (s, im) in enumerate(zip(self.samples, self.images)):
            det = self.detector.detect(im)
            self.samples[k] = Sample(s.q, s.T_base_tcp, det, s.label)
            if not det.ok:
                self.skipped.append(f"sample {k + 1} ({s.label}): board not detected: {det.reason}")
