"""rt.resample: camera rate -> 20 fps grid, screw interpolation, gaps, order."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from models.geometry import axis_angle_to_matrix, box_to_corners, corners_to_box
from rt.messages import BoxFrame
from rt.resample import Resampler, interpolate_boxes

MS = 1_000_000


def frame(i: int, t_ns: int, x: float = 0.0, angle: float = 0.0, valid=True) -> BoxFrame:
    r = axis_angle_to_matrix(np.array([0.0, angle, 0.0]))
    c = box_to_corners(np.array([x, 0.1, 0.0]), r, np.array([0.05, 0.1, 0.02]))
    return BoxFrame(frame_id=i, capture_ns=t_ns, corners=c[None].astype(np.float32),
                    part_ids=np.zeros(1, np.uint8), valid=np.array([valid]),
                    confidence=np.ones(1, np.float32))


def test_30_to_20_fps_emits_two_of_three_on_a_50ms_grid() -> None:
    rs = Resampler(20.0)
    t0 = 1_000 * MS
    out = []
    for i in range(91):  # 3 s at 30 fps
        out += rs.push(frame(i, t0 + round(i * 1e9 / 30), x=0.01 * i))
    assert len(out) == 61  # t = 0, 50, ..., 3000 ms
    t = np.array([m.capture_ns for m in out])
    np.testing.assert_allclose(np.diff(t), 50 * MS, atol=1)


def test_linear_motion_is_interpolated_exactly() -> None:
    rs = Resampler(20.0)
    a, b = frame(0, 0 + 10 * MS, x=0.0, angle=0.0), frame(1, 10 * MS + 100 * MS, x=0.1, angle=0.4)
    rs.push(a)
    out = rs.push(b)
    assert [m.capture_ns for m in out] == [60 * MS, 110 * MS]
    c, r, h = corners_to_box(out[0].corners[0])
    np.testing.assert_allclose(c, [0.05, 0.1, 0.0], atol=1e-6)
    np.testing.assert_allclose(r, axis_angle_to_matrix(np.array([0, 0.2, 0])), atol=1e-5)
    np.testing.assert_allclose(h, [0.05, 0.1, 0.02], atol=1e-6)
    assert out[0].frame_id == 0 and out[1].frame_id == 1
    assert out[1] is b


def test_a_part_valid_on_one_side_takes_the_nearer_side() -> None:
    a, b = frame(0, 0, x=0.0, valid=True), frame(1, 100 * MS, x=0.1, valid=False)
    _, valid, _ = interpolate_boxes(a, b, 0.3)
    assert valid[0]
    corners, valid, _ = interpolate_boxes(a, b, 0.7)
    assert not valid[0]
    np.testing.assert_array_equal(corners, b.corners)


def test_gaps_restart_the_grid_and_old_frames_are_ignored() -> None:
    rs = Resampler(20.0, max_gap_s=0.25)
    assert len(rs.push(frame(0, 1000 * MS))) == 1
    out = rs.push(frame(1, 2000 * MS))  # 1 s gap: not bridged
    assert [m.capture_ns for m in out] == [2000 * MS] and rs.gaps == 1
    assert rs.push(frame(2, 1500 * MS)) == [] and rs.ignored == 1


@settings(max_examples=30, deadline=None)
@given(st.lists(st.integers(5, 60), min_size=2, max_size=60))
def test_output_is_strictly_increasing_and_within_the_inputs(gaps_ms) -> None:
    rs = Resampler(20.0)
    t = 5_000 * MS
    ins, outs = [], []
    for i, g in enumerate(gaps_ms):
        t += g * MS
        ins.append(t)
        outs += [m.capture_ns for m in rs.push(frame(i, t, x=0.001 * i))]
    assert all(b > a for a, b in zip(outs, outs[1:], strict=False))
    assert outs[0] == ins[0] and outs[-1] <= ins[-1]
    # no grid instant is skipped: output count = floor(span / 50 ms) + 1
    assert len(outs) == (ins[-1] - ins[0]) // (50 * MS) + 1


def test_prediction_emits_the_instant_after_a_frame_without_waiting() -> None:
    """lead_s (the live box stage's 25 ms): the grid instant 16.7 ms after a 30 fps frame is
    extrapolated when that frame arrives, exactly for constant motion, and never again."""
    rs = Resampler(20.0, lead_s=0.025)
    t0 = 1_000 * MS
    out_at = []
    for i in range(31):  # 1 s at 30 fps, x and the angle moving at constant rates
        t = t0 + round(i * 1e9 / 30)
        out_at.append([m.capture_ns for m in rs.push(frame(i, t, x=0.3 * i / 30,
                                                           angle=0.6 * i / 30))])
    emitted = [t for ts in out_at for t in ts]
    assert emitted == sorted(set(emitted))  # each instant once, in order
    assert len(emitted) == 21  # 0, 50, ..., 1000 ms: every instant, no extra
    # the 50 ms instant leaves with the 33 ms frame (i = 1), not with the 67 ms one
    assert t0 + 50 * MS in out_at[1] and t0 + 50 * MS not in out_at[2]
    assert rs.predicted == 10
    rs2 = Resampler(20.0, lead_s=0.025)
    rs2.push(frame(0, t0, x=0.0, angle=0.0))
    m = rs2.push(frame(1, t0 + 33_333_333, x=0.01, angle=0.02))[-1]
    assert m.capture_ns == t0 + 50 * MS and m.frame_id == 1
    centre, rot, _ = corners_to_box(m.corners[0].astype(np.float64))
    np.testing.assert_allclose(centre[0], 0.015, atol=1e-5)  # x at 50 ms on the line
    want = axis_angle_to_matrix(np.array([0.0, 0.03, 0.0]))
    assert np.degrees(np.arccos(np.clip((np.trace(rot.T @ want) - 1) / 2, -1, 1))) < 0.1


def test_lead_out_of_range_is_refused() -> None:
    import pytest

    with pytest.raises(ValueError, match="lead"):
        Resampler(20.0, lead_s=-0.01)
