"""msgpack with numpy arrays, as openpi's websocket protocol carries them (openpi-client's `msgpack_numpy`).

Every message is one msgpack value (strings as str, raw bytes as bin). numpy values travel as msgpack maps whose
keys are bin (bytes), never str:

    ndarray        {b"__ndarray__": True, b"data": bin (C-order bytes), b"dtype": str (dtype.str, e.g. "|u1",
                    "<f4"), b"shape": array of ints}
    numpy scalar   {b"__npgeneric__": True, b"data": the value as a plain msgpack number / bool / str,
                    b"dtype": str}

Decoding turns such a map back into an array (read-only, viewing the message's bytes) or a numpy scalar; every other
map stays a dict. Only plain data types travel: bool, signed / unsigned integers, floats, byte and unicode strings.
Object, void (structured), complex and datetime dtypes are refused both ways, and an array whose shape does not
match its byte count is refused before numpy sees it. Any malformed message raises `OpenpiDecodeError` saying what
was wrong.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import msgpack
import numpy as np

NDARRAY, NPGENERIC = b"__ndarray__", b"__npgeneric__"
#: numpy dtype kinds that may travel: bool, int, uint, float, bytes, unicode
PLAIN_KINDS = "biufSU"


class OpenpiDecodeError(ValueError):
    """A message that is not valid msgpack, or carries a numpy value that cannot be rebuilt."""


def _plain_dtype(text: Any) -> np.dtype:
    if not isinstance(text, str):
        raise OpenpiDecodeError(f"numpy dtype must be a string such as '<f4', got {type(text).__name__}")
    try:
        dtype = np.dtype(text)
    except TypeError:
        raise OpenpiDecodeError(f"unknown numpy dtype {text!r}") from None
    if dtype.kind not in PLAIN_KINDS:
        raise OpenpiDecodeError(f"numpy dtype {text!r} is not a plain data type (bool, int, float, string)")
    return dtype


def _shape(value: Any) -> tuple[int, ...]:
    if not isinstance(value, Sequence) or not all(isinstance(n, int) and n >= 0 for n in value):
        raise OpenpiDecodeError(f"ndarray shape must be a list of non-negative integers, got {value!r}")
    return tuple(value)


def _decode_numpy(obj: dict[Any, Any]) -> Any:
    if NDARRAY in obj:
        data, dtype, shape = obj.get(b"data"), _plain_dtype(obj.get(b"dtype")), _shape(obj.get(b"shape"))
        if not isinstance(data, bytes):
            raise OpenpiDecodeError(f"ndarray data must be bin, got {type(data).__name__}")
        if math.prod(shape) * dtype.itemsize != len(data):
            raise OpenpiDecodeError(f"ndarray of shape {list(shape)} and dtype {dtype.str} needs "
                                    f"{math.prod(shape) * dtype.itemsize} bytes, the message carries {len(data)}")
        return np.frombuffer(data, dtype=dtype).reshape(shape)
    if NPGENERIC in obj:
        dtype = _plain_dtype(obj.get(b"dtype"))
        try:
            return dtype.type(obj.get(b"data"))
        except (TypeError, ValueError, OverflowError) as e:
            raise OpenpiDecodeError(f"numpy scalar of dtype {dtype.str}: {e}") from None
    return obj


def _encode_numpy(obj: Any) -> Any:
    if isinstance(obj, np.ndarray):
        if obj.dtype.kind not in PLAIN_KINDS:
            raise TypeError(f"cannot send an array of dtype {obj.dtype} (plain data types only)")
        return {NDARRAY: True, b"data": np.ascontiguousarray(obj).tobytes(), b"dtype": obj.dtype.str,
                b"shape": list(obj.shape)}
    if isinstance(obj, np.generic):
        if obj.dtype.kind not in PLAIN_KINDS:
            raise TypeError(f"cannot send a numpy scalar of dtype {obj.dtype} (plain data types only)")
        return {NPGENERIC: True, b"data": obj.item(), b"dtype": obj.dtype.str}
    raise TypeError(f"cannot send a {type(obj).__name__} over msgpack")


def packb(obj: Any) -> bytes:
    """One message: `obj` (dicts, lists, str, bytes, numbers, numpy arrays and scalars) as msgpack bytes."""
    return msgpack.packb(obj, default=_encode_numpy, use_bin_type=True)


def unpackb(data: bytes) -> Any:
    """The value of one message, numpy values rebuilt; raises OpenpiDecodeError for anything malformed."""
    try:
        return msgpack.unpackb(data, object_hook=_decode_numpy, raw=False)
    except OpenpiDecodeError:
        raise
    except (ValueError, TypeError, msgpack.UnpackException) as e:  # bad bytes, extra data, unhashable keys, depth
        raise OpenpiDecodeError(f"not a msgpack message ({type(e).__name__}: {e})") from None
