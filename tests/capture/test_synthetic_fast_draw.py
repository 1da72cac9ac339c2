"""BoxRenderer's row-interval drawing (capture/scene/render.py) draws exactly what its former
per-pixel edge-function drawing drew, kept here as the oracle: the same image, depth, labels
and silhouette areas."""

from __future__ import annotations

import cv2
import numpy as np
import pytest

from capture.scene.render import _FACES, AMBIENT, NEAR_M, BoxRenderer, quad_rows
from capture.sources.synthetic import OccluderSpec, SyntheticScene
from capture.types import CameraIntrinsics
from models.geometry import make_transform, project_points, random_rotation, transform_points


class _ReferenceRenderer(BoxRenderer):
    """The former BoxRenderer.draw: a per-pixel edge-function test over each quad's bounding
    box and numpy masked copies."""

    def draw(self, image: np.ndarray, depth: np.ndarray, labels: np.ndarray,
             camera_from_part: np.ndarray) -> np.ndarray:
        """Draw all parts in place. camera_from_part: (K, 4, 4). image (H, W, 3) uint8, depth
        (H, W) float32 (z-buffer, pre-filled with the background), labels (H, W) uint8 (part k
        -> k + 1). Returns (K,) float64 silhouette areas in pixels (front faces, clipped to the
        image), as if each part were alone in the scene."""
        k_parts = len(camera_from_part)
        silhouette = np.zeros(k_parts)
        h_img, w_img = depth.shape
        for k in range(k_parts):
            corners = transform_points(camera_from_part[k], self.local_corners[k])  # (8, 3) cam
            if np.any(corners[:, 2] < NEAR_M):
                continue
            uv = project_points(self.k_matrix, corners)  # (8, 2)
            rot = camera_from_part[k][:3, :3]
            for f, (a, s, idx) in enumerate(_FACES):
                normal = rot[:, a] * s
                p0 = corners[idx[0]]
                if float(normal @ corners[idx].mean(0)) >= 0.0:
                    continue  # back face
                quad = uv[idx].astype(np.float32)
                area, _ = cv2.intersectConvexConvex(quad, self._img_rect)
                silhouette[k] += area
                x0 = max(int(np.floor(quad[:, 0].min())), 0)
                y0 = max(int(np.floor(quad[:, 1].min())), 0)
                x1 = min(int(np.ceil(quad[:, 0].max())) + 1, w_img)
                y1 = min(int(np.ceil(quad[:, 1].max())) + 1, h_img)
                if x1 <= x0 or y1 <= y0:
                    continue
                w, h = x1 - x0, y1 - y0
                local = quad - np.array([x0, y0], dtype=np.float32)
                tex = self.textures[k][f]
                hom = cv2.getPerspectiveTransform(self._tex_quads[k][f], local)
                warped = cv2.warpPerspective(tex, hom, (w, h), flags=cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_REPLICATE)
                inside = self._inside(quad, x0, x1, y0, y1)
                # plane n.X = d  ->  1/Z = (n . K^-1 [u, v, 1]) / d, affine in (u, v)
                coef = (normal @ self.k_inv) / float(normal @ p0)
                inv_z = (coef[0] * self._u[None, x0:x1] + coef[1] * self._v[y0:y1, None]
                         + coef[2]).astype(np.float32)
                with np.errstate(divide="ignore"):
                    z = 1.0 / inv_z
                d_roi = depth[y0:y1, x0:x1]
                sel = inside & (z < d_roi) & (z > NEAR_M)
                shade = AMBIENT + (1 - AMBIENT) * max(float(normal @ self.light_cam), 0.0)
                warped = cv2.convertScaleAbs(warped, alpha=shade)
                np.copyto(image[y0:y1, x0:x1], warped, where=sel[..., None])
                np.copyto(d_roi, z, where=sel)
                labels[y0:y1, x0:x1][sel] = k + 1
        return silhouette


    def _inside(self, quad: np.ndarray, x0: int, x1: int, y0: int, y1: int) -> np.ndarray:
        """(y1-y0, x1-x0) bool: pixel centres inside the convex quad (4, 2), edges included on
        the top-left side only so that faces sharing an edge do not both claim it."""
        u = self._u[None, x0:x1]
        v = self._v[y0:y1, None]
        q = quad.astype(np.float64)
        e = np.roll(q, -1, axis=0) - q  # (4, 2) edge vectors
        area2 = float(np.sum(q[:, 0] * np.roll(q[:, 1], -1) - np.roll(q[:, 0], -1) * q[:, 1]))
        sgn = 1.0 if area2 > 0 else -1.0
        out = np.ones((y1 - y0, x1 - x0), dtype=bool)
        for i in range(4):
            # cross(e_i, p - q_i) * sgn >= 0 means p is on the inner side of edge i
            ex, ey = e[i] * sgn
            f = ex * (v - q[i, 1]) - ey * (u - q[i, 0])
            top_left = (ey < 0) or (ey == 0 and ex > 0)
            out &= (f >= 0) if top_left else (f > 0)
        return out


def _reference(scene: SyntheticScene) -> BoxRenderer:
    b = scene._boxes
    return _ReferenceRenderer(b.intr, b.half, b.textures, b.light_cam)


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
    assert type(scene._boxes) is BoxRenderer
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
    fast = BoxRenderer(intr, half, tex, light)
    ref = _ReferenceRenderer(intr, half, tex, light)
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
    """Row intervals == the reference's _inside, quads of either winding, axis-aligned edges,
    vertices on pixel centres (the top-left rule decides)."""
    rng = np.random.default_rng(0)
    intr = CameraIntrinsics.from_fov(64, 48, 60.0)
    r = _ReferenceRenderer(intr, np.ones((1, 3)), [[np.zeros((2, 2, 3), np.uint8)] * 6],
                           np.ones(3))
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
