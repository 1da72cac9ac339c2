"""The synthetic source's cheaper box drawing (capture/sources/_box_draw.py) draws exactly what
capture.scene.render.BoxRenderer draws: the same image, depth, labels and silhouette areas."""

from __future__ import annotations

import numpy as np
import pytest

from capture.scene.render import BoxRenderer
from capture.sources._box_draw import FastBoxRenderer, quad_rows
from capture.sources.synthetic import OccluderSpec, SyntheticScene
from capture.types import CameraIntrinsics
from models.geometry import make_transform, random_rotation


def _reference(scene: SyntheticScene) -> BoxRenderer:
    b = scene._boxes
    return BoxRenderer(b.intr, b.half, b.textures, b.light_cam)


def _draw(renderer: BoxRenderer, scene: SyntheticScene, camera_from_part: np.ndarray):
    image, depth = scene.background.copy(), scene.background_depth.copy()
    labels = np.zeros(depth.shape, dtype=np.uint8)
    sil = renderer.draw(image, depth, labels, camera_from_part)
    return image, depth, labels, sil


@pytest.mark.parametrize(("preset", "size"), [("humanoid6", (1280, 720)),
                                              ("upper4", (640, 480)), ("box1", (97, 61))])
def test_fast_draw_is_bit_identical_to_box_renderer(preset: str, size: tuple[int, int]) -> None:
    scene = SyntheticScene(preset, width=size[0], height=size[1], fps=60,
                           occluder=OccluderSpec(start_s=0.2), noise_std=2.0)
    assert isinstance(scene._boxes, FastBoxRenderer)
    ref = _reference(scene)
    for i in range(0, 400, 13):
        cfp = scene.camera_from_world[None] @ scene.part_poses(i)
        new, old = _draw(scene._boxes, scene, cfp), _draw(ref, scene, cfp)
        for a, b in zip(new, old, strict=True):
            np.testing.assert_array_equal(a, b, err_msg=f"{preset} frame {i}")
        # the source's frame: its GT counts come from the drawn bbox only
        g = scene.render_grab(i)
        _, _, labels, _ = new
        if scene.occluder is None or g.gt.occluder_mask is None or not g.gt.occluder_mask.any():
            counts = np.bincount(labels.ravel(), minlength=scene.num_parts + 1)[1:]
            np.testing.assert_array_equal(g.gt.visible_px, counts)


def test_fast_draw_boxes_near_the_camera_and_off_the_image() -> None:
    """Random boxes: large, close, half outside the image, behind the near plane."""
    rng = np.random.default_rng(5)
    intr = CameraIntrinsics.from_fov(160, 120, 70.0)
    half = np.array([[0.05, 0.08, 0.03], [0.2, 0.02, 0.1], [0.01, 0.01, 0.01]])
    tex = [[rng.integers(0, 255, (9 + f, 7 + k, 3), dtype=np.uint8) for f in range(6)]
           for k in range(3)]
    light = np.array([0.2, -0.9, -0.3]) / np.linalg.norm([0.2, -0.9, -0.3])
    fast, ref = FastBoxRenderer(intr, half, tex, light), BoxRenderer(intr, half, tex, light)
    for _ in range(150):
        cfp = np.stack([make_transform(random_rotation(rng),
                                       rng.uniform([-0.5, -0.4, 0.02], [0.5, 0.4, 1.5]))
                        for _ in range(3)])
        bg = rng.integers(0, 255, (120, 160, 3), dtype=np.uint8)
        depth0 = rng.uniform(0.3, 2.0, (120, 160)).astype(np.float32)
        out = []
        for r in (fast, ref):
            image, depth = bg.copy(), depth0.copy()
            labels = np.zeros(depth.shape, dtype=np.uint8)
            out.append((image, depth, labels, r.draw(image, depth, labels, cfp)))
        for a, b in zip(*out, strict=True):
            np.testing.assert_array_equal(a, b)
        x0, y0, x1, y1 = fast.last_bbox
        written = np.zeros((120, 160), dtype=bool)
        written[y0:y1, x0:x1] = True
        assert not out[1][2][~written].any()  # no label outside the reported bbox


def test_quad_rows_match_the_edge_function_test() -> None:
    """Row intervals == BoxRenderer._inside, quads of either winding, axis-aligned edges,
    vertices on pixel centres (the top-left rule decides)."""
    rng = np.random.default_rng(0)
    intr = CameraIntrinsics.from_fov(64, 48, 60.0)
    r = BoxRenderer(intr, np.ones((1, 3)), [[np.zeros((2, 2, 3), np.uint8)] * 6], np.ones(3))
    quads = [np.array([[3, 4], [20, 4], [20, 30], [3, 30]], np.float32),  # on pixel centres
             np.array([[3, 30], [20, 30], [20, 4], [3, 4]], np.float32)]  # the other winding
    for _ in range(300):
        c = rng.uniform(-10, 70, 2)
        ang = np.sort(rng.uniform(0, 2 * np.pi, 4))[:: rng.choice([-1, 1])]
        rad = rng.uniform(0.5, 30, 4)
        q = c + np.stack([np.cos(ang), np.sin(ang)], -1) * rad[:, None]
        if rng.random() < 0.3:
            q = np.round(q * 2) / 2  # axis-aligned edges and vertices on centres / half pixels
        quads.append(q.astype(np.float32))
    for q in quads:
        x0, y0 = max(int(np.floor(q[:, 0].min())), 0), max(int(np.floor(q[:, 1].min())), 0)
        x1 = min(int(np.ceil(q[:, 0].max())) + 1, 64)
        y1 = min(int(np.ceil(q[:, 1].max())) + 1, 48)
        if x1 <= x0 or y1 <= y0:
            continue
        want = r._inside(q, x0, x1, y0, y1)
        lo, hi = quad_rows(q, r._u[x0:x1], r._v[y0:y1])
        cols = np.arange(x1 - x0)
        got = (cols >= lo[:, None]) & (cols < hi[:, None])
        np.testing.assert_array_equal(got, want, err_msg=str(q.tolist()))
