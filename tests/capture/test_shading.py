"""Face shading of box hypotheses (capture.shading): which visible face a pixel lies on, and
the share of a part's colour variance its faces leave unexplained."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.shading import face_of_pixels, shading_cost
from capture.types import CameraIntrinsics
from models.geometry import BOX_CORNER_SIGNS, axis_angle_to_matrix, make_transform

INTR = CameraIntrinsics.from_fov(640, 480)
HALF = np.array([0.045, 0.05, 0.03])


def _standing(yaw: float) -> np.ndarray:
    """camera_from_part of a box 1 m ahead, standing (its Y along the camera's -Y, looked at
    from 30 deg above), turned yaw about its vertical axis."""
    pitch = axis_angle_to_matrix(np.array([np.deg2rad(-30.0), 0.0, 0.0]))
    flip = np.diag([1.0, -1.0, -1.0])  # part +Y up (camera -Y), part +Z towards the camera
    rot = pitch @ flip @ axis_angle_to_matrix(np.array([0.0, yaw, 0.0]))
    return make_transform(rot, [0.0, 0.0, 1.0])


def _drawn(pose: np.ndarray, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray]:
    """(image (480, 640, 3) uint8, mask) of the box at pose with each visible face filled in
    its own flat grey (Lambert-like: one light) plus speckle noise, drawn face by face with
    OpenCV (independent of capture.shading)."""
    img = np.full((480, 640, 3), 90, np.uint8)
    mask = np.zeros((480, 640), np.uint8)
    corners = (BOX_CORNER_SIGNS * HALF) @ pose[:3, :3].T + pose[:3, 3]
    uv = corners[:, :2] / corners[:, 2:] * [INTR.fx, INTR.fy] + [INTR.cx, INTR.cy]
    light = np.array([-0.4, -0.8, -0.45]) / np.linalg.norm([-0.4, -0.8, -0.45])
    for a in range(3):
        for s in (-1, 1):
            normal = pose[:3, a] * s
            ring = [i for i in range(8) if BOX_CORNER_SIGNS[i, a] == s]
            if normal @ corners[ring].mean(axis=0) >= 0:
                continue  # faces away from the camera
            poly = cv2.convexHull(np.round(uv[ring]).astype(np.int32))
            shade = int(60 + 150 * max(float(normal @ light), 0.0))
            cv2.fillConvexPoly(img, poly, (shade, shade, shade))
            cv2.fillConvexPoly(mask, poly, 1)
    noise = rng.integers(-12, 13, img.shape)
    return np.clip(img + noise, 0, 255).astype(np.uint8), mask > 0


def test_pixels_fall_on_the_visible_face() -> None:
    """A box seen square on from the front: its image centre lies on the face towards the
    camera (part +Z), a pixel far off on none; a hypothesis behind no pixel covers none."""
    pose = make_transform(np.diag([1.0, -1.0, -1.0]), [0.0, 0.0, 1.0])  # +Z faces the camera
    pix = np.array([[INTR.cx, INTR.cy], [5.0, 5.0]])
    face = face_of_pixels(INTR.matrix, pose[None], HALF[None], pix)
    assert face.shape == (1, 2)
    assert face[0, 1] == -1
    # face order: axis-major, sign - then + : +Z is index 5
    assert face[0, 0] == 5


def test_true_heading_explains_the_shading_best() -> None:
    """Boxes at 12 headings drawn with flat-shaded faces: over headings every 3 deg, the one
    whose faces leave the least colour variance is within 4 deg of the truth (up to a
    quarter turn), and its mirror heading (the one a front view's outline confuses it with)
    leaves clearly more."""
    rng = np.random.default_rng(5)
    yaws = np.deg2rad(np.arange(0.0, 90.0, 3.0))
    for true_deg in np.linspace(8.0, 82.0, 12):
        img, mask = _drawn(_standing(np.deg2rad(true_deg)), rng)
        ys, xs = np.nonzero(mask)
        poses = np.stack([_standing(y) for y in yaws])
        cost = shading_cost(INTR.matrix, poses, np.tile(HALF, (len(yaws), 1)),
                            np.stack([xs, ys], axis=1), img[ys, xs])
        best = float(np.degrees(yaws[int(np.argmin(cost))]))
        err = abs(best - true_deg) % 90.0
        assert min(err, 90.0 - err) <= 4.0, (true_deg, best)
        mirror = int(np.argmin(np.abs((90.0 - true_deg) - np.degrees(yaws))))
        if abs(true_deg - 45.0) > 10.0:  # (near 45 deg a box is its own mirror)
            assert cost[mirror] > cost.min() + 0.1


def test_bad_input_is_refused() -> None:
    pose = _standing(0.3)[None]
    with pytest.raises(ValueError, match="poses"):
        face_of_pixels(INTR.matrix, pose[0], HALF[None], np.zeros((3, 2)))
    with pytest.raises(ValueError, match="colours"):
        shading_cost(INTR.matrix, pose, HALF[None], np.zeros((3, 2)), np.zeros((2, 3)))
    flat = shading_cost(INTR.matrix, pose, HALF[None], np.zeros((3, 2)), np.full((3, 3), 7.0))
    assert np.all(flat == 1.0)  # one colour: nothing to explain
