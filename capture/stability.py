"""A stability report for the masks of any video, no ground truth needed.

Fed frame by frame with the image and the label image the capture chain produced for it
(:meth:`StabilityReport.add`), it keeps per part (label k + 1 = part k):

* ``tracked_frac``: share of frames in which the part has a mask (at least ``min_px`` pixels);
  ``lost_frames``: how many frames it has none, ``lost_spans``: those frames as
  ``[first, last]`` frame-id runs;
* ``area_ratio_min`` / ``area_ratio_max``: mask area over the part's first-frame area, over
  the frames that have a mask (a mask that shrinks to a sliver or swells over its
  neighbours);
* ``leak_frac``: share of frames where the mask is more than ``leak_growth`` (1.5) times as
  large as it was at its smallest within the previous ``leak_window`` (5) frames: a sudden
  spread onto the background or another part, not the slow change of a part turning;
* ``max_overlap``: the largest share, over frames, of the part's previous mask carried into
  this frame by an optical flow of the report's own (DIS, independent of the tracker's) and
  eroded by ``erode_px`` (a pixel of flow error at its border) that the frame's labels give
  to *another part*: the part being eaten by a neighbour (or eating one, seen from the
  neighbour's row). Background is not counted here (an occluder may cover a part).

and ``ms_per_frame`` (the capture chain's median, passed in by the caller). :meth:`to_json`
returns ``{"frames", "ms_per_frame", "parts": [{name, tracked_frac, ...}, ...]}``.
"""

from __future__ import annotations

from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from typing import Any

import cv2
import numpy as np


@dataclass
class StabilityConfig:
    """Defaults, with the reason for each value."""

    min_px: int = 20  # full-resolution pixels: fewer is no mask (a few stray pixels)
    leak_growth: float = 1.5  # mask area growth that counts as a leak ...
    leak_window: int = 5  # ... within this many frames
    flow_side: int = 320  # px, long side the report's own flow runs at
    erode_px: int = 1  # flow px: a carried mask's border is uncertain by about a pixel


@dataclass
class _Part:
    name: str
    area0: float = 0.0
    areas: list[float] = field(default_factory=list)  # per frame, 0 = no mask
    frame_ids: list[int] = field(default_factory=list)
    overlap: float = 0.0


class StabilityReport:
    """Per-part mask stability over a video (module docstring). names: part names, label k + 1
    = names[k]."""

    def __init__(self, names: list[str] | tuple[str, ...],
                 config: StabilityConfig | None = None) -> None:
        self.cfg = config or StabilityConfig()
        self.parts = [_Part(str(n)) for n in names]
        self._prev_gray: np.ndarray | None = None
        self._prev_labels: np.ndarray | None = None
        self._dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_FAST)
        self._k = np.ones((2 * self.cfg.erode_px + 1,) * 2, np.uint8)

    def add(self, frame_id: int, image: np.ndarray, labels: np.ndarray) -> None:
        """One frame: image (H, W, 3) BGR or (H, W) gray uint8, labels (H, W) uint8."""
        c = self.cfg
        counts = np.bincount(labels.ravel(), minlength=len(self.parts) + 1)
        for k, p in enumerate(self.parts):
            a = float(counts[k + 1]) if counts[k + 1] >= c.min_px else 0.0
            if p.area0 == 0.0 and not p.areas:
                p.area0 = a
            p.areas.append(a)
            p.frame_ids.append(int(frame_id))
        gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        s = min(1.0, c.flow_side / max(gray.shape))
        size = (max(8, round(gray.shape[1] * s)), max(8, round(gray.shape[0] * s)))
        g = cv2.resize(gray, size, interpolation=cv2.INTER_AREA)
        lab = cv2.resize(labels, size, interpolation=cv2.INTER_NEAREST)
        if self._prev_gray is not None and self._prev_gray.shape == g.shape:
            self._overlaps(g, lab)
        self._prev_gray, self._prev_labels = g, lab

    def _overlaps(self, g: np.ndarray, lab: np.ndarray) -> None:
        flow = self._dis.calc(g, self._prev_gray, None)  # backward: cur(x) ~ prev(x + flow)
        h, w = g.shape
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        carried = cv2.remap(self._prev_labels, gx + flow[..., 0], gy + flow[..., 1],
                            cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        for k, p in enumerate(self.parts):
            m = cv2.erode((carried == k + 1).astype(np.uint8), self._k) > 0
            n = int(m.sum())
            if n < 10:
                continue
            got = lab[m]
            other = int(np.count_nonzero((got > 0) & (got != k + 1)))
            p.overlap = max(p.overlap, other / n)

    def tap(self, events: Iterable[tuple[str, Any]]) -> Iterator[tuple[str, Any]]:
        """Pass a ``(stream, message)`` sequence (:func:`rt.offline.replay`) through unchanged,
        adding each ``masks`` message (PartMasks) with its ``video`` frame's pixels."""
        pixels: dict[int, np.ndarray] = {}
        for stream, msg in events:
            if stream == "video":
                pixels[msg.frame_id] = msg.pixels
                while len(pixels) > 8:
                    pixels.pop(min(pixels))
            elif stream == "masks" and msg.frame_id in pixels:
                self.add(msg.frame_id, pixels.pop(msg.frame_id), msg.labels)
            yield stream, msg

    def part_json(self, p: _Part) -> dict:
        c = self.cfg
        a = np.asarray(p.areas)
        n = len(a)
        has = a > 0
        ratio = a[has] / p.area0 if p.area0 > 0 else np.zeros(0)
        leaks = 0
        for t in range(1, n):
            if not has[t]:
                continue
            past = a[max(0, t - c.leak_window):t]
            past = past[past > 0]
            if len(past) and a[t] > c.leak_growth * past.min():
                leaks += 1
        spans: list[list[int]] = []
        for t in np.flatnonzero(~has):
            fid = p.frame_ids[t]
            if spans and spans[-1][1] == p.frame_ids[t - 1] and not has[t - 1]:
                spans[-1][1] = fid
            else:
                spans.append([fid, fid])
        return {
            "name": p.name,
            "tracked_frac": round(float(has.mean()) if n else 0.0, 4),
            "lost_frames": int(n - has.sum()),
            "lost_spans": spans,
            "area_ratio_min": round(float(ratio.min()), 4) if len(ratio) else 0.0,
            "area_ratio_max": round(float(ratio.max()), 4) if len(ratio) else 0.0,
            "leak_frac": round(leaks / n if n else 0.0, 4),
            "max_overlap": round(p.overlap, 4),
        }

    def to_json(self, ms_per_frame: float | None = None) -> dict:
        frames = len(self.parts[0].areas) if self.parts else 0
        return {"frames": frames,
                "ms_per_frame": None if ms_per_frame is None else round(float(ms_per_frame), 2),
                "parts": [self.part_json(p) for p in self.parts]}


def format_report(report: dict) -> str:
    """The report as a small table (one row per part)."""
    head = ("part", "tracked", "lost", "area min", "area max", "leak", "overlap")
    lines = ["  ".join(f"{h:>9}" for h in head)]
    for p in report["parts"]:
        cells = (p["name"], f"{p['tracked_frac']:.3f}", p["lost_frames"],
                 f"{p['area_ratio_min']:.2f}", f"{p['area_ratio_max']:.2f}",
                 f"{p['leak_frac']:.3f}", f"{p['max_overlap']:.3f}")
        lines.append("  ".join(f"{c!s:>9}" for c in cells))
    if report.get("ms_per_frame") is not None:
        lines.append(f"{report['frames']} frames, {report['ms_per_frame']:.1f} ms per frame")
    return "\n".join(lines)
