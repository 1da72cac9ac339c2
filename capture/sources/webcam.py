"""Webcam (or any OpenCV capture device) as a frame source.

``OpenCVCameraSource(0)`` opens ``cv2.VideoCapture(0)``; requested width/height/fps are asked
of the driver, which may pick others (the frames say what it chose). Intrinsics: the ones
given (scaled if the driver picked another resolution), else the default field of view
(:meth:`CameraIntrinsics.from_fov`, 60 degrees). Tests inject a fake through
``capture_factory`` (or by replacing :func:`open_capture`).

A camera is a ``live`` source: when it cannot be opened or stops delivering (unplugged), the
capture stage reopens it with back-off. The open error says which of the usual causes it is
when the system tells (Linux: ``/dev/videoN`` missing = not plugged in, not readable = no
permission, else in use by another program).
"""

from __future__ import annotations

import logging
import os
import sys
from collections.abc import Callable
from typing import Any

import cv2
import numpy as np

from capture.sources.base import FrameSource, Grab, SourceError
from capture.types import CameraIntrinsics

log = logging.getLogger(__name__)


def fit_intrinsics(intr: CameraIntrinsics | None, width: int, height: int,
                   hfov_deg: float = 60.0) -> CameraIntrinsics:
    """Intrinsics for frames of (width, height): ``intr`` rescaled if it was stated for another
    size, or the default field of view when none are known."""
    if intr is None:
        return CameraIntrinsics.from_fov(width, height, hfov_deg)
    if (intr.width, intr.height) == (width, height):
        return intr
    sx, sy = width / intr.width, height / intr.height
    log.warning("intrinsics for %dx%d rescaled to frames of %dx%d", intr.width, intr.height,
                width, height)
    return CameraIntrinsics(intr.fx * sx, intr.fy * sy, (intr.cx + 0.5) * sx - 0.5,
                            (intr.cy + 0.5) * sy - 0.5, width, height, intr.dist)


_failed_before: set[int | str] = set()  # devices whose last open failed (retries are quiet)


def open_capture(index: int | str) -> Any:
    """The default capture object: ``cv2.VideoCapture(index)``. OpenCV's own warnings are
    shown for the first failed open of a device only: retries (the capture stage reopens a
    missing camera every few seconds) would repeat them, and our error says the same."""
    quiet = index in _failed_before
    level = cv2.utils.logging.getLogLevel()
    if quiet:
        cv2.utils.logging.setLogLevel(cv2.utils.logging.LOG_LEVEL_ERROR)
    try:
        cap = cv2.VideoCapture(index)
    finally:
        if quiet:
            cv2.utils.logging.setLogLevel(level)
    if cap.isOpened():
        _failed_before.discard(index)
    else:
        _failed_before.add(index)
    return cap


def why_not_open(index: int | str) -> str:
    """The likely reason camera ``index`` (an OpenCV index or a device path) did not open."""
    dev = f"/dev/video{index}" if isinstance(index, int) else str(index)
    if sys.platform.startswith("linux") and dev.startswith("/dev/"):
        if not os.path.exists(dev):
            return f"no such camera ({dev} does not exist): is it plugged in?"
        if not os.access(dev, os.R_OK | os.W_OK):
            return (f"no permission to open {dev} (add your user to the 'video' group, then "
                    "log in again)")
        return f"could not open {dev}: is another program using the camera?"
    return "could not open the camera (not connected, in use, or no permission)"


def to_bgr(image: np.ndarray) -> np.ndarray:
    """(H, W), (H, W, 1), (H, W, 3) or (H, W, 4) uint8 -> (H, W, 3) uint8 BGR."""
    if image.ndim == 2 or image.shape[2] == 1:
        return cv2.cvtColor(image, cv2.COLOR_GRAY2BGR)
    if image.shape[2] == 4:
        return cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return image


class OpenCVCameraSource(FrameSource):
    """A camera by OpenCV index (or device path / URL).

    index: ``cv2.VideoCapture`` argument; width, height, fps: requested from the driver;
    intrinsics: known intrinsics (else the default 60 degree field of view); capture_factory:
    callable making the capture object (default ``cv2.VideoCapture``); other keywords go to
    :class:`FrameSource` (max_consecutive_failures, join_timeout_s).
    """

    live = True

    def __init__(self, index: int | str = 0, *, width: int | None = None,
                 height: int | None = None, fps: float | None = None,
                 intrinsics: CameraIntrinsics | None = None, hfov_deg: float = 60.0,
                 capture_factory: Callable[[int | str], Any] | None = None,
                 **kwargs: Any) -> None:
        super().__init__(f"webcam {index}", **kwargs)
        self.index = index
        self.request = (width, height, fps)
        self.hfov_deg = hfov_deg
        self._given = intrinsics
        self._intr: CameraIntrinsics | None = None
        self._factory = capture_factory
        self._cap: Any = None

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        cap = (self._factory or open_capture)(self.index)
        if cap is None or not cap.isOpened():
            if cap is not None:
                cap.release()
            why = (why_not_open(self.index) if self._factory is None else
                   "could not open the camera (not connected, in use, or no permission)")
            raise SourceError(f"{self.name}: {why}")
        width, height, fps = self.request
        if width:
            cap.set(cv2.CAP_PROP_FRAME_WIDTH, width)
        if height:
            cap.set(cv2.CAP_PROP_FRAME_HEIGHT, height)
        if fps:
            cap.set(cv2.CAP_PROP_FPS, fps)
        self._cap = cap
        self._intr = None

    def _read(self) -> Grab | None:
        ok, image = self._cap.read()
        if not ok or image is None or image.size == 0:
            return None
        image = to_bgr(np.asarray(image))
        h, w = image.shape[:2]
        if self._intr is None or (self._intr.width, self._intr.height) != (w, h):
            self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg)
        return Grab(image=image)

    def _close_backend(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
