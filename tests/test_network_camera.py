"""The networked camera and the frame codec over a real zenoh link on loopback."""

import time

import numpy as np
import pytest

from drivers.cameras.frame_codec import FrameDecodeError, decode_frame, encode_frame
from drivers.cameras.network import FramePublisher, NetworkCamera
from runtime.contracts.devices import CameraIntrinsics, DriverError
from runtime.zenoh_session import free_tcp_port, open_session


def test_codec_round_trip_raw_and_jpeg():
    rng = np.random.default_rng(0)
    img = rng.integers(0, 255, size=(48, 64, 3), dtype=np.uint8)
    w = decode_frame(encode_frame(img, seq=7, age_s=0.012, serial="cam-1"))
    assert w.seq == 7 and w.serial == "cam-1" and abs(w.age_s - 0.012) < 1e-12
    np.testing.assert_array_equal(w.image, img)
    smooth = np.tile(np.linspace(0, 255, 64, dtype=np.uint8)[None, :, None], (48, 1, 3))
    j = decode_frame(encode_frame(smooth, 1, 0.0, jpeg_quality=95))
    assert j.image.shape == smooth.shape and np.abs(j.image.astype(int) - smooth).mean() < 3


@pytest.mark.parametrize(
    "payload", [b"", b"XXXX" + bytes(40), encode_frame(np.zeros((4, 4, 3), np.uint8), 1, 0.0)[:-5]]
)
def test_codec_rejects_garbage(payload):
    with pytest.raises(FrameDecodeError):
        decode_frame(payload)


@pytest.fixture
def sessions():
    port = free_tcp_port()
    a = open_session(listen=[f"tcp/127.0.0.1:{port}"])
    b = open_session(connect=[f"tcp/127.0.0.1:{port}"])
    time.sleep(0.3)
    yield a, b
    b.close()
    a.close()


def test_network_camera_receives_newest_frame_with_local_timestamp(sessions):
    pub_session, sub_session = sessions
    intr = CameraIntrinsics(64, 48, 50.0, 50.0, 32.0, 24.0)
    pub = FramePublisher(pub_session, "test/cam", intr, serial="sim-cam")
    cam = NetworkCamera(sub_session, "test/cam")
    cam.start()
    time.sleep(0.2)
    for i in range(3):
        t_capture = time.monotonic() - 0.05  # exposed 50 ms before sending
        pub.publish(np.full((48, 64, 3), i, np.uint8), t_capture)
        time.sleep(0.05)
    frame = cam.read(timeout=2.0)
    assert frame.seq == 3 and frame.image[0, 0, 0] == 2 and frame.camera_serial == "sim-cam"
    assert frame.t <= time.monotonic() - 0.05
    assert cam.intrinsics() == intr and cam.serial == "sim-cam"
    cam.close()
    pub.close()


def test_network_camera_times_out_with_clear_error(sessions):
    _, sub_session = sessions
    cam = NetworkCamera(sub_session, "test/nothing", info_timeout_s=0.3)
    cam.start()
    with pytest.raises(DriverError, match="no frame within"):
        cam.read(timeout=0.2)
    with pytest.raises(DriverError, match="no answer"):
        cam.intrinsics()
    cam.close()
