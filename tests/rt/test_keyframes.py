"""Keyframe mode: SE(3) in-betweens of key boxes (property tests) and the CLI."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.geometry import (
    axis_angle_to_matrix,
    box_to_corners,
    corners_to_box,
    matrix_to_axis_angle,
    random_rotation,
)
from rt.keyframes import interpolate_keys, keys_at, parse_int_list

ROOT = Path(__file__).resolve().parents[2]


def box(center, rot, half=(0.05, 0.1, 0.02)) -> np.ndarray:  # noqa: ANN001
    return box_to_corners(np.asarray(center, float), rot, np.asarray(half, float))


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), counts=st.lists(st.integers(0, 12), min_size=1, max_size=4))
def test_keys_are_reproduced_and_frames_counted(seed: int, counts: list[int]) -> None:
    rng = np.random.default_rng(seed)
    n, k = len(counts) + 1, 3
    kc = np.stack([[box(rng.normal(size=3), random_rotation(rng)) for _ in range(k)]
                   for _ in range(n)])
    corners, valid, key_frames = interpolate_keys(kc, np.ones((n, k), bool), counts)
    assert len(corners) == sum(counts) + n == key_frames[-1] + 1
    assert valid.all()
    np.testing.assert_allclose(corners[key_frames], kc, atol=1e-5)


@settings(max_examples=40, deadline=None)
@given(seed=st.integers(0, 10_000), m=st.integers(1, 15))
def test_rotation_is_slerped_and_translation_follows_the_screw(seed: int, m: int) -> None:
    """A box turning by theta about an axis through a point off its centre: every in-between
    is the same rigid turn by a fraction of theta (centre on the circle about the axis)."""
    rng = np.random.default_rng(seed)
    axis = rng.normal(size=3)
    axis /= np.linalg.norm(axis)
    theta = rng.uniform(0.2, 2.5)
    pivot = rng.normal(size=3)
    r0 = random_rotation(rng)
    c0 = rng.normal(size=3)

    def turned(a: float) -> tuple[np.ndarray, np.ndarray]:
        r = axis_angle_to_matrix(a * theta * axis)
        return r @ (c0 - pivot) + pivot, r @ r0

    kc = np.stack([[box(*turned(0.0))], [box(*turned(1.0))]])
    corners, _, _ = interpolate_keys(kc, np.ones((2, 1), bool), m)
    for s in range(m + 2):
        want = box(*turned(s / (m + 1)))
        np.testing.assert_allclose(corners[s, 0], want, atol=1e-5)
    c, r, _ = corners_to_box(corners[:, 0].astype(np.float64))
    steps = [np.linalg.norm(matrix_to_axis_angle(r[i].T @ r[i + 1])) for i in range(m + 1)]
    np.testing.assert_allclose(steps, theta / (m + 1), atol=1e-4)  # constant angular speed


def test_half_extents_lerp_and_partial_validity() -> None:
    eye = np.eye(3)
    kc = np.stack([[box([0, 0, 0], eye, (0.1, 0.1, 0.1)), box([1, 0, 0], eye)],
                   [box([0, 1, 0], eye, (0.3, 0.1, 0.1)), box([2, 0, 0], eye)]])
    kv = np.array([[True, True], [True, False]])
    corners, valid, _ = interpolate_keys(kc, kv, 3)  # alphas 0, .25, .5, .75, 1
    _, _, half = corners_to_box(corners[:, 0].astype(np.float64))
    np.testing.assert_allclose(half[:, 0], [0.1, 0.15, 0.2, 0.25, 0.3], atol=1e-6)
    assert valid[:, 1].tolist() == [True, True, True, False, False]
    np.testing.assert_allclose(corners[2, 1], kc[0, 1], atol=1e-6)  # holds the valid key


def test_bad_keys_are_named() -> None:
    kc = np.stack([[box([0, 0, 0], np.eye(3))]] * 3)
    with pytest.raises(ValueError, match="at least 2 keys"):
        interpolate_keys(kc[:1], np.ones((1, 1), bool), 4)
    with pytest.raises(ValueError, match="key 1 has no valid box"):
        interpolate_keys(kc, np.array([[True], [False], [True]]), 4)
    nan = kc.copy()
    nan[2, 0, 3, 1] = np.nan
    with pytest.raises(ValueError, match="key 2 has no valid box"):
        interpolate_keys(nan, np.ones((3, 1), bool), 4)
    with pytest.raises(ValueError, match="3 values for 2 segments"):
        interpolate_keys(kc, np.ones((3, 1), bool), [1, 2, 3])
    with pytest.raises(ValueError, match="inbetween -1"):
        interpolate_keys(kc, np.ones((3, 1), bool), -1)
    with pytest.raises(ValueError, match="outside the take's 3 box frames"):
        keys_at(kc, np.ones((3, 1), bool), [0, 3])
    with pytest.raises(ValueError, match="--keys '0,a'"):
        parse_int_list("0,a", "--keys")


def write_boxes_npz(path: Path, frames: int = 24) -> Path:
    """A take's boxes.npz: three parts of a puppet swaying (via rt.outputs.write_boxes)."""
    from rt.messages import BoxFrame
    from rt.outputs import write_boxes

    out = []
    for i in range(frames):
        r = axis_angle_to_matrix(np.array([0.0, 0.0, 0.3 * np.sin(i / 4)]))
        cs = np.stack([box([0.0, 0.25, 0.0], r, (0.06, 0.08, 0.04)),
                       box(r @ [0.0, 0.12, 0.0] + [0.0, 0.25, 0.0], r, (0.04, 0.04, 0.04)),
                       box([0.03 * i / frames, 0.08, 0.0], np.eye(3), (0.02, 0.08, 0.02))])
        out.append(BoxFrame(frame_id=i, capture_ns=10**9 + i * 50_000_000,
                            corners=cs.astype(np.float32), part_ids=np.arange(3, dtype=np.uint8),
                            valid=np.ones(3, bool), confidence=np.ones(3, np.float32)))
    write_boxes(path.parent, out, 20.0, ["body", "head", "leg"], stem=path.stem)
    return path


