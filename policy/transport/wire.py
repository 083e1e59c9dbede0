"""Binary request / reply payloads between a policy client and `cogact-serve` (no pickle, no JSON for arrays).

All integers and floats little-endian. Times are each side's own `time.monotonic()` seconds: the client's clock
only travels to be echoed back, and the server's receive / send stamps are only ever subtracted from each other.

Request (client -> server), header `<4sBBBBQddHHHHHI` (46 bytes), then the variable parts in this order:
    magic        4s   b"CGQ1"
    version      u8   1
    flags        u8   bit 0: also return the normalized chunk
    encoding     u8   0 = raw RGB (H*W*3 bytes), 1 = JPEG
    reserved     u8   0
    request_id   u64  the client's id for this request (never reused by one client)
    client_send  f64  client clock at sending (echoed in the reply)
    obs_age_s    f64  age of the image at sending (client clock): the server stamps t_obs = t_recv - obs_age_s
    width        u16
    height       u16
    instr_len    u16  bytes of UTF-8 instruction
    key_len      u16  bytes of UTF-8 unnorm_key (0 = the policy's only / default key)
    options_len  u16  bytes of a UTF-8 JSON object of scalar options (0 = none)
    image_len    u32  bytes of image data
    instruction, unnorm_key, options, image

Reply (server -> client), header `<4sBBBBQdddfHHHH` (52 bytes), then:
    magic        4s   b"CGA1"
    version      u8   1
    status       u8   Status below
    flags        u8   bit 0: a normalized chunk follows the actions
    reserved     u8   0
    request_id   u64  copied from the request
    client_send  f64  copied from the request
    server_recv  f64  server clock when the request arrived
    server_send  f64  server clock when the reply was sent
    infer_ms     f32  time inside policy.predict
    rows, cols   u16  16, 7 for status OK, 0, 0 otherwise
    model_len    u16  bytes of UTF-8 model id
    error_len    u16  bytes of UTF-8 error text
    model_id, error, actions (rows*cols float32, row-major), [normalized (rows*cols float32)]

Every decode failure raises `WireDecodeError` naming the field and what was wrong. A JPEG is checked before it is
decoded: its frame header must give the declared width and height, it may not be bigger than its raw size plus
JPEG_SLACK_BYTES nor carry more than MAX_JPEG_SCANS scans (`check_jpeg_before_decoding`), so the work a request
costs is bounded by the size it declares (at most MAX_SIDE x MAX_SIDE).
"""

from __future__ import annotations

import enum
import json
import math
import struct
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from policy.transport.jpeg_header import JpegHeaderError, jpeg_frame_size, jpeg_scan_count
from runtime.contracts import ACTION_DIM, CHUNK_LENGTH

VERSION = 1
REQUEST_MAGIC = b"CGQ1"
REPLY_MAGIC = b"CGA1"
_REQ = struct.Struct("<4sBBBBQddHHHHHI")
_REP = struct.Struct("<4sBBBBQdddfHHHH")
FLAG_NORMALIZED = 0x01
RAW, JPEG = 0, 1
MAX_SIDE = 4096
MAX_TEXT = 4096
#: a JPEG may carry at most this many bytes over its raw RGB size (headers, tables: a few kB from cv2.imencode)
JPEG_SLACK_BYTES = 65536
#: progressive JPEGs carry about 10 scans; each scan is a decoding pass over the whole image
MAX_JPEG_SCANS = 32


class Status(enum.IntEnum):
    OK = 0
    BAD_REQUEST = 1  # the server could not decode the request
    POLICY_ERROR = 2  # policy.predict raised
    UNKNOWN_UNNORM_KEY = 3
    BAD_OUTPUT = 4  # the policy returned a chunk of the wrong shape or with non-finite values
    EXPIRED = 5  # the request waited in the server's queue longer than the client's deadline_s option
    BUSY = 6  # the server's queue was full: the request was answered at once, not queued


class WireDecodeError(ValueError):
    """A payload that is not a valid request / reply; `field` names the part that is wrong."""

    def __init__(self, field: str, detail: str) -> None:
        super().__init__(f"{field}: {detail}")
        self.field = field
        self.detail = detail


