"""A JPEG's size is checked from its frame header before it is decoded: a request that declares 10 x 10 and carries a
bigger image is refused without decoding, and a flood of them does not stop the server answering a real request."""

from __future__ import annotations

import struct
import time

import cv2
import numpy as np
import pytest

from policy.transport.jpeg_header import JpegHeaderError, jpeg_frame_size, jpeg_scan_count
from policy.transport.wire import (
    _REQ,
    JPEG,
    MAX_JPEG_SCANS,
    REQUEST_MAGIC,
    VERSION,
    Status,
    WireDecodeError,
    decode_reply,
    decode_request,
    encode_request,
)


def jpeg(w: int, h: int, quality: int = 80, progressive: bool = False) -> bytes:
    yy, xx = np.mgrid[0:h, 0:w]
    img = np.stack([(xx * 255 // max(w - 1, 1)), (yy * 255 // max(h - 1, 1)), np.full_like(xx, 90)], -1)
    params = [cv2.IMWRITE_JPEG_QUALITY, quality] + ([cv2.IMWRITE_JPEG_PROGRESSIVE, 1] if progressive else [])
    ok, buf = cv2.imencode(".jpg", img.astype(np.uint8), params)
    assert ok
    return buf.tobytes()


def forged_request(data: bytes, w: int, h: int, rid: int = 1) -> bytes:
    """A well-formed request header declaring w x h around arbitrary JPEG bytes (what a hostile client sends)."""
    instr = b"put the red block on the blue plate"
    header = _REQ.pack(REQUEST_MAGIC, VERSION, 0, JPEG, 0, rid, time.monotonic(), 0.0, w, h, len(instr), 0, 0, len(data))
    return header + instr + data


@pytest.fixture
def no_decoding(monkeypatch):
    """Fail the test if anything reaches the JPEG decoder."""
    def refuse(*_a, **_k):
        raise AssertionError("cv2.imdecode was called")

    monkeypatch.setattr(cv2, "imdecode", refuse)


def test_frame_size_from_baseline_and_progressive_headers():
    assert jpeg_frame_size(jpeg(64, 48)) == (64, 48, 3)
    prog = jpeg(320, 200, progressive=True)
    assert jpeg_frame_size(prog) == (320, 200, 3)
    assert jpeg_scan_count(jpeg(64, 48)) == 1 and 1 < jpeg_scan_count(prog) <= MAX_JPEG_SCANS
    gray = cv2.imencode(".jpg", np.zeros((30, 40), np.uint8))[1].tobytes()
    assert jpeg_frame_size(gray) == (40, 30, 1)
    for bad, why in ((b"", "not a JPEG"), (b"\x89PNG\r\n\x1a\n" + b"\0" * 20, "not a JPEG"),
                     (b"\xff\xd8\xff\xda\x00\x02", "before any frame header"),
                     (b"\xff\xd8\xff\xe0\x01\x00JFIF", "claims 256 bytes"),
                     (jpeg(64, 48)[:20], "no frame header")):
        with pytest.raises(JpegHeaderError, match=why):
            jpeg_frame_size(bad)


def test_a_big_jpeg_declared_small_is_refused_without_decoding(no_decoding):
    big = jpeg(2000, 2000, quality=30)  # a real 2000 x 2000 JPEG, small on the wire
    assert len(big) < 3 * 10 * 10 + 65536
    with pytest.raises(WireDecodeError, match=r"JPEG header says 2000x2000, the request declares 10x10") as e:
        decode_request(forged_request(big, 10, 10))
    assert e.value.field == "image"
    # the same bytes with an 8000 x 8000 frame header patched in: refused the same way, still nothing decoded
    sof = big.index(b"\xff\xc0")
    patched = big[:sof + 5] + struct.pack(">HH", 8000, 8000) + big[sof + 9:]
    assert jpeg_frame_size(patched)[:2] == (8000, 8000)
    with pytest.raises(WireDecodeError, match="8000x8000"):
        decode_request(forged_request(patched, 10, 10))


def test_other_formats_oversized_and_many_scan_jpegs_are_refused(no_decoding):
    png = cv2.imencode(".png", np.zeros((10, 10, 3), np.uint8))[1].tobytes()  # PNG sent as "JPEG": cv2 would decode it
    with pytest.raises(WireDecodeError, match="not a JPEG"):
        decode_request(forged_request(png, 10, 10))
    padded = jpeg(10, 10) + b"\0" * 70000
    with pytest.raises(WireDecodeError, match="larger than its raw RGB size"):
        decode_request(forged_request(padded, 10, 10))
    small = jpeg(10, 10)
    many_scans = small[:-2] + b"\xff\xda\x00\x02" * (MAX_JPEG_SCANS + 1) + small[-2:]
    with pytest.raises(WireDecodeError, match=r"scans, at most"):
        decode_request(forged_request(many_scans, 10, 10))


def test_an_honest_jpeg_still_decodes():
    img = np.zeros((48, 64, 3), np.uint8)
    img[:, 32:] = (20, 180, 40)
    r = decode_request(encode_request(5, img, "x", jpeg_quality=90))
    assert r.image.shape == (48, 64, 3) and np.abs(r.image.astype(int) - img.astype(int)).mean() < 3
    prog = jpeg(320, 200, progressive=True)
    assert decode_request(forged_request(prog, 320, 200)).image.shape == (200, 320, 3)


class ConstantPolicy:
    model_id, action_frame, unnorm_keys = "constant", "base", ()

    def predict(self, image, instruction, unnorm_key=None):
        return np.full((16, 7), 0.1, np.float32), None


def test_a_flood_of_forged_jpegs_does_not_starve_a_real_request():
    """Ten forged requests queued ahead of a real one over zenoh: each is answered BAD_REQUEST at once (no decoding),
    and the real request is answered within its usual timeout."""
    from policy.transport.client import ZenohPolicyClient
    from policy.transport.keys import infer_key
    from policy.transport.server import PolicyServer
    from runtime.contracts import Observation
    from runtime.zenoh_session import free_tcp_port, open_session
    from tests.waiting import wait_for_server

    endpoint = f"tcp/127.0.0.1:{free_tcp_port()}"
    big = jpeg(2000, 2000, quality=30)
    with open_session(listen=[endpoint]) as s_server, PolicyServer(ConstantPolicy(), s_server, prefix="flood"):
        with ZenohPolicyClient(endpoint, prefix="flood", timeout=1.0) as client:
            wait_for_server(client)
            pending = [client.session.get(infer_key("flood"), payload=forged_request(big, 10, 10, rid=100 + i),
                                          timeout=5.0) for i in range(10)]
            t0 = time.monotonic()
            chunk = client.infer(Observation(image=np.zeros((224, 224, 3), np.uint8), t_obs=t0, instruction="x"))
            assert chunk.actions.shape == (16, 7) and time.monotonic() - t0 < 1.0
            for replies in pending:
                rep = [decode_reply(r.ok.payload.to_bytes()) for r in replies if r.ok is not None]
                assert len(rep) == 1 and rep[0].status is Status.BAD_REQUEST and "2000x2000" in rep[0].error
