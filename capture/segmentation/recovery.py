"""Finding a lost part again by the look of its first-frame region (no new click).

At the prompt, :meth:`PartRecovery.remember` keeps per part its mask and ORB keypoints with
descriptors from inside it (full resolution). While a part is lost (its mask vanished or
collapsed), :meth:`PartRecovery.search` detects ORB features in the frame once, matches each
lost part's descriptors (Hamming, Lowe's ratio test), fits a similarity transform (rotation,
uniform scale, translation) by RANSAC and, when enough matches agree and the scale is
plausible, returns the first-frame mask moved by that transform: where the part is now.
A part of an object whose parts all look alike (a plush) also matches its siblings; the
RANSAC fit keeps only matches that move together, and the caller only gives it pixels no
other part holds.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np


@dataclass
class RecoveryConfig:
    """Defaults, with the reason for each value."""

    features: int = 400  # ORB keypoints per part at the prompt
    search_features: int = 600  # ORB keypoints per search (in the window around the object)
    ratio: float = 0.8  # Lowe's ratio test on the two nearest descriptors
    ransac_px: float = 4.0  # reprojection threshold of the similarity fit
    min_inliers: int = 8  # fewer agreeing matches is chance (plush fur matches anywhere)
    min_inlier_frac: float = 0.3  # of the ratio-test matches
    scale_range: tuple[float, float] = (0.5, 2.0)  # the part cannot shrink/grow more than this
    margin_px: int = 24  # search window: the part's first-frame box grown by its size + this


@dataclass
class _Template:
    mask: np.ndarray  # (H, W) bool, first-frame mask (full resolution)
    points: np.ndarray  # (N, 2) float32 keypoint pixels
    desc: np.ndarray  # (N, 32) uint8 ORB descriptors


class PartRecovery:
    """ORB templates of each part's first-frame region (module docstring)."""

    def __init__(self, config: RecoveryConfig | None = None) -> None:
        self.cfg = config or RecoveryConfig()
        self.orb = cv2.ORB_create(nfeatures=self.cfg.features, fastThreshold=5, edgeThreshold=15,
                                  patchSize=15)
        self.orb_search = cv2.ORB_create(nfeatures=self.cfg.search_features, fastThreshold=5,
                                         edgeThreshold=15, patchSize=15)
        self.matcher = cv2.BFMatcher(cv2.NORM_HAMMING)
        self.templates: dict[int, _Template] = {}

    def remember(self, gray: np.ndarray, labels: np.ndarray, parts: list[int]) -> None:
        """Keep the templates of ``parts`` from this frame. gray (H, W) uint8; labels (H, W)."""
        for k in parts:
            m = labels == k + 1
            if not m.any():
                self.templates.pop(k, None)
                continue
            kp, desc = self.orb.detectAndCompute(gray, m.astype(np.uint8))
            if desc is None or len(kp) < self.cfg.min_inliers:
                self.templates.pop(k, None)
                continue
            pts = np.array([p.pt for p in kp], np.float32)
            self.templates[k] = _Template(m, pts, desc)

    def search(self, gray: np.ndarray, parts: list[int],
               window: tuple[int, int, int, int] | None = None) -> dict[int, np.ndarray]:
        """Where the lost ``parts`` are in this frame. gray (H, W) uint8; window: optional
        (x0, y0, x1, y1) where to look (e.g. around the object: features are detected in that
        crop only); -> part -> (H, W) bool mask (found only)."""
        c = self.cfg
        parts = [k for k in parts if k in self.templates]
        if not parts:
            return {}
        x0, y0, x1, y1 = window if window is not None else (0, 0, gray.shape[1], gray.shape[0])
        kp, desc = self.orb_search.detectAndCompute(np.ascontiguousarray(gray[y0:y1, x0:x1]),
                                                    None)
        if desc is None or len(kp) < c.min_inliers:
            return {}
        pts = np.array([p.pt for p in kp], np.float32) + np.array([x0, y0], np.float32)
        out: dict[int, np.ndarray] = {}
        h, w = gray.shape
        for k in parts:
            t = self.templates[k]
            pairs = self.matcher.knnMatch(t.desc, desc, k=2)
            good = [m[0] for m in pairs if len(m) == 2 and m[0].distance < c.ratio * m[1].distance]
            if len(good) < c.min_inliers:
                continue
            src = t.points[[m.queryIdx for m in good]]
            dst = pts[[m.trainIdx for m in good]]
            a, inl = cv2.estimateAffinePartial2D(src, dst, method=cv2.RANSAC,
                                                 ransacReprojThreshold=c.ransac_px)
            if a is None or inl is None:
                continue
            n_in = int(inl.sum())
            scale = float(np.hypot(a[0, 0], a[1, 0]))
            if (n_in < c.min_inliers or n_in < c.min_inlier_frac * len(good)
                    or not c.scale_range[0] <= scale <= c.scale_range[1]):
                continue
            moved = cv2.warpAffine(t.mask.astype(np.uint8), a, (w, h), flags=cv2.INTER_NEAREST)
            if moved.any():
                out[k] = moved > 0
        return out
