"""Plain data types shared by the capture stages (sources, calibration, segmentation, boxes).

Frames: camera frame of :mod:`models.geometry` (OpenCV: +X right, +Y down, +Z forward, metres);
world frame: +Y up, origin on the ground. Images are BGR uint8 (H, W, 3), OpenCV's order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np


@dataclass(frozen=True)
class CameraIntrinsics:
    """Pinhole intrinsics with OpenCV distortion.

    fx, fy, cx, cy in pixels; width, height of the image they belong to; dist: (k1, k2, p1, p2,
    k3) or empty for none.
    """

    fx: float
    fy: float
    cx: float
    cy: float
    width: int
    height: int
    dist: tuple[float, ...] = ()

    @property
    def matrix(self) -> np.ndarray:
        """(3, 3) K."""
        return np.array([[self.fx, 0.0, self.cx], [0.0, self.fy, self.cy], [0.0, 0.0, 1.0]])

    @property
    def dist_coeffs(self) -> np.ndarray:
        """(5,) OpenCV distortion coefficients (zeros when none)."""
        d = np.zeros(5)
        d[: len(self.dist)] = self.dist[:5]
        return d

    @staticmethod
    def from_fov(width: int, height: int, hfov_deg: float = 60.0) -> CameraIntrinsics:
        """Square pixels, principal point at the centre, horizontal field of view in degrees.

        60 degrees is the stated default for webcams and phones when nothing else is known.
        """
        f = (width / 2) / np.tan(np.deg2rad(hfov_deg) / 2)
        return CameraIntrinsics(float(f), float(f), width / 2, height / 2, width, height)


@dataclass(frozen=True)
class GroundTruth:
    """What the synthetic scene knows about a frame (absent for real sources).

    labels: (H, W) uint8 label image (0 background, also under the hand occluder; k = part
    k-1); world_from_part: (K, 4, 4) rigid pose of each part's box frame; half_extents:
    (K, 3) metres; corners: (K, 8, 3) world metres in
    :data:`models.geometry.BOX_CORNER_SIGNS` order; visible_frac: (K,) share of each part's
    pixels not hidden by the occluder (0 where the part has no pixels at all).
    visible_px: (K,) int64 pixels labelled with each part; silhouette_px: (K,) float64 area in
    pixels of each part's projected box clipped to the image as if the part were alone (so
    visible_px / silhouette_px is the share left visible by everything: other parts, the
    occluder, the table); occluder_mask: (H, W) bool pixels covered by the hand occluder, or
    None when the scene has none.
    """

    labels: np.ndarray
    world_from_part: np.ndarray
    half_extents: np.ndarray
    corners: np.ndarray
    visible_frac: np.ndarray
    visible_px: np.ndarray | None = None
    silhouette_px: np.ndarray | None = None
    occluder_mask: np.ndarray | None = None


@dataclass(frozen=True)
class CapturedFrame:
    """One frame from a source.

    frame_id: counter from 0 per source; capture_ns: time.monotonic_ns() when the frame was
    captured (never re-stamped later); image: (H, W, 3) uint8 BGR; depth: optional (H, W)
    float32 metres along the camera Z axis (0 or NaN = unknown); intrinsics: when the source
    knows them; world_from_camera: optional (4, 4) when the source knows its pose (synthetic);
    gt: ground truth (synthetic only).
    """

    frame_id: int
    capture_ns: int
    image: np.ndarray
    depth: np.ndarray | None = None
    intrinsics: CameraIntrinsics | None = None
    world_from_camera: np.ndarray | None = None
    gt: GroundTruth | None = None
    meta: dict[str, object] = field(default_factory=dict)
