"""Monocular silhouette lock: a box pose recovered from its outline (and tracks)."""

from __future__ import annotations

import numpy as np
from hypothesis import assume, given, settings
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
from tests.capture.scenes import box_silhouette

INTR = CameraIntrinsics.from_fov(640, 480)
HALF = np.array([0.035, 0.06, 0.022])


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _mask(camera_from_part: np.ndarray, half: np.ndarray) -> np.ndarray:
    """(480, 640) bool silhouette of the box [-half, half] (the hull of its corners)."""
    return box_silhouette(INTR.matrix, camera_from_part, half)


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
    # three faces in view: a box seen face-on (or edge-on to one face) outlines a rectangle
    # (or a four-sided hexagon) that hardly changes as it tilts about an axis in the image
    view = np.abs(truth[2, :3])
    assume(view.max() < 0.95 and view.min() > 0.15)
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


# --------------------------------------------------------------------------- starting pose


def _sym_angle(a: np.ndarray, b: np.ndarray) -> float:
    """Angle (deg) between rotations a and b up to the box's symmetries."""
    from models.geometry import box_symmetries

    best = max(float(np.trace(a.T @ b @ s)) for s in box_symmetries())
    return float(np.degrees(np.arccos(np.clip((best - 1) / 2, -1, 1))))


def test_symmetry_cell_grid_covers_every_box_orientation() -> None:
    """Every orientation lies within a few degrees of a grid rotation turned by a symmetry
    (the grid is one cell of SO(3) / box symmetries, ~n rotations)."""
    from capture.silhouette import symmetry_cell_grid
    from models.geometry import box_symmetries, random_rotation

    grid = symmetry_cell_grid(300)
    assert 200 <= len(grid) <= 400
    assert np.allclose(np.linalg.det(grid), 1.0)
    sym = box_symmetries()
    rots = random_rotation(np.random.default_rng(0), (200,))
    tr = np.einsum("gji,njk,skl->ngsil", grid, rots, sym)  # G^T R S
    cos = (np.trace(tr, axis1=3, axis2=4).reshape(len(rots), -1).max(axis=1) - 1) / 2
    assert np.degrees(np.arccos(np.clip(cos, -1, 1))).max() < 12.0


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 10_000))
def test_support_fit_is_exact_for_the_true_orientation_far_away(seed: int) -> None:
    """Far from the camera a box's outline is the zonotope of its projected axes: for the true
    orientation the support residual vanishes and the half extents come back."""
    from capture.silhouette import _support_fit
    from models.geometry import random_rotation

    rng = np.random.default_rng(seed)
    rot = random_rotation(rng)
    d = rot[:2] / np.linalg.norm(rot[:2], axis=0)  # projected axis directions
    sines = [abs(d[0, i] * d[1, j] - d[1, i] * d[0, j]) for i, j in ((0, 1), (1, 2), (0, 2))]
    # an axis along the view shows no extent; two axes projecting onto one line share theirs
    assume(np.abs(rot[2]).max() < 0.8 and min(sines) > 0.3)
    half = rng.permutation([0.5, 1.0, 1.5])
    pose = make_transform(rot, [0.0, 0.0, 40.0])  # 40 m: weak perspective is near exact
    uv = project_points(INTR.matrix, (BOX_CORNER_SIGNS * half) @ rot.T + pose[:3, 3])
    ang = np.linspace(0, 2 * np.pi, 36, endpoint=False)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    support = (uv @ u.T).max(axis=0)
    res, x = _support_fit(INTR.matrix, u, support, uv.mean(axis=0), 40.0, rot[None])
    size = float(np.ptp(uv, axis=0).max())  # px; perspective leaves ~0.5 % of it
    assert res[0] < 0.01 * size
    assert np.allclose(x[0, 2:], half, rtol=0.05, atol=0.03)
    turned = axis_angle_to_matrix(np.array([0.0, 0.0, 0.3])) @ rot  # turned in the image
    res2, _ = _support_fit(INTR.matrix, u, support, uv.mean(axis=0), 40.0, turned[None])
    assert res2[0] > 3 * res[0]


