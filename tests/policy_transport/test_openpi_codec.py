"""openpi's msgpack-with-numpy encoding (policy/transport/openpi_msgpack.py) and the observation / reply mapping onto
the policy server's wire format (policy/transport/openpi_obs.py), without any server."""

from __future__ import annotations

import msgpack
import numpy as np
import pytest

from policy.transport.openpi_msgpack import OpenpiDecodeError, packb, unpackb
from policy.transport.openpi_obs import IMAGE_KEYS, model_image_size, reply_message, request_from_obs
from policy.transport.wire import Status, decode_request, encode_reply

IMG = np.arange(24 * 32 * 3, dtype=np.uint8).reshape(24, 32, 3)


def test_arrays_and_scalars_round_trip_in_openpi_layout():
    value = {"a": np.arange(12, dtype="<f4").reshape(3, 4), "b": np.array([True, False]), "c": np.int64(-3),
             "d": np.float32(0.5), "e": {"nested": [np.zeros((0, 2), np.uint16), "text", b"raw"]}, "f": 1.5}
    out = unpackb(packb(value))
    np.testing.assert_array_equal(out["a"], value["a"])
    assert out["a"].dtype == np.dtype("<f4") and out["b"].dtype == bool
    assert out["c"] == -3 and type(out["c"]) is np.int64 and type(out["d"]) is np.float32
    assert out["e"]["nested"][0].shape == (0, 2) and out["e"]["nested"][1:] == ["text", b"raw"] and out["f"] == 1.5
    # the layout itself: bin keys, dtype.str, the shape as a list (what openpi-client's unpacker expects)
    raw = msgpack.unpackb(packb({"x": np.ones((2, 3), np.uint8)}), raw=False)["x"]
    assert raw == {b"__ndarray__": True, b"data": bytes([1] * 6), b"dtype": "|u1", b"shape": [2, 3]}
    raw = msgpack.unpackb(packb(np.float32(2.0)), raw=False)  # (np.float64 is a float: a plain msgpack float)
    assert raw == {b"__npgeneric__": True, b"data": 2.0, b"dtype": "<f4"}


def ndarray(data: bytes, dtype: str, shape: list) -> bytes:
    return msgpack.packb({b"__ndarray__": True, b"data": data, b"dtype": dtype, b"shape": shape}, use_bin_type=True)


@pytest.mark.parametrize("message, expected", [
    (ndarray(b"\0" * 8, "|O", [1]), "not a plain data type"),
    (ndarray(b"\0" * 8, "<c8", [1]), "not a plain data type"),
    (ndarray(b"\0" * 5, "<f4", [2]), "needs 8 bytes, the message carries 5"),
    (ndarray(b"\0" * 4, "<f4", [-1]), "non-negative integers"),
    (ndarray(b"\0" * 4, "no-such-type", [1]), "unknown numpy dtype"),
    (ndarray("text", "<f4", [1]), "data must be bin"),
    (msgpack.packb({b"__npgeneric__": True, b"data": "x", b"dtype": "<i4"}), "numpy scalar of dtype <i4"),
    (b"\xc1", "not a msgpack message"),
    (packb({"a": 1}) + b"\x00", "not a msgpack message"),
    (msgpack.packb({1: 2}), "not a msgpack message"),
])
def test_malformed_messages_are_refused_with_the_reason(message, expected):
    with pytest.raises(OpenpiDecodeError, match=expected):
        unpackb(message)


def test_object_arrays_are_not_sent():
    with pytest.raises(TypeError, match="plain data types"):
        packb({"x": np.array([object()])})


def test_an_observation_becomes_the_same_wire_request_a_zenoh_client_sends():
    obs = {"observation/wrist_image": np.zeros((8, 8, 3), np.uint8), "observation/state": np.zeros(8),
           "observation/image": IMG, "image": np.zeros((4, 4, 3), np.uint8), "prompt": "pick the cup",
           "unnorm_key": "bridge_orig", "cfg_scale": np.float32(2.0), "ddim_steps": 5}
    req = decode_request(request_from_obs(obs, 7))
    np.testing.assert_array_equal(req.image, IMG)  # the first of IMAGE_KEYS wins; the wrist image is ignored
    assert (req.instruction, req.unnorm_key, req.request_id) == ("pick the cup", "bridge_orig", 7)
    assert req.options == {"cfg_scale": 2.0, "ddim_steps": 5}
    for key in IMAGE_KEYS:
        assert decode_request(request_from_obs({key: IMG, "prompt": "x"}, 1)).image.shape == (24, 32, 3)


@pytest.mark.parametrize("obs, expected", [
    ([1, 2], "must be a map"),
    ({"prompt": "x", "observation/wrist_image": IMG}, "no image: send an H x W x 3 uint8 RGB array under one of "
                                                      "observation/image, image, observation/exterior_image_1_left"),
    ({"image": IMG}, "'prompt' must be the instruction as a string, got nothing"),
    ({"image": IMG, "prompt": 3}, "got int"),
    ({"image": b"jpeg bytes", "prompt": "x"}, "image: image must be an H x W x 3 uint8 RGB array, got bytes"),
    ({"image": IMG[:, :, :2], "prompt": "x"}, r"image: image must be H x W x 3 uint8 RGB, got shape \(24, 32, 2\)"),
    ({"observation/image": IMG.astype(np.float32), "prompt": "x"}, "observation/image: .* dtype float32"),
    ({"image": np.zeros((0, 4, 3), np.uint8), "prompt": "x"}, "outside 1..4096 pixels"),
    ({"image": IMG, "prompt": "x" * 5000}, "instruction is 5000 bytes; at most 4096"),
    ({"image": IMG, "prompt": "x", "unnorm_key": 5}, "'unnorm_key' must be a string"),
    ({"image": IMG, "prompt": "x", "cfg_scale": "high"}, "must be numbers"),
])
def test_bad_observations_say_what_is_wrong(obs, expected):
    with pytest.raises(ValueError, match=expected):
        request_from_obs(obs, 1)


def test_replies_become_an_actions_dict_or_an_error_text():
    a = np.arange(112, dtype=np.float32).reshape(16, 7)
    ok = unpackb(reply_message(encode_reply(1, Status.OK, 0.0, 10.0, 10.25, 200.0, "m", a)))
    np.testing.assert_array_equal(ok["actions"], a)
    assert ok["actions"].dtype == np.float32 and ok["model_id"] == "m"
    assert ok["server_timing"]["infer_ms"] == pytest.approx(200.0) and ok["server_timing"]["server_ms"] == 250.0
    err = reply_message(encode_reply(1, Status.UNKNOWN_UNNORM_KEY, 0.0, 0.0, 0.0, 0.0, "m", error="known: a, b"))
    assert err == "UNKNOWN_UNNORM_KEY: known: a, b"


def test_model_image_size_of_the_small_policy_and_of_a_policy_without_one():
    from policy.small_backbone import SmallPolicyConfig

    class Small:
        config = SmallPolicyConfig(image_size=96)

    assert model_image_size(Small()) == 96 and model_image_size(object()) is None
