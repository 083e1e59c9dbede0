"""`cogact-bench calibration`: hand-eye error versus number of poses, image noise and joint-encoder noise.

Synthetic but end-to-end: the real RM75-B forward kinematics (runtime/kinematics.py) puts a 7 x 5 ChArUco board
(35 mm squares) on the flange; a 640 x 480 camera (fy 615 px, the D435 colour stream) 0.65 m away looks at it.
Poses come from calibration/poses.py around the home pose, joints from damped least-squares IK (calibration/reach.py);
corners are projected with cv2.projectPoints, noised, and solved with the full pipeline (closed form -> refinement
-> report). Image noise is Gaussian on every corner (px); joint noise is Gaussian on every measured joint (rad)
before FK, as an encoder error would be. Each cell: median and p90 over seeds of |t_err| (mm) and angle (deg), and
the median of the report's predicted 1-sigma (Jacobian of the refinement; it sees image noise, not joint noise).

Baseline, on the same samples in the same run: OpenCV's `cv2.calibrateHandEye` with Tsai-Lenz (what most hand-eye
scripts call, closed form only); each row gives its median error and the ratio baseline / ours (above 1: ours is
more accurate).
"""

from __future__ import annotations

import argparse
import time

import numpy as np

from calibration.board import BoardSpec
from calibration.compute import CalibrationError, compute_calibration
from calibration.poses import board_visible, generate_poses
from calibration.solvers import closed_form_solutions, mount_poses
from calibration.reach import solve_ik_dls
from calibration.synthetic import SyntheticSetup, synthetic_samples
from calibration.transforms import make_T, pose_error
from runtime.robots.models import arm_spec


def _look_at_cv(eye: np.ndarray, target: np.ndarray) -> np.ndarray:
    z = target - eye
    z /= np.linalg.norm(z)
    x = np.cross(z, [0.0, 0.0, 1.0])
    x /= np.linalg.norm(x)
    return np.column_stack([x, np.cross(z, x), z])


def bench_setup(model: str = "rm75b"):
    from runtime.kinematics import ArmKinematics  # pinocchio: loaded once the command line is read

    kin = ArmKinematics.from_model(model)
    q_home = np.array(arm_spec(model).home_q)
    T_home = kin.fk(q_home)
    spec = BoardSpec(7, 5, 0.035, 0.026, "DICT_5X5_100")
    eye = np.array([0.95, 0.12, 0.42])
    board_centre_base = T_home[:3, 3] + np.array([0.06, 0.0, 0.0])
    R_cam = _look_at_cv(eye, board_centre_base)
    X = make_T(R_cam, eye)
    # board facing the camera at home (board z = camera z), centred 6 cm in front of the TCP towards the camera
    R_tcp_board = T_home[:3, :3].T @ R_cam
    centre_tcp = T_home[:3, :3].T @ (board_centre_base - T_home[:3, 3])
    Y = make_T(R_tcp_board, centre_tcp - R_tcp_board @ spec.center_m)
    K = np.array([[615.0, 0, 319.5], [0, 615.0, 239.5], [0, 0, 1.0]])
    setup = SyntheticSetup("eye_to_hand", X, Y, K, np.zeros(5), (640, 480), spec)
    return kin, q_home, T_home, setup


SOLVE_TIMES: list[float] = []  # seconds per compute_calibration call (closed form + refinement + report)


BASELINE_METHOD = "TSAI"


def baseline_solution(samples) -> np.ndarray | None:
    """T_base_cam from OpenCV's Tsai-Lenz closed form on the samples' FK poses and PnP board poses (None: failed)."""
    usable = [s for s in samples if s.detection.ok]
    P = mount_poses([s.T_base_tcp for s in usable], "eye_to_hand")
    return closed_form_solutions(P, [s.detection.T_cam_board for s in usable]).get(BASELINE_METHOD)


