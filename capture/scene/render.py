"""A small z-buffered renderer for the synthetic scene (numpy + OpenCV, one core).

Static background (table with checkerboard, back wall) is ray-cast once per camera, 3x3
supersampled; per frame the visible faces of each part's box are warped from their textures
with a homography into their image bounding box, z-tested against the depth buffer with the
face's exact per-pixel depth (1/Z is affine in pixel coordinates on a plane) and written with
Lambert shading; an optional hand-like occluder is drawn last.

Pixel convention: pixel (x, y) has its centre at integer coordinates (OpenCV). Depth: float32
metres along the camera Z axis.
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.board import WORLD_FROM_BOARD, Checkerboard
from capture.scene.textures import table_albedo, wall_albedo
from capture.types import CameraIntrinsics
from models.geometry import BOX_CORNER_SIGNS, invert_transform, project_points, transform_points

#: Faces closer than this to the camera plane are not drawn (metres).
NEAR_M = 0.02
#: Direction towards the light in the world (unit), from above, front-left.
LIGHT_WORLD = np.array([-0.35, 0.85, 0.4]) / np.linalg.norm([-0.35, 0.85, 0.4])
AMBIENT = 0.5


def box_faces() -> list[tuple[int, int, np.ndarray]]:
    """The 6 faces as (axis a, sign s, corner indices (4,)): corners in the order
    (s_b, s_c) = (-,-), (+,-), (+,+), (-,+) over the two other axes b = (a+1)%3, c = (a+2)%3."""
    faces = []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for s in (-1, 1):
            idx = []
            for sb, sc in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                sign = np.zeros(3)
                sign[a], sign[b], sign[c] = s, sb, sc
                idx.append(int(np.flatnonzero(np.all(BOX_CORNER_SIGNS == sign, axis=1))[0]))
            faces.append((a, s, np.array(idx)))
    return faces


_FACES = box_faces()


def _pixel_rays(intr: CameraIntrinsics, ss: int) -> np.ndarray:
    """(H*ss, W*ss, 3) float32 camera rays (z = 1) through supersample centres."""
    u = (np.arange(intr.width * ss, dtype=np.float32) + 0.5) / ss - 0.5
    v = (np.arange(intr.height * ss, dtype=np.float32) + 0.5) / ss - 0.5
    x = (u - intr.cx) / intr.fx
    y = (v - intr.cy) / intr.fy
    rays = np.empty((len(v), len(u), 3), dtype=np.float32)
    rays[..., 0] = x[None, :]
    rays[..., 1] = y[:, None]
    rays[..., 2] = 1.0
    return rays


def render_background(intr: CameraIntrinsics, world_from_camera: np.ndarray, board: Checkerboard,
                      wall_z: float = -1.2, ss: int = 3) -> tuple[np.ndarray, np.ndarray]:
    """Table (y = 0) with the checkerboard on it, and a back wall at world z = ``wall_z``.

    Returns image (H, W, 3) uint8 BGR (ss x ss supersampled, ss odd) and depth (H, W) float32
    metres at pixel centres.
    """
    if ss < 1 or ss % 2 == 0:
        raise ValueError(f"render_background: supersampling must be odd, got {ss}")
    wfc = world_from_camera.astype(np.float32)
    rays = _pixel_rays(intr, ss) @ wfc[:3, :3].T  # world directions; camera depth = ray param
    eye = wfc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s_ground = np.where(rays[..., 1] < -1e-6, -eye[1] / rays[..., 1], np.inf)
        s_wall = np.where(rays[..., 2] < -1e-6, (wall_z - eye[2]) / rays[..., 2], np.inf)
    s = np.minimum(s_ground, s_wall)
    s = np.where(np.isfinite(s), s, 20.0).astype(np.float32)
    p = eye + rays * s[..., None]
    on_ground = s_ground <= s_wall
    col = np.where(on_ground[..., None], table_albedo(p[..., 0], p[..., 2]),
                   wall_albedo(p[..., 0], p[..., 1]))
    board_from_world = invert_transform(WORLD_FROM_BOARD).astype(np.float32)
    pb = p @ board_from_world[:3, :3].T + board_from_world[:3, 3]
    refl = board.shade(pb[..., 0], pb[..., 1])
    paper = on_ground & np.isfinite(refl)
    col = np.where(paper[..., None], (np.nan_to_num(refl) * 245.0)[..., None], col)
    light = np.where(on_ground, AMBIENT + (1 - AMBIENT) * LIGHT_WORLD[1],
                     AMBIENT + (1 - AMBIENT) * max(LIGHT_WORLD[2], 0.0))
    img = np.clip(col * light[..., None], 0, 255).astype(np.float32)
    img = cv2.resize(img, (intr.width, intr.height), interpolation=cv2.INTER_AREA)
    depth = s[ss // 2 :: ss, ss // 2 :: ss]  # the centre sample of each pixel
    return img.round().astype(np.uint8), depth.astype(np.float32)


def render_board_view(intr: CameraIntrinsics, camera_from_board: np.ndarray, board: Checkerboard,
                      background: int = 110, ss: int = 3) -> np.ndarray:
    """A board alone in front of a flat grey background (for calibration tests).

    camera_from_board: (4, 4). Returns (H, W, 3) uint8 BGR, ss x ss supersampled.
    """
    bfc = invert_transform(camera_from_board).astype(np.float32)
    rays = _pixel_rays(intr, ss) @ bfc[:3, :3].T
    o = bfc[:3, 3]
    with np.errstate(divide="ignore", invalid="ignore"):
        s = -o[2] / rays[..., 2]
    p = o + rays * s[..., None]
    refl = board.shade(p[..., 0], p[..., 1])
    ok = (s > 0) & np.isfinite(refl)
    grey = np.where(ok, np.nan_to_num(refl) * 235.0 + 10.0, float(background)).astype(np.float32)
    grey = cv2.resize(grey, (intr.width, intr.height), interpolation=cv2.INTER_AREA)
    return cv2.cvtColor(grey.round().astype(np.uint8), cv2.COLOR_GRAY2BGR)


def quad_rows(quad: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of the ROI, the column interval [lo, hi) of pixel centres inside the convex
    quad (4, 2), edges included on the top-left side only (faces sharing an edge do not both
    claim it), with the same float64 edge values as the per-pixel edge-function test it
    replaced (kept as the oracle in tests/capture/test_synthetic_fast_draw.py). Each edge
    function is monotone along a row, so an edge bounds the row to a prefix or a suffix,
    found with ``searchsorted``. u: (w,) float32 column coordinates of the ROI, v: (h,) rows.
    Returns lo, hi (h,) int64 indices into u (hi <= lo: the row is empty)."""
    q = quad.astype(np.float64)
    x, y = q[:, 0].tolist(), q[:, 1].tolist()
    area2 = sum(x[i] * y[(i + 1) % 4] - x[(i + 1) % 4] * y[i] for i in range(4))
    sgn = 1.0 if area2 > 0 else -1.0
    # the original: e = roll(q, -1) - q, then (ex, ey) = e * sgn, all in float64
    ex = [(x[(i + 1) % 4] - x[i]) * sgn for i in range(4)]
    ey = [(y[(i + 1) % 4] - y[i]) * sgn for i in range(4)]
    # f = ex * (v - qy) - ey * (u - qx) = a[row] - b[col]; f >= 0 <=> a >= b (IEEE), so each
    # edge bounds a row to a prefix (b non-decreasing along u: ey > 0) or a suffix (ey < 0:
    # search -b, exact negation); ey == 0: the whole row or none of it. All 4 edges at once.
    a = np.array(ex)[:, None] * (v.astype(np.float64)[None, :] - q[:, 1:2])  # (4, h)
    b = np.array(ey)[:, None] * (u.astype(np.float64)[None, :] - q[:, 0:1])  # (4, w)
    lo = np.zeros(len(v), dtype=np.int64)
    hi = np.full(len(v), len(u), dtype=np.int64)
    for i in range(4):
        top_left = (ey[i] < 0) or (ey[i] == 0 and ex[i] > 0)
        if ey[i] > 0:
            np.minimum(hi, np.searchsorted(b[i], a[i], side="right" if top_left else "left"),
                       out=hi)
        elif ey[i] < 0:
            np.maximum(lo, np.searchsorted(-b[i], -a[i], side="left" if top_left else "right"),
                       out=lo)
        else:
            hi[~((a[i] >= 0) if top_left else (a[i] > 0))] = 0
    return lo, hi


