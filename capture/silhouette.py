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

The starting pose (:func:`outline_box_hypotheses`) needs no previous pose: under weak
perspective a box's outline is a zonotope whose support function is linear in its centre and
half extents, so every orientation of a grid over one cell of SO(3) modulo the box's symmetries
gets a least-squares fit at once; the best distinct ones are refined in perspective and ranked
with an upright prior. :class:`CoverMap` makes a box pay for projecting over background (where
the outline left out along a neighbour cannot hold it).

Frames: camera OpenCV (+X right, +Y down, +Z forward, metres); pixels (x, y) of the full
image; ``camera_from_part`` (4, 4) as in :mod:`models.geometry`.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import NamedTuple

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
    own_edges: bool = True  # lock onto the part's own edges only: outline pixels along another
    # part or the image border may be where it goes on hidden (usable_outline)
    contact_px: float = 2.0  # ... within this of another part's pixels or the border
    cover_weight: float = 1.0  # the cover term's weight relative to the outline's (CoverMap)
    cover_samples: int = 3  # points per projected hull edge for it
    min_aspect: float = 0.35  # learnt half extents stay within these x the middle one
    max_aspect: float = 4.0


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


class CoverMap:
    """Where a part's box may project: the distance (px) from each pixel of a crop to the
    nearest pixel of ``allowed`` (the part's mask and whatever may hide it: the other parts),
    with its gradient, sampled bilinearly. A box whose projection reaches over background
    pays that distance (:func:`refine_silhouette`'s cover term), so a box cannot grow or turn
    unseen into the background where the outline is left out (contact edges)."""

    def __init__(self, allowed: np.ndarray, mask: np.ndarray, margin_px: int = 40) -> None:
        pts = cv2.findNonZero(mask.astype(np.uint8))
        h, w = allowed.shape
        if pts is None:
            x, y, bw, bh = 0, 0, w, h
        else:
            x, y, bw, bh = cv2.boundingRect(pts)
        self.x0, self.y0 = max(x - margin_px, 0), max(y - margin_px, 0)
        x1, y1 = min(x + bw + margin_px, w), min(y + bh + margin_px, h)
        crop = np.ascontiguousarray(allowed[self.y0:y1, self.x0:x1], dtype=np.uint8)
        self.dist = cv2.distanceTransform((crop == 0).astype(np.uint8), cv2.DIST_L2, 3)
        self.gy, self.gx = np.gradient(self.dist)

    def sample(self, uv: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Distance (N,) px and its gradient (N, 2) at pixels uv (N, 2) (clamped to the crop)."""
        h, w = self.dist.shape
        x = np.clip(uv[:, 0] - self.x0, 0, w - 1.001)
        y = np.clip(uv[:, 1] - self.y0, 0, h - 1.001)
        xi, yi = x.astype(int), y.astype(int)
        fx, fy = x - xi, y - yi

        def bil(img: np.ndarray) -> np.ndarray:
            return ((1 - fx) * (1 - fy) * img[yi, xi] + fx * (1 - fy) * img[yi, xi + 1]
                    + (1 - fx) * fy * img[yi + 1, xi] + fx * fy * img[yi + 1, xi + 1])

        return bil(self.dist), np.stack([bil(self.gx), bil(self.gy)], axis=1)


def refine_silhouette(k: np.ndarray, camera_from_part: np.ndarray, lo: np.ndarray,
                      hi: np.ndarray, outline: np.ndarray, anchors: np.ndarray,
                      pixels: np.ndarray, cfg: SilhouetteConfig, extent: bool = False,
                      cover: CoverMap | None = None
                      ) -> tuple[np.ndarray, np.ndarray, np.ndarray, float]:
    """Lock the box onto the part's outline (module docstring).

    k: (3, 3); camera_from_part: (4, 4) start; lo, hi: (3,) box in the part frame; outline:
    (N, 2) outline pixels; anchors (M, 3) part frame and pixels (M, 2): the tracks; cover:
    optionally, where the box may project (:class:`CoverMap`): points along its projected
    hull's edges pay their distance to it (weight ``cover_weight`` of the outline's). Returns
    (camera_from_part, lo, hi, median outline distance in px after the fit).
    """
    lo, hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
    n_o, n_t = len(outline), len(anchors)
    w_c = cfg.cover_weight * (1.0 - cfg.track_weight) if cover is not None else 0.0
    t_c = (np.arange(cfg.cover_samples) + 0.5) / cfg.cover_samples  # along each hull edge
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
        if w_c:  # hull edge points over background
            ea, eb = hull, np.roll(hull, -1)
            ia_c, ib_c = np.repeat(ea, len(t_c)), np.repeat(eb, len(t_c))
            tt = np.tile(t_c, len(hull))
            q = (1 - tt)[:, None] * uv[ia_c] + tt[:, None] * uv[ib_c]
            dc, gc = cover.sample(q)
            w_ci = w_c / len(q)
            cost += w_ci * float(np.sum(np.where(dc <= hub, dc * dc, 2 * hub * dc - hub * hub)))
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
        if w_c:
            jac_q = np.einsum("ni,nij->nj", gc, (1 - tt)[:, None, None] * jac_c[ia_c]
                              + tt[:, None, None] * jac_c[ib_c])
            wq = np.where(dc <= hub, 1.0, hub / np.maximum(dc, 1e-9)) * w_ci
            h += (jac_q * wq[:, None]).T @ jac_q
            g += (jac_q * wq[:, None]).T @ dc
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


# --------------------------------------------------------------------------- starting pose

@dataclass
class OutlineInitConfig:
    """Defaults for :func:`outline_box_hypotheses`, with the reason for each value."""

    grid: int = 1200  # orientations tried, one box-symmetry cell (about 5 deg apart)
    directions: int = 36  # support directions of the outline (10 deg apart)
    candidates: int = 8  # distinct orientations refined in perspective
    distinct_deg: float = 15.0  # candidates closer than this (up to box symmetry) are one
    refine_iters: int = 8  # perspective LM steps per candidate (from a ~5 deg grid cell)
    extent_prior: float = 1.0  # weak: the zonotope's extents are a good start but not exact
    min_thickness: float = 0.35  # an axis along the view gets this x the smaller other half
    max_aspect: float = 4.0  # ... and at most this x the middle half extent (a leg: ~3.6)
    upright_px_per_deg: float = 0.04  # prior: parts stand upright (0.4 px of outline per 10
    # deg of tilt of the box axis nearest to gravity) -- breaks the silhouette's depth-reversal
    # (Necker) ambiguity when the camera looks down on the part
    contact_px: float = 2.0  # outline pixels this close to another part or the image border
    # are not the part's own outline (it may be hidden there): not used
    clip_px: float = 4.5  # an outline pixel further off than this counts as this (occluders)
    cover: bool = True  # candidates pay for projecting over background (CoverMap)
    redetect_grid: int = 300  # orientations of the re-detection search (about 8 deg apart)
    extent_ridge: float = 1e-3  # box_fit_at: _support_fit's ridge
    view_axis_cos: float = 0.75  # box_fit_at: an axis this close to the view ray images along
    thickness_ratio: float = 0.7  # the others: its half extent is this x the smaller other one
    nonneg: bool = True  # upright_outline_box: extents held >= 0 in the fit (_support_fit)


_GRID_CACHE: dict[int, np.ndarray] = {}


class OutlineBox(NamedTuple):
    """A box that explains an outline: camera_from_part (4, 4) (the box centred on its
    frame), half (3,) metres, score (:func:`outline_score`, px), and flat: the outline shows
    only two of its axes (the third came out thinner than ``min_thickness`` x the middle half
    extent and was set to that: its orientation about the view is a guess)."""

    pose: np.ndarray
    half: np.ndarray
    score: float
    flat: bool


def symmetry_cell_grid(n: int) -> np.ndarray:
    """(~n, 3, 3) rotations spread evenly over one cell of SO(3) modulo the box's 24
    symmetries (:func:`models.geometry.box_symmetries`): of 24 n super-Fibonacci samples
    (Alexa, CVPR 2022), those nearer the identity than any of their symmetric copies. Every
    box orientation equals one of them turned by a symmetry, up to the grid spacing."""
    if n in _GRID_CACHE:
        return _GRID_CACHE[n]
    from models.geometry import box_symmetries, quat_to_matrix

    m = 24 * n
    i = np.arange(m) + 0.5
    s = i / m
    r, r2 = np.sqrt(s), np.sqrt(1.0 - s)
    a, b = 2 * np.pi * i / np.sqrt(2.0), 2 * np.pi * i / 1.533751168755204288118041
    rots = quat_to_matrix(np.stack([r * np.sin(a), r * np.cos(a), r2 * np.sin(b),
                                    r2 * np.cos(b)], axis=1))
    traces = np.einsum("nij,sij->ns", rots, box_symmetries())  # trace(R S^T)... per symmetry
    own = np.trace(rots, axis1=1, axis2=2)
    keep = own >= traces.max(axis=1) - 1e-12
    _GRID_CACHE[n] = rots[keep]
    return _GRID_CACHE[n]


def usable_outline(mask: np.ndarray, others: np.ndarray | None, n: int, contact_px: float
                    ) -> tuple[np.ndarray, np.ndarray]:
    """(outline (<= n, 2), own (<= n,) bool): outline pixels of the mask, and which of them
    are the part's own edge (not within contact_px of another part's pixels or the image
    border, where the part may continue hidden)."""
    outline = outline_points(mask, n)
    own = np.ones(len(outline), bool)
    if not len(outline):
        return outline, own
    h, w = mask.shape
    r = contact_px
    own &= ((outline[:, 0] > r) & (outline[:, 0] < w - 1 - r) & (outline[:, 1] > r)
            & (outline[:, 1] < h - 1 - r))
    if others is not None and others.any():
        ri = int(np.ceil(r))
        near = cv2.dilate(others.astype(np.uint8), np.ones((2 * ri + 1,) * 2, np.uint8))
        xi = np.clip(np.rint(outline[:, 0]).astype(int), 0, w - 1)
        yi = np.clip(np.rint(outline[:, 1]).astype(int), 0, h - 1)
        own &= near[yi, xi] == 0
    return outline, own


def outline_score(k: np.ndarray, camera_from_part: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                  outline: np.ndarray, up_camera: np.ndarray, cfg: OutlineInitConfig,
                  cover: CoverMap | None = None) -> float:
    """How badly a box explains outline pixels (N, 2): the mean distance (px, each clipped at
    ``clip_px``) from each to the boundary of the box's projected hull (plus, with ``cover``,
    the mean clipped distance of points along the hull's edges to where the box may project:
    :class:`CoverMap`), plus the upright prior
    (``upright_px_per_deg`` x the tilt from gravity of the box axis nearest to up_camera (3,)
    unit, camera frame). inf when the box reaches behind the camera."""
    y = ((lo + hi) / 2 + BOX_CORNER_SIGNS * (hi - lo) / 2) @ camera_from_part[:3, :3].T \
        + camera_from_part[:3, 3]
    if np.any(y[:, 2] < 0.05):
        return float("inf")
    uv = y[:, :2] / y[:, 2:] * [k[0, 0], k[1, 1]] + [k[0, 2], k[1, 2]]
    hull = cv2.convexHull(uv.astype(np.float32), returnPoints=False).ravel()
    dist, _, _, _ = _boundary_distance(outline, uv[hull])
    fit = float(np.mean(np.minimum(dist, cfg.clip_px)))
    if cover is not None:  # and its hull's edges over background (CoverMap)
        t = (np.arange(3) + 0.5) / 3
        a, b = uv[hull], uv[np.roll(hull, -1)]
        q = (a[:, None] * (1 - t)[None, :, None] + b[:, None] * t[None, :, None]).reshape(-1, 2)
        fit += float(np.mean(np.minimum(cover.sample(q)[0], cfg.clip_px)))
    tilt = np.degrees(np.arccos(np.clip(np.abs(up_camera @ camera_from_part[:3, :3]).max(),
                                        0.0, 1.0)))
    return fit + cfg.upright_px_per_deg * float(tilt)


def outline_box_hypotheses(k: np.ndarray, mask: np.ndarray, depth_m: float,
                           up_camera: np.ndarray, cfg: OutlineInitConfig,
                           others: np.ndarray | None = None,
                           lock: SilhouetteConfig | None = None
                           ) -> list[OutlineBox]:
    """Box poses that explain a part's mask outline in one view, best first.

    Under weak perspective a box projects to a zonotope (the sum of its three axes' projected
    segments), whose support function in an image direction u is linear in the unknowns:
    ``s(u) = u . c + sum_i h_i |u . d_i|`` (c the centre pixel, h_i the half extents, d_i the
    projected unit axes, which depend on the orientation only). For each orientation of
    :func:`symmetry_cell_grid` the least-squares (c, h) against the outline's support function
    give its fit; the best distinct orientations are refined in perspective by
    :func:`refine_silhouette` (pose and extent, outline only) and ranked by their outline
    distance plus an upright prior (``upright_px_per_deg`` x the tilt from gravity of the box
    axis nearest to it). Outline pixels along another part (``others``, (H, W) bool) or the
    image border are left out: the part may go on hidden there.

    k: (3, 3); mask: (H, W) bool; depth_m: camera Z of the part's centre (the scale an outline
    cannot give); up_camera: (3,) world up in the camera frame. Returns :class:`OutlineBox`
    es (empty when the outline is too short).
    """
    lock = lock or SilhouetteConfig()
    prep = _support(mask, others, cfg, lock)
    if prep is None:
        return []
    pts, u, support = prep
    grid = symmetry_cell_grid(cfg.grid)
    res, x = _support_fit(k, u, support, pts.mean(axis=0), depth_m, grid)
    # distinct candidates, best first (distance up to the box's symmetries)
    from models.geometry import box_symmetries

    sym = box_symmetries()
    cos_d = np.cos(np.deg2rad(cfg.distinct_deg))
    chosen: list[int] = []
    for n in np.argsort(res):
        if len(chosen) >= cfg.candidates:
            break
        ok = True
        for c in chosen:  # cos of the angle: (trace - 1) / 2, best over symmetries
            tr = np.einsum("ij,sjk,ik->s", grid[c].T, sym, grid[n].T.T).max()
            if (tr - 1) / 2 > cos_d:
                ok = False
                break
        if ok:
            chosen.append(int(n))
    up = np.asarray(up_camera, np.float64) / np.linalg.norm(up_camera)
    sub = pts[np.linspace(0, len(pts) - 1, min(len(pts), lock.outline_points)).round()
              .astype(int)]
    cover = _cover(mask, others, cfg)
    out = [h for n in chosen
           if (h := _refined(k, grid[n], x[n], sub, depth_m, up, cfg, lock, cover)) is not None]
    out.sort(key=lambda t: t.score)
    return out


def _cover(mask: np.ndarray, others: np.ndarray | None, cfg: OutlineInitConfig
           ) -> CoverMap | None:
    """The part's :class:`CoverMap` (its mask and the other parts), or None when off."""
    if not cfg.cover:
        return None
    return CoverMap(mask if others is None else mask | others, mask)


