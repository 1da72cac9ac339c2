"""Monocular silhouette lock: a part's box pose (and slowly its extent) fitted to its mask.

Without depth, the part's mask is the dense cue that does not drift (point tracks slide by a
pixel or more over a second; the mask's outline does not). Per frame the box ``[lo, hi]`` at
``camera_from_part`` projects to a convex polygon (the hull of its 8 projected corners); the
pose is refined by Gauss-Newton so that

* the part's outline pixels (sampled on the mask's outer contour) lie on that polygon's
  boundary: residual = the distance from each outline pixel to the polygon's boundary
  (Huber-weighted: outline pixels along an occluder or a neighbour's edge are not the box's),
* and the tracks' anchors reproject onto their pixels (weight ``track_weight``: they fix what
  the outline cannot, e.g. a spin about the part's own symmetric axis),

the same split as the RGB-D surface lock (:meth:`capture.boxes.PartBox.refine_surface`): the
outline fixes orientation and depth against drift, the tracks fix the slide along it. With
``extent=True`` the three half extents are refined as well (log-scale steps, with a prior
that holds them near their current values: an extent is only learnt slowly, over many views).

Frames: camera OpenCV (+X right, +Y down, +Z forward, metres); pixels (x, y) of the full
image; ``camera_from_part`` (4, 4) as in :mod:`models.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from models.geometry import BOX_CORNER_SIGNS, axis_angle_to_matrix, skew


@dataclass
class SilhouetteConfig:
    """Defaults, with the reason for each value."""

    outline_points: int = 48  # outline pixels per part: ~1 per 3 px of a 40 px part's outline
    iters: int = 3  # LM steps (the PnP or last pose is the start: a few px off)
    huber_px: float = 1.5  # outline residuals beyond this are down-weighted (occluded edges)
    track_weight: float = 0.35  # share of the cost given to the tracks
    extent_prior: float = 0.1  # a 10 % extent change costs as much as 1 px of outline distance
    min_outline: int = 12  # fewer outline pixels: no lock
    learn_extent: bool = True  # refine the half extents too (slowly, see extent_prior)


def outline_points(mask: np.ndarray, n: int) -> np.ndarray:
    """(<= n, 2) pixels evenly spaced along the outer contour of the mask's largest component
    (empty when the mask is empty)."""
    pts = cv2.findNonZero(mask.view(np.uint8) if mask.dtype == bool else mask)
    if pts is None:
        return np.zeros((0, 2))
    x, y, w, h = cv2.boundingRect(pts)  # contour the part's box only (masks are small)
    m = np.ascontiguousarray(mask[y:y + h, x:x + w], dtype=np.uint8)
    contours, _ = cv2.findContours(m, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
    if not contours:
        return np.zeros((0, 2))
    c = max(contours, key=len).reshape(-1, 2).astype(np.float64) + [x, y]
    if len(c) <= n:
        return c
    return c[np.linspace(0, len(c) - 1, n).round().astype(int)]


def _project_jac(k: np.ndarray, y: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Pixels (N, 2) of camera points y (N, 3) and d pixel / d (omega, v) (N, 2, 6) for a left
    perturbation exp(delta) of the pose that made them."""
    fx, fy = k[0, 0], k[1, 1]
    z = np.maximum(y[:, 2], 1e-6)
    uv = np.stack([fx * y[:, 0] / z + k[0, 2], fy * y[:, 1] / z + k[1, 2]], axis=1)
    d_proj = np.zeros((len(y), 2, 3))
    d_proj[:, 0, 0] = fx / z
    d_proj[:, 0, 2] = -fx * y[:, 0] / z**2
    d_proj[:, 1, 1] = fy / z
    d_proj[:, 1, 2] = -fy * y[:, 1] / z**2
    jac = np.zeros((len(y), 2, 6))
    jac[:, :, :3] = -d_proj @ skew(y)
    jac[:, :, 3:] = d_proj
    return uv, jac


def _boundary_distance(pts: np.ndarray, poly: np.ndarray
                       ) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """Distance of points (N, 2) to the boundary of a closed polygon (V, 2): (d (N,), edge
    start index (N,), parameter t in [0, 1] along that edge (N,), unit direction from the
    closest boundary point to the point (N, 2))."""
    a = poly
    b = np.roll(poly, -1, axis=0)
    e = b - a  # (V, 2)
    ap = pts[:, None, :] - a[None]  # (N, V, 2)
    t = np.clip(np.sum(ap * e[None], axis=2) / np.maximum(np.sum(e * e, axis=1), 1e-12),
                0.0, 1.0)
    q = a[None] + t[..., None] * e[None]  # (N, V, 2) closest points per edge
    diff = pts[:, None, :] - q
    dist = np.linalg.norm(diff, axis=2)
    j = np.argmin(dist, axis=1)
    rows = np.arange(len(pts))
    d = dist[rows, j]
    u = diff[rows, j] / np.maximum(d, 1e-9)[:, None]
    return d, j, t[rows, j], u


