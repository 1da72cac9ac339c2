"""Proxy boxes: each group's joints stay inside its rigidly moving box, corner order, the
groupings, and augmentations that keep shapes and masks valid."""

from __future__ import annotations

import numpy as np
import pytest

from distill.proxy_boxes import (
    BY_COUNT,
    GROUPINGS,
    MAX_BOXES,
    NO_AUGMENT,
    PARTS,
    BoxAugment,
    fit_boxes,
    group_joints,
    synthesize_boxes,
)
from models import geometry as g
from models.skeleton import CANONICAL, NUM_JOINTS
from tests.distill.fixtures import canonical_motion


@pytest.fixture(scope="module")
def clip() -> tuple[np.ndarray, np.ndarray]:
    loc, root = canonical_motion(t=50, seed=11)
    return CANONICAL.fk(loc, root)  # positions (T, 22, 3), world rotations (T, 22, 3, 3)


def test_groupings_cover_one_to_eight_boxes_and_every_joint() -> None:
    assert sorted(BY_COUNT) == list(range(1, 9))
    assert BY_COUNT[6] == ("puppet",) and "banana" in BY_COUNT[4]
    for name, boxes in GROUPINGS.items():
        joints = set().union(*(group_joints(b)[0] for b in boxes))
        assert joints == set(range(NUM_JOINTS)), name
        assert all(p in PARTS for b in boxes for p in b)


@pytest.mark.parametrize("with_rot", [True, False])
@pytest.mark.parametrize("name", list(GROUPINGS))
def test_joints_inside_rigid_boxes(clip, name: str, with_rot: bool) -> None:
    pos, rot = clip
    corners = fit_boxes(pos, name, rot if with_rot else None)
    t, k = corners.shape[:2]
    assert corners.shape == (len(pos), len(GROUPINGS[name]), 8, 3)
    assert corners.dtype == np.float32
    center, axes, half = g.corners_to_box(corners.astype(np.float64))
    # corner order is BOX_CORNER_SIGNS: rebuilding from (center, axes, half) gives it back
    np.testing.assert_allclose(g.box_to_corners(center, axes, half), corners, atol=1e-5)
    np.testing.assert_allclose(np.linalg.det(axes), 1.0, atol=1e-5)
    np.testing.assert_allclose(half, half[:1].repeat(t, 0), atol=1e-5)  # rigid: fixed size
    for i, parts in enumerate(GROUPINGS[name]):
        joints, margin = group_joints(parts)
        inside = g.points_in_box(pos[:, list(joints)], center[:, i], axes[:, i],
                                 half[:, i] - margin, tol=1e-4)
        assert inside.all(), (name, parts)  # inside even with the thickness margin peeled off


def test_rotations_fix_the_twist_of_one_bone_boxes(clip) -> None:
    pos, rot = clip
    corners = fit_boxes(pos, "split_arms8", rot)
    _, axes, _ = g.corners_to_box(corners.astype(np.float64))
    # box 2 = left upper arm: carried by the left shoulder's frame, so axes relative to that
    # frame stay constant over the clip
    rel = np.swapaxes(rot[:, 16], -1, -2) @ axes[:, 2]
    np.testing.assert_allclose(rel, rel[:1].repeat(len(rel), 0), atol=1e-5)


def test_synthesize_shapes_masks_and_determinism(clip) -> None:
    pos, rot = clip
    a = synthesize_boxes(pos, np.random.default_rng(3), rot)
    b = synthesize_boxes(pos, np.random.default_rng(3), rot)
    assert a.corners.shape == (len(pos), MAX_BOXES, 8, 3) and a.valid.shape == (len(pos), 8)
    assert a.corners.dtype == np.float32 and a.valid.dtype == bool
    np.testing.assert_array_equal(a.corners, b.corners)
    np.testing.assert_array_equal(a.valid, b.valid)
    assert a.grouping == b.grouping and a.scale == b.scale
    assert np.all(a.corners[~a.valid] == 0)
    k = len(GROUPINGS[a.grouping])
    assert sum(1 for s in a.slot_groups if s) == k and a.valid.any(axis=0).sum() <= k


