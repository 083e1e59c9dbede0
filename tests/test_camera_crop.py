"""cameras[i].crop: the square of the frame the policy sees, in real time (CroppedCamera over any camera) and on
simulated time (SimTimeCamera renders the whole frame at the policy's scale and crops the same square)."""

from __future__ import annotations

import numpy as np
import pytest

from drivers.cameras.crop import CroppedCamera, crop_image, cropped_intrinsics
from runtime.contracts import CameraFrame
from runtime.contracts.devices import Camera, CameraIntrinsics, DriverError
from runtime.sim_time.camera import crop_render_plan

K = CameraIntrinsics(640, 576, 452.0, 451.0, 319.5, 287.5)


class FrameSource(Camera):
    def __init__(self, image: np.ndarray) -> None:
        self.image, self.seq, self.started, self.closed = image, 0, False, False
        self.serial = "src"

    def start(self) -> None:
        self.started = True

    def read(self, timeout: float = 1.0) -> CameraFrame:
        self.seq += 1
        return CameraFrame(self.image, t=1.5, seq=self.seq, camera_serial=self.serial)

    def intrinsics(self) -> CameraIntrinsics:
        return K

    def close(self) -> None:
        self.closed = True


def _pixels(h: int = 576, w: int = 640) -> np.ndarray:
    return np.random.default_rng(0).integers(0, 256, (h, w, 3), dtype=np.uint8)


def test_cropped_camera_hands_out_the_square_with_the_frame_stamp():
    img = _pixels()
    cam = CroppedCamera(FrameSource(img), (120, 184, 352), "kinect")
    cam.start()
    f = cam.read()
    assert f.image.shape == (352, 352, 3) and f.image.flags["C_CONTIGUOUS"]
    assert np.array_equal(f.image, img[184:536, 120:472])
    assert (f.t, f.seq, f.camera_serial) == (1.5, 1, "src")
    assert np.array_equal(cam.latest().image, f.image)
    cam.close()
    assert cam.camera.started and cam.camera.closed


def test_a_crop_is_a_pinhole_camera_with_the_principal_point_moved():
    k = CroppedCamera(FrameSource(_pixels()), (120, 184, 352)).intrinsics()
    assert (k.width, k.height, k.fx, k.fy) == (352, 352, 452.0, 451.0)
    assert (k.cx, k.cy) == (319.5 - 120, 287.5 - 184)
    # a point projects to the same pixel, less the box's corner
    p = np.array([0.05, -0.02, 0.9])
    u, v = K.fx * p[0] / p[2] + K.cx, K.fy * p[1] / p[2] + K.cy
    assert (k.fx * p[0] / p[2] + k.cx, k.fy * p[1] / p[2] + k.cy) == pytest.approx((u - 120, v - 184))
    # scaled by s as well: pixel centres map as (u + 0.5) s - 0.5
    ks = cropped_intrinsics(K, (120, 184, 352), scale=128 / 352)
    assert ks.width == 128 and ks.fx * p[0] / p[2] + ks.cx == pytest.approx((u - 120 + 0.5) * 128 / 352 - 0.5)


def test_a_frame_smaller_than_the_crop_is_a_driver_error_naming_the_camera():
    cam = CroppedCamera(FrameSource(_pixels(480, 640)), (120, 184, 352), "kinect")
    with pytest.raises(DriverError, match=r"camera 'kinect': crop \[120, 184, 352\] reaches past the 640x480 frame"):
        cam.read()
    with pytest.raises(ValueError, match="crop must be"):
        CroppedCamera(FrameSource(_pixels()), (-1, 0, 10))
    with pytest.raises(DriverError, match="past the 8x8"):
        crop_image(np.zeros((8, 8, 3), np.uint8), (0, 0, 9))


def test_the_render_plan_scales_the_frame_and_the_box_to_the_policy_size():
    w, h, box = crop_render_plan(640, 576, (120, 184, 352), 128)
    assert (w, h) == (round(640 * 128 / 352), round(576 * 128 / 352)) and box[2] == 128
    assert box == (round(120 * 128 / 352), round(184 * 128 / 352), 128)
    assert box[0] + 128 <= w and box[1] + 128 <= h
    # a box at the frame's far corner never rounds out of the render
    w, h, box = crop_render_plan(641, 577, (289, 225, 352), 128)
    assert box[0] + 128 <= w and box[1] + 128 <= h


def test_sim_time_camera_crops_the_same_square_of_its_render():
    from runtime.sim_time.camera import SimTimeCamera, resolve_image
    from sim_mocks.world import SimWorld

    with SimWorld("franka_table", seed=0) as world:
        w, h, box = crop_render_plan(640, 576, (120, 184, 352), 96)
        full = SimTimeCamera(world, w, h, lambda: 0.0)
        cropped = SimTimeCamera(world, w, h, lambda: 0.0, crop=box)
        try:
            whole = resolve_image(full.grab().image)
            part = resolve_image(cropped.grab().image)
            left, top, side = box
            assert whole.shape == (h, w, 3) and part.shape == (96, 96, 3)
            assert np.array_equal(part, whole[top:top + side, left:left + side]) and part.std() > 1.0
            k = cropped.intrinsics()
            assert (k.width, k.height) == (96, 96) and k.cx == pytest.approx(full.intrinsics().cx - left)
        finally:
            full.close()
            cropped.close()
        with pytest.raises(DriverError, match="past"):
            SimTimeCamera(world, 100, 100, lambda: 0.0, crop=(10, 10, 96))


def test_the_runtime_launch_crops_the_yaml_camera(monkeypatch):
    from contextlib import ExitStack

    import runtime.app as app
    from runtime.config.load import load_robot_config

    cfg = load_robot_config("franka_sim").config
    cfg = cfg.model_copy(update={"cameras": [cfg.cameras[0].model_copy(update={"crop": (120, 184, 352)})]})
    source = FrameSource(_pixels())
    monkeypatch.setattr(app, "make_camera", lambda cam_cfg, zenoh_session=None: source)
    lines: list[str] = []
    with ExitStack() as stack:
        camera, first = app.start_camera(cfg, None, stack, lines.append)
        assert isinstance(camera, CroppedCamera) and first.image.shape == (352, 352, 3)
        assert np.array_equal(first.image, source.image[184:536, 120:472])
    assert source.closed and "352x352" in lines[0]


def test_sim_time_runs_frame_the_profile_crop_unless_told_the_whole_frame():
    from runtime.app import LaunchError
    from runtime.sim_time.session import SimTimeOptions, SimTimeRun

    run = SimTimeRun(SimTimeOptions(robot="franka_sim", width=128, height=128))
    cam = run.loaded.config.cameras[0]
    assert cam.crop is not None  # the shipped franka_sim profile crops its workspace
    assert (*run.render_size, run.render_crop) == (*crop_render_plan(cam.width, cam.height, cam.crop, 128)[:2],
                                                   crop_render_plan(cam.width, cam.height, cam.crop, 128)[2])
    whole = SimTimeRun(SimTimeOptions(robot="franka_sim", width=128, height=128, whole_frame=True))
    assert whole.render_crop is None and tuple(whole.render_size) == (128, 128)
    assert SimTimeRun(SimTimeOptions(robot="realman_sim", width=96, height=96)).render_crop is None
    with pytest.raises(LaunchError, match=r"cameras\[0\]\.crop is square"):
        SimTimeRun(SimTimeOptions(robot="franka_sim", width=128, height=96))
