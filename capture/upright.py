"""Monocular boxes of a given orientation, and the heading of a standing part.

:func:`box_fits_at` gives, for each of several orientations, the box (centre and half
extents) that best explains a part's whole outline in that orientation: the weak-perspective
zonotope fit of :mod:`capture.silhouette` (:func:`capture.silhouette._support_fit`), an axis
that the view looks along getting the thickness prior. :func:`upright_outline_box` finds the
heading (the turn about world up) of a part standing upright -- a puppet's torso on a table
-- from two cues that each fail on their own:

* its outline: the zonotope fit of its *own* outline (and its limbs' outlines) at each
  heading; a touching part shows too little of its own outline to tell its heading, and for
  a box seen from the front the silhouettes of heading h and of its mirror -h are nearly one;
* its face shading (:func:`capture.shading.shading_cost`): the visible faces of the box of
  each heading (and of its limbs turned like it) should split their mask's colours into
  evenly lit regions; the inner edges between faces lie where the outline says nothing.

The cost of a heading is the mean shading cost (share of the colour variance left within the
faces) plus ``outline_per_px`` x the RMS outline residual (px).

Frames: camera OpenCV (+X right, +Y down, +Z forward, metres); pixels (x, y) of the image or
crop that the intrinsics ``k`` (3, 3) belong to; ``camera_from_part`` (4, 4).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capture.shading import shading_cost
from capture.silhouette import (
    OutlineBox,
    OutlineInitConfig,
    SilhouetteConfig,
    _support,
    _support_fit,
    outline_points,
)
from models.geometry import box_symmetries

_SYM = box_symmetries()


@dataclass
class UprightConfig:
    """Defaults for :func:`upright_outline_box`, with the reason for each value."""

    step_deg: float = 2.0  # headings tried, over 90 deg (a quarter turn is a box symmetry)
    # face shading as a heading cue (capture.shading). Heading error of the prompt frame's
    # torso over 9 frames of each synthetic motion, 4 / 6 parts, the outline alone: 3-12 /
    # 17-25 deg; shading (root and limbs) alone: 8-14 / 6-13 deg; both at 0.1 per px: 4-10 /
    # 3-14 deg
    shading: bool = True
    outline_per_px: float = 0.1  # shading-cost units per px of RMS outline residual
    shade_max_px: int = 400  # mask pixels per part for the shading cost (evenly subsampled)
    # per frame (a start given: near): fewer pixels, and (near_deg < 45) only headings within
    # near_deg of it; a window of 10 deg lost the recovery from a wrong start (upper4 walk /
    # fast 14.4 / 19.3 deg (outline alone) -> 15.3 / 21.8, the whole turn 10.6 / 15.4)
    near_deg: float = 90.0
    near_max_px: int = 150
    # ... and headings this far apart (4 with FitConfig.root_steer_every 3: boxes stage p50
    # +2 ms over no shading, upper4/humanoid6 toy rows within 2 deg of step 2)
    near_step_deg: float = 2.0
    shade_blur_px: int = 5  # median filter over the image first: texture speckle is not shade


_YAW_CACHE: dict[float, np.ndarray] = {}


def yaw_turns(step_deg: float) -> np.ndarray:
    """(N, 3, 3) turns about world +Y every step_deg over [0, 90) degrees."""
    if step_deg not in _YAW_CACHE:
        yaws = np.deg2rad(np.arange(0.0, 90.0, step_deg))
        c, s = np.cos(yaws), np.sin(yaws)
        turn = np.zeros((len(yaws), 3, 3))
        turn[:, 0, 0], turn[:, 0, 2], turn[:, 1, 1] = c, s, 1.0
        turn[:, 2, 0], turn[:, 2, 2] = -s, c
        _YAW_CACHE[step_deg] = turn
    return _YAW_CACHE[step_deg]


def upright_sse(k: np.ndarray, rots: np.ndarray, parts: list[tuple[np.ndarray, np.ndarray, float]],
                cfg: OutlineInitConfig, lock: SilhouetteConfig) -> tuple[np.ndarray, int]:
    """Pooled squared support residual (N,) px^2 of the own outlines of parts (mask, others,
    camera depth m) for rotations rots (N, 3, 3) camera_from_part, and the number of support
    directions pooled (0: no part had an outline long enough)."""
    sse = np.zeros(len(rots))
    n = 0
    for mask, others, z in parts:
        got = _support(mask, others, cfg, lock)
        if got is None:
            continue
        pts, u, support = got
        res, _ = _support_fit(k, u, support, pts.mean(axis=0), z, rots, nonneg=cfg.nonneg)
        sse += res ** 2 * len(u)
        n += len(u)
    return sse, n


def shade_image(image: np.ndarray, cfg: UprightConfig) -> np.ndarray:
    """The image (H, W, C) uint8 as the shading cost reads it: median-filtered, float32."""
    if image.dtype != np.uint8:
        raise ValueError(f"shade_image: uint8 image expected, got {image.dtype}")
    out = cv2.medianBlur(image, cfg.shade_blur_px) if cfg.shade_blur_px > 1 else image
    return out.astype(np.float32)


def heading_shading(k: np.ndarray, rots: np.ndarray,
                    parts: list[tuple[np.ndarray, float]], image: np.ndarray,
                    cfg: OutlineInitConfig, lock: SilhouetteConfig, max_px: int
                    ) -> np.ndarray | None:
    """Mean shading cost (N,) over parts (mask, camera depth m) of the boxes of rotations
    rots (N, 3, 3) fitted to each mask (:func:`box_fits_at`), read in image (H, W, C) float32
    (:func:`shade_image`) at up to max_px pixels of each mask; None when no part has a box."""
    total, n = np.zeros(len(rots)), 0
    for mask, z in parts:
        fits = box_fits_at(k, mask, rots, z, cfg, lock)
        if fits is None:
            continue
        poses, halves, _ = fits
        ys, xs = np.nonzero(mask)
        step = max(1, int(np.ceil(len(xs) / max_px)))
        ys, xs = ys[::step], xs[::step]
        total += shading_cost(k, poses, halves, np.stack([xs, ys], axis=1), image[ys, xs])
        n += 1
    return total / n if n else None


def upright_outline_box(k: np.ndarray, mask: np.ndarray, depth_m: float,
                        camera_from_world_r: np.ndarray, cfg: OutlineInitConfig,
                        others: np.ndarray | None = None, lock: SilhouetteConfig | None = None,
                        ucfg: UprightConfig | None = None,
                        joined: list[tuple[np.ndarray, np.ndarray, float]] = (),
                        image: np.ndarray | None = None,
                        shaded: list[tuple[np.ndarray, float]] = (),
                        near: np.ndarray | None = None) -> OutlineBox | None:
    """The upright box (one axis along world up, +Y) that best explains a standing part: its
    heading (every ``step_deg`` over 90 degrees) from its own outline's zonotope fit, pooled
    with the own outlines of ``joined`` parts (mask, others, depth_m: parts turned like it, a
    puppet's limbs), and, given the image (:func:`shade_image`, same pixels as the masks),
    the face shading of the part and of the ``shaded`` parts (mask, depth_m) turned like it
    (module docstring); its centre and extents then from its whole outline
    (:func:`box_fit_at`). near: (3, 3) camera_from_part, the part's current rotation: only
    headings within ``near_deg`` of it (up to the box's symmetries) are shaded and chosen from
    (a per-frame step). camera_from_world_r: (3, 3). None when the own outline is too short."""
    lock = lock or SilhouetteConfig()
    ucfg = ucfg or UprightConfig()
    if _support(mask, others, cfg, lock) is None:
        return None
    rots = np.einsum("ij,njk->nik", camera_from_world_r, yaw_turns(ucfg.step_deg))
    sse, n = upright_sse(k, rots, [(mask, others, depth_m), *joined], cfg, lock)
    cost = np.sqrt(sse / max(n, 1))
    pick = np.arange(len(rots))
    max_px = ucfg.shade_max_px
    if near is not None:
        max_px = ucfg.near_max_px
        pick = pick[::max(int(round(ucfg.near_step_deg / ucfg.step_deg)), 1)]
        if ucfg.near_deg < 45.0:
            tr = np.einsum("ij,sjk,nik->ns", np.asarray(near, np.float64).T, _SYM,
                           rots).max(axis=1)
            pick = pick[(tr[pick] - 1) / 2 >= np.cos(np.deg2rad(ucfg.near_deg))]
            if not len(pick):
                return None
    cost = cost[pick]
    if image is not None and ucfg.shading:
        shade = heading_shading(k, rots[pick], [(mask, depth_m), *shaded], image, cfg, lock,
                                max_px)
        if shade is not None:
            cost = shade + ucfg.outline_per_px * cost
    return box_fit_at(k, mask, rots[pick[int(np.argmin(cost))]], depth_m, cfg, lock)


def box_fits_at(k: np.ndarray, mask: np.ndarray, rots: np.ndarray, depth_m: float,
                cfg: OutlineInitConfig, lock: SilhouetteConfig | None = None
                ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
    """For each orientation rots (N, 3, 3) camera_from_part, the box that best explains the
    part's whole outline (contact edges included: a touching part ends about where its
    neighbour begins, and its own edges alone leave an extent free), centred at camera depth
    depth_m: centre and half extents from the zonotope fit, held to ``min_thickness`` ..
    ``max_aspect`` x the middle one. An axis that the view looks along (``view_axis_cos``)
    images along the other two, so its extent is not seen: it gets ``thickness_ratio`` x the
    smaller other one. Returns (poses (N, 4, 4) camera_from_part, halves (N, 3), flat (N,):
    the thinnest came out at the floor), or None when the outline is too short."""
    lock = lock or SilhouetteConfig()
    rots = np.asarray(rots, np.float64)
    if rots.ndim != 3 or rots.shape[1:] != (3, 3):
        raise ValueError(f"box_fits_at: rotations (N, 3, 3) expected, got {rots.shape}")
    pts = outline_points(mask, 4 * lock.outline_points)
    if len(pts) < lock.min_outline:
        return None
    ang = np.linspace(0, 2 * np.pi, cfg.directions, endpoint=False)
    u = np.stack([np.cos(ang), np.sin(ang)], axis=1)
    support = (pts @ u.T).max(axis=0)
    centre = pts.mean(axis=0)
    _, x = _support_fit(k, u, support, centre, depth_m, rots, cfg.extent_ridge)

    def rays(x: np.ndarray) -> np.ndarray:
        return np.stack([(x[:, 0] - k[0, 2]) / k[0, 0], (x[:, 1] - k[1, 2]) / k[1, 1],
                         np.ones(len(x))], axis=1)

    ray = rays(x)
    along = np.abs(np.einsum("nji,nj->ni", rots, ray)) / np.linalg.norm(ray, axis=1)[:, None]
    j = np.argmax(along, axis=1)
    held = np.flatnonzero(along[np.arange(len(j)), j] > cfg.view_axis_cos)
    if len(held):  # its extent images along the others': the thickness prior (two passes)
        a = _design(k, u, centre, depth_m, rots[held])  # (H, M, 5)
        col = 2 + j[held]
        for _ in range(2):
            ext = x[held, 2:].copy()
            ext[np.arange(len(held)), j[held]] = np.inf
            h_j = cfg.thickness_ratio * np.min(np.maximum(ext, 1e-3), axis=1)
            x[held] = _solve_holding(a, support, col, h_j)
    half = np.maximum(x[:, 2:], 1e-3)
    mid_h = np.maximum(np.sort(half, axis=1)[:, 1], 1e-3)
    flat = half.min(axis=1) < 1.05 * cfg.min_thickness * mid_h
    half = np.clip(half, cfg.min_thickness * mid_h[:, None], cfg.max_aspect * mid_h[:, None])
    poses = np.broadcast_to(np.eye(4), (len(rots), 4, 4)).copy()
    poses[:, :3, :3] = rots
    poses[:, :3, 3] = rays(x) * depth_m
    return poses, half, flat


def _design(k: np.ndarray, u: np.ndarray, centre_px: np.ndarray, depth_m: float,
            rots: np.ndarray) -> np.ndarray:
    """The zonotope fit's design matrices (N, M, 5) of rotations (N, 3, 3) (as in
    :func:`capture.silhouette._support_fit`: centre px (2), half extents (3) m)."""
    x0 = np.array([(centre_px[0] - k[0, 2]) / k[0, 0], (centre_px[1] - k[1, 2]) / k[1, 1], 1.0])
    x0 *= depth_m
    jac = np.array([[k[0, 0] / depth_m, 0.0, -k[0, 0] * x0[0] / depth_m**2],
                    [0.0, k[1, 1] / depth_m, -k[1, 1] * x0[1] / depth_m**2]])
    d = np.einsum("ij,njk->nik", jac, rots)
    return np.concatenate([np.broadcast_to(u, (len(rots), *u.shape)),
                           np.abs(np.einsum("mi,nik->nmk", u, d))], axis=2)


def _solve_holding(a: np.ndarray, support: np.ndarray, col: np.ndarray, h: np.ndarray
                   ) -> np.ndarray:
    """Least squares a (N, M, 5) x = support (M,) with x[n, col[n]] held at h[n]: (N, 5)
    (extents clipped at 0)."""
    n = len(a)
    rows = np.arange(n)
    rhs = support[None] - a[rows, :, col] * h[:, None]  # (N, M)
    free = np.ones((n, 5), bool)
    free[rows, col] = False
    a_f = a * free[:, None, :]
    ata = np.einsum("nmi,nmj->nij", a_f, a_f) + np.eye(5) * (~free)[:, None, :] \
        + 1e-12 * np.eye(5)
    x = np.linalg.solve(ata, np.einsum("nmi,nm->ni", a_f, rhs)[..., None])[..., 0]
    x[rows, col] = h
    x[:, 2:] = np.maximum(x[:, 2:], 0.0)
    return x


def box_fit_at(k: np.ndarray, mask: np.ndarray, rot: np.ndarray, depth_m: float,
               cfg: OutlineInitConfig, lock: SilhouetteConfig | None = None
               ) -> OutlineBox | None:
    """The box of one orientation rot (3, 3) camera_from_part that best explains the part's
    whole outline (:func:`box_fits_at`); score 0: not scored. None when the outline is too
    short."""
    got = box_fits_at(k, mask, np.asarray(rot)[None], depth_m, cfg, lock)
    if got is None:
        return None
    poses, halves, flat = got
    return OutlineBox(poses[0], halves[0], 0.0, bool(flat[0]))
