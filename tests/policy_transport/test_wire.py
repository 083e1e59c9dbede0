"""Wire format: round trips, and every kind of garbage rejected with the field named."""

from __future__ import annotations

import struct

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from policy.transport.wire import (
    InferReply,
    Status,
    WireDecodeError,
    decode_reply,
    decode_request,
    encode_reply,
    encode_request,
)

IMG = np.random.default_rng(0).integers(0, 256, (224, 224, 3), dtype=np.uint8)


def test_request_round_trip_raw():
    p = encode_request(42, IMG, "put the red block on the blue plate", "bridge_orig", client_send=12.5, obs_age_s=0.03,
                       want_normalized=True, options={"cfg_scale": 1.5})
    r = decode_request(p)
    assert r.request_id == 42 and r.instruction.startswith("put the red") and r.unnorm_key == "bridge_orig"
    assert r.client_send == 12.5 and r.obs_age_s == 0.03 and r.want_normalized and r.options == {"cfg_scale": 1.5}
    np.testing.assert_array_equal(r.image, IMG)
    assert len(p) < 224 * 224 * 3 + 200


def test_request_round_trip_jpeg_and_no_key():
    smooth = np.zeros((48, 64, 3), dtype=np.uint8)
    smooth[:, :32] = (200, 30, 30)
    r = decode_request(encode_request(1, smooth, "x", None, jpeg_quality=95))
    assert r.unnorm_key is None and r.image.shape == (48, 64, 3)
    assert np.abs(r.image.astype(int) - smooth.astype(int)).mean() < 3


def test_reply_round_trip_with_normalized():
    a = np.arange(112, dtype=np.float32).reshape(16, 7) / 7
    n = np.clip(a / 20, -1, 1)
    rep = decode_reply(encode_reply(7, Status.OK, 1.0, 2.0, 2.25, 200.0, "cogact-base", a, n))
    assert isinstance(rep, InferReply) and rep.request_id == 7 and rep.status is Status.OK
    np.testing.assert_array_equal(rep.actions, a)
    np.testing.assert_array_equal(rep.normalized, n)
    assert rep.model_id == "cogact-base" and rep.server_ms == pytest.approx(250.0)


def test_error_reply_round_trip():
    rep = decode_reply(encode_reply(3, Status.UNKNOWN_UNNORM_KEY, 0, 0, 0, 0, "m", error="unnorm_key 'x' unknown"))
    assert rep.status is Status.UNKNOWN_UNNORM_KEY and rep.actions is None and "unknown" in rep.error


def test_encode_refuses_bad_inputs():
    with pytest.raises(ValueError, match="uint8"):
        encode_request(1, IMG.astype(np.float32), "x")
    with pytest.raises(ValueError, match="16x7"):
        encode_reply(1, Status.OK, 0, 0, 0, 0, "m", np.zeros((15, 7)))


@pytest.mark.parametrize(
    "mutate, field",
    [
        (lambda p: p[:10], "header"),
        (lambda p: b"XXXX" + p[4:], "magic"),
        (lambda p: p[:4] + b"\x09" + p[5:], "version"),
        (lambda p: p[:-1], "image"),
        (lambda p: p + b"\x00", "image"),
        (lambda p: p[:6] + b"\x07" + p[7:], "encoding"),
    ],
)
def test_garbage_requests_are_typed(mutate, field):
    p = encode_request(5, IMG[:8, :8], "pick", "k")
    with pytest.raises(WireDecodeError) as e:
        decode_request(mutate(p))
    assert e.value.field == field


def test_request_with_bad_utf8_and_bad_options():
    p = bytearray(encode_request(5, IMG[:4, :4], "ab", "k"))
    p[46] = 0xFF  # first instruction byte
    with pytest.raises(WireDecodeError, match="instruction"):
        decode_request(bytes(p))
    p = encode_request(5, IMG[:4, :4], "ab", "k", options={"a": 1})
    p = p.replace(b'{"a":1}', b'[1,2,3]')
    with pytest.raises(WireDecodeError, match="options"):
        decode_request(p)


def test_garbage_replies_are_typed():
    good = encode_reply(7, Status.OK, 1.0, 2.0, 3.0, 4.0, "m", np.zeros((16, 7)))
    with pytest.raises(WireDecodeError, match="actions"):
        decode_reply(good[:-4])
    with pytest.raises(WireDecodeError, match="status"):
        decode_reply(good[:5] + b"\x63" + good[6:])
    nan = np.zeros((16, 7), dtype=np.float32)
    nan[2, 2] = np.inf
    with pytest.raises(WireDecodeError, match="non-finite"):
        decode_reply(encode_reply(7, Status.OK, 1.0, 2.0, 3.0, 4.0, "m", nan))
    # a header that claims 15 x 7
    hdr = struct.Struct("<4sBBBBQdddfHHHH")
    fields = list(hdr.unpack_from(good))
    fields[10] = 15
    with pytest.raises(WireDecodeError, match="16x7"):
        decode_reply(hdr.pack(*fields) + good[hdr.size:])


@settings(max_examples=200, deadline=None)
@given(st.binary(max_size=200))
def test_random_bytes_never_crash_the_decoders(data):
    for decode in (decode_request, decode_reply):
        try:
            decode(data)
        except WireDecodeError:
            pass