@dataclass(frozen=True)
class InferRequest:
    request_id: int
    image: np.ndarray  # H x W x 3 uint8 RGB (decoded)
    instruction: str
    unnorm_key: str | None = None
    client_send: float = 0.0
    obs_age_s: float = 0.0
    want_normalized: bool = False
    options: dict[str, Any] = field(default_factory=dict)
    encoding: int = RAW


@dataclass(frozen=True)
class InferReply:
    request_id: int
    status: Status
    client_send: float
    server_recv: float
    server_send: float
    infer_ms: float
    model_id: str
    actions: np.ndarray | None  # (16, 7) float32 when status is OK
    normalized: np.ndarray | None = None
    error: str = ""

    @property
    def server_ms(self) -> float:
        """Time the request spent inside the server (receive to send)."""
        return (self.server_send - self.server_recv) * 1e3


# ------------------------------------------------------------------------------------------------ request
def check_image(image: Any) -> np.ndarray:
    """`image` as a request can carry it: H x W x 3 uint8 RGB, 1..MAX_SIDE pixels per side; ValueError otherwise."""
    img = np.asarray(image)
    if img.dtype != np.uint8 or img.ndim != 3 or img.shape[2] != 3:
        raise ValueError(f"image must be H x W x 3 uint8 RGB, got shape {img.shape} dtype {img.dtype}")
    h, w = img.shape[:2]
    if not (0 < h <= MAX_SIDE and 0 < w <= MAX_SIDE):
        raise ValueError(f"image {w}x{h} is outside 1..{MAX_SIDE} pixels per side")
    return img


def encode_request(
    request_id: int,
    image: np.ndarray,
    instruction: str,
    unnorm_key: str | None = None,
    client_send: float = 0.0,
    obs_age_s: float = 0.0,
    want_normalized: bool = False,
    options: dict[str, Any] | None = None,
    jpeg_quality: int | None = None,
) -> bytes:
    img = check_image(image)
    h, w = img.shape[:2]
    if not 0 <= request_id < 2**64:
        raise ValueError(f"request_id must fit in 64 bits, got {request_id}")
    instr = instruction.encode()
    key = (unnorm_key or "").encode()
    opts = json.dumps(options, separators=(",", ":")).encode() if options else b""
    for name, b in (("instruction", instr), ("unnorm_key", key), ("options", opts)):
        if len(b) > MAX_TEXT:
            raise ValueError(f"{name} is {len(b)} bytes; at most {MAX_TEXT}")
    if jpeg_quality is None:
        encoding, data = RAW, np.ascontiguousarray(img).tobytes()
    else:
        import cv2

        ok, buf = cv2.imencode(".jpg", np.ascontiguousarray(img[:, :, ::-1]), [cv2.IMWRITE_JPEG_QUALITY, int(jpeg_quality)])
        if not ok:
            raise ValueError("JPEG encoding failed")
        encoding, data = JPEG, buf.tobytes()
    flags = FLAG_NORMALIZED if want_normalized else 0
    header = _REQ.pack(REQUEST_MAGIC, VERSION, flags, encoding, 0, request_id, float(client_send), float(obs_age_s),
                       w, h, len(instr), len(key), len(opts), len(data))
    return b"".join((header, instr, key, opts, data))


def _text(buf: memoryview, off: int, n: int, name: str) -> tuple[str, int]:
    if off + n > len(buf):
        raise WireDecodeError(name, f"needs {n} bytes at offset {off}, payload has {len(buf)}")
    try:
        return bytes(buf[off : off + n]).decode("utf-8"), off + n
    except UnicodeDecodeError as e:
        raise WireDecodeError(name, f"not UTF-8 ({e.reason})") from None


def _check_magic_version(magic: bytes, version: int, expected: bytes) -> None:
    if magic != expected:
        raise WireDecodeError("magic", f"expected {expected!r}, got {bytes(magic)!r}")
    if version != VERSION:
        raise WireDecodeError("version", f"this side speaks version {VERSION}, the payload is version {version}")


def _finite_time(value: float, name: str) -> float:
    if not math.isfinite(value):
        raise WireDecodeError(name, f"must be finite, got {value}")
    return value


