"""The synthetic puppet scene: ground truth agrees with the pixels it rendered."""

from __future__ import annotations

import threading

import cv2
import numpy as np
import pytest

from capture.board import Checkerboard
from capture.scene.puppet import BoxMotion, ProceduralPuppet
from capture.sources.synthetic import OccluderSpec, SyntheticScene, SyntheticSource
from models.geometry import (
    box_to_corners,
    invert_transform,
    make_transform,
    project_points,
    random_rotation,
    transform_points,
)


@pytest.fixture(scope="module")
def scene() -> SyntheticScene:
    return SyntheticScene(occluder=OccluderSpec(start_s=0.5), seed=1)


def _unproject(frame, ys: np.ndarray, xs: np.ndarray) -> np.ndarray:
    """(N, 3) world points of pixels (xs, ys) using the frame's depth."""
    k_inv = np.linalg.inv(frame.intrinsics.matrix)
    z = frame.depth[ys, xs].astype(np.float64)
    cam = (np.stack([xs, ys, np.ones_like(xs)], -1) @ k_inv.T) * z[:, None]
    return transform_points(frame.world_from_camera, cam)


@pytest.mark.parametrize("frame_id", [0, 23, 41, 77])
def test_labelled_pixels_lie_on_their_box_surface(scene: SyntheticScene, frame_id: int) -> None:
    f = scene.render(frame_id)
    gt = f.gt
    assert gt is not None and f.depth is not None
    assert f.image.shape == (480, 640, 3) and f.depth.dtype == np.float32
    for k in range(scene.num_parts):
        ys, xs = np.nonzero(gt.labels == k + 1)
        if len(xs) == 0:
            continue
        world = _unproject(f, ys, xs)
        local = transform_points(invert_transform(gt.world_from_part[k]), world)
        ratio = np.abs(local) / gt.half_extents[k]  # (N, 3): inside <= 1, on a face == 1
        assert np.quantile(ratio.max(axis=1), 0.99) < 1.0 + 0.002 / gt.half_extents[k].min()
        on_face = np.abs(np.abs(local) - gt.half_extents[k]).min(axis=1)
        assert np.quantile(on_face, 0.99) < 1.5e-3, f"part {k}: depth off the box surface"


@pytest.mark.parametrize("frame_id", [0, 41])
def test_projected_corners_enclose_labels(scene: SyntheticScene, frame_id: int) -> None:
    f = scene.render(frame_id)
    cam = transform_points(invert_transform(f.world_from_camera), f.gt.corners)  # (K, 8, 3)
    uv = project_points(f.intrinsics.matrix, cam)
    seen = 0
    for k in range(scene.num_parts):
        hull = cv2.convexHull(uv[k].astype(np.float32))
        mask = np.zeros(f.gt.labels.shape, np.uint8)
        cv2.fillConvexPoly(mask, np.round(hull * 16).astype(np.int32), 1, cv2.LINE_8, 4)
        mask = cv2.dilate(mask, np.ones((3, 3), np.uint8))
        lab = f.gt.labels == k + 1
        if not lab.any():  # hidden behind the hand
            assert f.gt.occluder_mask.any() and f.gt.visible_frac[k] == 0
            continue
        seen += 1
        assert (lab & (mask > 0)).sum() == lab.sum(), f"part {k} pixels outside its box"
        # inside the box's silhouette, whatever is not this part is in front of it
        inside = cv2.erode(mask, np.ones((5, 5), np.uint8)) > 0
        others = inside & ~lab
        assert np.all(f.depth[others] <= cam[k, :, 2].max() + 1e-3)
    assert seen >= 4
    np.testing.assert_allclose(f.gt.corners, box_to_corners(
        f.gt.world_from_part[:, :3, 3], f.gt.world_from_part[:, :3, :3], f.gt.half_extents))


