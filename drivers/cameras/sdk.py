"""Lazy import of optional camera SDKs, with one clear message when one is missing."""

from __future__ import annotations

import importlib
from types import ModuleType

from runtime.contracts.devices import DriverError

_INSTALL_HINT = {
    "pyrealsense2": "pip install 'cogact-robot[realsense]' (Intel RealSense SDK 2 Python wrapper)",
    "pyk4a": "pip install 'cogact-robot[kinect]' (needs the Azure Kinect Sensor SDK, libk4a, installed on the system)",
    "cv2": "pip install opencv-python-headless",
}


def import_sdk(module: str, camera_type: str) -> ModuleType:
    try:
        return importlib.import_module(module)
    except ImportError as e:
        raise DriverError(f"{camera_type} camera needs the {module!r} package, which is not importable ({e}); install it with: {_INSTALL_HINT.get(module, 'pip install ' + module)}") from None