def peek_request_ids(payload: bytes | memoryview) -> tuple[int, float] | None:
    """(request_id, client_send) from a request's header without decoding the rest; None if it is no request."""
    if len(payload) < _REQ.size:
        return None
    fields = _REQ.unpack_from(payload)
    magic, version, request_id, client_send = fields[0], fields[1], fields[5], fields[6]
    if magic != REQUEST_MAGIC or version != VERSION:
        return None
    return int(request_id), float(client_send)


def decode_request(payload: bytes | memoryview) -> InferRequest:
    buf = memoryview(payload)
    if len(buf) < _REQ.size:
        raise WireDecodeError("header", f"request needs at least {_REQ.size} bytes, got {len(buf)}")
    (magic, version, flags, encoding, _, rid, client_send, obs_age, w, h, n_instr, n_key, n_opt,
     n_img) = _REQ.unpack_from(buf)
    _check_magic_version(magic, version, REQUEST_MAGIC)
    _finite_time(client_send, "client_send")
    if not (math.isfinite(obs_age) and 0.0 <= obs_age < 3600.0):
        raise WireDecodeError("obs_age_s", f"must be finite and in [0, 3600) s, got {obs_age}")
    if not (0 < w <= MAX_SIDE and 0 < h <= MAX_SIDE):
        raise WireDecodeError("image", f"size {w}x{h} outside 1..{MAX_SIDE}")
    off = _REQ.size
    instruction, off = _text(buf, off, n_instr, "instruction")
    key, off = _text(buf, off, n_key, "unnorm_key")
    opt_text, off = _text(buf, off, n_opt, "options")
    options: dict[str, Any] = {}
    if opt_text:
        try:
            options = json.loads(opt_text)
        except json.JSONDecodeError as e:
            raise WireDecodeError("options", f"not JSON ({e.msg})") from None
        if not isinstance(options, dict) or not all(
                isinstance(v, (int, float, str, bool)) or v is None for v in options.values()):
            raise WireDecodeError("options", "must be a JSON object of scalars")
    if len(buf) - off != n_img:
        raise WireDecodeError("image", f"declared {n_img} bytes, payload carries {len(buf) - off}")
    data = buf[off:]
    if encoding == RAW:
        if n_img != w * h * 3:
            raise WireDecodeError("image", f"raw {w}x{h} RGB needs {w * h * 3} bytes, got {n_img}")
        image = np.frombuffer(data, dtype=np.uint8).reshape(h, w, 3).copy()  # writable, owns its memory
    elif encoding == JPEG:
        check_jpeg_before_decoding(data, w, h)
        import cv2

        bgr = cv2.imdecode(np.frombuffer(data, dtype=np.uint8), cv2.IMREAD_COLOR)
        if bgr is None or bgr.shape[:2] != (h, w):
            raise WireDecodeError("image", f"JPEG does not decode to the declared {w}x{h}")
        image = np.ascontiguousarray(bgr[:, :, ::-1])
    else:
        raise WireDecodeError("encoding", f"unknown image encoding {encoding} (0 raw, 1 JPEG)")
    return InferRequest(request_id=int(rid), image=image, instruction=instruction, unnorm_key=key or None,
                        client_send=float(client_send), obs_age_s=float(obs_age),
                        want_normalized=bool(flags & FLAG_NORMALIZED), options=options, encoding=int(encoding))


def check_jpeg_before_decoding(data: memoryview, w: int, h: int) -> None:
    """Refuse a JPEG whose frame header is not the declared w x h, or that is bigger or has more scans than an
    image of that size needs, before any decoding: the decoder's time and memory grow with the real size, not the
    declared one (policy/transport/jpeg_header.py)."""
    if len(data) > 3 * w * h + JPEG_SLACK_BYTES:
        raise WireDecodeError("image", f"a {w}x{h} JPEG of {len(data)} bytes is larger than its raw RGB size plus "
                                       f"{JPEG_SLACK_BYTES} bytes")
    try:
        jw, jh, components = jpeg_frame_size(data)
    except JpegHeaderError as e:
        raise WireDecodeError("image", f"JPEG header: {e}") from None
    if (jw, jh) != (w, h):
        raise WireDecodeError("image", f"JPEG header says {jw}x{jh}, the request declares {w}x{h}; not decoded")
    if components not in (1, 3):
        raise WireDecodeError("image", f"JPEG has {components} components (1 gray or 3 colour)")
    scans = jpeg_scan_count(data)
    if scans > MAX_JPEG_SCANS:
        raise WireDecodeError("image", f"JPEG has {scans} scans, at most {MAX_JPEG_SCANS}")