def test_background_depth_is_the_ground_plane(scene: SyntheticScene) -> None:
    f = scene.render(0)
    ys, xs = np.nonzero((f.gt.labels == 0) & ~f.gt.occluder_mask)
    world = _unproject(f, ys, xs)
    ground = np.abs(world[:, 1]) < 1e-4  # table pixels lie on y = 0 ...
    wall = np.abs(world[:, 2] - (-1.2)) < 1e-3  # ... the rest on the back wall (z = -1.2)
    assert ground.mean() > 0.6 and np.all(ground | wall)
    # the checkerboard's inner corners land where the board's geometry says
    grey = cv2.cvtColor(f.image, cv2.COLOR_BGR2GRAY)
    ok, found = cv2.findChessboardCornersSB(grey, scene.board.pattern_size)
    assert ok
    cam = transform_points(scene.camera_from_world, scene.board.world_corners())
    want = project_points(scene.intrinsics.matrix, cam)
    err = np.linalg.norm(found.reshape(-1, 2) - want, axis=1)
    err_rev = np.linalg.norm(found.reshape(-1, 2)[::-1] - want, axis=1)
    assert min(err.max(), err_rev.max()) < 0.5


def test_occluder_hides_parts_and_counts_visibility() -> None:
    occ = OccluderSpec(start_s=0.0, period_s=4.0, pass_s=2.0)
    with_hand = SyntheticScene(occluder=occ)
    without = SyntheticScene()
    fracs = []
    for i in range(0, 60, 3):
        a, b = with_hand.render(i), without.render(i)
        np.testing.assert_array_equal(np.bincount(b.gt.labels.ravel(), minlength=7)[1:],
                                      b.gt.visible_px)
        assert np.all(b.gt.visible_frac[b.gt.visible_px > 0] == 1.0)
        assert b.gt.occluder_mask is None
        hidden = np.bincount(b.gt.labels[a.gt.occluder_mask & (b.gt.labels > 0)],
                             minlength=7)[1:]
        np.testing.assert_array_equal(a.gt.visible_px, b.gt.visible_px - hidden)
        assert np.all(a.gt.labels[a.gt.occluder_mask] == 0)
        fracs.append(a.gt.visible_frac)
    fracs = np.array(fracs)
    assert fracs.min() < 0.5, "the hand should pass over some part"
    assert (fracs == 1.0).all(axis=1).any(), "and leave the puppet alone at other times"


def test_silhouette_matches_pixels_for_a_lone_box() -> None:
    s = SyntheticScene("box1")
    for i in (0, 17, 50):
        gt = s.render(i).gt
        assert gt.visible_px[0] == pytest.approx(gt.silhouette_px[0], rel=0.05)


def test_given_box_motion_is_rendered_where_it_says() -> None:
    rng = np.random.default_rng(0)
    t, k = 12, 3
    half = np.array([[0.03, 0.04, 0.02], [0.02, 0.02, 0.05], [0.04, 0.015, 0.03]])
    centers = np.array([[0.0, 0.06, -0.15], [0.1, 0.08, -0.12], [0.2, 0.06, -0.18]])
    rot = random_rotation(rng, (t, k))
    w = make_transform(rot, centers[None] + rng.normal(0, 0.01, (t, k, 3)))
    corners = box_to_corners(w[..., :3, 3], w[..., :3, :3], half)
    motion = BoxMotion.from_corners(corners, fps=10.0, loop=False)
    np.testing.assert_allclose(motion.half_extents, half, atol=1e-9)
    scene = SyntheticScene(motion, fps=20.0)
    assert scene.n_frames == 24 and scene.num_parts == 3
    frames = list(SyntheticSource(scene).frames())
    assert [f.frame_id for f in frames] == list(range(24))
    np.testing.assert_allclose(frames[4].gt.world_from_part, w[2], atol=1e-9)  # t = 0.2 s
    mid = frames[5].gt.world_from_part  # halfway between samples 2 and 3
    np.testing.assert_allclose(mid[:, :3, 3], (w[2, :, :3, 3] + w[3, :, :3, 3]) / 2, atol=2e-3)
    for f in frames[::6]:
        cam = transform_points(scene.camera_from_world, f.gt.world_from_part[:, :3, 3])
        uv = np.round(project_points(scene.intrinsics.matrix, cam)).astype(int)
        for j in range(k):  # a box's centre pixel shows that box (nothing here is in front)
            lab = f.gt.labels[uv[j, 1] - 1 : uv[j, 1] + 2, uv[j, 0] - 1 : uv[j, 0] + 2]
            assert (lab == j + 1).any() or f.gt.visible_px[j] < f.gt.silhouette_px[j] * 0.8


