"""A cheaper drop-in for :meth:`capture.scene.render.BoxRenderer.draw` (the synthetic source's
per-frame cost), drawing the same pixels.

At 1280x720 a frame's ~18 visible faces cover only ~4,000 pixels each, so the cost was numpy's
per-call overhead and two slow calls, not pixels. Per face this draw: tests inside-the-quad as
one column interval per row (each of the four edge functions is monotone along a row, so an
edge bounds the row to a prefix or a suffix, found with ``searchsorted`` on the same float64
edge values ``BoxRenderer._inside`` compares; all four edges in one array, no ``np.roll``);
works on the sub-box of rows/columns the quad covers; skips the ``z > NEAR_M`` test when every
corner is beyond 2 * NEAR_M (z inside the quad lies between the corners' depths); and writes
colour, depth and labels with ``cv2.copyTo`` under the mask (numpy's ``copyto(where=)`` with a
broadcast 3-channel mask cost ~100 us a face). The warp, 1/Z (affine in pixels), the shading
and the z-test are computed as in ``BoxRenderer.draw``, so image, depth, labels and silhouette
areas are bit-identical (``tests/capture/test_synthetic_fast_draw.py`` compares them).
render_grab at 1280x720, one thread: 10.2 -> 6.7 ms a frame (640x480: 6.8 -> 5.3 ms).

``last_bbox`` after a draw: (x0, y0, x1, y1) of the pixels it may have written (empty when
x1 <= x0), so the caller can count labels there instead of over the whole image.
"""

from __future__ import annotations

import cv2
import numpy as np

from capture.scene.render import _FACES, AMBIENT, NEAR_M, BoxRenderer
from models.geometry import project_points, transform_points


def quad_rows(quad: np.ndarray, u: np.ndarray, v: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per row of the ROI, the column interval [lo, hi) of pixel centres inside the convex
    quad (4, 2), with the same top-left edge rule and float64 edge values as
    ``BoxRenderer._inside``. u: (w,) float32 column coordinates of the ROI, v: (h,) rows.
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


class FastBoxRenderer(BoxRenderer):
    """BoxRenderer with a cheaper ``draw`` (same output); see the module docstring."""

    def __init__(self, *args: object, **kwargs: object) -> None:
        super().__init__(*args, **kwargs)  # type: ignore[arg-type]
        self._cols = np.arange(self.intr.width, dtype=np.int64)
        self.last_bbox = (0, 0, 0, 0)
        self._labels_full: dict[int, np.ndarray] = {}

    def _label_value(self, value: int, shape: tuple[int, int]) -> np.ndarray:
        """A (h, w) uint8 view filled with ``value`` (one image-sized buffer per value)."""
        full = self._labels_full.get(value)
        if full is None:
            full = np.full((self.intr.height, self.intr.width), value, dtype=np.uint8)
            self._labels_full[value] = full
        return full[: shape[0], : shape[1]]

    def draw(self, image: np.ndarray, depth: np.ndarray, labels: np.ndarray,
             camera_from_part: np.ndarray) -> np.ndarray:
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
