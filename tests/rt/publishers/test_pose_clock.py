"""Re-timing the 20 fps skeleton to the receiver's rate: interpolate, extrapolate, hold."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from models.geometry import quat_slerp, quat_to_matrix
from rt.publishers.pose_clock import PoseClock
from tests.rt.publishers.test_vmc import skeleton_frame

MS = 1_000_000


def stream(clock: PoseClock, n: int, latency_ms: float = 30.0) -> list:
    frames = [skeleton_frame(i, 10**9 + i * 50 * MS) for i in range(n)]
    for f in frames:
        clock.push(f, f.capture_ns + int(latency_ms * MS))
    return frames


@settings(max_examples=40, deadline=None)
@given(latency=st.floats(0.0, 300.0), u=st.floats(0.0, 1.0))
def test_interpolation_is_exact_at_frames_and_slerps_between(latency: float, u: float) -> None:
    clock = PoseClock("interpolate")
    f = stream(clock, 4, latency)
    lat = int(latency * MS)
    for k in range(4):  # frame k is shown one period (50 ms) after it arrived
        pose = clock.sample(f[k].capture_ns + lat + 50 * MS)
        np.testing.assert_allclose(quat_to_matrix(pose.rotations), quat_to_matrix(f[k].rotations),
                                   atol=1e-6)
    t = f[1].capture_ns + int(u * 50 * MS)
    pose = clock.sample(t + lat + 50 * MS)
    a = (t - f[1].capture_ns) / (50 * MS)
    want = quat_slerp(f[1].rotations.astype(np.float64), f[2].rotations.astype(np.float64), a)
    np.testing.assert_allclose(quat_to_matrix(pose.rotations), quat_to_matrix(want), atol=1e-5)
    np.testing.assert_allclose(pose.root, f[1].root_translation + a * (
        f[2].root_translation - f[1].root_translation), atol=1e-5)


def test_extrapolation_continues_and_is_capped() -> None:
    clock = PoseClock("extrapolate", max_extrapolate_s=0.1)
    f = stream(clock, 2)
    step = f[1].root_translation - f[0].root_translation
    pose = clock.sample(f[1].capture_ns + 30 * MS + 25 * MS)  # half a period past the newest
    assert pose.alpha == pytest.approx(1.5)
    np.testing.assert_allclose(pose.root, f[1].root_translation + 0.5 * step, atol=1e-5)
    late = clock.sample(f[1].capture_ns + 30 * MS + 1000 * MS)  # a stalled stream: held
    assert late.alpha == pytest.approx(3.0)  # 100 ms cap = two periods past frame 0 -> 1


def test_hold_shows_the_newest_frame() -> None:
    clock = PoseClock("hold")
    f = stream(clock, 3)
    pose = clock.sample(0)
    assert pose.alpha is None and pose.motion_ns == f[2].capture_ns


def test_latency_estimate_ignores_outliers_and_gaps_reset() -> None:
    clock = PoseClock()
    stream(clock, 10, latency_ms=40.0)
    late = skeleton_frame(10, 10**9 + 10 * 50 * MS)
    clock.push(late, late.capture_ns + 400 * MS)  # one very late frame
    assert clock.offset_ns == 40 * MS  # the median is unmoved
    clock.push(skeleton_frame(11, 10**9 + 5 * 50 * MS), 0)  # out of order: ignored
    assert len(clock.frames) == 4
    clock.push(skeleton_frame(12, 10**9 + 60 * 50 * MS), 0)  # 2.5 s gap: a new timeline
    assert len(clock.frames) == 1
    assert clock.sample(0) is not None and PoseClock().sample(0) is None
    with pytest.raises(ValueError, match="expected one of interpolate"):
        PoseClock("cubic")
