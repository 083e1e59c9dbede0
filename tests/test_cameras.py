"""Camera adapters: the SDK-backed ones fail clearly without their SDK; the MuJoCo one yields stamped frames."""

import sys
import time

import pytest

from drivers.cameras.factory import make_camera
from runtime.config.schema import CameraConfig
from runtime.contracts.devices import DriverError


@pytest.mark.parametrize(
    "camera_type, module, hint",
    [("realsense", "pyrealsense2", "cogact-robot\\[realsense\\]"), ("kinect", "pyk4a", "cogact-robot\\[kinect\\]")],
)
def test_missing_sdk_gives_install_hint(monkeypatch, camera_type, module, hint):
    monkeypatch.setitem(sys.modules, module, None)  # make the import fail even where the SDK is installed
    with pytest.raises(DriverError, match=f"needs the '{module}' package.*{hint}"):
        make_camera(CameraConfig(type=camera_type, height=720))


def test_uvc_without_device_fails_clearly():
    cam = make_camera(CameraConfig(type="uvc", source="/dev/does-not-exist"))
    with pytest.raises(DriverError, match="cannot open device"):
        cam.start()
    with pytest.raises(DriverError, match="no intrinsics"):
        cam.intrinsics()


def test_network_camera_needs_session_and_key():
    with pytest.raises(DriverError, match="zenoh session"):
        make_camera(CameraConfig(type="network", source="k"))
    with pytest.raises(DriverError, match="source must name"):
        make_camera(CameraConfig(type="network"), zenoh_session=object())


def test_mujoco_camera_frames_are_stamped_and_sized():
    from sim_mocks.world import SimWorld

    with SimWorld("franka_table", seed=0) as world:
        cam = make_camera(CameraConfig(type="mujoco", width=224, height=224, fps=20), sim_world=world)
        cam.start()
        try:
            t0 = time.monotonic()
            first = cam.read(timeout=5.0)
            time.sleep(0.15)
            later = cam.read()
            assert first.image.shape == (224, 224, 3) and first.image.std() > 1.0
            assert later.seq > first.seq and later.t > first.t >= t0 - 0.1
            intr = cam.intrinsics()
            assert (intr.width, intr.height) == (224, 224) and intr.fx > 0
        finally:
            cam.close()
