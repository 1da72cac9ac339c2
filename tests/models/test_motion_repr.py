"""The window frame (models.motion_repr.WindowFrame, box_heading): property tests."""

from __future__ import annotations

import numpy as np
import pytest

from models import geometry as g
from models.motion_repr import (
    MOTION_DIM,
    WindowFrame,
    box_heading,
    features_to_positions,
    motion_to_features,
    yaw_matrix,
)
from models.skeleton import NUM_JOINTS


def _features(rng: np.random.Generator, t: int = 6) -> np.ndarray:
    root = rng.normal(size=(t, 3))
    rot = g.random_rotation(rng, (t, NUM_JOINTS))
    return motion_to_features(root, rot, (rng.random((t, 4)) > 0.5).astype(np.float32))


def _boxes(rng: np.random.Generator, yaw: float, centre: np.ndarray) -> np.ndarray:
    """(1, 3, 8, 3): three boxes along a line (a 'shoulder line') turned by ``yaw``."""
    r = yaw_matrix(yaw)
    out = []
    for x in (-0.3, 0.0, 0.3):
        c = r @ np.array([x, 1.0 + rng.normal(scale=0.05), 0.0]) + centre
        out.append(g.box_to_corners(c, r, np.array([0.1, 0.2, 0.05])))
    return np.stack(out)[None]


@pytest.mark.parametrize("seed", range(5))
def test_window_frame_round_trips_and_commutes_with_fk(seed: int) -> None:
    rng = np.random.default_rng(seed)
    wf = WindowFrame(np.array([rng.normal(), 0.0, rng.normal()]), float(rng.uniform(-3, 3)))
    f = _features(rng)
    local = wf.features_to_window(f)
    assert local.shape == (6, MOTION_DIM)
    assert np.allclose(wf.features_to_world(local), f, atol=1e-5)
    # turning the features is turning the skeleton: FK commutes with the frame change
    assert np.allclose(features_to_positions(local),
                       wf.points_to_window(features_to_positions(f)), atol=1e-4)
    p = rng.normal(size=(4, 3))
    assert np.allclose(wf.points_to_world(wf.points_to_window(p)), p)
    # local joint rotations and contacts do not change
    assert np.allclose(local[:, 9:], f[:, 9:], atol=1e-6)


@pytest.mark.parametrize("yaw", [-1.2, -0.4, 0.0, 0.7, 1.4])
def test_box_heading_follows_a_turn_of_the_boxes(yaw: float) -> None:
    rng = np.random.default_rng(1)
    centre = np.array([0.5, 0.0, -2.0])
    corners = _boxes(rng, yaw, centre)
    valid = np.ones(corners.shape[:2], bool)
    assert box_heading(corners, valid) == pytest.approx(yaw, abs=1e-6)
    # in its own window frame the boxes' heading is 0 and their anchor the origin
    wf = WindowFrame.from_boxes(corners, valid, heading=True)
    local = wf.corners_to_window(corners, valid)
    assert box_heading(local, valid) == pytest.approx(0.0, abs=1e-5)
    assert np.allclose(local.mean(axis=(1, 2))[0, [0, 2]], 0.0, atol=1e-5)
    # without heading only the anchor moves
    flat = WindowFrame.from_boxes(corners, valid, heading=False)
    assert flat.yaw == 0.0 and np.allclose(flat.shift[[0, 2]], centre[[0, 2]], atol=1e-6)


def test_no_box_means_fallback_anchor_and_no_turn() -> None:
    corners = np.zeros((3, 2, 8, 3))
    valid = np.zeros((3, 2), bool)
    assert box_heading(corners, valid) == 0.0
    wf = WindowFrame.from_boxes(corners, valid, heading=True, fallback_xz=np.array([1.0, 2.0]))
    assert wf.yaw == 0.0 and np.allclose(wf.shift, [1.0, 0.0, 2.0])
    # invalid slots keep their (zero) corners
    assert np.all(wf.corners_to_window(corners, valid) == 0.0)
