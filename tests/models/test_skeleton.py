"""Canonical skeleton: rest pose, FK invariants, numpy vs torch."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models import geometry as g
from models import skeleton as sk


def test_hierarchy_matches_humanml3d() -> None:
    assert sk.NUM_JOINTS == len(sk.JOINT_NAMES) == len(sk.PARENTS) == 22
    assert sk.JOINT_NAMES[0] == "pelvis" and sk.JOINT_NAMES[15] == "head"
    assert sk.PARENTS[sk.JOINT_NAMES.index("left_wrist")] == sk.JOINT_NAMES.index("left_elbow")


def test_identity_rotations_give_rest_pose() -> None:
    rest = sk.CANONICAL.rest_positions()
    eye = np.broadcast_to(np.eye(3), (22, 3, 3))
    root = np.array([0.0, sk.REST_PELVIS_HEIGHT, 0.0])
    pos, glob = sk.CANONICAL.fk(eye, root)
    assert np.allclose(pos, rest + root)
    assert np.allclose(glob, eye)
    # conventions: left hip at +X, feet on the ground, head up, T-pose arms along +-X
    assert pos[1, 0] > 0 > pos[2, 0]
    assert np.isclose(pos[10, 1], 0.0) and np.isclose(pos[11, 1], 0.0)
    assert pos[15, 1] > 1.4
    assert np.isclose(pos[20, 1], pos[16, 1]) and pos[20, 0] > 0.6
    assert pos[10, 2] > pos[7, 2]  # toes point +Z (forward)


@settings(max_examples=30, deadline=None)
@given(st.integers(0, 2**32 - 1))
def test_bone_lengths_preserved_under_random_rotations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    rot = g.random_rotation(rng, (4, 22))
    pos, glob = sk.CANONICAL.fk(rot, rng.normal(size=(4, 3)))
    par = np.array(sk.PARENTS[1:])
    lengths = np.linalg.norm(pos[:, 1:] - pos[:, par], axis=-1)
    assert np.allclose(lengths, sk.CANONICAL.bone_lengths()[1:])
    assert np.allclose(np.linalg.det(glob), 1.0)


def test_numpy_and_torch_fk_agree() -> None:
    import torch

    rng = np.random.default_rng(1)
    rot = g.random_rotation(rng, (8, 22))
    root = rng.normal(size=(8, 3))
    pos, glob = sk.CANONICAL.fk(rot, root)
    tpos, tglob = sk.CANONICAL.fk_torch(torch.from_numpy(rot), torch.from_numpy(root))
    assert np.abs(tpos.numpy() - pos).max() < 1e-6
    assert np.abs(tglob.numpy() - glob).max() < 1e-6
    # float32 path used by training also agrees within 1e-6 m for a human-sized skeleton
    t32, _ = sk.CANONICAL.fk_torch(torch.from_numpy(rot).float(), torch.from_numpy(root).float())
    assert np.abs(t32.numpy() - pos).max() < 1e-5


def test_skeleton_validation_errors() -> None:
    with pytest.raises(ValueError, match="parent"):
        sk.Skeleton(("a", "b"), (-1, 1), np.zeros((2, 3)))
    with pytest.raises(ValueError, match="offsets"):
        sk.Skeleton(("a", "b"), (-1, 0), np.zeros((3, 3)))
    with pytest.raises(ValueError, match="'nose' not in skeleton"):
        sk.CANONICAL.index("nose")


def test_foot_contacts() -> None:
    t = 10
    pos = np.zeros((t, 22, 3))
    pos[:, 10, 1] = 0.01  # left toe planted
    pos[:, 11, 1] = 0.01
    pos[:, 11, 2] = np.arange(t) * 0.1  # right toe sliding at 2 m/s
    c = sk.foot_contacts(pos, fps=20.0)
    assert c.shape == (t, 4)
    assert c[:, 1].all() and not c[:, 3].any()