def test_presets_and_motion_validation() -> None:
    assert SyntheticScene("box1").num_parts == 1
    assert SyntheticScene("upper4").num_parts == 4
    assert SyntheticScene().part_names == ("torso", "head", "arm_l", "arm_r", "leg_l", "leg_r")
    with pytest.raises(ValueError, match="preset"):
        ProceduralPuppet("spider")
    with pytest.raises(ValueError, match="parts"):
        BoxMotion(np.tile(np.eye(4), (2, 9, 1, 1)), np.ones((9, 3)), 30.0)
    with pytest.raises(ValueError, match="half_extents"):
        BoxMotion(np.tile(np.eye(4), (2, 2, 1, 1)), np.ones((3, 3)), 30.0)
    # the procedural puppet stands on the table and is ~25 cm tall
    p = ProceduralPuppet()
    lows, highs = [], []
    for t in np.linspace(0, 10, 41):
        w = p.pose_at(float(t))
        c = box_to_corners(w[:, :3, 3], w[:, :3, :3], p.half_extents)
        lows.append(c[..., 1].min())
        highs.append(c[..., 1].max())
    assert -0.012 < min(lows) and max(lows) < 0.02
    assert 0.22 < np.median(highs) < 0.30
    sampled = p.to_box_motion(2.0, 15.0)
    np.testing.assert_allclose(sampled.pose_at(1.0), p.pose_at(1.0), atol=1e-9)


def test_scaled_to_stage_fits_puppet_size() -> None:
    w = np.tile(np.eye(4), (5, 2, 1, 1))
    w[:, 0, :3, 3] = [1.0, 0.9, 3.0]  # a 1.8 m tall "person" in mocap units
    w[:, 1, :3, 3] = [1.0, 0.3, 3.0]
    m = BoxMotion(w, np.array([[0.2, 0.3, 0.1], [0.2, 0.3, 0.1]]), 30.0).scaled_to_stage(0.25)
    c = box_to_corners(m.world_from_part[..., :3, 3], m.world_from_part[..., :3, :3],
                       m.half_extents)
    assert np.ptp(c[0, ..., 1]) == pytest.approx(0.25)
    assert c[..., 1].min() == pytest.approx(0.0, abs=1e-12)


def test_deterministic_and_threaded_source_agree() -> None:
    scene = SyntheticScene("upper4", noise_std=3.0, seed=5)
    offline = [f.image for f in SyntheticSource(scene, n_frames=4).frames()]
    np.testing.assert_array_equal(offline[2], scene.render(2).image)
    assert not np.array_equal(offline[1], offline[2])
    src = SyntheticSource(scene, realtime=False, n_frames=6)
    src.open()
    got = []
    while (f := src.read_latest(timeout=2.0)) is not None:
        got.append(f)
    src.close()
    assert [f.frame_id for f in got] == list(range(6))  # lossless: all frames, in order
    np.testing.assert_array_equal(got[3].image, offline[3])
    assert all(a.capture_ns < b.capture_ns for a, b in zip(got, got[1:], strict=False))
    assert src.ended and not any(t.name == "source:synthetic" for t in threading.enumerate())


def test_realtime_source_paces_and_drops() -> None:
    scene = SyntheticScene("box1", fps=100.0)
    src = SyntheticSource(scene)
    with src:
        first = src.read_latest(timeout=2.0)
        threading.Event().wait(0.1)  # a slow consumer: ~10 frames are produced meanwhile
        newest = src.read_latest(timeout=2.0)
    assert first is not None and newest is not None
    assert newest.frame_id >= first.frame_id + 5
    assert src.stats.dropped >= 4
    assert newest.intrinsics == scene.intrinsics


def test_board_spec_round_trip() -> None:
    b = Checkerboard.parse("9x6", 0.025)
    assert b.object_points().shape == (54, 3)
    np.testing.assert_allclose(b.world_corners()[10], [0.025, 0.0, 0.025])
    with pytest.raises(ValueError, match="COLSxROWS"):
        Checkerboard.parse("nine")