def test_clean_boxes_shuffled_slots_and_scale(clip) -> None:
    pos, rot = clip
    clean = fit_boxes(pos, "puppet", rot)
    aug = BoxAugment(0.3, 0.0, 0, 0.0, 0.0, 0.0, 0.0, 0, True, 0.0, 0.0)
    pb = synthesize_boxes(pos, np.random.default_rng(0), rot, grouping="puppet", augment=aug)
    used = [s for s, grp in enumerate(pb.slot_groups) if grp]
    assert len(used) == 6 and pb.valid[:, used].all() and not pb.valid[:, [
        s for s in range(8) if s not in used]].any()
    assert used != list(range(6)) or pb.slot_groups[0] != group_joints(("head",))[0]
    order = [next(i for i, p in enumerate(GROUPINGS["puppet"])
                  if group_joints(p)[0] == pb.slot_groups[s]) for s in used]
    _, _, h_clean = g.corners_to_box(clean[:, order].astype(np.float64))
    _, _, h_aug = g.corners_to_box(pb.corners[:, used].astype(np.float64))
    np.testing.assert_allclose(h_aug, h_clean * pb.scale, rtol=1e-4)
    assert 0.7 <= pb.scale <= 1.3
    none = synthesize_boxes(pos, np.random.default_rng(0), rot, grouping="puppet",
                            augment=NO_AUGMENT)
    np.testing.assert_allclose(none.corners[:, :6], clean, atol=1e-6)


def test_tracking_jolts_are_rigid_and_hit_about_a_fifth_of_frames(clip) -> None:
    pos, rot = clip
    pos = np.concatenate([pos] * 8)  # 400 frames for a stable rate
    rot = np.concatenate([rot] * 8)
    aug = BoxAugment(0.0, 0.2, 2, 15.0, 0.05, 0.0, 0.0, 0, False, 0.0, 0.0)
    pb = synthesize_boxes(pos, np.random.default_rng(1), rot, grouping="puppet", augment=aug)
    clean = fit_boxes(pos, "puppet", rot)
    moved = np.abs(pb.corners[:, :6] - clean).max(axis=(2, 3)) > 1e-5  # (T, 6)
    assert 0.12 < moved.any(axis=1).mean() < 0.28
    assert moved.sum(axis=1).max() <= 2
    _, _, h = g.corners_to_box(pb.corners[:, :6].astype(np.float64))
    np.testing.assert_allclose(h, h[:1].repeat(len(h), 0), atol=1e-5)  # still rigid boxes


def test_drops_occlusion_and_guidance_flags(clip) -> None:
    pos, rot = clip
    rng = np.random.default_rng(5)
    counts, dropped_all, dropped_text = set(), 0, 0
    for _ in range(60):
        pb = synthesize_boxes(pos, rng, rot)
        counts.add(len(GROUPINGS[pb.grouping]))
        dropped_all += pb.boxes_dropped
        dropped_text += pb.text_dropped
        if pb.boxes_dropped:
            assert not pb.valid.any()
        else:
            assert pb.valid.any()  # never all boxes dropped by the per-box drop
    assert counts == set(range(1, 9))
    assert 0 < dropped_all < 20 and 0 < dropped_text < 20
    occ = BoxAugment(0.0, 0.0, 0, 0.0, 0.0, 0.0, 1.0, 10, False, 0.0, 0.0)
    pb = synthesize_boxes(pos, rng, rot, grouping="banana", augment=occ)
    gaps = (~pb.valid[:, :4]).sum(axis=0)
    assert np.all((gaps >= 1) & (gaps <= 10))
    with pytest.raises(ValueError, match="num_boxes"):
        synthesize_boxes(pos, rng, rot, num_boxes=9)
    with pytest.raises(ValueError, match="positions"):
        fit_boxes(pos[:, :10], "whole")


def test_slot_sides_follow_the_shuffled_groups(clip) -> None:
    from models.sides import side_of
    from models.skeleton import JOINT_NAMES

    pos, rot = clip
    for seed in range(5):
        pb = synthesize_boxes(pos, np.random.default_rng(seed), rot, grouping="puppet")
        for slot, joints in enumerate(pb.slot_groups):
            names = {side_of(JOINT_NAMES[j].replace("_", " ")) for j in joints}
            want = names.pop() if len(names) == 1 else 0  # one side for all its joints
            assert pb.sides[slot] == (want if joints else 0)
        assert sorted(pb.sides[[s for s, grp in enumerate(pb.slot_groups) if grp]]) == [
            -1, -1, 0, 0, 1, 1]