def _support(mask: np.ndarray, others: np.ndarray | None, cfg: OutlineInitConfig,
             lock: SilhouetteConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """The part's own outline pixels (P, 2), the image directions (M, 2) whose extreme outline
    pixel is one of them, and the outline's support (M,) along those; None when too short."""
    outline, own = usable_outline(mask, others, 4 * lock.outline_points, cfg.contact_px)
    if own.sum() < lock.min_outline:
        return None
    pts = outline[own]
    ang = np.linspace(0, 2 * np.pi, cfg.directions, endpoint=False)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)  # (M, 2)
    support = (pts @ u.T).max(axis=0)
    # the full outline's extreme may lie on a contact pixel (the part goes on hidden there)
    use = (outline @ u.T).max(axis=0) <= support + 0.5
    if use.sum() < 8:
        use[:] = True
    return pts, u[use], support[use]


def _support_fit(k: np.ndarray, u: np.ndarray, support: np.ndarray, centre_px: np.ndarray,
                 depth_m: float, rots: np.ndarray, ridge: float = 0.0, nonneg: bool = False
                 ) -> tuple[np.ndarray, np.ndarray]:
    """Weak-perspective zonotope fit (:func:`outline_box_hypotheses`) of rotations (N, 3, 3)
    camera_from_part: RMS support residual (N,) px and (N, 5) (centre px (2), half (3) m).
    ridge: the extents' normal equations get ridge x their mean diagonal added: two axes that
    image along one direction (up, and towards a camera looking down at a part facing it)
    share its length as the smallest extents that explain it, not at random. nonneg: an
    extent the unconstrained fit makes negative is held at 0 and the rest fitted again (two
    passes), so the residual is that of the best box, not of a clipped solution (which can
    be thousands of px at an orientation that fits well)."""
    x0 = np.array([(centre_px[0] - k[0, 2]) / k[0, 0], (centre_px[1] - k[1, 2]) / k[1, 1], 1.0])
    x0 *= depth_m
    jac = np.array([[k[0, 0] / depth_m, 0.0, -k[0, 0] * x0[0] / depth_m**2],
                    [0.0, k[1, 1] / depth_m, -k[1, 1] * x0[1] / depth_m**2]])
    d = np.einsum("ij,njk->nik", jac, rots)  # (N, 2, 3) pixels per metre of each axis
    a = np.concatenate([np.broadcast_to(u, (len(rots), *u.shape)),
                        np.abs(np.einsum("mi,nik->nmk", u, d))], axis=2)  # (N, M, 5)
    ata = np.einsum("nmi,nmj->nij", a, a) + 1e-6 * np.eye(5)
    if ridge > 0:
        diag = np.einsum("nii->ni", ata[:, 2:, 2:]).mean(axis=1)
        ata[:, 2:, 2:] += ridge * diag[:, None, None] * np.eye(3)
    aty = np.einsum("nmi,m->ni", a, support)
    x = np.linalg.solve(ata, aty[..., None])[..., 0]
    if nonneg:
        free = np.ones(x.shape, bool)
        for _ in range(2):
            neg = free & (x < 0.0)
            neg[:, :2] = False
            if not neg.any():
                break
            free &= ~neg
            keep = free[:, :, None] & free[:, None, :]
            ata_f = np.where(keep, ata, 0.0) + np.eye(5) * (~free)[:, None, :]
            x = np.linalg.solve(ata_f, np.where(free, aty, 0.0)[..., None])[..., 0]
    x[:, 2:] = np.maximum(x[:, 2:], 0.0)
    res = np.sqrt(np.mean((np.einsum("nmi,ni->nm", a, x) - support) ** 2, axis=1))
    return res, x


