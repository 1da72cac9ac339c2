"""The causal box window the live graph runs (capture.window at delay 0, issue 18): boxes leave
with their own frame, the buffer stays bounded, a one-frame loss is predicted along the line,
a longer one is missing, and a wild frame after a consistent past is still rejected."""

from __future__ import annotations

import numpy as np

from capture.boxes import Measurement
from capture.window import SlidingWindow, WindowConfig
from models.geometry import axis_angle_to_matrix, make_transform

HALF = np.array([0.05, 0.03, 0.02])


def _meas(angle_deg: float, x: float) -> Measurement:
    pose = make_transform(axis_angle_to_matrix(np.array([0.0, np.radians(angle_deg), 0.0])),
                          [x, 0.1, 0.0])
    return Measurement(pose, 1.0)


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _window(**kw: float) -> SlidingWindow:
    w = SlidingWindow(WindowConfig(**kw))
    w.set_part(0, "block", -HALF, HALF)
    return w


def test_default_window_is_causal_and_its_buffer_stays_bounded() -> None:
    cfg = WindowConfig()
    assert cfg.delay == 0
    w = _window()
    for t in range(300):
        out, _ = w.push(t, t * 33_333_333, [_meas(1.0 * t, 0.004 * t)])
        assert [o.frame_id for o in out] == [t]  # the frame's own boxes, at once
        assert len(w._frames) <= cfg.past + 1  # was never trimmed at delay 0
    # the newest estimate follows the motion (no lag from a window that grew since frame 0)
    est = out[0]
    truth = _meas(299.0, 0.004 * 299).pose
    assert _angle_deg(est.world_from_box[0, :3, :3], truth[:3, :3]) < 0.5
    assert np.linalg.norm(est.world_from_box[0, :3, 3] - truth[:3, 3]) < 1e-3


def test_one_lost_frame_is_predicted_and_a_longer_loss_is_missing() -> None:
    w = _window()
    got = {}
    for t in range(20):
        m = None if t in (8, 12, 13, 14) else _meas(2.0 * t, 0.01 * t)
        out, _ = w.push(t, t * 33_333_333, [m])
        got.update({o.frame_id: o for o in out})
    p = got[8]
    assert p.valid[0] and 0 < p.confidence[0] < got[7].confidence[0]
    truth = _meas(16.0, 0.08).pose  # where the line through frames 5-7 puts frame 8
    assert _angle_deg(p.world_from_box[0, :3, :3], truth[:3, :3]) < 0.5
    assert np.linalg.norm(p.world_from_box[0, :3, 3] - truth[:3, 3]) < 1e-3
    assert got[12].valid[0]  # the first frame of the longer loss is predicted
    assert not got[13].valid[0] and not got[14].valid[0]
    assert np.all(np.isfinite(got[13].corners))
    assert got[15].valid[0]


def test_a_wild_frame_after_a_consistent_past_is_rejected_at_delay_0() -> None:
    w = _window()
    got = {}
    for t in range(12):
        m = _meas(2.0 * t + (40.0 if t == 6 else 0.0), 0.01 * t + (0.05 if t == 6 else 0.0))
        out, _ = w.push(t, t * 33_333_333, [m])
        got.update({o.frame_id: o for o in out})
    e6 = got[6]
    truth = _meas(12.0, 0.06).pose
    assert e6.valid[0] and e6.confidence[0] < got[5].confidence[0]
    assert _angle_deg(e6.world_from_box[0, :3, :3], truth[:3, :3]) < 1.0
    assert np.linalg.norm(e6.world_from_box[0, :3, 3] - truth[:3, 3]) < 0.003
