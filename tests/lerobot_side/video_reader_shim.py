"""lerobot 0.4.4's `video_backend="pyav"` decodes through `torchvision.io.VideoReader`, which torchvision removed
(0.29.1, the only torchvision that loads beside this project's torch 2.14.1, has none). Where it is missing, this
puts back a VideoReader with the same interface lerobot calls (constructor, `seek(ts, keyframes_only)`, iteration
yielding {"data": uint8 C x H x W tensor, "pts": seconds}, `container`), decoding with PyAV as torchvision's pyav
backend did. Everything else stays lerobot's own: which file and timestamps it asks for, the tolerance check, the
closest-frame choice and the conversion to float.

Imported by the lerobot-side scripts before lerobot (they run under .venv-lerobot/bin/python, never in the
project's environment)."""

from __future__ import annotations

import av
import torch
import torchvision.io


class PyAVVideoReader:
    def __init__(self, path: str, stream: str = "video") -> None:
        if stream != "video":
            raise ValueError(f"only the video stream is supported, not {stream!r}")
        self.container = av.open(str(path))
        self._stream = self.container.streams.video[0]
        self._frames = None

    def seek(self, time_s: float, keyframes_only: bool = False) -> "PyAVVideoReader":
        # PyAV seeks to the key frame at or before the time; decoding forward from there reaches every later frame
        offset = int(max(0.0, time_s) / self._stream.time_base)
        self.container.seek(offset, stream=self._stream, backward=True, any_frame=not keyframes_only)
        self._frames = None
        return self

    def __iter__(self):
        return self

    def __next__(self) -> dict:
        if self._frames is None:
            self._frames = self.container.decode(self._stream)
        frame = next(self._frames)  # StopIteration at the end of the stream
        data = torch.from_numpy(frame.to_ndarray(format="rgb24")).permute(2, 0, 1).contiguous()
        return {"data": data, "pts": float(frame.pts * self._stream.time_base)}


def install() -> None:
    if not hasattr(torchvision.io, "VideoReader"):
        torchvision.io.VideoReader = PyAVVideoReader


install()