class BoxRenderer:
    """Draws textured boxes into colour/depth/label buffers with a z-test.

    intr: the camera; half_extents: (K, 3) metres; textures: K lists of 6 face textures in
    :func:`box_faces` order; light_cam: (3,) unit direction towards the light, camera frame.
    """

    def __init__(self, intr: CameraIntrinsics, half_extents: np.ndarray,
                 textures: list[list[np.ndarray]], light_cam: np.ndarray) -> None:
        self.intr = intr
        self.k_matrix = intr.matrix
        self.k_inv = np.linalg.inv(self.k_matrix)
        self.half = np.asarray(half_extents, dtype=np.float64)
        self.local_corners = BOX_CORNER_SIGNS[None] * self.half[:, None, :]  # (K, 8, 3)
        self.textures = textures
        self.light_cam = np.asarray(light_cam, dtype=np.float64)
        self._u = np.arange(intr.width, dtype=np.float32)
        self._v = np.arange(intr.height, dtype=np.float32)
        self._tex_quads = [
            [np.array([[-0.5, -0.5], [t.shape[1] - 0.5, -0.5], [t.shape[1] - 0.5, t.shape[0] - 0.5],
                       [-0.5, t.shape[0] - 0.5]], dtype=np.float32) for t in part]
            for part in textures
        ]
        self._img_rect = np.array([[-0.5, -0.5], [intr.width - 0.5, -0.5],
                                   [intr.width - 0.5, intr.height - 0.5],
                                   [-0.5, intr.height - 0.5]], dtype=np.float32)
        self._cols = np.arange(intr.width, dtype=np.int64)
        self.last_bbox = (0, 0, 0, 0)  # (x0, y0, x1, y1) the last draw may have written
        self._labels_full: dict[int, np.ndarray] = {}  # label value -> (H, W) filled buffer

    def _label_value(self, value: int, shape: tuple[int, int]) -> np.ndarray:
        """A (h, w) uint8 view filled with ``value`` (one image-sized buffer per value)."""
        full = self._labels_full.get(value)
        if full is None:
            full = np.full((self.intr.height, self.intr.width), value, dtype=np.uint8)
            self._labels_full[value] = full
        return full[: shape[0], : shape[1]]

    def draw(self, image: np.ndarray, depth: np.ndarray, labels: np.ndarray,
             camera_from_part: np.ndarray) -> np.ndarray:
        """Draw all parts in place. camera_from_part: (K, 4, 4). image (H, W, 3) uint8, depth
        (H, W) float32 (z-buffer, pre-filled with the background), labels (H, W) uint8 (part k
        -> k + 1). Returns (K,) float64 silhouette areas in pixels (front faces, clipped to the
        image), as if each part were alone in the scene. ``last_bbox`` is then (x0, y0, x1, y1)
        of the pixels it may have written (empty when x1 <= x0).

        Per face: pixel centres inside the quad as one column interval per row
        (:func:`quad_rows`), on the sub-box of rows and columns the quad covers; no
        ``z > NEAR_M`` test when every corner is beyond 2 * NEAR_M (z inside the quad lies
        between the corners' depths); colour, depth and labels written with ``cv2.copyTo``
        under the mask (numpy's ``copyto(where=)`` with a broadcast 3-channel mask cost
        ~100 us a face). At 1280x720 a frame's ~18 visible faces cover ~4,000 pixels each, so
        numpy's per-call overhead was the cost: 10.2 -> 6.7 ms a frame (640x480: 6.8 -> 5.3),
        the same pixels as the per-pixel edge test it replaced
        (tests/capture/test_synthetic_fast_draw.py)."""
        k_parts = len(camera_from_part)
        silhouette = np.zeros(k_parts)
        h_img, w_img = depth.shape
        bx0, by0, bx1, by1 = w_img, h_img, 0, 0
        for k in range(k_parts):
            corners = transform_points(camera_from_part[k], self.local_corners[k])  # (8, 3) cam
            if np.any(corners[:, 2] < NEAR_M):
                continue
            uv = project_points(self.k_matrix, corners)  # (8, 2)
            # inside the quad z lies between the corners' depths: z > NEAR_M needs no test
            far = bool(corners[:, 2].min() > 2 * NEAR_M)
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
                lo, hi = quad_rows(quad, self._u[x0:x1], self._v[y0:y1])
                rows = np.flatnonzero(hi > lo)
                if len(rows) == 0:
                    continue
                # only the rows and columns the quad covers (a sub-box of the ROI)
                ya, yb = y0 + int(rows[0]), y0 + int(rows[-1]) + 1
                xa, xb = x0 + int(lo[rows].min()), x0 + int(hi[rows].max())
                lo_r = lo[rows[0] : rows[-1] + 1] + (x0 - xa)
                hi_r = hi[rows[0] : rows[-1] + 1] + (x0 - xa)
                w, h = x1 - x0, y1 - y0
                local = quad - np.array([x0, y0], dtype=np.float32)
                tex = self.textures[k][f]
                hom = cv2.getPerspectiveTransform(self._tex_quads[k][f], local)
                warped = cv2.warpPerspective(tex, hom, (w, h), flags=cv2.INTER_LINEAR,
                                             borderMode=cv2.BORDER_REPLICATE)
                warped = warped[ya - y0 : yb - y0, xa - x0 : xb - x0]
                cols = self._cols[: xb - xa]
                inside = (cols >= lo_r[:, None]) & (cols < hi_r[:, None])
                coef = (normal @ self.k_inv) / float(normal @ p0)
                inv_z = (coef[0] * self._u[None, xa:xb] + coef[1] * self._v[ya:yb, None]
                         + coef[2]).astype(np.float32)
                with np.errstate(divide="ignore"):
                    z = 1.0 / inv_z
                d_roi = depth[ya:yb, xa:xb]
                sel = np.less(z, d_roi)
                sel &= inside
                if not far:
                    sel &= z > NEAR_M
                mask = sel.view(np.uint8)
                shade = AMBIENT + (1 - AMBIENT) * max(float(normal @ self.light_cam), 0.0)
                warped = cv2.convertScaleAbs(warped, alpha=shade)
                # masked copies in place into the views (cv2.copyTo: ~20x numpy's copyto where=)
                cv2.copyTo(warped, mask, image[ya:yb, xa:xb])
                cv2.copyTo(z, mask, d_roi)
                cv2.copyTo(self._label_value(k + 1, mask.shape), mask, labels[ya:yb, xa:xb])
                bx0, by0 = min(bx0, xa), min(by0, ya)
                bx1, by1 = max(bx1, xb), max(by1, yb)
        self.last_bbox = (bx0, by0, bx1, by1)
        return silhouette


