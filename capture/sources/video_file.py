"""A video file (anything OpenCV/FFmpeg decodes) as a frame source.

Two modes: ``realtime=True`` replays at the file's frame rate with read-latest semantics (a
slow consumer skips frames, as with a camera); ``realtime=False`` (default) decodes as fast
as the consumer takes frames and delivers every frame in order, none dropped (offline
processing). ``frames()`` is the same without a thread. ``loop=True`` restarts at the end.
Each frame's ``meta`` holds ``index`` (frame number in the file) and ``pos_ms``.

Bad files: opening decodes the first frame, so a missing, empty, corrupt, truncated or
unsupported file (or a text file named ``.mp4``) fails at ``open()`` with a
:class:`SourceError` naming the file and the reason. A frame that cannot be decoded later is
a failed read naming its index (counted, skipped); when the rest of the file cannot be
decoded (a file truncated or corrupt from some frame on) the stream ends there: the source's
``error`` says from which frame, and the frames before it were delivered.
"""

from __future__ import annotations

import logging
from pathlib import Path
from typing import Any

import cv2
import numpy as np

from capture.sources.base import EndOfStream, FrameSource, Grab, SourceError
from capture.sources.webcam import fit_intrinsics, to_bgr
from capture.types import CameraIntrinsics

#: Frame rate assumed when a file does not state one.
DEFAULT_FPS = 30.0
#: Extensions of the containers OpenCV's FFmpeg backend commonly reads (for messages only: a
#: decodable file opens whatever its name).
VIDEO_EXTS = (".mp4", ".m4v", ".mov", ".avi", ".mkv", ".webm", ".mpg", ".mpeg", ".wmv",
              ".flv", ".ogv", ".3gp", ".ts", ".mjpeg")
#: Failed reads in a row after which the rest of a file counts as undecodable.
MAX_BAD_RUN = 30
#: Undecodable frames at the very end that are not worth a warning: some containers (WebM,
#: MKV) only estimate their frame count from the duration, and may overstate it by a frame or
#: two.
END_SLACK = 2

log = logging.getLogger(__name__)


def _looks_like_text(head: bytes) -> bool:
    """True when the file's first bytes are printable UTF-8 text (not a video container)."""
    if not head:
        return False
    try:
        text = head.decode("utf-8")
    except UnicodeDecodeError:
        return False
    return all(c.isprintable() or c in "\r\n\t" for c in text)


def why_not_decodable(path: Path) -> str:
    """The reason a file OpenCV did not open is unusable, as specific as the bytes allow."""
    size = path.stat().st_size
    if size == 0:
        return "the file is empty (0 bytes)"
    with path.open("rb") as f:
        head = f.read(512)
    if _looks_like_text(head):
        return "it is a text file, not a video"
    ext = path.suffix.lower()
    if ext not in VIDEO_EXTS:
        return (f"not a video OpenCV/FFmpeg can decode (the extension {ext or '(none)'!r} is "
                f"not a video format; expected one of {' '.join(VIDEO_EXTS)})")
    return ("cannot be decoded: the file is corrupt or truncated (an .mp4 cut short loses "
            "its index), or its codec is missing")


class VideoFileSource(FrameSource):
    """path: the video; realtime: pace at the file's fps (else lossless, as fast as possible);
    loop: restart at the end; fps: override the file's frame rate; intrinsics: known
    intrinsics (else the default 60 degree field of view)."""

    def __init__(self, path: str | Path, *, realtime: bool = False, loop: bool = False,
                 fps: float | None = None, intrinsics: CameraIntrinsics | None = None,
                 hfov_deg: float = 60.0, **kwargs: Any) -> None:
        kwargs.setdefault("max_consecutive_failures", MAX_BAD_RUN + 1)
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
        self._first: tuple[np.ndarray, float] | None = None  # decoded by open()
        self._bad_from: int | None = None  # first index of the current run of bad frames
        self._last_good = -1
        self._warned = False
        self.frame_count = 0

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        if not self.path.is_file():
            raise SourceError(f"{self.name}: no such file" if not self.path.exists()
                              else f"{self.name}: not a file")
        cap = cv2.VideoCapture(str(self.path))
        if not cap.isOpened():
            cap.release()
            raise SourceError(f"{self.name}: {why_not_decodable(self.path)}")
        ok, image = cap.read()
        if not ok or image is None:
            cap.release()
            raise SourceError(f"{self.name}: opened, but its first frame cannot be decoded "
                              "(the file is corrupt or truncated, or its codec is missing)")
        file_fps = cap.get(cv2.CAP_PROP_FPS)
        self.fps = self._fps_override or (file_fps if file_fps and file_fps > 0 else DEFAULT_FPS)
        self.pace_fps = self.fps if self.realtime else None
        self.frame_count = int(cap.get(cv2.CAP_PROP_FRAME_COUNT) or 0)
        h, w = image.shape[:2]
        self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg)
        self._cap = cap
        self._first = (image, 0.0)
        self._index = 0
        self._bad_from, self._last_good = None, -1

    def _broken_end(self) -> EndOfStream:
        """End of the decodable part of the file; names the frames that could not be read."""
        of = f" of {self.frame_count}" if self.frame_count > 0 else ""
        last = self._index - 1
        span = f"frame {last}" if self._bad_from == last else f"frames {self._bad_from}-{last}"
        return EndOfStream(f"{self.name}: {span}{of} cannot be decoded (the file is truncated "
                           f"or corrupt from frame {self._bad_from} on); the stream ended after "
                           f"frame {self._last_good}")

    def _read(self) -> Grab | None:
        assert self._cap is not None
        if self._first is not None:
            (image, pos_ms), self._first = self._first, None
        else:
            pos_ms = float(self._cap.get(cv2.CAP_PROP_POS_MSEC))
            ok, image = self._cap.read()
            if not ok:
                at_end = self.frame_count <= 0 or self._index >= self.frame_count - 1
                if self._bad_from is None and not at_end:
                    self._bad_from = self._index
                self._index += 1
                if not at_end and self._index - self._bad_from < MAX_BAD_RUN:
                    # one broken frame: a failed read (counted), skipped
                    raise SourceError(f"{self.name}: frame {self._index - 1} cannot be decoded")
                if self._bad_from is not None and self._index - self._bad_from > END_SLACK:
                    broken = self._broken_end()  # the rest of the file is undecodable
                    if not self.loop or self._last_good < 0:
                        raise broken
                    if not self._warned:
                        self._warned = True
                        log.warning("%s; looping back to frame 0", broken)
                elif not self.loop or self._last_good < 0:
                    raise EndOfStream
                self._cap.set(cv2.CAP_PROP_POS_FRAMES, 0)
                self._index = 0
                pos_ms = 0.0
                ok, image = self._cap.read()
                if not ok:
                    raise EndOfStream
        self._bad_from = None
        self._last_good = self._index
        image = to_bgr(image)
        h, w = image.shape[:2]
        if self._intr is None or (self._intr.width, self._intr.height) != (w, h):
            self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg)
        grab = Grab(image=image, meta={"index": self._index, "pos_ms": pos_ms})
        self._index += 1
        return grab

    def _close_backend(self) -> None:
        self._first = None
        if self._cap is not None:
            self._cap.release()
            self._cap = None
