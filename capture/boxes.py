"""Per-part boxes: initial PCA box, then a rigid pose per frame from the part's tracks.

Each part has its own rigid *part frame*: the box frame at initialisation (origin at the initial
box centre, axes the box axes). The box is ``[lo, hi]`` (3,) + (3,) metres in that frame (so
extent refinement may move the centre); tracks carry anchors in the part frame
(:mod:`capture.tracking`). Per frame the pose ``world_from_part`` (4, 4) is fitted

* with depth: robust Kabsch-Umeyama (3D-3D) from anchors to the tracks' back-projected points;
* without depth (or too few depth points): PnP (2D-3D, ``cv2.solvePnPRansac``) from anchors to
  the tracks' pixels, starting from the previous pose.

With depth, a frame also *observes* the faces of the box that face the camera (the coordinate of
the part's surface along that axis); the sliding window (:mod:`capture.window`) refines the
extent from these observations.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capture.lifting import backproject, pixels_to_rays, ray_ellipsoid, sample_depth
from capture.types import CameraIntrinsics
from models.geometry import (
    invert_transform,
    kabsch_umeyama,
    make_transform,
    matrix_to_axis_angle,
    pca_box,
    skew,
    surface_box,
    transform_points,
)


@dataclass
class BoxConfig:
    """Defaults, with the reason for each value."""

    min_points_3d: int = 4  # Kabsch needs 3; one more so one outlier cannot decide the pose
    min_points_pnp: int = 6  # PnP RANSAC is unreliable with fewer
    inlier_m: float = 0.008  # 3D residual of an inlier (depth noise + LK jitter on ~25 cm puppets)
    gate_m: float = 0.05  # points this far from the previous pose's prediction start as outliers
    pnp_reproj_px: float = 2.5  # PnP RANSAC inlier threshold
    thickness_ratio: float = 0.7  # unseen depth of a part: this x its smaller visible half extent
    outlier_mad: float = 3.0  # init points beyond this x median distance from the median drop
    facing_cos: float = 0.3  # a face counts as seen when its normal faces the camera this much
    max_surface: int = 160  # mask pixels sampled per frame for ICP and extents (cost ~ N x model)
    erode_px: int = 2  # mask erosion before depth sampling (silhouette pixels mix depths)
    icp_iters: int = 8  # Gauss-Newton steps of the surface refinement (tracks give the start)
    icp_max_m: float = 0.012  # surface points / tracks further off than this are outliers
    face_search_m: float = 0.01  # points this close to a face plane are taken to lie on it
    face_slack_m: float = 0.004  # how far past a face's edges a point may still count for it
    good_share: float = 0.9  # a fit this good from the tracks' pose needs no second start
    min_share: float = 0.4  # share of surface points on the box for a pose to be accepted
    track_weight: float = 0.1  # share of the refinement's weight given to the track pairs


@dataclass
class Measurement:
    """One frame's raw estimate for one part.

    pose: (4, 4) world_from_part or None (not measurable); quality in [0, 1] (inlier share x
    support); faces: (6,) observed face coordinates in the part frame, order (-x, +x, -y, +y,
    -z, +z), NaN where unseen; n_points: tracks used.
    """

    pose: np.ndarray | None
    quality: float = 0.0
    faces: np.ndarray | None = None
    n_points: int = 0


def _mask_pixels(mask: np.ndarray, max_points: int, erode_px: int) -> np.ndarray:
    """(N, 2) pixels on a regular grid inside the (eroded) mask, N <= ~max_points."""
    m = mask.astype(np.uint8)
    if erode_px > 0:
        er = cv2.erode(m, np.ones((2 * erode_px + 1,) * 2, np.uint8))
        if cv2.countNonZero(er) >= 12:
            m = er
    stride = max(1, int(np.ceil(np.sqrt(cv2.countNonZero(m) / max_points))))
    sub = m[::stride, ::stride]
    ys, xs = np.nonzero(sub)
    return np.stack([xs * stride, ys * stride], axis=1).astype(np.float64)


def _drop_outliers(p: np.ndarray, k: float) -> np.ndarray:
    """Points (N, 3) within k x the median distance of the coordinate-wise median."""
    if len(p) < 8:
        return p
    d = np.linalg.norm(p - np.median(p, axis=0), axis=1)
    return p[d <= k * max(float(np.median(d)), 1e-4)]


def surface_points(mask: np.ndarray, depth: np.ndarray, intr: CameraIntrinsics,
                   world_from_camera: np.ndarray, max_points: int, erode_px: int) -> np.ndarray:
    """World points (N, 3) of a regular sample of the (eroded) mask's pixels with depth."""
    pix = _mask_pixels(mask, max_points, erode_px)
    z = sample_depth(depth, pix)
    ok = np.isfinite(z)
    return transform_points(world_from_camera, backproject(intr, pix[ok], z[ok]))


