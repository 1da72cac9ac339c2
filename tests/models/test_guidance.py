"""Box-joint spatial guidance pulls joints into their boxes."""

from __future__ import annotations

import numpy as np

from models import geometry as g
from models.guidance import GuidanceConfig, box_joint_gaps, coverage, guide_motion
from models.skeleton import CANONICAL, REST_PELVIS_HEIGHT


def _box_around(points: np.ndarray, offset: np.ndarray) -> np.ndarray:
    c, a, h = g.pca_box(points + offset, margin=0.03)
    return g.box_to_corners(c, a, h)


def test_gaps_are_zero_inside_and_exact_outside() -> None:
    corners = g.box_to_corners(np.zeros(3), np.eye(3), np.ones(3))[None, None]  # (1,1,8,3)
    pos = np.array([[[0.5, 0, 0], [3.0, 0, 0], [0, -2.0, 0]]])  # (1, 3, 3)
    gap, dist, w = box_joint_gaps(pos, corners, np.ones((1, 1), bool), tau_m=0.1)
    assert np.allclose(dist[0, 0], [0.0, 2.0, 1.0])
    assert np.allclose(gap[0, 0, 1], [2.0, 0, 0]) and np.allclose(gap[0, 0, 2], [0, -1.0, 0])
    assert np.isclose(w.sum(), 1.0) and w[0, 0, 0] > 0.99


def test_guidance_moves_motion_into_displaced_boxes() -> None:
    rng = np.random.default_rng(0)
    t = 6
    local = g.axis_angle_to_matrix(rng.normal(scale=0.2, size=(t, 22, 3)))
    root = np.tile([0.0, REST_PELVIS_HEIGHT, 0.0], (t, 1))
    pos = CANONICAL.fk(local, root)[0]
    groups = [[15, 12], [20, 18], [10, 7], [0, 3, 6]]  # head, left hand, left foot, torso
    shift = np.array([0.25, 0.0, 0.1])  # every box displaced 25 cm from the body
    corners = np.stack([[_box_around(pos[f, grp], shift) for grp in groups] for f in range(t)])
    valid = np.ones((t, len(groups)), bool)
    before = coverage(pos, corners, valid)
    r2, l2 = guide_motion(root, local, corners, valid, GuidanceConfig(iterations=12))
    after_pos = CANONICAL.fk(l2, r2)[0]
    after = coverage(after_pos, corners, valid)
    _, d_before, _ = box_joint_gaps(pos, corners, valid, 1.0)
    _, d_after, _ = box_joint_gaps(after_pos, corners, valid, 1.0)
    gap_before, gap_after = d_before.min(-1).mean(), d_after.min(-1).mean()
    assert before < 0.5 and after >= 0.8, (before, after)
    assert gap_before > 0.1 and gap_after < 0.005, (gap_before, gap_after)
    # rotations stay proper and bone lengths are untouched (FK)
    assert np.allclose(np.linalg.det(l2), 1.0)


def test_frame_weight_zero_leaves_history_alone() -> None:
    t = 3
    local = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()
    root = np.tile([0.0, 1.0, 0.0], (t, 1))
    corners = g.box_to_corners(np.array([1.0, 1.0, 0.0]), np.eye(3), np.full(3, 0.05))
    corners = np.broadcast_to(corners, (t, 1, 8, 3))
    r2, l2 = guide_motion(root, local, corners, np.ones((t, 1), bool),
                          frame_weight=np.array([0.0, 1.0, 1.0]))
    assert np.allclose(r2[0], root[0]) and np.allclose(l2[0], local[0])
    assert not np.allclose(r2[1], root[1])
