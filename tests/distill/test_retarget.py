"""Retargeting: exact on canonical rigs (any names, units, scale), recovers twist on a rig with
no rest pose ("motion" correction), measures proportion differences, names missing joints."""

from __future__ import annotations

import numpy as np
import pytest

from distill.joint_maps import (
    CANONICAL_MAP,
    DEEPMIMIC_MAP,
    JointMap,
    Point,
    RetargetError,
    joint_map_for,
)
from distill.readers import RawClip, read_clip, read_deepmimic
from distill.retarget import rest_correction, retarget
from models.skeleton import CANONICAL, JOINT_NAMES, Skeleton
from tests.distill.fixtures import (
    RENAMED_CANONICAL,
    TEST_MAP,
    TEST_NAMES,
    TEST_SKELETON,
    bvh_text,
    canonical_motion,
    deepmimic_json,
    odd_rig,
)


def _read(skeleton: Skeleton, loc: np.ndarray, root: np.ndarray, order: str = "ZXY"):
    return read_clip(RawClip("t.bvh", bvh_text(skeleton, loc, root, order=order).encode()))


def test_canonical_bvh_round_trips_exactly() -> None:
    loc, root = canonical_motion()
    r = retarget(_read(CANONICAL, loc, root), CANONICAL_MAP)
    assert r.err_m.max() * 100 < 1e-3  # cm
    assert r.scale == pytest.approx(0.01, rel=1e-6)  # centimetres -> metres
    np.testing.assert_allclose(r.local_rot, loc, atol=1e-6)
    np.testing.assert_allclose(r.root, root, atol=1e-7)


def test_renamed_scaled_rig_other_channel_order_is_exact() -> None:
    loc, root = canonical_motion(seed=3)
    renamed = JointMap("renamed", TEST_MAP.points, "rest")
    r = retarget(_read(RENAMED_CANONICAL, loc, root, order="YXZ"), renamed)
    assert r.err_m.max() * 100 < 1e-3
    np.testing.assert_allclose(r.local_rot, loc, atol=1e-6)
    np.testing.assert_allclose(r.root, root / 1.1, atol=1e-6)  # scaled to canonical height


def test_motion_correction_recovers_rig_without_rest_pose() -> None:
    loc, root = canonical_motion(t=60, seed=5)
    sk, odd_loc, q = odd_rig(loc)
    odd_map = JointMap("odd", {n: Point(f"odd{j}") for j, n in enumerate(JOINT_NAMES)}, "motion")
    m = _read(sk, odd_loc, root)
    r = retarget(m, odd_map)
    assert r.err_m.max() * 100 < 1e-3
    np.testing.assert_allclose(r.local_rot, loc, atol=1e-5)  # twist included
    assert r.swing_deg.max() < 1e-3
    with pytest.raises(RetargetError, match="correction='motion'"):
        rest_correction(m, JointMap("odd_rest", odd_map.points, "rest"))


def test_other_proportions_are_measured_not_hidden() -> None:
    loc, root = canonical_motion(seed=7)
    r = retarget(_read(TEST_SKELETON, loc, root), TEST_MAP)
    err_cm = r.err_m.mean(axis=0) * 100
    assert err_cm[0] < 1e-6  # the root is placed exactly
    assert err_cm[[7, 8]].min() > 1.0  # longer shins: the canonical ankles fall short
    assert err_cm.max() < 15.0
    assert r.swing_deg.max() < 1e-3  # every bone direction came from the source's own rotation


def test_deepmimic_is_retargeted_through_its_virtual_joints() -> None:
    m = read_deepmimic(deepmimic_json(t=10)[0], "dm.txt")
    r = retarget(m, DEEPMIMIC_MAP)
    assert np.isfinite(r.local_rot).all() and r.err_m.mean() < 0.08
    assert r.scale == pytest.approx(1.0, abs=0.05)  # DeepMimic's humanoid is adult-sized
    # the humanoid faces +X at rest: the rest correction turns the canonical +Z facing onto it
    c = rest_correction(m, DEEPMIMIC_MAP)
    np.testing.assert_allclose(c[3] @ [0, 0, 1.0], [1, 0, 0], atol=1e-6)


def test_missing_joint_is_named() -> None:
    loc, root = canonical_motion(t=4)
    names = list(TEST_NAMES)
    names[10] = "J_LeftToeTip"  # the map wants J_LeftFoot
    sk = Skeleton(tuple(names), TEST_SKELETON.parents, TEST_SKELETON.offsets)
    with pytest.raises(RetargetError, match=r"'J_LeftFoot' \(for canonical left_foot\)"):
        retarget(_read(sk, loc, root), TEST_MAP)
    with pytest.raises(RetargetError, match="no joint map fits"):
        joint_map_for("somewhere", names)
    assert joint_map_for("bandai_namco_2", []).name == "bandai_namco"
    with pytest.raises(RetargetError, match="canonical joints missing"):
        JointMap("half", {"pelvis": Point("root")})
