"""Resampling (slerp / linear, irregular times), grounding + facing, left/right mirroring."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from distill.normalize import ground_and_face, heading, mirror
from distill.resample import resample
from models import geometry as g
from models.skeleton import CANONICAL, FOOT_JOINTS, LEFT_RIGHT_PAIRS
from tests.distill.fixtures import canonical_motion


def test_slerp_midpoints_and_linear_root() -> None:
    rot = g.axis_angle_to_matrix(np.array([[[0, 0, 0.0]], [[0, np.pi / 2, 0]]]))  # (2, 1, 3, 3)
    q, r = resample(g.matrix_to_quat(rot), np.array([[0, 0, 0], [1.0, 2, 3]]),
                    np.array([0.0, 0.1]), fps=20)
    assert q.shape == (3, 1, 4) and r.shape == (3, 3)
    np.testing.assert_allclose(g.matrix_to_axis_angle(g.quat_to_matrix(q[1, 0])),
                               [0, np.pi / 4, 0], atol=1e-9)
    np.testing.assert_allclose(r[1], [0.5, 1, 1.5])


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0.01, 0.08), min_size=2, max_size=12), st.integers(0, 2**16))
def test_resample_irregular_times_hits_the_geodesic(gaps: list[float], seed: int) -> None:
    rng = np.random.default_rng(seed)
    times = np.concatenate([[0.0], np.cumsum(gaps)])
    # one rotation about a fixed axis, angle linear in time: slerp reproduces it exactly
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    rate = rng.uniform(-3, 3)
    quat = g.matrix_to_quat(g.axis_angle_to_matrix(np.outer(rate * times, axis)))[:, None]
    root = np.outer(times, [1.0, -2.0, 0.5])
    q, r = resample(quat, root, times, fps=20)
    t_out = np.arange(len(q)) / 20
    assert len(q) == int(np.floor(times[-1] * 20 + 1e-6)) + 1 and t_out[-1] <= times[-1] + 1e-9
    want = g.axis_angle_to_matrix(np.outer(rate * t_out, axis))
    np.testing.assert_allclose(g.quat_to_matrix(q[:, 0]), want, atol=1e-9)
    np.testing.assert_allclose(r, np.outer(t_out, [1.0, -2.0, 0.5]), atol=1e-12)


def test_resample_rejects_bad_times() -> None:
    with pytest.raises(ValueError, match="strictly increasing"):
        resample(np.ones((3, 1, 4)), np.zeros((3, 3)), np.array([0, 0.1, 0.1]))
    with pytest.raises(ValueError, match="T >= 2"):
        resample(np.ones((1, 1, 4)), np.zeros((1, 3)), np.array([0.0]))


def test_ground_and_face() -> None:
    loc, root = canonical_motion(seed=2)
    turn = g.axis_angle_to_matrix(np.array([0, 1.2, 0]))
    loc[:, 0] = turn @ loc[:, 0]
    root = root @ turn.T + np.array([3.0, 0.4, -1.0])
    before = CANONICAL.fk(loc, root)[0]
    loc2, root2, pos = ground_and_face(loc, root)
    np.testing.assert_allclose(CANONICAL.fk(loc2, root2)[0], pos, atol=1e-9)
    assert abs(heading(pos[0])) < 1e-9
    assert pos[:, list(FOOT_JOINTS), 1].min() == pytest.approx(0.0, abs=1e-12)
    np.testing.assert_allclose(root2[0, [0, 2]], 0.0, atol=1e-12)
    d0 = np.linalg.norm(before[:, None] - before[:, :, None], axis=-1)
    d1 = np.linalg.norm(pos[:, None] - pos[:, :, None], axis=-1)
    np.testing.assert_allclose(d0, d1, atol=1e-9)  # a rigid move of the whole clip
    np.testing.assert_allclose(loc2[:, 1:], loc[:, 1:])


def test_mirror_swaps_sides_and_flips_x() -> None:
    loc, root = canonical_motion(seed=4)
    pos = CANONICAL.fk(loc, root)[0]
    ml, mr = mirror(loc, root)
    mpos = CANONICAL.fk(ml, mr)[0]
    want = pos * np.array([-1.0, 1, 1])
    for a, b in LEFT_RIGHT_PAIRS:
        want[:, [a, b]] = want[:, [b, a]]
    np.testing.assert_allclose(mpos, want, atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(ml), 1.0)
    back = mirror(ml, mr)
    np.testing.assert_allclose(back[0], loc, atol=1e-12)
    np.testing.assert_allclose(back[1], root)