class PartBox:
    """One part's box model and per-frame pose fitting (module docstring)."""

    def __init__(self, world_from_part: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                 config: BoxConfig) -> None:
        self.world_from_part = world_from_part
        self.lo, self.hi = np.asarray(lo, np.float64), np.asarray(hi, np.float64)
        self.cfg = config

    @property
    def half(self) -> np.ndarray:
        return (self.hi - self.lo) / 2

    # ------------------------------------------------------------------ initialisation

    @staticmethod
    def from_depth(mask: np.ndarray, depth: np.ndarray, intr: CameraIntrinsics,
                   world_from_camera: np.ndarray, config: BoxConfig) -> PartBox | None:
        """PCA box of the part's back-projected mask pixels (outliers dropped), completed behind
        the visible surface by the thickness prior. None when too few depth pixels."""
        pts = surface_points(mask, depth, intr, world_from_camera, 4 * config.max_surface,
                             config.erode_px)
        if len(pts) < 12:
            return None
        pts = _drop_outliers(pts, config.outlier_mad)
        _, axes, _ = pca_box(pts)
        center, axes, half = surface_box(pts, axes)  # PCA axes: arbitrary on cubes, partial views
        return PartBox._completed(center, axes, half, world_from_camera[:3, 3], config)

    @staticmethod
    def from_mask(mask: np.ndarray, plane_point: np.ndarray, plane_normal: np.ndarray,
                  intr: CameraIntrinsics, world_from_camera: np.ndarray,
                  config: BoxConfig) -> PartBox | None:
        """Monocular: the mask's 2D PCA footprint lifted onto the object's *mid-plane*
        (plane_point (3,), plane_normal (3,) unit, world; e.g. the vertical plane facing the
        camera through the object's ground contact), with the thickness prior along the
        normal. None for an empty mask or a plane the rays do not meet in front."""
        ys, xs = np.nonzero(mask)
        if len(xs) < 6:
            return None
        p = np.stack([xs, ys], 1).astype(np.float64)
        mu = p.mean(axis=0)
        _, vec = np.linalg.eigh(np.cov((p - mu).T) + 1e-9 * np.eye(2))
        vec = vec[:, ::-1]  # major axis first
        local = (p - mu) @ vec
        lo, hi = np.percentile(local, 1, axis=0), np.percentile(local, 99, axis=0)
        mid = mu + vec @ ((lo + hi) / 2)
        half_px = np.maximum((hi - lo) / 2, 1.0)
        ends = np.stack([mid, mid + vec[:, 0] * half_px[0], mid + vec[:, 1] * half_px[1]])
        rays = pixels_to_rays(intr, ends) @ world_from_camera[:3, :3].T  # (3, 3) world
        origin = world_from_camera[:3, 3]
        denom = rays @ plane_normal
        if np.any(np.abs(denom) < 1e-6):
            return None
        s = ((plane_point - origin) @ plane_normal) / denom
        if np.any(s <= 0):
            return None
        pts = origin + rays * s[:, None]  # centre, major end, minor end on the plane
        e1 = pts[1] - pts[0]
        a = float(np.linalg.norm(e1))
        e1 /= max(a, 1e-9)
        n = plane_normal / np.linalg.norm(plane_normal)
        e2 = np.cross(n, e1)
        b = float(abs((pts[2] - pts[0]) @ e2))
        c = config.thickness_ratio * min(a, b)
        axes = np.stack([e1, e2, n], axis=1)  # det +1: e1 x (n x e1) = n
        return PartBox(make_transform(axes, pts[0]), -np.array([a, b, c]),
                       np.array([a, b, c]), config)

    @staticmethod
    def _completed(center: np.ndarray, axes: np.ndarray, half: np.ndarray, cam_world: np.ndarray,
                   config: BoxConfig) -> PartBox:
        """Give the unseen back its depth: the box's thinnest axis (the visible surface is flat
        along it) grows away from the camera until its half extent is at least
        thickness_ratio x the smaller other one."""
        view = center - cam_world
        view /= max(np.linalg.norm(view), 1e-9)
        i = int(np.argmin(half))
        others = [half[j] for j in range(3) if j != i]
        want = max(half[i], config.thickness_ratio * min(others))
        lo, hi = -half.copy(), half.copy()
        if axes[:, i] @ view > 0:  # +axis points away from the camera: grow the + side
            hi[i] = lo[i] + 2 * want
        else:
            lo[i] = hi[i] - 2 * want
        return PartBox(make_transform(axes, center), lo, hi, config)

    # ------------------------------------------------------------------ anchoring

    def anchor(self, pixels: np.ndarray, intr: CameraIntrinsics, world_from_camera: np.ndarray,
               depth: np.ndarray | None) -> np.ndarray:
        """Part-frame anchors (N, 3) of track pixels (N, 2) at the current pose: back-projected
        depth where known, else the ray's hit on the box's inscribed ellipsoid."""
        part_from_camera = invert_transform(self.world_from_part) @ world_from_camera
        out = np.full((len(pixels), 3), np.nan)
        rays = pixels_to_rays(intr, pixels)
        have = np.zeros(len(pixels), bool)
        if depth is not None:
            z = sample_depth(depth, pixels)
            have = np.isfinite(z)
            out[have] = transform_points(part_from_camera, rays[have] * z[have, None])
        if (~have).any():
            mid = (self.lo + self.hi) / 2
            o = part_from_camera[:3, 3] - mid
            d = rays[~have] @ part_from_camera[:3, :3].T
            out[~have] = ray_ellipsoid(o, d, self.half) + mid
        if have.any():  # depth points far off the box are mixed pixels or occluders: not anchors
            slack = 0.5 * self.half + 0.01
            bad = np.any((out < self.lo - slack) | (out > self.hi + slack), axis=1)
            out[bad] = np.nan
        return out

    # ------------------------------------------------------------------ per-frame pose

    def fit_3d(self, anchors: np.ndarray, observed: np.ndarray
               ) -> tuple[np.ndarray | None, float, np.ndarray]:
        """Robust Kabsch: anchors (N, 3) part frame -> observed (N, 3) world.

        Returns (pose or None, quality, inliers (N,) bool)."""
        c = self.cfg
        inl = np.zeros(len(anchors), bool)
        if len(anchors) < c.min_points_3d:
            return None, 0.0, inl
        pred = transform_points(self.world_from_part, anchors)
        inl = np.linalg.norm(pred - observed, axis=1) < c.gate_m
        if inl.sum() < c.min_points_3d:
            inl[:] = True
        pose = self.world_from_part
        for _ in range(3):
            pose, _ = kabsch_umeyama(anchors[inl], observed[inl])
            res = np.linalg.norm(transform_points(pose, anchors) - observed, axis=1)
            new = res < max(c.inlier_m, 2.5 * float(np.median(res[inl])))
            if new.sum() < c.min_points_3d:
                return None, 0.0, new
            if np.array_equal(new, inl):
                break
            inl = new
        return pose, float(inl.mean()) * min(1.0, inl.sum() / 12), inl

    def refine_surface(self, pose: np.ndarray, surface: np.ndarray, anchors: np.ndarray,
                       observed: np.ndarray, camera_world: np.ndarray
                       ) -> tuple[np.ndarray | None, float]:
        """Lock the pose onto the box: Gauss-Newton on point-to-face distances of this frame's
        surface points (P, 3) world (each on its nearest camera-facing face of ``[lo, hi]``),
        jointly with the track pairs anchors (N, 3) part frame -> observed (N, 3) world. The
        faces fix the rotation and the depth without drift; the tracks fix the slide along flat
        faces. The sets carry total weights 1 - track_weight and track_weight.

        camera_world: (3,) camera centre in the world. Returns (pose, share of surface points
        within icp_max_m of the box) or (None, 0) when neither set has enough points."""
        c = self.cfg
        n_s, n_t = len(surface), len(anchors)
        if n_s < 12 and n_t < c.min_points_3d:
            return None, 0.0
        share = 0.0
        signs = np.array([-1.0, 1.0])
        lo_s, hi_s = self.lo - c.face_slack_m, self.hi + c.face_slack_m
        bounds = np.stack([self.lo, self.hi], 1)  # (3, 2): face planes per axis and side
        w_s = 1.0 - c.track_weight if n_t >= c.min_points_3d else 1.0
        w_t = c.track_weight if n_s >= 12 else 1.0
        if n_t >= c.min_points_3d:  # track rows: d(T delta a)/d(omega, t) = [-[a]x, I]
            jac_t = np.zeros((n_t, 3, 6))
            jac_t[:, :, :3] = -skew(anchors)
            jac_t[:, :, 3:] = np.eye(3)
        for _ in range(c.icp_iters):
            r_mat, t_vec = pose[:3, :3], pose[:3, 3]
            h = np.zeros((6, 6))
            g = np.zeros(6)
            used = False
            if n_s >= 12:
                q = (surface - t_vec) @ r_mat  # (P, 3) part frame
                cam = (camera_world - t_vec) @ r_mat
                dist = (q[:, :, None] - bounds[None]) * signs  # (P, 3, 2) signed, > 0 outside
                facing = ((cam[:, None] - bounds) * signs > 0).reshape(6)  # faces seen
                score = np.abs(dist).reshape(-1, 6)
                score[:, ~facing] = np.inf
                f = np.argmin(score, axis=1)
                rows = np.arange(len(q))
                r = dist.reshape(-1, 6)[rows, f]
                axis = f // 2
                # a point must lie over its face (not beyond the box's extent along the face:
                # the extent may still be short, and such a point belongs to no face yet)
                over = np.all((q >= lo_s) & (q <= hi_s) | (np.arange(3)[None] == axis[:, None]),
                              axis=1)
                ok = np.isfinite(score[rows, f]) & (np.abs(r) < c.icp_max_m) & over
                share = float(ok.mean())
                m = int(ok.sum())
                if m >= 12:
                    qa, ax, sg, ra = q[ok], axis[ok], signs[f[ok] % 2], r[ok]
                    # rows [-(q x n), -n] with n = sg * e_ax (q x e_x = (0, qz, -qy), ...)
                    jac = np.zeros((m, 6))
                    j1, j2 = (ax + 1) % 3, (ax + 2) % 3
                    jac[np.arange(m), j1] = -sg * qa[np.arange(m), j2]
                    jac[np.arange(m), j2] = sg * qa[np.arange(m), j1]
                    jac[np.arange(m), 3 + ax] = -sg
                    wgt = w_s / m
                    h += wgt * jac.T @ jac
                    g += wgt * jac.T @ ra
                    used = True
            if n_t >= c.min_points_3d:
                e = anchors - (observed - t_vec) @ r_mat  # (N, 3)
                ok = np.einsum("ij,ij->i", e, e) < c.icp_max_m ** 2
                m = int(ok.sum())
                if m >= c.min_points_3d:
                    jac = jac_t[ok].reshape(-1, 6)  # (3N', 6)
                    wgt = w_t / m
                    h += wgt * jac.T @ jac
                    g += wgt * jac.T @ e[ok].reshape(-1)
                    used = True
            if not used:
                return None, 0.0
            h += 1e-3 * np.trace(h) / 6 * np.eye(6)  # Levenberg damping: no wild steps
            x = -np.linalg.solve(h, g)  # (omega, t) in the part frame
            step = np.eye(4)
            step[:3, :3] = cv2.Rodrigues(x[:3])[0]
            step[:3, 3] = x[3:]
            pose = pose @ step
            if x[:3] @ x[:3] < 2.5e-7 and x[3:] @ x[3:] < 2.5e-9:
                break  # converged: under 0.03 degrees and 0.05 mm
        return pose, share

    def fit_pnp(self, anchors: np.ndarray, pixels: np.ndarray, intr: CameraIntrinsics,
                world_from_camera: np.ndarray) -> tuple[np.ndarray | None, float, np.ndarray]:
        """PnP RANSAC from anchors (N, 3) part frame to pixels (N, 2).

        Returns (pose or None, quality, inliers (N,) bool)."""
        c = self.cfg
        mask = np.zeros(len(anchors), bool)
        if len(anchors) < c.min_points_pnp:
            return None, 0.0, mask
        camera_from_part = invert_transform(world_from_camera) @ self.world_from_part
        rvec = matrix_to_axis_angle(camera_from_part[:3, :3]).reshape(3, 1)
        tvec = camera_from_part[:3, 3].reshape(3, 1).copy()
        ok, rvec, tvec, inl = cv2.solvePnPRansac(
            anchors.astype(np.float64), pixels.astype(np.float64), intr.matrix, intr.dist_coeffs,
            rvec, tvec, useExtrinsicGuess=True, iterationsCount=60,
            reprojectionError=c.pnp_reproj_px, confidence=0.99, flags=cv2.SOLVEPNP_ITERATIVE)
        if not ok or inl is None or len(inl) < c.min_points_pnp or tvec[2, 0] <= 0:
            return None, 0.0, mask
        mask[inl.ravel()] = True
        r = cv2.Rodrigues(rvec)[0]
        pose = world_from_camera @ make_transform(r, tvec.ravel())
        return pose, float(len(inl) / len(anchors)) * min(1.0, len(inl) / 12), mask

    def observe_faces(self, surface: np.ndarray, world_from_camera: np.ndarray,
                      pose: np.ndarray) -> np.ndarray:
        """(6,) coordinates of the camera-facing faces seen this frame (part frame), NaN else.

        surface: (P, 3) world points of the part's visible surface this frame."""
        c = self.cfg
        faces = np.full(6, np.nan)
        if len(surface) < 12:
            return faces
        part_from_world = invert_transform(pose)
        p = transform_points(part_from_world, surface)
        slack = 0.5 * self.half + 0.01
        p = p[np.all((p > self.lo - slack) & (p < self.hi + slack), axis=1)]
        if len(p) < 12:
            return faces
        cam = transform_points(part_from_world, world_from_camera[None, :3, 3])[0]
        mid = (self.lo + self.hi) / 2
        for i in range(3):
            others = [j for j in range(3) if j != i]
            over = np.all((p[:, others] > self.lo[others] - c.face_slack_m)
                          & (p[:, others] < self.hi[others] + c.face_slack_m), axis=1)
            for s, bound in ((0, self.lo[i]), (1, self.hi[i])):
                sign = 1.0 if s else -1.0
                face = mid.copy()
                face[i] = bound
                to_cam = cam - face
                if sign * to_cam[i] / max(np.linalg.norm(to_cam), 1e-9) <= c.facing_cos:
                    continue
                # the face's plane: the median of the points lying near it and over it
                near = over & (np.abs(p[:, i] - bound) < c.face_search_m)
                if near.sum() >= 8:
                    faces[2 * i + s] = float(np.median(p[near, i]))
        return faces
