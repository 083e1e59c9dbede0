"""The camera stream as an mp4 file, through PyAV (`av`): written one frame at a time, read back by timestamp.

Written: H.264 (libx264, which every LeRobot reader decodes: its pyav and torchcodec backends alike), frame i at
pts i in a 1/fps time base, so frame i's timestamp is exactly i / fps (what LeRobot asks the video for); yuv420p
(yuv444p where the width or height is odd, which 4:2:0 cannot hold), constant quality `crf`, a key frame at least
every `gop` frames, x264's `preset` (speed against size). The encoder runs on one thread: the recorder's writer
thread must not take the control loop's cores.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from fractions import Fraction
from pathlib import Path
from typing import Any

import numpy as np

from policy.lerobot_format.schema import LeRobotFormatError

CODEC = "libx264"
CRF = 18
GOP = 10
PRESET = "veryfast"  # the recorder's live sessions take "ultrafast": a third of the CPU for ~2x the bytes


class VideoWriter:
    """Frames in, an mp4 file out; `close()` flushes the encoder and the file (fsync)."""

    def __init__(self, path: "str | Path", fps: int, height: int, width: int, crf: int = CRF, gop: int = GOP,
                 preset: str = PRESET) -> None:
        import av

        self.path = Path(path)
        self.fps, self.height, self.width = int(fps), int(height), int(width)
        self.pix_fmt = "yuv420p" if height % 2 == 0 and width % 2 == 0 else "yuv444p"
        self._container = av.open(str(self.path), mode="w", format="mp4")
        try:
            stream = self._container.add_stream(CODEC, rate=self.fps, options={
                "crf": str(int(crf)), "g": str(int(gop)), "preset": preset, "threads": "1"})
            stream.width, stream.height, stream.pix_fmt = self.width, self.height, self.pix_fmt
            stream.time_base = Fraction(1, self.fps)
            stream.codec_context.time_base = Fraction(1, self.fps)
        except BaseException:
            self._container.close()
            raise
        self._stream = stream
        self.frames = 0
        self._closed = False

    def add(self, image: np.ndarray) -> None:
        import av

        if image.shape != (self.height, self.width, 3) or image.dtype != np.uint8:
            raise ValueError(f"frame {self.frames} is {image.shape} {image.dtype}, the video is "
                             f"({self.height}, {self.width}, 3) uint8")
        frame = av.VideoFrame.from_ndarray(np.ascontiguousarray(image), format="rgb24")
        frame.pts = self.frames
        frame.time_base = Fraction(1, self.fps)
        for packet in self._stream.encode(frame):
            self._container.mux(packet)
        self.frames += 1

    def close(self) -> None:
        if self._closed:
            return
        self._closed = True
        try:
            for packet in self._stream.encode(None):
                self._container.mux(packet)
        finally:
            self._container.close()

    def abort(self) -> None:
        """Close without caring whether the file is whole (it is about to be removed)."""
        if self._closed:
            return
        self._closed = True
        try:
            self._container.close()
        except Exception:  # noqa: BLE001 - a broken or full file is being thrown away anyway
            pass


def video_info(path: "str | Path") -> dict[str, Any]:
    """info.json's "info" of a video feature, from the file itself."""
    import av

    with av.open(str(path)) as c:
        s = c.streams.video[0]
        return {"video.height": int(s.height), "video.width": int(s.width),
                "video.codec": s.codec_context.codec.canonical_name,
                "video.pix_fmt": str(s.pix_fmt), "video.is_depth_map": False,
                "video.fps": int(round(float(s.average_rate or s.base_rate))), "video.channels": 3,
                "has_audio": len(c.streams.audio) > 0}


def frames_at(path: "str | Path", times_s: Sequence[float], tolerance_s: float) -> Iterator[np.ndarray]:
    """The frames shown at `times_s` (seconds in the file, ascending), as H x W x 3 uint8 RGB, one at a time: the
    decoded frame whose pts is nearest each time, which must lie within tolerance_s of it. Decodes forward from
    the key frame before the first time, so memory holds two frames."""
    import av

    times = [float(t) for t in times_s]
    if not times:
        return
    if any(b < a for a, b in zip(times, times[1:])):
        raise LeRobotFormatError(f"{path}: frame timestamps are not in order")
    try:
        container = av.open(str(path))
    except (OSError, av.error.FFmpegError) as e:
        raise LeRobotFormatError(f"{path}: cannot open the video ({e})") from None
    with container:
        stream = container.streams.video[0]
        tb = stream.time_base
        if times[0] > 0:
            container.seek(int(max(0.0, times[0] - tolerance_s) / tb), stream=stream, backward=True, any_frame=False)
        i = 0
        prev: tuple[float, Any] | None = None
        for frame in container.decode(stream):
            if frame.pts is None:
                continue
            t = float(frame.pts * tb)
            while i < len(times) and t >= times[i]:
                # the nearer of the frame before and this one
                best = (t, frame) if prev is None or abs(t - times[i]) <= abs(prev[0] - times[i]) else prev
                if abs(best[0] - times[i]) > tolerance_s:
                    raise LeRobotFormatError(f"{path}: no frame within {tolerance_s:g} s of {times[i]:.4f} s "
                                             f"(nearest at {best[0]:.4f} s)")
                yield best[1].to_ndarray(format="rgb24")
                i += 1
            if i == len(times):
                return
            prev = (t, frame)
        while i < len(times):  # past the last frame: it must still be within the tolerance
            if prev is None or abs(prev[0] - times[i]) > tolerance_s:
                end = "no frames" if prev is None else f"its last frame is at {prev[0]:.4f} s"
                raise LeRobotFormatError(f"{path}: no frame at {times[i]:.4f} s ({end})")
            yield prev[1].to_ndarray(format="rgb24")
            i += 1