# ------------------------------------------------------------------------------------------------ reply
def encode_reply(
    request_id: int,
    status: Status,
    client_send: float,
    server_recv: float,
    server_send: float,
    infer_ms: float,
    model_id: str,
    actions: np.ndarray | None = None,
    normalized: np.ndarray | None = None,
    error: str = "",
) -> bytes:
    model = model_id.encode()[:MAX_TEXT]
    err = error.encode()[:MAX_TEXT]
    body = b""
    rows = cols = 0
    flags = 0
    if status == Status.OK:
        a = np.ascontiguousarray(actions, dtype="<f4")
        if a.shape != (CHUNK_LENGTH, ACTION_DIM):
            raise ValueError(f"an OK reply carries {CHUNK_LENGTH}x{ACTION_DIM} actions, got {a.shape}")
        rows, cols = a.shape
        body = a.tobytes()
        if normalized is not None:
            n = np.ascontiguousarray(normalized, dtype="<f4")
            if n.shape != a.shape:
                raise ValueError(f"normalized chunk must be {a.shape}, got {n.shape}")
            body += n.tobytes()
            flags |= FLAG_NORMALIZED
    header = _REP.pack(REPLY_MAGIC, VERSION, int(status), flags, 0, request_id, float(client_send),
                       float(server_recv), float(server_send), float(infer_ms), rows, cols, len(model), len(err))
    return b"".join((header, model, err, body))


def decode_reply(payload: bytes | memoryview) -> InferReply:
    buf = memoryview(payload)
    if len(buf) < _REP.size:
        raise WireDecodeError("header", f"reply needs at least {_REP.size} bytes, got {len(buf)}")
    (magic, version, status_code, flags, _, rid, client_send, s_recv, s_send, infer_ms, rows, cols, n_model,
     n_err) = _REP.unpack_from(buf)
    _check_magic_version(magic, version, REPLY_MAGIC)
    try:
        status = Status(status_code)
    except ValueError:
        raise WireDecodeError("status", f"unknown status code {status_code}") from None
    for name, v in (("client_send", client_send), ("server_recv", s_recv), ("server_send", s_send)):
        _finite_time(v, name)
    off = _REP.size
    model_id, off = _text(buf, off, n_model, "model_id")
    error, off = _text(buf, off, n_err, "error")
    actions = normalized = None
    if status == Status.OK:
        if (rows, cols) != (CHUNK_LENGTH, ACTION_DIM):
            raise WireDecodeError("actions", f"an OK reply carries {CHUNK_LENGTH}x{ACTION_DIM}, got {rows}x{cols}")
        n_arrays = 2 if flags & FLAG_NORMALIZED else 1
        need = rows * cols * 4 * n_arrays
        if len(buf) - off != need:
            raise WireDecodeError("actions", f"needs {need} bytes of float32, payload carries {len(buf) - off}")
        arrays = np.frombuffer(buf[off:], dtype="<f4").reshape(n_arrays, rows, cols).astype(np.float32)
        actions = arrays[0]
        normalized = arrays[1] if n_arrays == 2 else None
        if not np.isfinite(actions).all():
            raise WireDecodeError("actions", "contain non-finite values")
        if not math.isfinite(infer_ms) or infer_ms < 0:
            raise WireDecodeError("infer_ms", f"must be finite and >= 0, got {infer_ms}")
    elif len(buf) != off:
        raise WireDecodeError("actions", f"a {status.name} reply carries no arrays, got {len(buf) - off} extra bytes")
    return InferReply(request_id=int(rid), status=status, client_send=float(client_send), server_recv=float(s_recv),
                      server_send=float(s_send), infer_ms=float(infer_ms), model_id=model_id, actions=actions,
                      normalized=normalized, error=error)
