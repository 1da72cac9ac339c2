"""Monocular structure from motion: the bundle adjustment and the keyframe bookkeeping."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.sfm import PartStructure, SfmConfig, bundle_adjust, project
from capture.types import CameraIntrinsics
from models.geometry import axis_angle_to_matrix, invert_transform, make_transform

INTR = CameraIntrinsics.from_fov(640, 480)


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _box_surface(rng: np.random.Generator, half: np.ndarray, n: int) -> np.ndarray:
    """n points on the surface of the box [-half, half] (part frame)."""
    p = rng.uniform(-1, 1, (n, 3))
    axis = rng.integers(0, 3, n)
    p[np.arange(n), axis] = np.sign(p[np.arange(n), axis] + 1e-9)
    return p * half


def _scene(seed: int, turn_deg: float, n_frames: int = 6, n_pts: int = 40):
    """A part 1 m in front of the camera turning by turn_deg in all over n_frames views."""
    rng = np.random.default_rng(seed)
    half = np.array([0.045, 0.05, 0.03])
    pts = _box_surface(rng, half, n_pts)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    base = make_transform(axis_angle_to_matrix(rng.normal(size=3) * 0.5), [0.02, -0.03, 1.0])
    poses = np.stack([base @ make_transform(
        axis_angle_to_matrix(axis * np.deg2rad(turn_deg) * i / (n_frames - 1)), np.zeros(3))
        for i in range(n_frames)])
    poses[:, :3, 3] += rng.normal(0, 0.01, (n_frames, 3))
    return rng, pts, poses


@settings(max_examples=12, deadline=None)
@given(seed=st.integers(0, 10_000), turn=st.floats(35.0, 60.0), noise=st.sampled_from([0.0, 0.3]))
def test_bundle_adjustment_recovers_structure_and_relative_rotation(seed: int, turn: float,
                                                                    noise: float) -> None:
    """From a relief guess 1 cm off and poses 3 degrees off, the views of a turning part give
    back its relative rotations (within 1 degree from exact pixels, 6 degrees at 0.3 px of
    noise: relief and rotation trade off, the bas-relief ambiguity) and its points up to the
    gauge (within 2 / 8 mm). At 0.3 px, over 206 scenes turning 35 or 45 degrees: rotation
    p99 3.6, max 4.7 degrees; structure p99 3.5 mm; the worst Hypothesis found 5.9 mm (the
    former 3 degree / 5 mm bounds failed on about 1 scene in 20: a flaky test)."""
    rng, pts, poses = _scene(seed, turn)
    k = INTR.matrix
    f_idx = np.repeat(np.arange(len(poses)), len(pts))
    p_idx = np.tile(np.arange(len(pts)), len(poses))
    px = project(k, poses, pts).reshape(-1, 2) + rng.normal(0, 1, (len(f_idx), 2)) * noise
    guess = pts + rng.normal(0, 0.01, pts.shape)
    start = poses.copy()
    for i in range(1, len(poses)):
        start[i] = make_transform(axis_angle_to_matrix(rng.normal(size=3) * np.deg2rad(3)),
                                  rng.normal(0, 0.005, 3)) @ poses[i]
    cfg = SfmConfig(iters=20, prior_m=0.1 if noise == 0 else 0.012)  # exact pixels: data wins
    out_poses, out_pts, err = bundle_adjust(k, start, guess, guess, f_idx, p_idx, px, cfg)
    assert np.median(err) < 0.2 + 2 * noise
    for i in range(1, len(poses)):
        rel_true = poses[i, :3, :3] @ poses[0, :3, :3].T
        rel_est = out_poses[i, :3, :3] @ out_poses[0, :3, :3].T
        assert _angle(rel_true, rel_est) < (1.0 if noise == 0 else 6.0)
    # the structure up to the gauge (a rigid motion + scale the prior pins only loosely)
    cam_true = np.einsum("ij,nj->ni", poses[0, :3, :3], pts) + poses[0, :3, 3]
    cam_est = np.einsum("ij,nj->ni", out_poses[0, :3, :3], out_pts) + out_poses[0, :3, 3]
    c_t, c_e = cam_true - cam_true.mean(0), cam_est - cam_est.mean(0)
    scale = np.linalg.norm(c_t) / np.linalg.norm(c_e)
    u, _, vt = np.linalg.svd(c_t.T @ c_e)
    r = u @ np.diag([1, 1, np.linalg.det(u @ vt)]) @ vt
    assert np.median(np.linalg.norm(c_t - scale * c_e @ r.T, axis=1)) < (
        0.002 if noise == 0 else 0.008)


def test_keyframes_need_parallax_and_keep_the_widest_spread() -> None:
    cfg = SfmConfig(keyframe_deg=3.0, keyframe_every=100, max_keyframes=4)
    s = PartStructure(cfg)
    ids = np.arange(10)
    px = np.zeros((10, 2))
    added = []
    for i in range(40):  # turns 1 degree per frame
        pose = make_transform(axis_angle_to_matrix(np.array([0.0, np.deg2rad(i), 0.0])),
                              [0, 0, 1.0])
        added.append(s.observe(i, pose, ids, px))
    assert added[0] and not added[1] and not added[2] and sum(added[:6]) == 2
    assert len(s.keyframes) == 4
    assert s.keyframes[-1].frame >= 35  # the newest view is always kept
    assert s.span_deg() > 30.0  # the first view is kept: it is furthest from the others
    assert s.confident
    few = PartStructure(cfg)
    assert not few.observe(0, np.eye(4), ids[:3], px[:3])  # too few tracks for a keyframe


def test_adjust_moves_anchors_towards_the_true_structure() -> None:
    rng, pts, poses = _scene(3, 30.0, n_frames=8)
    s = PartStructure(SfmConfig(keyframe_deg=0.0, iters=10))
    ids = np.arange(len(pts)) + 100
    guess = pts + rng.normal(0, 0.01, pts.shape)
    s.remember_priors(ids, guess)
    for i, pose in enumerate(poses):
        px = project(INTR.matrix, pose, pts)
        s.observe(i, pose, ids, px)
    out = s.adjust(INTR.matrix, ids, guess)
    assert out is not None
    anchors, outlier, newest = out
    assert not outlier.any()
    assert np.median(np.linalg.norm(anchors - pts, axis=1)) < 0.5 * np.median(
        np.linalg.norm(guess - pts, axis=1))
    assert _angle(newest[:3, :3], poses[-1, :3, :3]) < 2.0
    assert invert_transform(newest).shape == (4, 4)