def run_cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "rt.cli", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=120)


def test_keyframe_cli_writes_bvh_boxes_and_render(tmp_path) -> None:
    import bvhio

    npz = write_boxes_npz(tmp_path / "boxes.npz")
    r = run_cli("keyframe", str(npz), "--keys", "0,10,20", "--inbetween", "4,6",
                "--out", str(tmp_path / "kf"))
    assert r.returncode == 0, r.stderr[-2000:]
    bvh = bvhio.readAsBvh(str(tmp_path / "kf" / "keyframe.bvh"))
    assert bvh.FrameCount == 1 + 5 + 7 and bvh.FrameTime == pytest.approx(0.05)
    boxes = np.load(tmp_path / "kf" / "keyframe_boxes.npz")
    assert boxes["key_frames"].tolist() == [0, 5, 12]
    src = np.load(npz)
    np.testing.assert_allclose(boxes["corners"][[0, 5, 12]], src["corners"][[0, 10, 20]],
                               atol=1e-5)
    import cv2

    img = cv2.imread(str(tmp_path / "kf" / "keyframe.png"))
    assert img is not None and img.shape[1] == 5 * 220  # 3 keys + 2 in-betweens


def test_keyframe_cli_speed_and_errors(tmp_path) -> None:
    import bvhio

    npz = write_boxes_npz(tmp_path / "boxes.npz")
    r = run_cli("keyframe", str(npz), "--keys", "0,20", "--inbetween", "19", "--speed", "2",
                "--no-render", "--out", str(tmp_path / "fast"))
    assert r.returncode == 0, r.stderr[-2000:]
    assert bvhio.readAsBvh(str(tmp_path / "fast" / "keyframe.bvh")).FrameCount == 11
    r = run_cli("keyframe", str(npz), "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "no Keyframe marks; give --keys" in r.stderr
    r = run_cli("keyframe", str(npz), "--keys", "0,99", "--out", str(tmp_path / "x"))
    assert r.returncode == 2 and "key frame 99 is outside" in r.stderr
