"""Speed control and one-joint edits of a motion (property tests)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.geometry import axis_angle_to_matrix, quat_normalize, quat_to_matrix
from rt.motion_edit import JointEdit, change_speed, edit_joint, motion_positions, parse_edit


def motion(seed: int, t: int = 21) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    root = np.cumsum(0.02 * rng.standard_normal((t, 3)), axis=0)
    base = rng.standard_normal((22, 4))
    rot = quat_normalize(base + 0.05 * np.cumsum(rng.standard_normal((t, 22, 4)), axis=0))
    return root, rot


def same_rotation(a: np.ndarray, b: np.ndarray, atol: float = 1e-6) -> None:
    np.testing.assert_allclose(quat_to_matrix(a), quat_to_matrix(b), atol=atol)


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), half=st.integers(1, 30))
def test_double_speed_keeps_every_other_frame(seed: int, half: int) -> None:
    root, rot = motion(seed, 2 * half + 1)
    r2, q2 = change_speed(root, rot, 2.0)
    assert len(r2) == half + 1
    np.testing.assert_allclose(r2, root[::2], atol=1e-9)
    same_rotation(q2, rot[::2])


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 10_000), factor=st.floats(0.1, 10.0))
def test_speed_samples_the_original_at_i_times_factor(seed: int, factor: float) -> None:
    root, rot = motion(seed)
    r, q = change_speed(root, rot, factor)
    assert len(r) == int(np.floor(20 / factor + 1e-9)) + 1
    np.testing.assert_allclose(r[0], root[0], atol=1e-9)
    same_rotation(q[0], rot[0])
    i = len(r) - 1
    src = i * factor  # the last output frame interpolates the original there
    lo = min(int(np.floor(src)), 19)
    a = src - lo
    want = root[lo] + a * (root[min(lo + 1, 20)] - root[lo])
    np.testing.assert_allclose(r[i], want, atol=1e-9)
    np.testing.assert_allclose(np.linalg.norm(q, axis=-1), 1.0, atol=1e-9)


def test_half_speed_inserts_midpoints() -> None:
    root, rot = motion(3, 5)
    r, q = change_speed(root, rot, 0.5)
    assert len(r) == 9
    np.testing.assert_allclose(r[1], (root[0] + root[1]) / 2, atol=1e-9)
    p = motion_positions(r, q)
    assert p.shape == (9, 22, 3) and np.isfinite(p).all()


def test_edit_turns_one_joint_at_its_moment_only() -> None:
    root, rot = motion(4, 41)
    e = parse_edit("left_elbow@1.0=0,0,-40", width_s=0.5)
    out = edit_joint(rot, e, fps=20.0)
    j = e.joint
    want = axis_angle_to_matrix(np.radians([0.0, 0.0, -40.0])) @ quat_to_matrix(rot[20, j])
    np.testing.assert_allclose(quat_to_matrix(out[20, j]), want, atol=1e-9)
    same_rotation(out[:10], rot[:10])  # more than width_s away: untouched
    same_rotation(out[31:], rot[31:])
    others = [k for k in range(22) if k != j]
    same_rotation(out[:, others], rot[:, others])
    pos = motion_positions(root, out)
    before = motion_positions(root, rot)
    moved = np.linalg.norm(pos[20] - before[20], axis=1)
    assert moved[20] > 0.05 and moved[:18].max() < 1e-9  # only the wrist (elbow's child) moves


def test_bad_input_is_named() -> None:
    root, rot = motion(5)
    with pytest.raises(ValueError, match="speed 0"):
        change_speed(root, rot, 0.0)
    bad = root.copy()
    bad[7, 1] = np.nan
    with pytest.raises(ValueError, match="frame 7 is not finite"):
        change_speed(bad, rot, 1.0)
    with pytest.raises(ValueError, match="not in skeleton"):
        parse_edit("elbow@1=0,0,1")
    with pytest.raises(ValueError, match="JOINT@SECONDS"):
        parse_edit("left_elbow=0,0,1")
    with pytest.raises(ValueError, match="must be numbers"):
        parse_edit("left_elbow@x=0,0,1")
    with pytest.raises(ValueError, match="lasts 1.00 s"):
        edit_joint(rot, JointEdit(18, 5.0, (0.0, 0.0, 1.0)), fps=20.0)
