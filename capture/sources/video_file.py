"""A video file (anything OpenCV/FFmpeg decodes) as a frame source.

Two modes: ``realtime=True`` replays at the file's frame rate with read-latest semantics (a
slow consumer skips frames, as with a camera); ``realtime=False`` (default) decodes as fast
as the consumer takes frames and delivers every frame in order, none dropped (offline
processing). ``frames()`` is the same without a thread. ``loop=True`` restarts at the end.
Each frame's ``meta`` holds ``index`` (frame number in the file) and ``pos_ms``.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

import cv2

from capture.sources.base import EndOfStream, FrameSource, Grab, SourceError
from capture.sources.webcam import fit_intrinsics, to_bgr
from capture.types import CameraIntrinsics

#: Frame rate assumed when a file does not state one.
DEFAULT_FPS = 30.0


class VideoFileSource(FrameSource):
    """path: the video; realtime: pace at the file's fps (else lossless, as fast as possible);
    loop: restart at the end; fps: override the file's frame rate; intrinsics: known
    intrinsics (else the default 60 degree field of view)."""

    def __init__(self, path: str | Path, *, realtime: bool = False, loop: bool = False,
                 fps: float | None = None, intrinsics: CameraIntrinsics | None = None,
                 hfov_deg: float = 60.0, **kwargs: Any) -> None:
        super().__init__(f"video {path}", lossless=not realtime, **kwargs)
        self.path = Path(path)
        self.realtime = realtime
        self.loop = loop
        self._fps_override = fps
        self.fps = fps or DEFAULT_FPS
        self.hfov_deg = hfov_deg
        self._given = intrinsics
        self._intr: CameraIntrinsics | None = None
        self._cap: cv2.VideoCapture | None = None
        self._index = 0
        self.frame_count = 0

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        if not self.path.is_file():
            raise SourceError(f"{self.name}: no such file")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            raise SourceError(f"{self.name}: cannot be decoded (not a video, or codec missing)")
        file_fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = self._fps_override or (file_fps if file_fps and file_fps > 0 else DEFAULT_FPS)
        self.pace_fps = self.fps if self.realtime else None
        self.frame_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        w, h = int(cap.get(cv2.CAP_PROP_FRAME_WIDTH)), int(cap.get(cv2.CAP_PROP_FRAME_HEIGHT))
        self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg) if w and h else None
        self._cap = cap
        self._index = 0

    def _read(self) -> Grab | None:
        assert self._cap is not None
        pos_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
        ok, image = self._cap.read()
        if not ok:
            at_end = self.frame_count <= 0 or self._index >= self.frame_count - 1
            if not at_end:
                self._index += 1  # a broken frame in the middle: counted as a failure
                return None
            if not self.loop or self._index == 0:
                raise EndOfStream
            self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
            self._index = 0
            pos_ms = 0.0
            ok, image = self._cap.read()
            if not ok:
                raise EndOfStream
        image = to_bgr(image)
        h, w = image.shape[:2]
        if self._intr is None or (self._intr.width, self._intr.height) != (w, h):
            self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg)
        grab = Grab(image=image, meta={"index": self._index, "pos_ms": pos_ms})
        self._index += 1
        return grab

    def _close_backend(self) -> None:
        if self._cap is not None:
            self._cap.release()
            self._cap = None
