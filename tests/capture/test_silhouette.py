"""Monocular silhouette lock: a box pose recovered from its outline (and tracks)."""

from __future__ import annotations

import cv2
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.silhouette import (
    SilhouetteConfig,
    _boundary_distance,
    outline_points,
    refine_silhouette,
)
from capture.types import CameraIntrinsics
from models.geometry import (
    BOX_CORNER_SIGNS,
    axis_angle_to_matrix,
    make_transform,
    project_points,
)

INTR = CameraIntrinsics.from_fov(640, 480)
HALF = np.array([0.035, 0.06, 0.022])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _mask(camera_from_part: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(480, 640) bool silhouette of the box [-half, half] (the hull of its corners)."""
    uv = project_points(INTR.matrix, (BOX_CORNER_SIGNS * half) @ camera_from_part[:3, :3].T
                        + camera_from_part[:3, 3])
    m = np.zeros((480, 640), np.uint8)
    cv2.fillConvexPoly(m, np.round(cv2.convexHull(uv.astype(np.float32)) * 16).astype(np.int32),
                       1, cv2.LINE_AA, 4)
    return m > 0


def test_boundary_distance_of_a_square() -> None:
    square = np.array([[0.0, 0.0], [10.0, 0.0], [10.0, 10.0], [0.0, 10.0]])
    pts = np.array([[5.0, 5.0], [5.0, -2.0], [13.0, 13.0], [10.0, 4.0]])
    d, _, _, _ = _boundary_distance(pts, square)
    assert np.allclose(d, [5.0, 2.0, np.hypot(3, 3), 0.0])


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 10_000), deg=st.floats(5.0, 20.0))
def test_lock_recovers_a_turned_box_from_its_outline(seed: int, deg: float) -> None:
    """From a pose turned by up to 20 degrees and moved 1 cm, the outline of a box of known
    extent (and a few tracks) brings it back within 3 degrees and 1.5 cm."""
    rng = np.random.default_rng(seed)
    truth = make_transform(axis_angle_to_matrix(rng.normal(size=3) * 0.6), [0.03, 0.05, 1.0])
    outline = outline_points(_mask(truth, HALF), 48)
    anchors = rng.uniform(-1, 1, (12, 3)) * HALF
    pixels = project_points(INTR.matrix, anchors @ truth[:3, :3].T + truth[:3, 3])
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    start = truth @ make_transform(axis_angle_to_matrix(axis * np.deg2rad(deg)),
                                   rng.normal(0, 0.006, 3))
    pose, lo, hi, fit = refine_silhouette(INTR.matrix, start, -HALF, HALF, outline, anchors,
                                          pixels, SilhouetteConfig(iters=15))
    assert _angle(pose[:3, :3], truth[:3, :3]) < 3.0
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.015
    assert fit < 1.5
    assert np.allclose(lo, -HALF) and np.allclose(hi, HALF)  # extent fixed unless asked


def test_lock_learns_the_extent_slowly() -> None:
    """The tracks fix the scale (an outline alone cannot tell a small near box from a big far
    one): a box 20 % too small grows towards the outline, by part of the way per frame."""
    rng = np.random.default_rng(3)
    truth = make_transform(axis_angle_to_matrix(np.array([0.3, 0.6, 0.1])), [0.0, 0.05, 1.0])
    outline = outline_points(_mask(truth, HALF), 48)
    anchors = rng.uniform(-1, 1, (20, 3)) * HALF
    pixels = project_points(INTR.matrix, anchors @ truth[:3, :3].T + truth[:3, 3])
    small = 0.8 * HALF
    _, lo, hi, _ = refine_silhouette(INTR.matrix, truth, -small, small, outline, anchors,
                                     pixels, SilhouetteConfig(iters=10), extent=True)
    grown = (hi - lo) / 2
    assert np.mean(grown / small) > 1.03  # towards the truth ...
    assert np.all(grown < HALF * 1.25)  # ... without overshooting


def test_outline_points_follow_the_mask() -> None:
    m = np.zeros((100, 120), bool)
    m[20:60, 30:90] = True
    pts = outline_points(m, 40)
    assert 30 <= len(pts) <= 40
    assert np.all((pts[:, 0] >= 30) & (pts[:, 0] <= 89) & (pts[:, 1] >= 20) & (pts[:, 1] <= 59))
    assert len(outline_points(np.zeros((10, 10), bool), 8)) == 0