def _refined(k: np.ndarray, rot: np.ndarray, x: np.ndarray, pts: np.ndarray, depth_m: float,
             up: np.ndarray, cfg: OutlineInitConfig, lock: SilhouetteConfig,
             cover: CoverMap | None) -> OutlineBox | None:
    """One zonotope candidate (rotation (3, 3), its fit x (5,)) refined in perspective against
    outline pixels pts (P, 2) at depth depth_m, or None when it reaches behind the camera."""
    refine = SilhouetteConfig(outline_points=lock.outline_points, iters=cfg.refine_iters,
                              huber_px=lock.huber_px, track_weight=0.0,
                              extent_prior=cfg.extent_prior, min_outline=lock.min_outline,
                              cover_weight=lock.cover_weight, cover_samples=lock.cover_samples)
    half = x[2:] * 1.0
    mid_h = max(float(np.sort(half)[1]), 1e-3)
    half = np.clip(half, max(cfg.min_thickness * mid_h, 1e-3), cfg.max_aspect * mid_h)
    centre = np.array([(x[0] - k[0, 2]) / k[0, 0], (x[1] - k[1, 2]) / k[1, 1], 1.0])
    start = np.eye(4)
    start[:3, :3], start[:3, 3] = rot, centre * depth_m
    pose, lo, hi, _ = refine_silhouette(k, start, -half, half, pts, np.zeros((0, 3)),
                                        np.zeros((0, 2)), refine, extent=True, cover=cover)
    pose[:3, 3] += pose[:3, :3] @ ((lo + hi) / 2)  # the box centred on its frame
    half = (hi - lo) / 2
    if pose[2, 3] <= 0.05:
        return None
    scale = depth_m / pose[2, 3]  # an outline cannot tell size from distance: keep depth_m
    pose[:3, 3] *= scale
    # an axis the view looks along can grow unseen: hold it to the others' proportions
    mid_h = float(np.sort(half)[1]) * scale
    flat = bool(np.min(half * scale) < 1.05 * cfg.min_thickness * mid_h)
    half = np.clip(half * scale, cfg.min_thickness * mid_h, cfg.max_aspect * mid_h)
    score = outline_score(k, pose, -half, half, pts, up, cfg, cover)
    return OutlineBox(pose, half, score, flat) if np.isfinite(score) else None