def _upright_box(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(camera_from_part (4, 4), half (3,), world up in the camera (3,)): a box standing upright
    (turned about gravity, tilted up to 10 deg) about 1 m in front of a camera looking 30 deg
    down."""
    pitch = axis_angle_to_matrix(np.array([np.deg2rad(-30.0), 0.0, 0.0]))  # camera from level
    up = pitch @ np.array([0.0, -1.0, 0.0])  # world up in the camera frame (camera y is down)
    yaw = axis_angle_to_matrix(up * rng.uniform(-np.pi, np.pi))
    tilt_axis = np.cross(up, rng.normal(size=3))
    tilt = axis_angle_to_matrix(tilt_axis / np.linalg.norm(tilt_axis)
                                * np.deg2rad(rng.uniform(0, 10)))
    base = np.stack([np.cross(up, pitch[:, 2]), up, np.zeros(3)], axis=1)
    base[:, 0] /= np.linalg.norm(base[:, 0])
    base[:, 2] = np.cross(base[:, 0], base[:, 1])
    half = np.array([rng.uniform(0.025, 0.05), rng.uniform(0.04, 0.08), rng.uniform(0.02, 0.04)])
    truth = make_transform(tilt @ yaw @ base,
                           [rng.uniform(-0.1, 0.1), rng.uniform(-0.05, 0.1), 1.0])
    return truth, half, up


def test_outline_hypotheses_find_upright_boxes_seen_from_above() -> None:
    """Upright boxes seen from above are found from their mask alone (40 random ones): the
    best hypothesis within 5 deg (up to the box's symmetries) in the median and 12 deg for
    nine in ten (a face seen head-on leaves its tilt to the prior), its depth kept, its
    extents within 20 % in the median."""
    from capture.silhouette import OutlineInitConfig, outline_box_hypotheses

    rng = np.random.default_rng(7)
    errs, sizes = [], []
    for _ in range(40):
        truth, half, up = _upright_box(rng)
        hyps = outline_box_hypotheses(INTR.matrix, _mask(truth, half), 1.0, up,
                                      OutlineInitConfig())
        assert hyps
        pose, got = hyps[0].pose, hyps[0].half
        assert abs(pose[2, 3] - 1.0) < 1e-6
        errs.append(_sym_angle(pose[:3, :3], truth[:3, :3]))
        sizes.append(np.abs(np.sort(got) / np.sort(half) - 1).max())
    assert np.median(errs) < 5.0 and np.percentile(errs, 90) < 12.0
    assert np.median(sizes) < 0.2


def test_outline_hypotheses_without_the_upright_prior_are_worse() -> None:
    """The upright prior is what picks the right one of the outline's depth-reversed pair
    when the camera looks down: without it, the first hypothesis is wrong more often."""
    from capture.silhouette import OutlineInitConfig, outline_box_hypotheses

    rng = np.random.default_rng(11)
    wrong = {0.0: 0, OutlineInitConfig().upright_px_per_deg: 0}
    for _ in range(20):
        truth, half, up = _upright_box(rng)
        mask = _mask(truth, half)
        for w in wrong:
            pose = outline_box_hypotheses(INTR.matrix, mask, 1.0, up,
                                          OutlineInitConfig(upright_px_per_deg=w))[0][0]
            wrong[w] += _sym_angle(pose[:3, :3], truth[:3, :3]) > 12.0
    assert wrong[OutlineInitConfig().upright_px_per_deg] < wrong[0.0]


def test_cover_map_measures_the_way_back_to_the_allowed_pixels() -> None:
    from capture.silhouette import CoverMap

    allowed = np.zeros((120, 160), bool)
    allowed[40:80, 50:90] = True
    cover = CoverMap(allowed, allowed, margin_px=30)
    d, g = cover.sample(np.array([[60.0, 60.0], [100.0, 60.0], [70.0, 30.0]]))
    assert d[0] == 0.0
    assert abs(d[1] - 11.0) < 1.0 and abs(d[2] - 10.0) < 1.0
    assert g[1, 0] > 0.5 and abs(g[1, 1]) < 0.2  # further away to the right
    assert g[2, 1] < -0.5  # ... and upwards


def test_cover_keeps_a_box_from_growing_over_the_background() -> None:
    """Only the left half of the outline given (the right half touches a neighbour, say), the
    box starting 30 % too big: with the cover term it ends on the mask (its size over its
    distance, what an outline can tell, within 10 %), with or without the outline's pull."""
    from capture.silhouette import CoverMap

    truth = make_transform(axis_angle_to_matrix(np.array([0.2, 0.5, 0.1])), [0.0, 0.0, 1.0])
    mask = _mask(truth, HALF)
    outline = outline_points(mask, 96)
    left = outline[outline[:, 0] < np.median(outline[:, 0])]
    big = HALF * 1.3
    cfg = SilhouetteConfig(iters=15, track_weight=0.0, extent_prior=1.0)
    for outline in (left, left[:12]):
        pose, lo, hi, _ = refine_silhouette(INTR.matrix, truth, -big, big, outline,
                                            np.zeros((0, 3)), np.zeros((0, 2)), cfg,
                                            extent=True, cover=CoverMap(mask, mask))
        size = (hi - lo) / 2 / pose[2, 3]
        assert np.all(size < 1.1 * HALF) and np.all(size > 0.9 * HALF)


def test_redetection_replaces_a_wrong_box_and_keeps_a_right_one() -> None:
    """better_outline_box: a box turned 40 deg off its outline gets a replacement near the
    truth (up to the box's symmetries, at the same depth); the right box gets none."""
    from capture.silhouette import OutlineInitConfig, better_outline_box

    rng = np.random.default_rng(5)
    truth, half, up = _upright_box(rng)
    mask = _mask(truth, half)
    cfg = OutlineInitConfig()
    assert better_outline_box(INTR.matrix, mask, truth, -half, half, up, cfg, 0.3) is None
    wrong = truth @ make_transform(axis_angle_to_matrix(np.array([0.0, 0.7, 0.3])), np.zeros(3))
    got = better_outline_box(INTR.matrix, mask, wrong, -half, half, up, cfg, 0.3)
    assert got is not None
    pose, new_half = got
    assert _sym_angle(pose[:3, :3], truth[:3, :3]) < 8.0
    assert abs(pose[2, 3] - truth[2, 3]) < 1e-6
    assert np.allclose(np.sort(new_half), np.sort(half), rtol=0.25)
