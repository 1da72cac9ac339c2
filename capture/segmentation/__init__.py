"""Incremental part segmentation: a label image per frame from the previous frame's result.

Backends share one interface, :class:`Segmenter`:

* :class:`capture.segmentation.appearance.AppearanceSegmenter` (default, classical, real time on
  2 cores): per-part colour models seeded by flood-fill around the clicks, the previous labels
  propagated by dense optical flow, refined by seeded watershed on a downscaled image.
* :class:`capture.segmentation.onnx_segmenter.OnnxSegmenter`: a user-supplied SAM2 /
  EfficientTAM-style ONNX model (image + prompt points -> masks), prompted each frame with the
  part's tracked points.

Label images are (H, W) uint8: 0 background, k + 1 = part k. Part indices are stable for the
life of the pipeline (a re-prompted part keeps its index; a new part gets the next one).
"""

from __future__ import annotations

from typing import Protocol

import numpy as np


class Segmenter(Protocol):
    """What the pipeline needs from a segmentation backend (no look-ahead: frame by frame)."""

    def prompt(self, image: np.ndarray, seeds: dict[int, np.ndarray],
               background: np.ndarray | None = None) -> np.ndarray:
        """(Re)seed parts on this frame and return its labels.

        image: (H, W, 3) uint8 BGR; seeds: part index -> (N, 2) clicked pixels (x, y); background:
        optional (M, 2) negative clicks (not the object). Parts not in ``seeds`` keep their
        current masks (propagated into this frame). -> (H, W) uint8.
        """
        ...

    def update(self, image: np.ndarray, hints: dict[int, np.ndarray],
               outlines: dict[int, np.ndarray] | None = None) -> np.ndarray:
        """Labels of the next frame from the previous result.

        hints: part index -> (M, 2) pixels where that part's tracks are in this frame (may be
        empty); outlines: part index -> (V, 2) convex polygon (pixels) where the part's 3D box
        projects (its last pose), a prior for regions the part shows again after an
        occlusion (backends may ignore it). -> (H, W) uint8 labels.
        """
        ...


def make_segmenter(model: str | None = None) -> Segmenter:
    """The default classical segmenter, or the ONNX backend when ``model`` names a file."""
    if model:
        from capture.segmentation.onnx_segmenter import OnnxSegmenter

        return OnnxSegmenter(model)
    from capture.segmentation.appearance import AppearanceSegmenter

    return AppearanceSegmenter()
