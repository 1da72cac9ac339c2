"""Monocular: a part whose box was lost is found again where it moved while it was missing,
and is not declared missing because its mask once leaked."""

from __future__ import annotations

import numpy as np

from capture.boxes import BoxConfig, PartBox
from capture.fitting import FitConfig, PartFitter
from capture.tracking import LKTracker
from capture.types import CameraIntrinsics
from models.geometry import make_transform, project_points

INTR = CameraIntrinsics.from_fov(640, 480)


def _fitter_with_box(centre: np.ndarray) -> tuple[PartFitter, PartBox]:
    fit = PartFitter(FitConfig(), INTR, np.eye(4))  # camera at the origin looking along +Z
    fit.add_part()
    half = np.array([0.04, 0.05, 0.03])
    box = PartBox(make_transform(np.eye(3), centre), -half, half, BoxConfig())
    fit.parts = [box]
    return fit, box


def _mask_at(centre: np.ndarray, half_px: tuple[int, int] = (22, 28)) -> np.ndarray:
    u, v = project_points(INTR.matrix, centre[None])[0].round().astype(int)
    labels = np.zeros((480, 640), np.uint8)
    labels[v - half_px[1]:v + half_px[1], u - half_px[0]:u + half_px[0]] = 1
    return labels


def test_a_lost_part_is_found_again_further_the_longer_it_was_missing() -> None:
    """Monocular: the part's mask shows up 0.22 m from where its box was lost. Right after the
    loss that is a wrong region (max_jump_m 0.15 m); after 4 frames missing it is where the
    part can have gone (0.05 m a frame more) and its box is re-made there."""
    was = np.array([0.0, 0.0, 1.0])
    now = np.array([0.22, 0.0, 1.0])
    labels = _mask_at(now)
    fit, box = _fitter_with_box(was)
    fit.frame_no = 10
    fit._seen[0] = 9  # measured last frame
    assert not fit.refit(0, labels, None, keep_extent=True)
    assert np.allclose(box.world_from_part[:3, 3], was)
    fit._seen[0] = 5  # missing for 4 frames
    assert fit.refit(0, labels, None, keep_extent=True)
    centre = box.world_from_part @ np.append((box.lo + box.hi) / 2, 1.0)
    assert np.linalg.norm(centre[:3] - now) < 0.04
    far = np.array([-0.35, 0.1, 1.0])  # further than a part can go in that time: not it
    fit, box = _fitter_with_box(was)
    fit.frame_no, fit._seen[0] = 10, 5
    assert not fit.refit(0, _mask_at(far), None, keep_extent=True)


def test_a_mask_that_leaked_for_a_while_does_not_make_the_part_a_sliver() -> None:
    """Monocular: a part's recent mask areas were 4x the area its box was made from (the mask
    leaked onto a hand); its mask now 0.6x that area is followed, not missing; a real sliver
    (0.1x) is missing."""
    centre = np.array([0.0, 0.0, 1.0])
    fit, box = _fitter_with_box(centre)
    labels = _mask_at(centre)
    area = int(np.count_nonzero(labels))
    fit._init_area[0] = area
    fit._areas[0].extend([4 * area] * 20)
    assert fit._usual_area(0, mono=True) == fit.cfg.usual_cap * area
    assert fit._usual_area(0, mono=False) == 4 * area  # with depth: the recent median
    small = _mask_at(centre, (17, 22))  # 0.6x
    assert 0.5 < np.count_nonzero(small) / area < 0.7
    assert fit._follow(0, box, LKTracker(), small) is not None
    sliver = _mask_at(centre, (7, 9))  # 0.1x
    assert fit._follow(0, box, LKTracker(), sliver) is None
    fit._init_area[0] = 0  # no box area known: the recent median
    assert fit._usual_area(0, mono=True) == 4 * area
