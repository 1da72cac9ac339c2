"""Property tests for models.geometry: conversions round-trip, Kabsch recovers transforms."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from models import geometry as g

seeds = st.integers(0, 2**32 - 1)
ORDERS = ["XYZ", "XZY", "YXZ", "YZX", "ZXY", "ZYX"]


def _is_rotation(m: np.ndarray) -> bool:
    eye = np.broadcast_to(np.eye(3), m.shape)
    return bool(np.allclose(m @ np.swapaxes(m, -1, -2), eye, atol=1e-9)
                and np.allclose(np.linalg.det(m), 1.0, atol=1e-9))


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_quat_matrix_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q = g.quat_normalize(rng.normal(size=(16, 4)))
    m = g.quat_to_matrix(q)
    assert _is_rotation(m)
    q2 = g.matrix_to_quat(m)
    assert np.all(q2[:, 0] >= 0)
    # q and -q are the same rotation
    assert np.allclose(np.abs(np.sum(q * q2, axis=-1)), 1.0, atol=1e-9)
    assert np.allclose(g.quat_to_matrix(q2), m, atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_quat_multiply_matches_matrix_product(seed: int) -> None:
    rng = np.random.default_rng(seed)
    a, b = rng.normal(size=(2, 8, 4))
    lhs = g.quat_to_matrix(g.quat_multiply(a, b))
    assert np.allclose(lhs, g.quat_to_matrix(a) @ g.quat_to_matrix(b), atol=1e-9)
    assert np.allclose(g.quat_to_matrix(g.quat_conjugate(g.quat_normalize(a))),
                       np.swapaxes(g.quat_to_matrix(a), -1, -2), atol=1e-9)


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_rot6d_round_trip_and_gram_schmidt(seed: int) -> None:
    rng = np.random.default_rng(seed)
    m = g.random_rotation(rng, (10,))
    assert np.allclose(g.rot6d_to_matrix(g.matrix_to_rot6d(m)), m, atol=1e-9)
    noisy = g.matrix_to_rot6d(m) + 0.05 * rng.normal(size=(10, 6))
    assert _is_rotation(g.rot6d_to_matrix(noisy))


def test_rot6d_torch_matches_numpy() -> None:
    import torch

    rng = np.random.default_rng(0)
    d6 = rng.normal(size=(32, 6))
    ref = g.rot6d_to_matrix(d6)
    out = g.rot6d_to_matrix_torch(torch.from_numpy(d6)).numpy()
    assert np.allclose(out, ref, atol=1e-12)
    back = g.matrix_to_rot6d_torch(torch.from_numpy(ref)).numpy()
    assert np.allclose(back, g.matrix_to_rot6d(ref), atol=1e-12)


@settings(max_examples=40, deadline=None)
@given(seeds, st.sampled_from(ORDERS))
def test_euler_round_trip(seed: int, order: str) -> None:
    rng = np.random.default_rng(seed)
    ang = rng.uniform([-170, -85, -170], [170, 85, 170], size=(12, 3))
    m = g.euler_to_matrix(ang, order)
    assert _is_rotation(m)
    assert np.allclose(g.matrix_to_euler(m, order), ang, atol=1e-7)
    # explicit composition convention: R = R_a @ R_b @ R_c
    axes = {c: np.eye(3)[i] for i, c in enumerate("XYZ")}
    manual = np.eye(3)
    for k, c in enumerate(order):
        manual = manual @ g.axis_angle_to_matrix(axes[c] * np.deg2rad(ang[0, k]))
    assert np.allclose(m[0], manual)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_axis_angle_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    axis = g.quat_normalize(np.c_[np.zeros(8), rng.normal(size=(8, 3))])[:, 1:]
    v = axis * rng.uniform(0.0, np.pi - 1e-3, size=(8, 1))
    assert np.allclose(g.matrix_to_axis_angle(g.axis_angle_to_matrix(v)), v, atol=1e-8)


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_slerp_endpoints_and_constant_speed(seed: int) -> None:
    rng = np.random.default_rng(seed)
    q0, q1 = g.quat_normalize(rng.normal(size=(2, 4)))
    assert np.allclose(np.abs(g.quat_slerp(q0, q1, 0.0) @ q0), 1.0)
    assert np.allclose(np.abs(g.quat_slerp(q0, q1, 1.0) @ q1), 1.0)
    qs = g.quat_slerp(q0, q1, np.linspace(0, 1, 5))
    steps = [np.arccos(min(1.0, abs(float(qs[i] @ qs[i + 1])))) for i in range(4)]
    assert np.allclose(steps, steps[0], atol=1e-7)


@settings(max_examples=50, deadline=None)
@given(seeds, st.booleans())
def test_kabsch_recovers_noisy_rigid_transform(seed: int, with_scale: bool) -> None:
    rng = np.random.default_rng(seed)
    src = rng.normal(size=(40, 3))
    r = g.random_rotation(rng)
    t = rng.normal(size=3)
    s = rng.uniform(0.5, 2.0) if with_scale else 1.0
    dst = s * src @ r.T + t + rng.normal(scale=1e-3, size=src.shape)
    dst_from_src, scale = g.kabsch_umeyama(src, dst, with_scale=with_scale)
    assert np.allclose(dst_from_src[:3, :3], r, atol=1e-2)
    assert np.allclose(dst_from_src[:3, 3], t, atol=1e-2)
    assert abs(scale - s) < 1e-2
    assert _is_rotation(dst_from_src[:3, :3])


def test_kabsch_rejects_bad_shapes() -> None:
    import pytest

    with pytest.raises(ValueError, match="must be"):
        g.kabsch_umeyama(np.zeros((4, 3)), np.zeros((5, 3)))


@settings(max_examples=50, deadline=None)
@given(seeds)
def test_box_corners_round_trip(seed: int) -> None:
    rng = np.random.default_rng(seed)
    center = rng.normal(size=3)
    axes = g.random_rotation(rng)
    half = rng.uniform(0.01, 1.0, size=3)
    corners = g.box_to_corners(center, axes, half)
    assert corners.shape == (8, 3)
    # corner i sits at the documented sign pattern
    local = (corners - center) @ axes
    assert np.allclose(local, g.BOX_CORNER_SIGNS * half)
    c2, a2, h2 = g.corners_to_box(corners)
    assert np.allclose(c2, center) and np.allclose(a2, axes) and np.allclose(h2, half)
    assert np.allclose(g.box_to_corners(c2, a2, h2), corners)
    # 12 edges, each of length 2 * one half extent
    lengths = np.linalg.norm(corners[g.BOX_EDGES[:, 0]] - corners[g.BOX_EDGES[:, 1]], axis=-1)
    assert len(g.BOX_EDGES) == 12
    assert np.allclose(np.sort(lengths), np.sort(np.repeat(2 * half, 4)))


@settings(max_examples=40, deadline=None)
@given(seeds)
def test_pca_box_contains_points_and_is_deterministic(seed: int) -> None:
    rng = np.random.default_rng(seed)
    pts = rng.normal(size=(60, 3)) * np.array([1.0, 0.3, 0.1]) @ g.random_rotation(rng).T
    c, a, h = g.pca_box(pts, margin=0.01)
    assert _is_rotation(a)
    assert np.all(g.points_in_box(pts, c, a, h))
    assert not np.any(g.points_in_box(pts * 0 + c + 10.0, c, a, h))
    c2, a2, h2 = g.pca_box(pts[::-1], margin=0.01)
    assert np.allclose(a, a2) and np.allclose(h, h2) and np.allclose(c, c2)


@settings(max_examples=40, deadline=None)
@given(seeds, st.floats(0.0, 1.0))
def test_se3_interpolation_is_a_geodesic(seed: int, alpha: float) -> None:
    rng = np.random.default_rng(seed)
    a = g.make_transform(g.random_rotation(rng), rng.normal(size=3))
    b = g.make_transform(g.random_rotation(rng), rng.normal(size=3))
    assert np.allclose(g.se3_interpolate(a, b, 0.0), a, atol=1e-9)
    assert np.allclose(g.se3_interpolate(a, b, 1.0), b, atol=1e-7)
    mid = g.se3_interpolate(a, b, alpha)
    assert _is_rotation(mid[:3, :3])
    # rotation part is the slerp of the endpoint rotations
    qa, qb = g.matrix_to_quat(a[:3, :3]), g.matrix_to_quat(b[:3, :3])
    assert np.allclose(mid[:3, :3], g.quat_to_matrix(g.quat_slerp(qa, qb, alpha)), atol=1e-6)
    # exp/log inverse
    tw = g.se3_log(g.invert_transform(a) @ b)
    assert np.allclose(a @ g.se3_exp(tw), b, atol=1e-7)


def test_transform_points_and_inverse() -> None:
    rng = np.random.default_rng(3)
    b_from_a = g.make_transform(g.random_rotation(rng), rng.normal(size=3))
    p = rng.normal(size=(7, 3))
    back = g.transform_points(g.invert_transform(b_from_a), g.transform_points(b_from_a, p))
    assert np.allclose(back, p)
