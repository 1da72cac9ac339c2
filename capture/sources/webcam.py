"""Webcam (or any OpenCV capture device) as a frame source.

``OpenCVCameraSource(0)`` opens ``cv2.VideoCapture(0)``; requested width/height/fps are asked
of the driver, which may pick others (the frames say what it chose). Intrinsics: the ones
given (scaled if the driver picked another resolution), else the default field of view
(:meth:`CameraIntrinsics.from_fov`, 60 degrees). Tests inject a fake through
``capture_factory``.
"""

from __future__ import annotations

import logging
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
        self._factory = capture_factory or cv2.VideoCapture
        self._cap: Any = None

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        cap = self._factory(self.index)
        if cap is None or not cap.isOpened():
            raise SourceError(f"{self.name}: could not open the camera (not connected, in use, "
                              f"or no permission)")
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