def draw_hand(image: np.ndarray, depth: np.ndarray, labels: np.ndarray, skin: np.ndarray,
              k_matrix: np.ndarray, palm_cam: np.ndarray, radius_m: float,
              arm_dir: tuple[float, float]) -> np.ndarray:
    """Draw a hand-like occluder (palm ellipse, four fingers, forearm to the image edge).

    palm_cam: (3,) palm centre in the camera frame (metres); radius_m: palm radius; arm_dir:
    image direction (dx, dy) from the palm towards the forearm. Drawn at the palm's depth where
    it is nearer than the z-buffer; sets labels there to 0. Returns the (H, W) bool mask of
    pixels it covers.
    """
    h_img, w_img = depth.shape
    mask = np.zeros((h_img, w_img), dtype=np.uint8)
    z = float(palm_cam[2])
    if z < NEAR_M:
        return mask.astype(bool)
    c = project_points(k_matrix, palm_cam)
    r = k_matrix[0, 0] * radius_m / z
    d = np.asarray(arm_dir, dtype=np.float64)
    d = d / max(np.linalg.norm(d), 1e-9)
    angle = float(np.degrees(np.arctan2(d[1], d[0])))
    ci = (int(round(c[0] * 16)), int(round(c[1] * 16)))
    cv2.ellipse(mask, ci, (int(r * 16), int(r * 0.8 * 16)), angle, 0, 360, 1, -1, cv2.LINE_8, 4)
    far = c + d * (w_img + h_img)
    cv2.line(mask, (int(c[0]), int(c[1])), (int(far[0]), int(far[1])), 1, max(2, int(1.3 * r)))
    n = np.array([-d[1], d[0]])
    for i, off in enumerate((-0.6, -0.2, 0.2, 0.6)):
        base = c - d * 0.7 * r + n * off * r
        tip = base - d * (0.9 + 0.25 * (i in (1, 2))) * r
        cv2.line(mask, (int(base[0]), int(base[1])), (int(tip[0]), int(tip[1])), 1,
                 max(2, int(0.35 * r)))
    sel = (mask > 0) & (depth > z)
    np.copyto(image, skin, where=sel[..., None])
    depth[sel] = z
    labels[sel] = 0
    return sel


