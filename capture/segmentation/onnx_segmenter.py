"""Segmentation by a user-supplied ONNX model: image + prompt points -> one mask per part.

SAM2 / EfficientTAM-style promptable segmenters exported as one graph. Contract (names and
shapes; K = parts prompted at once, P = points per part, H, W fixed by the model or dynamic):

* input ``image``: float32 (1, 3, H, W), RGB in [0, 1] (the frame resized to H x W when fixed);
* input ``point_coords``: float32 (K, P, 2), pixels (x, y) of the model's H x W input;
* input ``point_labels``: float32 (K, P): 1 = on the part, 0 = not on it, -1 = padding;
* output ``masks``: float32 (K, M, h, w) logits (> 0 = inside), M >= 1 candidates, any h x w
  (resized back to the frame);
* optional output ``iou_predictions``: float32 (K, M); the best-scored candidate is taken
  (candidate 0 when absent).

Incremental use: on a prompt frame part k's points are its clicks (negatives: the other parts'
clicks and the ``bg`` clicks); afterwards they are the
part's tracked points of this frame (up to ``max_pos`` spread over the part) and a few points of
the other parts as negatives. A part with no points this frame is missing (empty mask). Where
masks overlap, the larger logit wins.
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.onnx_models import OnnxModel


class OnnxSegmenter:
    """Promptable ONNX segmenter behind :class:`capture.segmentation.Segmenter`."""

    INPUTS = {"image": (1, 3, "H", "W"), "point_coords": ("K", "P", 2), "point_labels": ("K", "P")}
    OUTPUTS = {"masks": ("K", None, None, None)}
    OPTIONAL = {"iou_predictions": ("K", None)}

    def __init__(self, model_path: str, max_pos: int = 6, max_neg_per_part: int = 2) -> None:
        self.model = OnnxModel(model_path, "segmenter", self.INPUTS, self.OUTPUTS,
                               optional_outputs=self.OPTIONAL)
        self.max_pos, self.max_neg = max_pos, max_neg_per_part
        self.parts: set[int] = set()

    def prompt(self, image: np.ndarray, seeds: dict[int, np.ndarray],
               background: np.ndarray | None = None) -> np.ndarray:
        """Negative clicks (background) join every part's negative points on this frame."""
        self.parts |= set(seeds)
        return self._segment(image, seeds, background)

    def update(self, image: np.ndarray, hints: dict[int, np.ndarray],
               outlines: dict[int, np.ndarray] | None = None) -> np.ndarray:
        """Prompted with the tracked points (hints); outlines are not used by this backend."""
        if not self.parts:
            raise RuntimeError("segmenter.update() before prompt(): click the parts first")
        return self._segment(image, {k: hints.get(k, np.zeros((0, 2))) for k in self.parts})

    def _spread(self, pts: np.ndarray, n: int) -> np.ndarray:
        """Up to n of pts (M, 2), evenly spaced through the list (deterministic)."""
        if len(pts) <= n:
            return pts
        return pts[np.linspace(0, len(pts) - 1, n).round().astype(int)]

    def _segment(self, image: np.ndarray, points: dict[int, np.ndarray],
                 background: np.ndarray | None = None) -> np.ndarray:
        h, w = image.shape[:2]
        labels = np.zeros((h, w), np.uint8)
        parts = sorted(k for k, p in points.items() if len(p))
        if not parts:
            return labels
        tensor, sx, sy = self.model.image_tensor(image, "image")
        pos = {k: self._spread(np.asarray(points[k], np.float32).reshape(-1, 2), self.max_pos)
               for k in parts}
        rows = []
        for k in parts:
            neg = [self._spread(pos[j], self.max_neg) for j in parts if j != k]
            if background is not None and len(background):
                neg.append(np.asarray(background, np.float32).reshape(-1, 2))
            rows.append((pos[k], np.concatenate(neg) if neg else np.zeros((0, 2), np.float32)))
        p = max(len(a) + len(b) for a, b in rows)
        coords = np.zeros((len(parts), p, 2), np.float32)
        plabels = np.full((len(parts), p), -1.0, np.float32)
        for i, (a, b) in enumerate(rows):
            both = np.concatenate([a, b])
            coords[i, : len(both)] = both * np.array([sx, sy], np.float32)
            plabels[i, : len(a)] = 1.0
            plabels[i, len(a): len(both)] = 0.0
        out = self.model.run({"image": tensor, "point_coords": coords, "point_labels": plabels},
                             {"K": len(parts)})
        masks = out["masks"]  # (K, M, h', w') logits
        best = (np.argmax(out["iou_predictions"], axis=1) if "iou_predictions" in out
                else np.zeros(len(parts), int))
        logits = np.stack([cv2.resize(masks[i, best[i]].astype(np.float32), (w, h),
                                      interpolation=cv2.INTER_LINEAR) for i in range(len(parts))])
        winner = np.argmax(logits, axis=0)  # (H, W) index into parts
        inside = np.max(logits, axis=0) > 0
        lut = np.array([k + 1 for k in parts], np.uint8)
        labels[inside] = lut[winner[inside]]
        return labels
