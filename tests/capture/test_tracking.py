"""Point tracking: LK on a translated texture, the 70 % resampling rule, the ONNX tracker."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capture.onnx_models import ModelError
from capture.tracking import LKTracker, OnnxPointTracker, TrackerConfig
from tests.capture import onnx_fixtures
from tests.capture.scenes import MovingRects


def test_lk_follows_a_translated_texture() -> None:
    scene = MovingRects([(200, 150, 150, 120, (60, 120, 200), (3.0, -2.0))])
    img, labels = scene.frame(0)
    tr = LKTracker()
    n = tr.sample(img, labels, [0])[0]
    assert n >= 20
    start = tr.points.copy()
    ids = tr.ids.copy()
    assert np.all(labels[start[:, 1].astype(int), start[:, 0].astype(int)] == 1)
    for t in range(1, 11):
        tr.step(scene.frame(t)[0])
    keep = np.isin(ids, tr.ids)
    assert keep.mean() > 0.8
    moved = tr.points - start[keep]
    np.testing.assert_allclose(np.median(moved, axis=0), [30.0, -20.0], atol=0.3)
    assert np.percentile(np.linalg.norm(moved - [30.0, -20.0], axis=1), 90) < 1.0


def test_forward_backward_check_drops_points_on_a_vanished_texture() -> None:
    scene = MovingRects([(200, 150, 150, 120, (60, 120, 200), (0.0, 0.0))])
    img, labels = scene.frame(0)
    tr = LKTracker()
    tr.sample(img, labels, [0])
    flat = img.copy()
    flat[150:270, 200:350] = 128  # the texture is gone: no point can be followed
    lost = tr.step(flat)
    assert lost > 0.8 * tr.initial[0]
    snap = tr.snapshot()
    assert (~snap.visible).sum() == lost  # lost points are reported once, not visible


def test_resample_when_70_percent_lost() -> None:
    scene = MovingRects([(100, 100, 150, 120, (60, 120, 200), (0, 0)),
                         (350, 200, 120, 120, (200, 100, 60), (0, 0))])
    img, labels = scene.frame(0)
    tr = LKTracker(TrackerConfig(max_per_part=40))
    counts = tr.sample(img, labels, [0, 1])
    n0 = counts[0]
    idx = np.flatnonzero(tr.part == 0)
    bad = np.zeros(len(tr.points), bool)
    bad[idx[: int(np.floor(0.69 * n0))]] = True  # 69 % lost: not yet
    tr.drop(bad)
    assert tr.parts_to_resample() == []
    idx = np.flatnonzero(tr.part == 0)
    alive_allowed = int(np.floor(0.3 * n0))
    bad = np.zeros(len(tr.points), bool)
    bad[idx[: len(idx) - alive_allowed]] = True  # now >= 70 % of the initial tracks are lost
    tr.drop(bad)
    assert tr.parts_to_resample() == [0]
    tr.sample(img, labels, [0])
    assert tr.parts_to_resample() == []
    assert (tr.part == 0).sum() == n0 and (tr.part == 1).sum() == counts[1]


def test_drop_outside_removes_tracks_that_left_their_part() -> None:
    scene = MovingRects([(100, 100, 150, 120, (60, 120, 200), (0, 0))])
    img, labels = scene.frame(0)
    tr = LKTracker()
    tr.sample(img, labels, [0])
    shrunk = labels.copy()
    shrunk[:, 175:] = 0  # the right half of the part is covered now
    dropped = tr.drop_outside(shrunk, dilate_px=0)
    assert dropped > 0 and np.all(tr.points[:, 0] < 176)


def test_onnx_tracker_moves_points_in_frame_pixels(tmp_path: Path) -> None:
    model = onnx_fixtures.tracker(tmp_path / "trk.onnx", size=32, shift=(1.5, -2.0))
    scene = MovingRects([(10, 10, 40, 40, (60, 120, 200), (0, 0))], size=(64, 64))
    img, labels = scene.frame(0)
    tr = OnnxPointTracker(str(model))
    tr.sample(img, labels, [0])
    before = tr.points.copy()
    tr.step(img)
    # 32x32 model input for 64x64 frames: 1.5, -2 model px = 3, -4 frame px
    np.testing.assert_allclose(tr.points - before, np.tile([3.0, -4.0], (len(before), 1)),
                               atol=1e-4)


def test_onnx_tracker_with_wrong_contract_is_refused(tmp_path: Path) -> None:
    seg = onnx_fixtures.segmenter(tmp_path / "seg.onnx")
    with pytest.raises(ModelError, match="point tracker model .* lacks input 'image0'"):
        OnnxPointTracker(str(seg))


def test_tracks_that_do_not_move_with_their_part_are_dropped() -> None:
    scene = MovingRects([(200, 150, 150, 120, (60, 120, 200), (3.0, -2.0))])
    img, labels = scene.frame(0)
    tr = LKTracker()
    tr.sample(img, labels, [0])
    n = len(tr.points)
    old = tr.points.copy()
    new = old + np.array([3.0, -2.0], np.float32)
    new[:4] += np.array([6.0, 5.0], np.float32)  # four slid off the part
    keep = tr._rigid_vote(old, new, np.ones(n, bool))
    assert not keep[:4].any() and keep[4:].all()
    np.testing.assert_allclose(tr.motions[0][:, 2], [3.0, -2.0], atol=0.05)


def test_query_features_searched_in_the_mask_box_equal_the_whole_image_search() -> None:
    import cv2

    from capture.sources.synthetic import SyntheticScene
    from capture.tracking import CORNER_BLOCK

    scene = SyntheticScene("humanoid6")
    tr = LKTracker()
    c = tr.cfg
    masks = []
    for i in (0, 40):
        f = scene.render(i)
        gray = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
        masks += [(gray, (f.gt.labels == k + 1).astype(np.uint8)) for k in range(6)
                  if (f.gt.labels == k + 1).sum() > 50]
    edge = np.zeros_like(gray)
    edge[:40, :60] = 1  # touches the image border
    edge[400:, 590:] = 1  # and a second blob far away: the box is most of the image
    masks.append((gray, edge))
    cornered = 0
    for g, m in masks:
        want = cv2.goodFeaturesToTrack(g, c.max_per_part, c.quality, c.min_distance, mask=m,
                                       blockSize=CORNER_BLOCK).reshape(-1, 2)
        got = tr._features(g, m)
        np.testing.assert_array_equal(got[: len(want)], want)  # the same corners, in order
        assert len(got) == max(len(want), c.min_per_part)  # topped up on a grid when few
        cornered += len(want) >= c.min_per_part
    assert cornered >= len(masks) // 2
    tiny = np.zeros_like(gray)
    tiny[200:203, 300:305] = 1  # no corners: the grid fallback, inside the mask
    pts = tr._features(np.full_like(gray, 128), tiny)
    assert len(pts) == c.min_per_part
    assert np.all(tiny[pts[:, 1].astype(int), pts[:, 0].astype(int)] == 1)