class PhotoBackground:
    """A busy photographic-looking background that moves: a larger
    :func:`capture.scene.textures.photo_texture` panned over the frame along a smooth
    Lissajous path (``pan_px`` amplitude), with a slow brightness drift.
    frame(t) -> (H, W, 3) uint8 BGR."""

    def __init__(self, width: int, height: int, seed: int = 0, pan_px: float = 14.0) -> None:
        from capture.scene.textures import photo_texture

        self.w, self.h = width, height
        self.pad = int(np.ceil(pan_px)) + 2
        self.pan = float(pan_px)
        self.texture = photo_texture(seed, height + 2 * self.pad, width + 2 * self.pad)

    def frame(self, t: float) -> np.ndarray:
        dx = self.pan * np.sin(2 * np.pi * 0.23 * t)
        dy = 0.6 * self.pan * np.sin(2 * np.pi * 0.37 * t + 1.0)
        m = np.float32([[1, 0, self.pad + dx], [0, 1, self.pad + dy]])
        out = cv2.warpAffine(self.texture, m, (self.w, self.h),
                             flags=cv2.INTER_LINEAR | cv2.WARP_INVERSE_MAP,
                             borderMode=cv2.BORDER_REFLECT)
        gain = 1.0 + 0.04 * np.sin(2 * np.pi * 0.11 * t)
        return cv2.convertScaleAbs(out, alpha=gain)


def soften_edges(image: np.ndarray, mask: np.ndarray, sigma_px: float) -> np.ndarray:
    """Blur image (H, W, 3) uint8 in a band around the border of mask (H, W) uint8 (fur and
    defocus: a soft silhouette). -> (H, W, 3) uint8."""
    if sigma_px <= 0 or not mask.any():
        return image
    r = max(1, int(np.ceil(2 * sigma_px)))
    k = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (2 * r + 1, 2 * r + 1))
    band = cv2.dilate(mask, k) > cv2.erode(mask, k)
    soft = cv2.GaussianBlur(image, (0, 0), sigma_px)
    out = image.copy()
    out[band] = soft[band]
    return out
