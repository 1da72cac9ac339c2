"""What the page's video shows, and when to warn about occlusion.

:func:`compose_jpeg` draws part masks, tracked points and projected boxes
(:mod:`capture.draw`) on a camera frame and encodes it as JPEG. Boxes are projected with the
session's known camera (synthetic scene, RGB-D folder); for other sources the camera the
tracker assumed is not on the wire, so boxes are left out of the picture (they still show in
the 3D view).

:class:`OcclusionMonitor` turns the streams into the page's warnings, with the rule of
:mod:`capture.window` (a part missing ``warn_frames`` camera frames in a row is occluded)
plus one for partial occlusion (under half of a part's tracked points visible).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from rt.messages import BoxFrame, PartMasks, PointTracks, VideoFrame

JPEG_QUALITY = 75  # ~30 KiB for 640x480: 15 fps fits a phone's Wi-Fi with room to spare
WARN_FRAMES = 15  # as capture.window.WindowConfig.warn_frames (0.5 s at 30 fps)
MIN_VISIBLE = 0.5  # fraction of a part's tracked points that must be visible


def bgr_image(msg: VideoFrame) -> np.ndarray:
    """(H, W, 3) uint8 BGR of any VideoFrame pixel format."""
    if msg.pixel_format == "rgb8":
        return np.ascontiguousarray(msg.pixels[..., ::-1])
    if msg.pixel_format == "gray8":
        return np.repeat(msg.pixels, 3, axis=2)
    return msg.pixels


def compose_jpeg(video: VideoFrame, masks: PartMasks | None, tracks: PointTracks | None,
                 boxes: BoxFrame | None, camera=None,  # noqa: ANN001 - (intrinsics, (4, 4))
                 names: Sequence[str] = (), quality: int = JPEG_QUALITY) -> bytes:
    """JPEG bytes of video's frame with the overlays drawn (each None is skipped; masks of
    another size than the frame are skipped too)."""
    from capture.draw import draw_boxes, draw_tracks, overlay_masks

    img = bgr_image(video)
    h, w = img.shape[:2]
    if masks is not None and masks.labels.shape == (h, w):
        out = overlay_masks(img, masks.labels)
    else:
        out = img.copy()
    if tracks is not None and len(tracks.points):
        draw_tracks(out, tracks.points, tracks.part_ids, tracks.visible)
    intr, wfc = camera if camera is not None else (None, None)
    if boxes is not None and len(boxes.part_ids) and intr is not None and wfc is not None:
        order = np.argsort(boxes.part_ids)
        label = [names[p] if p < len(names) else f"part{p}" for p in boxes.part_ids[order]]
        draw_boxes(out, boxes.corners[order].astype(np.float64), boxes.valid[order], intr,
                   wfc, label)
    ok, buf = cv2.imencode(".jpg", out, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    if not ok:
        raise ValueError(f"JPEG encoding failed for a {w}x{h} frame")
    return buf.tobytes()


@dataclass
class OcclusionMonitor:
    """Per part: consecutive camera frames without a measured box, and the visible fraction
    of its tracked points. ``warnings()`` -> the texts the page shows now."""

    names: list[str] = field(default_factory=list)
    warn_frames: int = WARN_FRAMES
    missing: dict[int, int] = field(default_factory=dict)
    visible: dict[int, float] = field(default_factory=dict)

    def name(self, part: int) -> str:
        return self.names[part] if 0 <= part < len(self.names) else f"part{part}"

    def reset(self) -> None:
        self.missing.clear()
        self.visible.clear()

    def on_boxes(self, msg: BoxFrame) -> None:
        """A camera-rate BoxFrame (``boxes_cam``)."""
        for p, ok in zip(msg.part_ids.tolist(), msg.valid.tolist(), strict=True):
            self.missing[p] = 0 if ok else self.missing.get(p, 0) + 1

    def on_tracks(self, msg: PointTracks) -> None:
        self.visible = {}
        for p in np.unique(msg.part_ids).tolist():
            sel = msg.part_ids == p
            self.visible[p] = float(msg.visible[sel].mean())

    def warnings(self) -> list[str]:
        out = []
        for p, n in sorted(self.missing.items()):
            if n >= self.warn_frames:
                out.append(f"{self.name(p)} occluded: not seen for {n} frames")
        for p, v in sorted(self.visible.items()):
            if v < MIN_VISIBLE and self.missing.get(p, 0) < self.warn_frames:
                out.append(f"{self.name(p)} partly hidden: {v:.0%} of its points visible")
        return out