def better_outline_box(k: np.ndarray, mask: np.ndarray, camera_from_part: np.ndarray,
                       lo: np.ndarray, hi: np.ndarray, up_camera: np.ndarray,
                       cfg: OutlineInitConfig, margin_px: float,
                       others: np.ndarray | None = None, lock: SilhouetteConfig | None = None
                       ) -> tuple[np.ndarray, np.ndarray] | None:
    """A box explaining the part's outline clearly better than its current box
    (camera_from_part (4, 4), [lo, hi] part frame), or None: the zonotope fit
    (:func:`outline_box_hypotheses`) over the coarse grid (``redetect_grid``) and the current
    orientation, each with the upright prior; when the best grid orientation beats the
    current one by margin_px and lies at least ``distinct_deg`` from it, it is refined in
    perspective at the current depth and kept if its :func:`outline_score` beats the
    current box's by margin_px. Returns (camera_from_part (4, 4) of the new box centred on
    its frame, half (3,))."""
    from models.geometry import box_symmetries

    lock = lock or SilhouetteConfig()
    prep = _support(mask, others, cfg, lock)
    if prep is None:
        return None
    pts, u, support = prep
    cur = camera_from_part[:3, :3]
    depth_m = float((camera_from_part @ np.append((lo + hi) / 2, 1.0))[2])
    if depth_m <= 0.05:
        return None
    rots = np.concatenate([symmetry_cell_grid(cfg.redetect_grid), cur[None]])
    res, x = _support_fit(k, u, support, pts.mean(axis=0), depth_m, rots)
    up = np.asarray(up_camera, np.float64) / np.linalg.norm(up_camera)
    tilt = np.degrees(np.arccos(np.clip(np.abs(np.einsum("i,nij->nj", up, rots)).max(axis=1),
                                        0.0, 1.0)))
    total = res + cfg.upright_px_per_deg * tilt
    best = int(np.argmin(total[:-1]))
    if total[best] > total[-1] - margin_px:
        return None
    near = np.einsum("ij,sjk,ik->s", rots[best].T, box_symmetries(), cur).max()
    if (near - 1) / 2 > np.cos(np.deg2rad(cfg.distinct_deg)):
        return None  # the same orientation: the lock's business
    sub = pts[np.linspace(0, len(pts) - 1, min(len(pts), lock.outline_points)).round()
              .astype(int)]
    cover = _cover(mask, others, cfg)
    got = _refined(k, rots[best], x[best], sub, depth_m, up, cfg, lock, cover)
    if got is None:
        return None
    now = outline_score(k, camera_from_part, lo, hi, sub, up, cfg, cover)
    return (got.pose, got.half) if got.score < now - margin_px and not got.flat else None
