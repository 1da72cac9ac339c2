"""The preview video (issue 18): the camera view beside the generated skeleton in 3D over the
ground grid, frame-synchronous, with the latency/fps line; ``--preview camera|skeleton|both``."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest

from models.geometry import quat_to_matrix
from models.skeleton import CANONICAL, JOINT_NAMES, REST_PELVIS_HEIGHT
from rt.messages import BoxFrame, SkeletonFrame, VideoFrame
from rt.skeleton_view import LEFT, RIGHT, SkeletonView, side_by_side

T0 = 10**9
CAM_NS = 33_333_333


def rest_pose(x: float = 0.0) -> SkeletonFrame:
    q = np.tile([1.0, 0.0, 0.0, 0.0], (22, 1))
    root = np.array([x, REST_PELVIS_HEIGHT, 0.0])
    pos = CANONICAL.fk(quat_to_matrix(q), root)[0]
    return SkeletonFrame(frame_id=0, capture_ns=T0, positions=pos.astype(np.float32),
                         rotations=q.astype(np.float32), root_translation=root.astype(np.float32),
                         foot_contacts=np.zeros(4, bool))


def _mask(img: np.ndarray, bgr: tuple[int, int, int], tol: int = 40) -> np.ndarray:
    return (np.abs(img.astype(int) - np.array(bgr)).max(axis=2) < tol)


def test_skeleton_view_draws_an_upright_character_over_the_grid() -> None:
    view = SkeletonView(320, 320)
    pose = rest_pose()
    img = view.render(pose.positions)
    assert img.shape == (320, 320, 3) and img.dtype == np.uint8
    left, right = _mask(img, LEFT), _mask(img, RIGHT)
    assert left.sum() > 50 and right.sum() > 50  # both sides of the body drawn
    px, front = view.project(pose.positions.astype(np.float64), *view._look(None))
    assert front.all()
    head, foot = px[JOINT_NAMES.index("head")], px[JOINT_NAMES.index("left_foot")]
    assert head[1] < foot[1] - 100  # upright: the head well above the feet in the image
    assert 0 < head[0] < 320 and 0 < foot[1] < 320  # in view
    # the character's left (+X) is drawn on the image's right when seen from its front
    assert np.mean(np.nonzero(left)[1]) > np.mean(np.nonzero(right)[1])
    empty = view.render(None)
    assert not _mask(empty, LEFT).any()  # no skeleton yet: the grid only
    assert (empty != empty[0, 0]).any(axis=2).sum() > 500  # grid lines


def test_follow_camera_keeps_a_walking_character_in_view() -> None:
    view = SkeletonView(240, 240)
    for step in range(60):
        pose = rest_pose(x=0.05 * step)
        img = view.render(pose.positions)
    px, _ = view.project(pose.positions.astype(np.float64), *view._look(pose.positions[0]))
    assert np.all((px > 0) & (px < 240))
    assert _mask(img, LEFT).sum() > 20


def test_side_by_side_scales_to_one_height_and_adds_the_status_line() -> None:
    cam = np.zeros((480, 640, 3), np.uint8)
    skel = np.zeros((240, 240, 3), np.uint8)
    out = side_by_side(cam, skel, "frame 1 | glass-to-skeleton 80 ms")
    assert out.shape == (480 + 26, 640 + 480, 3)
    assert side_by_side(cam, None).shape == (480, 640, 3)
    with pytest.raises(ValueError):
        side_by_side(None, None)


def _events(n_video: int = 12) -> list:
    """A small session: video at 30 fps, a box per frame, skeleton frames at 20 fps (each one
    with its root at x = its depicted time in seconds, so the pairing can be read back)."""
    part_ids = np.array([0], np.uint8)
    corners = np.zeros((1, 8, 3), np.float32)
    ev = []
    skel_t = 0
    for k in range(n_video):
        t = T0 + k * CAM_NS
        img = np.full((120, 160, 3), 60, np.uint8)
        ev.append(("video", VideoFrame(frame_id=k, capture_ns=t, width=160, height=120,
                                       pixel_format="bgr8", pixels=img, stamps=(
            ("capture", t + 1_000_000),))))
        ev.append(("boxes_cam", BoxFrame(frame_id=k, capture_ns=t, corners=corners,
                                         part_ids=part_ids, valid=np.array([True]),
                                         confidence=np.ones(1, np.float32),
                                         stamps=(("track", t + 20_000_000),))))
        while T0 + skel_t * 50_000_000 <= t:
            ts = T0 + skel_t * 50_000_000
            s = rest_pose(x=(ts - T0) / 1e9)
            ev.append(("skeleton", SkeletonFrame(
                frame_id=k, capture_ns=ts, positions=s.positions, rotations=s.rotations,
                root_translation=s.root_translation, foot_contacts=s.foot_contacts,
                stamps=(("capture", ts), ("generator", ts + 70_000_000)))))
            skel_t += 1
    return ev


def test_render_session_pairs_every_frame_with_the_nearest_skeleton(tmp_path: Path,
                                                                    monkeypatch) -> None:
    from rt import outputs
    from rt.offline import render_session

    calls = []
    real_add = outputs.PreviewWriter.add

    def spy(self, image, masks=None, tracks=None, boxes=None, caption="", **kw):  # noqa: ANN001
        calls.append((caption, kw.get("skeleton"), kw.get("status"), boxes))
        return real_add(self, image, masks, tracks, boxes, caption, **kw)

    monkeypatch.setattr(outputs.PreviewWriter, "add", spy)
    res = render_session(_events(), tmp_path, camera=None, names=["block"], fps=30.0,
                         preview_mode="both", expect_skeleton=True, live=True)
    assert res["preview_frames"] == 12 and len(calls) == 12
    for k, (caption, skel, status, boxes) in enumerate(calls):
        t = k * CAM_NS / 1e9
        assert caption == f"frame {k}" and boxes is not None and boxes.frame_id == k
        assert skel is not None
        # the skeleton shown depicts the instant nearest to the frame's (20 vs 30 fps)
        assert abs(float(skel.root_translation[0]) - t) <= 0.025 + 1e-6
        assert "glass-to-skeleton 70 ms" in status
    assert "skeleton 20.0 fps" in calls[-1][2]
    cap = cv2.VideoCapture(str(tmp_path / "preview.mp4"))
    ok, frame = cap.read()
    assert ok and frame.shape[1] == 160 + 120 and frame.shape[0] == 120 + 26


@pytest.mark.parametrize(("mode", "width"), [("camera", 160), ("skeleton", 120),
                                             ("both", 280)])
def test_preview_modes(tmp_path: Path, mode: str, width: int) -> None:
    from rt.offline import render_session

    res = render_session(_events(4), tmp_path, camera=None, names=["block"], fps=30.0,
                         preview_mode=mode, expect_skeleton=True)
    assert res["preview_mode"] == mode
    cap = cv2.VideoCapture(str(tmp_path / "preview.mp4"))
    ok, frame = cap.read()
    assert ok and frame.shape[1] == width


def test_frames_the_recording_lost_are_held(tmp_path: Path) -> None:
    from rt.offline import render_session

    ev = [e for e in _events(12) if not (e[0] == "video" and e[1].frame_id in (4, 5, 6))]
    res = render_session(ev, tmp_path, camera=None, names=["block"], fps=30.0,
                         preview_mode="camera", expect_skeleton=True)
    assert res["preview_frames"] == 12  # frame 3 is shown for 4, 5 and 6: timing kept


def test_a_frame_the_tracker_skipped_shows_the_last_result_captioned(tmp_path: Path,
                                                                    monkeypatch) -> None:
    from rt import outputs
    from rt.offline import render_session

    calls = []
    real_add = outputs.PreviewWriter.add

    def spy(self, image, masks=None, tracks=None, boxes=None, caption="", **kw):  # noqa: ANN001
        calls.append((caption, boxes))
        return real_add(self, image, masks, tracks, boxes, caption, **kw)

    monkeypatch.setattr(outputs.PreviewWriter, "add", spy)
    skipped = {3, 6, 7, 8, 9}  # 3: one frame; 6-9: longer than the overlay is held
    ev = [e for e in _events(12) if not (e[0] == "boxes_cam" and e[1].frame_id in skipped)]
    render_session(ev, tmp_path, camera=None, names=["block"], fps=30.0,
                   preview_mode="camera", expect_skeleton=True)
    caption, boxes = calls[3]
    assert caption == "frame 3 (tracker skipped it: frame 2's result)" and boxes.frame_id == 2
    assert calls[8][1].frame_id == 5 and calls[9][1] is None  # held 3 frames at most
    assert "skipped by the tracker" in calls[9][0]
    assert calls[10][0] == "frame 10" and calls[10][1].frame_id == 10


def test_an_instant_the_generator_dropped_holds_the_last_skeleton(tmp_path: Path,
                                                                  monkeypatch) -> None:
    from rt import outputs
    from rt.offline import render_session

    calls = []
    real_add = outputs.PreviewWriter.add

    def spy(self, image, masks=None, tracks=None, boxes=None, caption="", **kw):  # noqa: ANN001
        calls.append((kw.get("skeleton"), kw.get("status")))
        return real_add(self, image, masks, tracks, boxes, caption, **kw)

    monkeypatch.setattr(outputs.PreviewWriter, "add", spy)
    gone = {T0 + 150_000_000, T0 + 200_000_000, T0 + 250_000_000}  # 3 instants dropped
    ev = [e for e in _events(12) if not (e[0] == "skeleton" and e[1].capture_ns in gone)]
    render_session(ev, tmp_path, camera=None, names=["block"], fps=30.0, preview_mode="both",
                   expect_skeleton=True, live=True)
    skel, status = calls[6]  # t = 200 ms: nothing within 60 ms
    assert skel is not None and skel.capture_ns == T0 + 100_000_000
    assert "skeleton held from 100 ms earlier (the generator dropped this instant)" in status
    assert "glass-to-skeleton" in calls[10][1]  # back to live frames after the gap
