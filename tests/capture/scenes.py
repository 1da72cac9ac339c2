"""Tiny drawn scenes for the capture tests: textured shapes moving over a textured background."""

from __future__ import annotations

import cv2
import numpy as np


def texture(rng: np.random.Generator, h: int, w: int, base: tuple[int, int, int],
            spread: int = 40) -> np.ndarray:
    """(h, w, 3) uint8 BGR blotchy texture around colour ``base``: trackable corners."""
    noise = rng.integers(-spread, spread + 1, size=(h // 4 + 1, w // 4 + 1, 3)).astype(np.float32)
    noise = cv2.resize(noise, (w, h), interpolation=cv2.INTER_NEAREST)
    return np.clip(np.array(base, np.float32) + noise, 0, 255).astype(np.uint8)


class MovingRects:
    """Textured rectangles translating over a grey textured background.

    rects: list of (x, y, w, h, bgr colour, (vx, vy) px/frame). frame(t) -> (image (H, W, 3),
    labels (H, W) uint8 with k + 1 for rect k, drawn in order so later rects cover earlier).
    occluder: optional (x, y, w, h, (vx, vy)) skin-coloured box drawn on top, label 0.
    """

    def __init__(self, rects, size=(480, 640), occluder=None, seed: int = 0) -> None:
        rng = np.random.default_rng(seed)
        self.size = size
        self.bg = texture(rng, *size, (90, 100, 95), spread=25)
        self.rects = rects
        self.tex = [texture(rng, r[3], r[2], r[4]) for r in rects]
        self.occluder = occluder
        self.occ_tex = None if occluder is None else texture(rng, occluder[3], occluder[2],
                                                             (120, 160, 210), 15)

    def frame(self, t: int) -> tuple[np.ndarray, np.ndarray]:
        img = self.bg.copy()
        labels = np.zeros(self.size, np.uint8)
        for k, (rect, tex) in enumerate(zip(self.rects, self.tex, strict=True)):
            x, y, (vx, vy) = rect[0], rect[1], rect[5]
            self._paste(img, labels, tex, round(x + vx * t), round(y + vy * t), k + 1)
        if self.occluder is not None:
            x, y, _, _, (vx, vy) = self.occluder
            self._paste(img, labels, self.occ_tex, round(x + vx * t), round(y + vy * t), 0)
        return img, labels

    @staticmethod
    def _paste(img, labels, tex, x, y, value) -> None:
        H, W = labels.shape
        h, w = tex.shape[:2]
        x0, y0, x1, y1 = max(x, 0), max(y, 0), min(x + w, W), min(y + h, H)
        if x1 <= x0 or y1 <= y0:
            return
        img[y0:y1, x0:x1] = tex[y0 - y:y1 - y, x0 - x:x1 - x]
        labels[y0:y1, x0:x1] = value

    def centre(self, k: int, t: int = 0) -> tuple[float, float]:
        x, y, w, h, _, (vx, vy) = self.rects[k]
        return x + vx * t + w / 2, y + vy * t + h / 2


def iou(a: np.ndarray, b: np.ndarray) -> float:
    inter = np.logical_and(a, b).sum()
    union = np.logical_or(a, b).sum()
    return float(inter / union) if union else 1.0


def box_silhouette(intrinsic: np.ndarray, camera_from_part: np.ndarray, half: np.ndarray,
                   size: tuple[int, int] = (480, 640)) -> np.ndarray:
    """(H, W) bool silhouette of the box [-half, half] posed by (4, 4) ``camera_from_part``
    under the (3, 3) camera matrix: the anti-aliased hull of its projected corners."""
    from models.geometry import BOX_CORNER_SIGNS, project_points

    uv = project_points(intrinsic, (BOX_CORNER_SIGNS * half) @ camera_from_part[:3, :3].T
                        + camera_from_part[:3, 3])
    m = np.zeros(size, np.uint8)
    cv2.fillConvexPoly(m, np.round(cv2.convexHull(uv.astype(np.float32)) * 16).astype(np.int32),
                       1, cv2.LINE_AA, 4)
    return m > 0