def refine_silhouette(k: np.ndarray, camera_from_part: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray, outline: np.ndarray, anchors: np.ndarray,
                      pixels: np.ndarray, cfg: SilhouetteConfig, extent: bool = False
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Lock the box onto the part's outline (module docstring).

    k: (3, 3); camera_from_part: (4, 4) start; lo, hi: (3,) box in the part frame; outline:
    (N, 2) outline pixels; anchors (M, 3) part frame and pixels (M, 2): the tracks. Returns
    (camera_from_part, lo, hi, median outline distance in px after the fit).
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    n_o, n_t = len(outline), len(anchors)
    w_o = (1.0 - cfg.track_weight) / max(n_o, 1)
    w_t = cfg.track_weight / max(n_t, 1) if n_t else 0.0
    w_e = (1.0 - cfg.track_weight) / cfg.extent_prior**2
    mid0, half0 = (lo + hi) / 2, (hi - lo) / 2
    fx, fy = k[0, 0], k[1, 1]

    def linearise(pose: np.ndarray, log_s: np.ndarray, jac: bool
                  ) -> tuple[float, float, np.ndarray | None, np.ndarray | None]:
        """(cost, median outline distance, H, g) at a pose and log extent scale."""
        half = half0 * np.exp(log_s)
        r_mat, t_vec = pose[:3, :3], pose[:3, 3]
        y = (mid0 + BOX_CORNER_SIGNS * half) @ r_mat.T + t_vec  # (8, 3) corners, camera
        if np.any(y[:, 2] < 0.05):
            return np.inf, np.inf, None, None
        uv, jac_c = _project_jac(k, y)
        hull = cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()
        d, j, t, u = _boundary_distance(outline, uv[hull])
        hub = cfg.huber_px
        cost = w_o * float(np.sum(np.where(d <= hub, d * d, 2 * hub * d - hub * hub)))
        if n_t:
            ya = anchors @ r_mat.T + t_vec
            uva, jac_a = _project_jac(k, ya)
            res = uva - pixels
            e = np.linalg.norm(res, axis=1)
            cost += w_t * float(np.sum(np.where(e <= 2.0, e * e, 4.0 * e - 4.0)))
        cost += w_e * float(log_s @ log_s)
        if not jac:
            return cost, float(np.median(d)), None, None
        if extent:  # d corner / d log_s_i = sign_i * half_i along the part's axis i
            d_proj = np.zeros((8, 2, 3))
            z = y[:, 2]
            d_proj[:, 0, 0] = fx / z
            d_proj[:, 0, 2] = -fx * y[:, 0] / z**2
            d_proj[:, 1, 1] = fy / z
            d_proj[:, 1, 2] = -fy * y[:, 1] / z**2
            d_y = r_mat[None] * (BOX_CORNER_SIGNS * half)[:, None, :]  # (8, 3, 3)
            jac_c = np.concatenate([jac_c, d_proj @ d_y], axis=2)  # (8, 2, 9)
        ia, ib = hull[j], hull[(j + 1) % len(hull)]
        # d(distance)/d(params) = -u . d(closest point); closest = (1 - t) a + t b
        jac_o = -np.einsum("ni,nij->nj", u, (1 - t)[:, None, None] * jac_c[ia]
                           + t[:, None, None] * jac_c[ib])
        wgt = np.where(d <= hub, 1.0, hub / np.maximum(d, 1e-9)) * w_o
        h = (jac_o * wgt[:, None]).T @ jac_o
        g = (jac_o * wgt[:, None]).T @ d
        if n_t:
            ja = jac_a.reshape(-1, 6)
            if extent:
                ja = np.concatenate([ja, np.zeros((len(ja), 3))], axis=1)
            wr = np.repeat(np.where(e <= 2.0, 1.0, 2.0 / np.maximum(e, 1e-9)) * w_t, 2)
            h += (ja * wr[:, None]).T @ ja
            g += (ja * wr[:, None]).T @ res.ravel()
        if extent:
            h[6:, 6:] += w_e * np.eye(3)
            g[6:] += w_e * log_s
        return cost, float(np.median(d)), h, g

    pose = camera_from_part.copy()
    log_s = np.zeros(3)  # extent: half = half0 * exp(log_s), centre fixed
    cost, med, h, g = linearise(pose, log_s, True)
    lam = 1e-2
    for _ in range(cfg.iters):
        if h is None:
            break
        moved = False
        for _try in range(3):
            a = h + lam * np.diag(np.diag(h) + 1e-9)
            try:
                step = -np.linalg.solve(a, g)
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            upd = np.eye(4)
            upd[:3, :3] = axis_angle_to_matrix(step[:3])
            upd[:3, 3] = step[3:6]
            new_pose = upd @ pose
            new_log = log_s + step[6:] if extent else log_s
            c_new, m_new, h_new, g_new = linearise(new_pose, new_log, True)
            if c_new < cost:
                pose, log_s, cost, med, h, g = new_pose, new_log, c_new, m_new, h_new, g_new
                lam = max(lam / 3, 1e-6)
                moved = True
                break
            lam *= 10
        if not moved or np.abs(step).max() < 1e-5:
            break
    half = half0 * np.exp(log_s)
    return pose, mid0 - half, mid0 + half, med
