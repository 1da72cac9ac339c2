"""Drawing capture results onto frames: masks, tracks, projected boxes, part names.

Images are (H, W, 3) uint8 BGR; boxes are projected with the pipeline's intrinsics and
world_from_camera (world metres -> pixels).
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.types import CameraIntrinsics
from models.geometry import BOX_EDGES, invert_transform, transform_points

#: One BGR colour per part index (8 parts at most), distinct and readable on video.
PALETTE: tuple[tuple[int, int, int], ...] = (
    (60, 180, 255), (80, 220, 80), (255, 140, 40), (220, 80, 220),
    (40, 220, 220), (90, 90, 255), (255, 220, 120), (160, 255, 160),
)


def overlay_masks(image: np.ndarray, labels: np.ndarray, alpha: float = 0.45) -> np.ndarray:
    """Blend each part's colour over its mask, with a 1-px outline. -> (H, W, 3) uint8."""
    out = image.copy()
    colours = np.array(((0, 0, 0),) + PALETTE, np.uint8)
    lut = colours[np.minimum(labels, len(colours) - 1)]
    m = labels > 0
    out[m] = (image[m] * (1 - alpha) + lut[m] * alpha).astype(np.uint8)
    edges = cv2.morphologyEx(labels, cv2.MORPH_GRADIENT, np.ones((3, 3), np.uint8)) > 0
    out[edges & m] = lut[edges & m]
    return out


def draw_tracks(image: np.ndarray, points: np.ndarray, part_ids: np.ndarray,
                visible: np.ndarray) -> None:
    """Dots at tracks (N, 2): filled where visible, hollow where lost this frame (in place)."""
    for (x, y), k, v in zip(points, part_ids, visible, strict=True):
        c = PALETTE[int(k) % len(PALETTE)]
        cv2.circle(image, (round(float(x)), round(float(y))), 2, c if v else (0, 0, 255),
                   -1 if v else 1, cv2.LINE_AA)


def project(intr: CameraIntrinsics, world_from_camera: np.ndarray,
            points_world: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """World points (N, 3) -> (pixels (N, 2), in_front (N,) bool)."""
    cam = transform_points(invert_transform(world_from_camera), points_world)
    z = cam[:, 2]
    front = z > 1e-3
    zs = np.where(front, z, 1.0)
    px = np.stack([intr.fx * cam[:, 0] / zs + intr.cx, intr.fy * cam[:, 1] / zs + intr.cy], 1)
    return px, front


def draw_boxes(image: np.ndarray, corners: np.ndarray, valid: np.ndarray,
               intr: CameraIntrinsics, world_from_camera: np.ndarray,
               names: tuple[str, ...] | list[str] = ()) -> None:
    """Box edges of corners (K, 8, 3) world metres; missing parts dashed grey (in place)."""
    for k, box in enumerate(corners):
        px, front = project(intr, world_from_camera, box)
        if not front.all():
            continue
        c = PALETTE[k % len(PALETTE)] if valid[k] else (150, 150, 150)
        for i, j in BOX_EDGES:
            a = tuple(int(v) for v in np.round(px[i]))
            b = tuple(int(v) for v in np.round(px[j]))
            if valid[k]:
                cv2.line(image, a, b, c, 2, cv2.LINE_AA)
            else:
                for t in np.linspace(0, 1, 7)[::2]:
                    p0 = np.array(a) + (np.array(b) - np.array(a)) * t
                    p1 = np.array(a) + (np.array(b) - np.array(a)) * min(1.0, t + 1 / 6)
                    cv2.line(image, tuple(int(v) for v in p0), tuple(int(v) for v in p1), c, 1)
        if k < len(names):
            top = px[np.argmin(px[:, 1])]
            label = names[k] + ("" if valid[k] else " (missing)")
            cv2.putText(image, label, (int(top[0]) + 3, int(top[1]) - 4),
                        cv2.FONT_HERSHEY_SIMPLEX, 0.4, c, 1, cv2.LINE_AA)


def draw_result(image: np.ndarray, labels: np.ndarray, tracks, boxes,  # noqa: ANN001
                intr: CameraIntrinsics, world_from_camera: np.ndarray,
                names: tuple[str, ...] | list[str] = ()) -> np.ndarray:
    """Masks + tracks + boxes on a copy of image; boxes None draws none. -> (H, W, 3) uint8."""
    out = overlay_masks(image, labels)
    draw_tracks(out, tracks.points, tracks.part_ids, tracks.visible)
    if boxes is not None:
        draw_boxes(out, boxes.corners, boxes.valid, intr, world_from_camera, names)
    return out
