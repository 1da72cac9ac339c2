"""A folder of images as a frame source (natural sort order: ``img2`` before ``img10``).

Same modes as :mod:`capture.sources.video_file`: lossless as-fast-as-possible by default,
``realtime=True`` paces at ``fps`` with read-latest semantics, ``loop=True`` restarts. An
unreadable image, or one of another size than the first, is a failed read naming the file
(counted towards the failure cap) and is skipped. ``meta["path"]`` names each frame's file.
"""

from __future__ import annotations

import re
from pathlib import Path
from typing import Any

import cv2

from capture.sources.base import EndOfStream, FrameSource, Grab, SourceError
from capture.sources.webcam import fit_intrinsics, to_bgr
from capture.types import CameraIntrinsics

IMAGE_EXTS = (".png", ".jpg", ".jpeg", ".bmp", ".tif", ".tiff", ".webp")


def natural_key(path: Path) -> list[object]:
    """Sort key comparing the digit runs of a file name as numbers."""
    return [int(t) if t.isdigit() else t.lower() for t in re.split(r"(\d+)", path.name)]


def list_images(folder: Path) -> list[Path]:
    """Image files directly in ``folder``, naturally sorted."""
    return sorted((p for p in folder.iterdir() if p.suffix.lower() in IMAGE_EXTS and p.is_file()),
                  key=natural_key)


class ImageFolderSource(FrameSource):
    """folder: the images; fps: nominal frame rate (pacing in realtime mode); realtime, loop:
    see the module docstring; intrinsics: known intrinsics (else the default 60 degree
    field of view)."""

    def __init__(self, folder: str | Path, *, fps: float = 30.0, realtime: bool = False,
                 loop: bool = False, intrinsics: CameraIntrinsics | None = None,
                 hfov_deg: float = 60.0, **kwargs: Any) -> None:
        super().__init__(f"image folder {folder}", lossless=not realtime,
                         pace_fps=fps if realtime else None, **kwargs)
        self.folder = Path(folder)
        self.fps = fps
        self.loop = loop
        self.hfov_deg = hfov_deg
        self._given = intrinsics
        self._intr: CameraIntrinsics | None = None
        self.files: list[Path] = []
        self._index = 0

    @property
    def intrinsics(self) -> CameraIntrinsics | None:
        return self._intr

    def _open_backend(self) -> None:
        if not self.folder.is_dir():
            raise SourceError(f"{self.name}: not a folder")
        self.files = list_images(self.folder)
        if not self.files:
            raise SourceError(f"{self.name}: no images ({', '.join(IMAGE_EXTS)})")
        self._index = 0
        self._intr = None

    def _read(self) -> Grab:
        if self._index >= len(self.files):
            if not self.loop:
                raise EndOfStream
            self._index = 0
        path = self.files[self._index]
        self._index += 1
        image = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if image is None:
            raise SourceError(f"{path}: not a readable image")
        image = to_bgr(image)
        h, w = image.shape[:2]
        if self._intr is None:
            self._intr = fit_intrinsics(self._given, w, h, self.hfov_deg)
        elif (self._intr.width, self._intr.height) != (w, h):
            raise SourceError(f"{path}: {w}x{h} differs from the first image's "
                              f"{self._intr.width}x{self._intr.height}")
        return Grab(image=image, meta={"path": str(path), "index": self._index - 1})

    def _close_backend(self) -> None:
        self.files = []
