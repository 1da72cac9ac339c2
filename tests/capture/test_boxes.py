"""3D boxes: rigid pose from tracks (Kabsch, PnP), the surface lock, and the sliding window."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from capture.boxes import BoxConfig, Measurement, PartBox
from capture.types import CameraIntrinsics
from capture.window import SlidingWindow, WindowConfig
from models.geometry import (
    BOX_CORNER_SIGNS,
    axis_angle_to_matrix,
    invert_transform,
    make_transform,
    random_rotation,
    surface_box,
    transform_points,
)

INTR = CameraIntrinsics.from_fov(640, 480)
CAM = make_transform(np.diag([1.0, -1.0, -1.0]), np.array([0.0, 0.4, 1.0]))  # level, 1 m away


def _angle(a: np.ndarray, b: np.ndarray) -> float:
    return float(np.degrees(np.arccos(np.clip((np.trace(a.T @ b) - 1) / 2, -1, 1))))


def _box(pose: np.ndarray, half=(0.05, 0.03, 0.02)) -> PartBox:
    h = np.array(half)
    return PartBox(pose, -h, h, BoxConfig())


def test_kabsch_recovers_the_pose_despite_outliers() -> None:
    rng = np.random.default_rng(1)
    start = make_transform(np.eye(3), [0.0, 0.2, 0.0])
    truth = make_transform(axis_angle_to_matrix(np.array([0.1, -0.15, 0.05])), [0.01, 0.21, 0.0])
    anchors = rng.uniform(-1, 1, (40, 3)) * [0.05, 0.03, 0.02]
    observed = transform_points(truth, anchors) + rng.normal(0, 0.0005, (40, 3))
    observed[:8] += rng.uniform(-0.03, 0.03, (8, 3))  # 20 % of the tracks slid away
    pose, quality, inl = _box(start).fit_3d(anchors, observed)
    assert pose is not None and quality > 0.5
    assert _angle(pose[:3, :3], truth[:3, :3]) < 0.5
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.002
    assert not inl[:8].any() or inl[:8].mean() < 0.5


def test_pnp_recovers_the_pose_from_pixels() -> None:
    rng = np.random.default_rng(2)
    start = make_transform(np.eye(3), [0.0, 0.2, 0.0])
    truth = start @ make_transform(axis_angle_to_matrix(np.array([0.0, 0.3, 0.1])),
                                   [0.02, 0.0, -0.01])
    anchors = rng.uniform(-1, 1, (40, 3)) * [0.05, 0.03, 0.02]
    cam = transform_points(invert_transform(CAM) @ truth, anchors)
    pix = (cam[:, :2] / cam[:, 2:]) * INTR.fx + [INTR.cx, INTR.cy]
    pose, quality, inl = _box(start).fit_pnp(anchors, pix, INTR, CAM)
    assert pose is not None and inl.all()
    assert _angle(pose[:3, :3], truth[:3, :3]) < 0.5
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.003


def test_too_few_points_give_no_pose() -> None:
    box = _box(np.eye(4))
    assert box.fit_3d(np.zeros((3, 3)), np.zeros((3, 3)))[0] is None
    assert box.fit_pnp(np.zeros((5, 3)), np.zeros((5, 2)), INTR, CAM)[0] is None


def _visible_surface(pose: np.ndarray, half: np.ndarray, rng: np.random.Generator,
                     n: int = 600) -> np.ndarray:
    """World points on the box faces that face the camera CAM."""
    cam_local = transform_points(invert_transform(pose), CAM[None, :3, 3])[0]
    pts = []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            if sign * cam_local[axis] <= half[axis]:
                continue
            q = rng.uniform(-1, 1, (n, 3)) * half
            q[:, axis] = sign * half[axis]
            pts.append(q)
    return transform_points(pose, np.concatenate(pts))


def test_surface_lock_corrects_a_drifted_pose() -> None:
    rng = np.random.default_rng(3)
    half = np.array([0.045, 0.05, 0.03])
    truth = make_transform(axis_angle_to_matrix(np.array([0.3, 0.5, 0.0])), [0.0, 0.05, 0.0])
    drifted = truth @ make_transform(axis_angle_to_matrix(np.array([0.0, 0.08, 0.05])),
                                     [0.004, -0.003, 0.002])
    box = PartBox(drifted, -half, half, BoxConfig())
    surface = _visible_surface(truth, half, rng)
    anchors = rng.uniform(-1, 1, (20, 3)) * half
    observed = transform_points(truth, anchors)
    pose, share = box.refine_surface(drifted, surface, anchors, observed, CAM[:3, 3])
    assert share > 0.5
    assert _angle(pose[:3, :3], truth[:3, :3]) < 0.3
    assert np.linalg.norm(pose[:3, 3] - truth[:3, 3]) < 0.001


@settings(max_examples=60, deadline=None)
@given(st.integers(0, 10_000), st.floats(0.015, 0.06), st.floats(0.015, 0.06),
       st.floats(0.015, 0.06))
def test_surface_box_finds_the_axes_of_a_partly_seen_box(seed: int, a: float, b: float,
                                                         c: float) -> None:
    rng = np.random.default_rng(seed)
    half = np.array([a, b, c])
    pose = make_transform(random_rotation(rng), [0.0, 0.05, 0.0])
    pts = _visible_surface(pose, half, rng, 300)
    _, axes, _ = surface_box(pts)
    cos = np.abs(pose[:3, :3].T @ axes)  # a permutation matrix up to signs when aligned
    assert cos.max(axis=0).min() > 0.98


def _meas(angle_deg: float, x: float, quality: float = 1.0) -> Measurement:
    pose = make_transform(axis_angle_to_matrix(np.array([0.0, np.radians(angle_deg), 0.0])),
                          [x, 0.1, 0.0])
    return Measurement(pose, quality)


def _window(**kw) -> SlidingWindow:
    w = SlidingWindow(WindowConfig(**kw))
    w.set_part(0, "block", -np.array([0.05, 0.03, 0.02]), np.array([0.05, 0.03, 0.02]))
    return w


def test_window_rejects_an_outlier_frame_and_states_its_delay() -> None:
    w = _window(delay=2, past=4)
    emitted = []
    for t in range(12):
        m = _meas(2.0 * t, 0.01 * t)
        if t == 6:
            m = _meas(2.0 * t + 40.0, 0.01 * t + 0.05)  # one wild frame
        out, _ = w.push(t, t * 1000, [m])
        emitted += out
        if t < 2:
            assert out == []  # nothing before `delay` frames have arrived
        else:
            assert [o.frame_id for o in out] == [t - 2]
    emitted += w.flush()[0]
    assert [e.frame_id for e in emitted] == list(range(12))
    e6 = emitted[6]
    assert e6.valid[0]
    truth = _meas(12.0, 0.06).pose
    assert _angle(e6.world_from_box[0, :3, :3], truth[:3, :3]) < 1.0
    assert np.linalg.norm(e6.world_from_box[0, :3, 3] - truth[:3, 3]) < 0.003
    assert e6.confidence[0] < emitted[5].confidence[0]
    corners = e6.corners[0]
    assert corners.shape == (8, 3)
    local = transform_points(invert_transform(e6.world_from_box[0]), corners)
    np.testing.assert_allclose(local, BOX_CORNER_SIGNS * [0.05, 0.03, 0.02], atol=1e-9)


def test_occluded_part_is_missing_with_one_warning_and_a_recovery() -> None:
    w = _window(delay=1, past=3, warn_frames=5, predict_frames=0)  # no 1-frame prediction
    frames, events = [], []
    for t in range(30):
        m = None if 10 <= t < 20 else _meas(1.0 * t, 0.0)
        out, ev = w.push(t, t, [m])
        frames += out
        events += ev
    out, ev = w.flush()
    frames += out
    events += ev
    valid = {f.frame_id: bool(f.valid[0]) for f in frames}
    assert all(valid[t] for t in range(10)) and all(valid[t] for t in range(20, 30))
    assert not any(valid[t] for t in range(10, 20))  # missing, not frozen as valid
    warn = [e for e in events if e.kind == "occluded"]
    assert len(warn) == 1 and warn[0].level == "warning" and warn[0].frame_id == 14
    assert "block" in warn[0].message
    assert [e.kind for e in events if e.level == "info"] == ["recovered"]
    assert np.all(np.isfinite(frames[15].corners))


def test_brief_track_loss_is_bridged() -> None:
    w = _window(delay=2, past=4)
    frames = []
    for t in range(10):
        frames += w.push(t, t, [None if t == 5 else _meas(3.0 * t, 0.01 * t)])[0]
    frames += w.flush()[0]
    f5 = frames[5]
    assert f5.valid[0] and f5.confidence[0] < frames[4].confidence[0]
    truth = _meas(15.0, 0.05).pose
    assert _angle(f5.world_from_box[0, :3, :3], truth[:3, :3]) < 0.5


def test_box_symmetries_reorder_the_same_corners() -> None:
    from models.geometry import box_symmetries, box_to_corners

    sym = box_symmetries()
    assert sym.shape == (24, 3, 3) and len({s.tobytes() for s in sym}) == 24
    rng = np.random.default_rng(5)
    r, c, h = random_rotation(rng), rng.normal(size=3), np.array([0.05, 0.03, 0.02])
    ref = {tuple(np.round(p, 9)) for p in box_to_corners(c, r, h)}
    for s in sym:
        assert np.isclose(np.linalg.det(s), 1.0)
        assert {tuple(np.round(p, 9)) for p in box_to_corners(c, r @ s, np.abs(s.T @ h))} == ref


def test_eval_orientation_error_ignores_the_box_frame_ambiguity() -> None:
    from capture.eval import box_rot_err_deg
    from models.geometry import box_symmetries, box_to_corners

    rng = np.random.default_rng(6)
    r, c, h = random_rotation(rng), np.array([0.1, 0.2, 0.0]), np.array([0.05, 0.03, 0.02])
    truth = make_transform(r, c)
    for s in box_symmetries()[::5]:  # the same box written in another of its frames
        corners = box_to_corners(c, r @ s, np.abs(s.T @ h))
        assert box_rot_err_deg(corners, truth, h) < 1e-4
    tilted = r @ axis_angle_to_matrix(np.array([np.radians(7.0), 0.0, 0.0]))
    assert abs(box_rot_err_deg(box_to_corners(c, tilted, h), truth, h) - 7.0) < 1e-6


def test_monocular_anchors_are_retriangulated_once_the_part_turns() -> None:
    from capture.fitting import FitConfig, PartFitter
    from capture.tracking import LKTracker

    rng = np.random.default_rng(7)
    half = np.array([0.05, 0.03, 0.02])
    truth = rng.uniform(-1, 1, (30, 3)) * half  # the part's real surface points
    fitter = PartFitter(FitConfig(retri_frames=6, retri_min_deg=3.0), INTR, CAM)
    fitter.add_part()
    fitter.parts[0] = PartBox(make_transform(np.eye(3), [0.0, 0.4, 0.0]), -half, half,
                              BoxConfig())
    tracker = LKTracker()
    tracker.part = np.zeros(30, np.int32)
    tracker.ids = np.arange(30)
    guess = truth.copy()
    guess[:, 2] = 0.0  # the shape prior got the depth relief wrong
    tracker.anchor = guess.copy()
    cam_from_world = invert_transform(CAM)
    for t in range(6):  # the part turns 1.5 degrees a frame; pixels are exact
        pose = make_transform(axis_angle_to_matrix(np.array([0.0, np.radians(1.5 * t), 0.0])),
                              [0.01 * t, 0.4, 0.0])
        cam = transform_points(cam_from_world @ pose, truth)
        tracker.points = ((cam[:, :2] / cam[:, 2:]) * INTR.fx + [INTR.cx, INTR.cy]).astype(
            np.float32)
        fitter._retriangulate(0, tracker, pose)
    assert np.abs(tracker.anchor - truth).max() < 1e-3  # the relief is recovered
    assert np.abs(guess - truth).max() > 0.01


def test_monocular_part_without_tracks_is_followed_by_its_mask() -> None:
    """A visible part whose tracks are all gone keeps a pose (low confidence): its box moves
    with the mask's centroid at its depth, its orientation kept."""
    from capture.fitting import FitConfig, PartFitter
    from capture.tracking import LKTracker

    half = np.array([0.05, 0.03, 0.02])
    fitter = PartFitter(FitConfig(), INTR, CAM)
    fitter.add_part()
    start = make_transform(axis_angle_to_matrix(np.array([0.0, 0.3, 0.0])), [0.0, 0.4, 0.0])
    fitter.parts[0] = PartBox(start.copy(), -half, half, BoxConfig())
    labels = np.zeros((480, 640), np.uint8)
    labels[200:260, 280:360] = 1
    tracker = LKTracker()  # no tracks at all
    fitter._remember_offset(0, labels)
    moved = np.zeros_like(labels)
    moved[200:260, 292:372] = 1  # the part slid 12 px to the right
    m = fitter.measure_all(tracker, moved, None)[0]
    assert m is not None and fitter.low_confidence[0] and m.quality <= fitter.cfg.low_quality
    cam_from_world = invert_transform(CAM)
    before = transform_points(cam_from_world @ start, np.zeros((1, 3)))[0]
    after = transform_points(cam_from_world @ m.pose, np.zeros((1, 3)))[0]
    shift = (after[:2] / after[2] - before[:2] / before[2]) * INTR.fx
    assert abs(shift[0] - 12.0) < 0.5 and abs(shift[1]) < 0.5
    assert abs(after[2] - before[2]) < 1e-9
    assert _angle(m.pose[:3, :3], start[:3, :3]) < 1e-9
    assert fitter.measure_all(tracker, np.zeros_like(labels), None)[0] is None  # gone: missing


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 10_000), parts=st.integers(1, 8))
def test_label_stats_match_pixel_lists(seed: int, parts: int) -> None:
    """Exact counts and centroids; NaN for a part with no pixels."""
    from capture.fitting import label_stats

    rng = np.random.default_rng(seed)
    labels = np.zeros((120, 160), np.uint8)
    for k in range(parts - 1):  # the last part stays empty
        x0, y0 = rng.integers(0, 120), rng.integers(0, 90)
        labels[y0:y0 + rng.integers(4, 40), x0:x0 + rng.integers(4, 40)] = k + 1
    n, centroid = label_stats(labels, parts)
    for k in range(parts):
        ys, xs = np.nonzero(labels == k + 1)
        assert n[k] == len(xs)
        if len(xs):
            assert np.allclose(centroid[k], [xs.mean(), ys.mean()])
        else:
            assert np.isnan(centroid[k]).all()