def run_case(kin, q_home, T_home, setup, n_poses, image_noise, joint_noise, seed) -> tuple[float, ...] | None:
    """(error mm, error deg, predicted 1-sigma mm, predicted 1-sigma deg, baseline mm, baseline deg) of one
    calibration, None if it failed."""
    rng = np.random.default_rng(seed)
    corners = setup.spec.corner_points()
    accept = lambda T: board_visible(T, setup.X, setup.Y, corners, setup.K, setup.image_size)  # noqa: E731
    pivot = setup.Y[:3, :3] @ setup.spec.center_m + setup.Y[:3, 3]
    # the pattern's phase is shifted per seed so that seeds see different pose sets
    T_start = T_home @ make_T(np.eye(3), rng.normal(0, 0.01, 3))
    poses = generate_poses(T_start, n_poses, [0.1, -0.5, 0.02], [0.8, 0.5, 0.8], pivot_tcp=pivot, accept=accept)
    joints, reached = [], []
    for T in poses:
        q = solve_ik_dls(kin, T, q_home)
        if q is not None:
            joints.append(q)
            reached.append(kin.fk(q))
    samples = synthetic_samples(setup, reached, image_noise_px=image_noise, rng=rng, fk=kin.fk, joints=joints,
                                joint_noise_rad=joint_noise)
    t0 = time.perf_counter()
    try:
        out = compute_calibration(samples, "eye_to_hand", setup.K, setup.dist, check_scale=False)
    except CalibrationError:
        return None
    SOLVE_TIMES.append(time.perf_counter() - t0)
    dt, dr = pose_error(out.X, setup.X)
    X_base = baseline_solution(samples)
    bt, br = (float("nan"), float("nan")) if X_base is None else pose_error(X_base, setup.X)
    return (dt * 1e3, float(np.rad2deg(dr)), out.report.uncertainty_mm, out.report.uncertainty_deg, bt * 1e3,
            float(np.rad2deg(br)))


def _ratio(baseline: float, ours: float) -> str:
    return f"x{baseline / ours:.1f}" if ours > 1e-6 else "  -"  # both exact without noise: no ratio


def _row(label: str, results: list[tuple[float, ...] | None]) -> str:
    ok = np.array([r for r in results if r is not None])
    fails = sum(r is None for r in results)
    if len(ok) == 0:
        return f"  {label:<18} all {len(results)} runs failed"
    t, r, st, sr, bt, br = (ok[:, i] for i in range(6))
    bt_med, br_med = float(np.nanmedian(bt)), float(np.nanmedian(br))
    return (f"  {label:<12} t_err median {np.median(t):5.2f} mm  p90 {np.percentile(t, 90):5.2f} mm   "
            f"rot median {np.median(r):5.3f} deg  p90 {np.percentile(r, 90):5.3f} deg   "
            f"predicted 1-sigma {np.median(st):5.2f} mm {np.median(sr):5.3f} deg   "
            f"| OpenCV {BASELINE_METHOD} {bt_med:6.2f} mm {br_med:5.3f} deg = {_ratio(bt_med, np.median(t))} / "
            f"{_ratio(br_med, np.median(r))} our error"
            + (f"   ({fails} failed)" if fails else ""))


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(prog="cogact-bench calibration", description=__doc__.splitlines()[0])
    ap.add_argument("--seeds", type=int, default=8)
    ap.add_argument("--model", default="rm75b", choices=["rm75b", "fr3", "panda"])
    args = ap.parse_args(argv)
    kin, q_home, T_home, setup = bench_setup(args.model)
    seeds = range(args.seeds)
    t0 = time.perf_counter()
    print(f"hand-eye calibration accuracy ({args.model}, eye_to_hand, {setup.spec.describe()}, "
          f"{args.seeds} seeds; camera-pose error vs truth)")
    print("versus number of poses (image noise 0.5 px, joint noise 1e-4 rad):")
    for n in (6, 10, 15, 20):
        print(_row(f"{n} poses", [run_case(kin, q_home, T_home, setup, n, 0.5, 1e-4, s) for s in seeds]))
    print("versus image noise (15 poses, joint noise 0):")
    for px in (0.0, 0.5, 1.0, 2.0):
        print(_row(f"{px:.1f} px", [run_case(kin, q_home, T_home, setup, 15, px, 0.0, s) for s in seeds]))
    print("versus joint-encoder noise (15 poses, image noise 0.5 px):")
    for jn in (0.0, 2e-4, 5e-4, 1e-3):
        print(_row(f"{jn:.0e} rad", [run_case(kin, q_home, T_home, setup, 15, 0.5, jn, s) for s in seeds]))
    st = np.array(SOLVE_TIMES) * 1e3
    print(f"solve time per calibration (closed form x7 + refinement + report, {len(st)} runs): median "
          f"{np.median(st):.0f} ms, p99 {np.percentile(st, 99):.0f} ms")
    print(f"total {time.perf_counter() - t0:.1f} s")
    return 0
