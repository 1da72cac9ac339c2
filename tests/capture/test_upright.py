"""Boxes of given orientations and the heading of a standing part (capture.upright): the
batched box fit, the zonotope fit with extents held non-negative, and the heading from the
outline and the face shading."""

from __future__ import annotations

import numpy as np
import pytest

from capture.silhouette import OutlineInitConfig, _support, _support_fit
from capture.upright import (
    UprightConfig,
    box_fit_at,
    box_fits_at,
    shade_image,
    upright_outline_box,
    yaw_turns,
)
from models.geometry import axis_angle_to_matrix, box_symmetries, make_transform
from tests.capture.test_puppet_model import INTR, _camera_from_world_r, _silhouette
from tests.capture.test_shading import HALF, _drawn


def _sym_angle(a: np.ndarray, b: np.ndarray) -> float:
    best = max(float(np.trace(a.T @ b @ s)) for s in box_symmetries())
    return float(np.degrees(np.arccos(np.clip((best - 1) / 2, -1, 1))))


def _body(yaw: float) -> np.ndarray:
    r = _camera_from_world_r() @ axis_angle_to_matrix(np.array([0.0, yaw, 0.0]))
    return make_transform(r, [0.02, 0.03, 1.0])


def test_batched_box_fit_matches_one_at_a_time() -> None:
    """box_fits_at over 45 headings gives each heading's box_fit_at (centre, extents, flat),
    including the headings whose depth axis looks along the view (the thickness prior)."""
    cfg = OutlineInitConfig()
    mask = _silhouette(_body(0.4), HALF)
    rots = np.einsum("ij,njk->nik", _camera_from_world_r(), yaw_turns(2.0))
    poses, halves, flat = box_fits_at(INTR.matrix, mask, rots, 1.0, cfg)
    held = 0
    for n, rot in enumerate(rots):
        one = box_fit_at(INTR.matrix, mask, rot, 1.0, cfg)
        assert np.allclose(one.pose, poses[n]) and np.allclose(one.half, halves[n])
        assert one.flat == flat[n]
        ray = one.pose[:3, 3] / np.linalg.norm(one.pose[:3, 3])
        held += np.abs(rot.T @ ray).max() > cfg.view_axis_cos
    assert held > 0  # the thickness-prior branch was exercised
    with pytest.raises(ValueError, match="rotations"):
        box_fits_at(INTR.matrix, mask, rots[0], 1.0, cfg)


def test_non_negative_extents_never_fit_worse() -> None:
    """Holding extents >= 0 (nonneg) fits every heading at least as well as clipping the free
    solution, and far better where the free fit wanted a negative extent."""
    cfg = OutlineInitConfig()
    mask = _silhouette(_body(0.7), HALF)
    pts, u, support = _support(mask, None, cfg, __import__("capture.silhouette").silhouette
                               .SilhouetteConfig())
    rots = np.einsum("ij,njk->nik", _camera_from_world_r(), yaw_turns(2.0))
    clipped, _ = _support_fit(INTR.matrix, u, support, pts.mean(axis=0), 1.0, rots)
    held, x = _support_fit(INTR.matrix, u, support, pts.mean(axis=0), 1.0, rots, nonneg=True)
    assert np.all(held <= clipped + 1e-9) and np.all(x[:, 2:] >= 0)


def test_heading_with_shading_under_a_head() -> None:
    """A box standing in front of the camera with a head box on top hiding its top face
    (drawn over it): from its outline and the face shading of the drawn image its heading
    is within 6 deg every time (10 random headings), no worse on average than from its
    outline alone."""
    rng = np.random.default_rng(11)
    cfg = OutlineInitConfig()
    ucfg = UprightConfig()
    errs_outline, errs_shaded = [], []
    for _ in range(10):
        body = _body(rng.uniform(0.0, np.pi / 2))
        img, mask = _drawn(body, rng)
        head = make_transform(body[:3, :3], body[:3, 3] + body[:3, 1] * (HALF[1] + 0.032))
        head_mask = _silhouette(head, np.full(3, 0.032))
        img[head_mask] = (40, 160, 200)
        own = mask & ~head_mask
        plain = upright_outline_box(INTR.matrix, own, 1.0, _camera_from_world_r(), cfg,
                                    head_mask, ucfg=ucfg)
        shaded = upright_outline_box(INTR.matrix, own, 1.0, _camera_from_world_r(), cfg,
                                     head_mask, ucfg=ucfg, image=shade_image(img, ucfg))
        errs_outline.append(_sym_angle(plain.pose[:3, :3], body[:3, :3]))
        errs_shaded.append(_sym_angle(shaded.pose[:3, :3], body[:3, :3]))
    assert max(errs_shaded) < 6.0, errs_shaded
    assert np.mean(errs_shaded) <= np.mean(errs_outline) + 0.5, (errs_shaded, errs_outline)
    with pytest.raises(ValueError, match="uint8"):
        shade_image(img.astype(np.float32), ucfg)
