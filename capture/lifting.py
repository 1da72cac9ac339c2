"""3D lifting: per-pixel depth (RGB-D or an ONNX depth model) or, without depth, the ground plane
and a shape prior.

Frames: pixels (x, y) of the full image; camera frame OpenCV (metres); world frame +Y up with the
ground at y = 0 (:mod:`models.geometry`). Depth maps are (H, W) float32 metres along camera Z,
0 or NaN = unknown.

Without depth (monocular), the object's lowest mask pixel is taken to touch the ground: its ray
meets the calibrated ground plane at the object's depth. Each part's initial box then stands at
that depth, its image footprint scaled to metres, with thickness ``thickness_ratio`` times its
smaller visible half extent (a plush prior); tracks are anchored where their rays meet the
ellipsoid inscribed in that box. Without a calibration board either,
:func:`assumed_world_from_camera` states the assumption: a level camera, the object's base
``assumed_distance_m`` in front of it.
"""

from __future__ import annotations

import numpy as np

from capture.onnx_models import OnnxModel
from capture.types import CameraIntrinsics
from models.geometry import make_transform

#: Without a board: the camera is level (optical axis horizontal, no roll) and the object's
#: lowest point stands on the ground this far in front of it (a webcam/phone on a desk).
ASSUMED_DISTANCE_M = 1.0
#: Camera rotation of a level camera: camera x -> world +X, camera y (down) -> world -Y,
#: camera z (forward) -> world -Z.
LEVEL_WORLD_FROM_CAMERA_R = np.diag([1.0, -1.0, -1.0])


def pixels_to_rays(intr: CameraIntrinsics, pixels: np.ndarray) -> np.ndarray:
    """Camera-frame rays with z = 1 through pixels (N, 2) -> (N, 3) (distortion ignored)."""
    p = np.asarray(pixels, np.float64).reshape(-1, 2)
    return np.stack([(p[:, 0] - intr.cx) / intr.fx, (p[:, 1] - intr.cy) / intr.fy,
                     np.ones(len(p))], axis=1)


def sample_depth(depth: np.ndarray, pixels: np.ndarray) -> np.ndarray:
    """Depth (metres, NaN = unknown) at pixels (N, 2), nearest pixel -> (N,)."""
    h, w = depth.shape
    p = np.asarray(pixels, np.float64).reshape(-1, 2)
    xi = np.clip(np.rint(p[:, 0]).astype(int), 0, w - 1)
    yi = np.clip(np.rint(p[:, 1]).astype(int), 0, h - 1)
    z = depth[yi, xi].astype(np.float64)
    z[~(z > 0)] = np.nan
    return z


def backproject(intr: CameraIntrinsics, pixels: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Camera points (N, 3) of pixels (N, 2) at depths z (N,) metres along camera Z."""
    return pixels_to_rays(intr, pixels) * np.asarray(z, np.float64).reshape(-1, 1)


def ray_ground_depth(intr: CameraIntrinsics, world_from_camera: np.ndarray,
                     pixel: np.ndarray) -> float | None:
    """Camera Z (metres) where the ray through pixel (2,) meets the ground y = 0; None when the
    ray points at or above the horizon."""
    d_world = world_from_camera[:3, :3] @ pixels_to_rays(intr, pixel)[0]
    o = world_from_camera[:3, 3]
    if d_world[1] >= -1e-9:
        return None
    s = -o[1] / d_world[1]  # o + s * d has y = 0; d has camera z = 1, so s is the depth
    return float(s) if s > 0 else None


def assumed_world_from_camera(intr: CameraIntrinsics, base_pixel: np.ndarray,
                              distance_m: float = ASSUMED_DISTANCE_M) -> np.ndarray:
    """(4, 4) world_from_camera of a level camera whose ray through ``base_pixel`` (2,) meets the
    ground at depth ``distance_m`` (the no-calibration assumption, module docstring). A base pixel
    above the principal row would put the camera under the ground; its height is floored at 5 cm.
    """
    y_cam = (float(base_pixel[1]) - intr.cy) / intr.fy * distance_m  # camera-y of the base point
    height = max(y_cam, 0.05)  # world y of the camera: base point y_world = height - y_cam = 0
    return make_transform(LEVEL_WORLD_FROM_CAMERA_R, np.array([0.0, height, 0.0]))


def base_pixel(labels: np.ndarray) -> np.ndarray | None:
    """(2,) lowest point of all part masks: the median column of the bottom rows (the object's
    contact with the ground); None when every mask is empty."""
    ys, xs = np.nonzero(labels)
    if len(ys) == 0:
        return None
    bottom = ys >= np.percentile(ys, 99)
    return np.array([float(np.median(xs[bottom])), float(ys.max())])


def ray_ellipsoid(origin: np.ndarray, dirs: np.ndarray, half: np.ndarray) -> np.ndarray:
    """Nearest intersections of rays with the axis-aligned ellipsoid of semi-axes half (3,).

    origin (3,) and dirs (N, 3) in the ellipsoid's frame -> (N, 3) points; a ray that misses
    gets its point of closest approach to the centre (on the silhouette rim).
    """
    o = np.asarray(origin, np.float64) / half
    d = np.asarray(dirs, np.float64) / half
    a = np.sum(d * d, axis=1)
    b = 2 * d @ o
    c = float(o @ o) - 1.0
    disc = b * b - 4 * a * c
    t = np.where(disc >= 0, (-b - np.sqrt(np.maximum(disc, 0))) / (2 * a), -b / (2 * a))
    return (o + t[:, None] * d) * half


class OnnxDepth:
    """A user-supplied monocular metric depth model (Depth-Anything-metric-style export).

    Contract: input ``image`` float32 (1, 3, H, W) RGB in [0, 1] (frames resized to a fixed H x W);
    output ``depth`` float32 (1, 1, h, w) metres along camera Z (any h x w; resized back to the
    frame). Non-positive or non-finite values mean unknown.
    """

    INPUTS = {"image": (1, 3, "H", "W")}
    OUTPUTS = {"depth": (1, 1, None, None)}

    def __init__(self, model_path: str) -> None:
        self.model = OnnxModel(model_path, "depth", self.INPUTS, self.OUTPUTS)

    def __call__(self, image: np.ndarray) -> np.ndarray:
        """(H, W, 3) BGR -> (H, W) float32 metres (NaN unknown)."""
        import cv2

        h, w = image.shape[:2]
        t, _, _ = self.model.image_tensor(image, "image")
        d = self.model.run({"image": t})["depth"][0, 0].astype(np.float32)
        d = cv2.resize(d, (w, h), interpolation=cv2.INTER_LINEAR)
        d[~(np.isfinite(d) & (d > 0))] = np.nan
        return d
