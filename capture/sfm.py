"""Monocular structure from motion of one rigid part: keyframes and a small bundle adjustment.

A part is rigid: its tracks are views of one fixed point set ``X_j`` (part frame, metres) that
moves by ``camera_from_part`` ``T_i`` (4, 4) in front of a calibrated camera. Without depth the
points start on a shape prior (the relief guess of :mod:`capture.lifting`); once the part has
turned, its tracks over a few *keyframes* pin the points down:

* :class:`PartStructure` keeps at most ``max_keyframes`` keyframes (pose, track ids, pixels). A
  frame becomes a keyframe when the part has turned ``keyframe_deg`` since the newest one (new
  parallax) or ``keyframe_every`` frames have passed (the views stay current when it only
  slides). When full, a keyframe whose removal keeps the span goes, the one closest in
  rotation to another (the set keeps the widest spread of views the part has shown);
* :func:`bundle_adjust` refines the keyframe poses and the points jointly: Levenberg-Marquardt
  on the pixel reprojection error (Huber-weighted) plus a weak Gaussian prior that keeps each
  point near its relief guess (std ``prior_m``). The prior fixes what the images cannot: the
  part frame (the gauge), the metric scale (from the ground contact of the prompt frame) and,
  while the views are still close together, the depth relief (the bas-relief ambiguity); once
  the views span enough rotation the pixels dominate it. The scale is held: an adjustment
  never changes the views' mean depth (any change would be drift along the one direction
  the pixels cannot see);
* :meth:`PartStructure.span_deg`: the largest rotation between two keyframes, the parallax the
  structure rests on. Below ``confident_deg`` the part's poses are flagged low-confidence.

Cost: a problem of F <= 9 keyframes and P <= 64 points has 6 F + 3 P <= 246 unknowns: the
normal equations are assembled per observation (2 x 9 Jacobian blocks) and solved densely
(about 1 ms per iteration on one core). The capture chain runs at most one adjustment per frame
(:mod:`capture.fitting`), PnP against the structure on every frame.

Frames: camera OpenCV (+X right, +Y down, +Z forward), pixels (x, y) of the full image, poses
``camera_from_part`` as in :mod:`models.geometry`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from models.geometry import axis_angle_to_matrix, skew


@dataclass
class SfmConfig:
    """Defaults, with the reason for each value."""

    keyframe_deg: float = 3.0  # a new keyframe once the part turned this much (new parallax)
    keyframe_every: int = 15  # ... or after this many frames (0.5 s: the views stay current)
    max_keyframes: int = 8  # 6 F + 3 P unknowns stay small enough for a dense solve
    min_points: int = 6  # points seen in >= 2 keyframes for an adjustment
    iters: int = 6  # LM iterations per adjustment (warm-started from the last one)
    pixel_sigma: float = 0.5  # px: LK jitter on textured fabric
    huber_px: float = 2.0  # px: residuals beyond this are down-weighted (tracks that slid)
    outlier_px: float = 4.0  # px: a track reprojecting worse after the adjustment is dropped
    prior_m: float = 0.012  # m: how far a point may leave its relief guess at one sigma
    confident_deg: float = 10.0  # keyframes spanning this much rotation: structure observed


@dataclass
class Keyframe:
    """One view of the part: frame number, camera_from_part (4, 4), track ids (M,) int64 and
    their pixels (M, 2) float64."""

    frame: int
    camera_from_part: np.ndarray
    ids: np.ndarray
    pixels: np.ndarray


def _angle_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between rotations a, b (3, 3) in degrees."""
    c = (np.trace(a.T @ b) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def project(k: np.ndarray, camera_from_part: np.ndarray, points: np.ndarray) -> np.ndarray:
    """Pixels (..., N, 2) of part-frame points (N, 3) under camera_from_part (..., 4, 4) and
    K (3, 3) (no distortion)."""
    y = points @ np.swapaxes(camera_from_part[..., :3, :3], -1, -2) \
        + camera_from_part[..., None, :3, 3]
    z = np.maximum(y[..., 2:3], 1e-6)
    return np.concatenate([k[0, 0] * y[..., 0:1] / z + k[0, 2],
                           k[1, 1] * y[..., 1:2] / z + k[1, 2]], axis=-1)


def bundle_adjust(k: np.ndarray, poses: np.ndarray, points: np.ndarray, prior: np.ndarray,
                  obs_frame: np.ndarray, obs_point: np.ndarray, obs_px: np.ndarray,
                  cfg: SfmConfig) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Levenberg-Marquardt over keyframe poses and points (module docstring).

    k: (3, 3) intrinsics; poses: (F, 4, 4) camera_from_part; points: (P, 3) part frame; prior:
    (P, 3) relief guesses; observations: frame index (O,), point index (O,), pixels (O, 2).
    Returns (poses (F, 4, 4), points (P, 3), reprojection error (O,) px) after the update.
    """
    n_f, n_p = len(poses), len(points)
    fx, fy = k[0, 0], k[1, 1]
    poses, points = poses.copy(), points.copy()
    one_f = np.zeros((len(obs_frame), n_f))  # (O, F) one-hot frame of each observation
    one_f[np.arange(len(obs_frame)), obs_frame] = 1.0
    one_p = np.zeros((len(obs_point), n_p))  # (O, P) its point
    one_p[np.arange(len(obs_point)), obs_point] = 1.0
    w_prior = (cfg.pixel_sigma / cfg.prior_m) ** 2  # prior in pixel-sigma units

    def cost(p: np.ndarray, x: np.ndarray) -> tuple[float, np.ndarray]:
        e = np.linalg.norm(project(k, p[obs_frame], x[obs_point, None])[:, 0] - obs_px, axis=1)
        h = cfg.huber_px
        rob = np.where(e <= h, e * e, 2 * h * e - h * h)
        return float(rob.sum() + w_prior * np.sum((x - prior) ** 2)), e

    current, err = cost(poses, points)
    lam = 1e-3
    for _ in range(cfg.iters):
        r_mat, t_vec = poses[obs_frame, :3, :3], poses[obs_frame, :3, 3]
        y = (r_mat @ points[obs_point][:, :, None])[:, :, 0] + t_vec  # (O, 3) camera
        z = np.maximum(y[:, 2], 1e-6)
        res = np.stack([fx * y[:, 0] / z + k[0, 2], fy * y[:, 1] / z + k[1, 2]], 1) - obs_px
        e = np.linalg.norm(res, axis=1)
        wgt = np.where(e <= cfg.huber_px, 1.0, cfg.huber_px / np.maximum(e, 1e-9))
        d_proj = np.zeros((len(y), 2, 3))  # d pixel / d camera point
        d_proj[:, 0, 0] = fx / z
        d_proj[:, 0, 2] = -fx * y[:, 0] / z**2
        d_proj[:, 1, 1] = fy / z
        d_proj[:, 1, 2] = -fy * y[:, 1] / z**2
        jac = np.zeros((len(y), 2, 9))
        jac[:, :, :3] = -d_proj @ skew(y)  # left perturbation exp(delta) T: dY/domega = -[Y]x
        jac[:, :, 3:6] = d_proj  # dY/dv = I
        jac[:, :, 6:] = d_proj @ r_mat  # dY/dX = R
        jw = jac * wgt[:, None, None]
        h_o = np.swapaxes(jw, 1, 2) @ jac  # (O, 9, 9)
        g_o = (np.swapaxes(jw, 1, 2) @ res[:, :, None])[:, :, 0]  # (O, 9)
        # normal equations in blocks: poses A (6F, 6F), cross W (6F, 3P), points V (P, 3, 3);
        # a point is seen once per keyframe, so each (frame, point) block has one observation
        a_pp = np.zeros((n_f, 6, n_f, 6))
        a_pp[np.arange(n_f), :, np.arange(n_f)] = (one_f.T @ h_o[:, :6, :6].reshape(-1, 36)
                                                   ).reshape(n_f, 6, 6)
        a_pp = a_pp.reshape(6 * n_f, 6 * n_f)
        w4 = np.zeros((n_f, n_p, 6, 3))
        w4[obs_frame, obs_point] = h_o[:, :6, 6:]
        w_px = w4.transpose(0, 2, 1, 3).reshape(6 * n_f, 3 * n_p)
        v_xx = (one_p.T @ h_o[:, 6:, 6:].reshape(-1, 9)).reshape(n_p, 3, 3) + w_prior * np.eye(3)
        g_p = (one_f.T @ g_o[:, :6]).ravel()
        g_x = one_p.T @ g_o[:, 6:] + w_prior * (points - prior)
        d_a = np.diag(a_pp).copy()
        d_v = np.diagonal(v_xx, axis1=1, axis2=2).copy()
        improved = False
        for _try in range(4):
            # Schur complement on the points: (A - W V^-1 W^T) dp = -g_p + W V^-1 g_x
            a = a_pp + lam * np.diag(d_a + 1e-9)
            v = v_xx + lam * (d_v[:, :, None] * np.eye(3))
            try:
                v_inv = np.linalg.inv(v)  # (P, 3, 3)
                wv = (w_px.reshape(6 * n_f, n_p, 3).transpose(1, 0, 2) @ v_inv)  # (P, 6F, 3)
                wv = wv.transpose(1, 0, 2).reshape(6 * n_f, 3 * n_p)
                d_p = np.linalg.solve(a - wv @ w_px.T, -g_p + wv @ g_x.ravel())
            except np.linalg.LinAlgError:
                lam *= 10
                continue
            d_x = (v_inv @ (-g_x - (w_px.T @ d_p).reshape(n_p, 3))[:, :, None])[:, :, 0]
            step = np.concatenate([d_p, d_x.ravel()])
            new_poses = poses.copy()
            for f in range(n_f):
                d = step[6 * f:6 * f + 6]
                upd = np.eye(4)
                upd[:3, :3] = axis_angle_to_matrix(d[:3])
                upd[:3, 3] = d[3:]
                new_poses[f] = upd @ poses[f]
            new_points = points + step[6 * n_f:].reshape(n_p, 3)
            c_new, e_new = cost(new_poses, new_points)
            if c_new < current:
                poses, points, current, err = new_poses, new_points, c_new, e_new
                lam = max(lam / 3, 1e-7)
                improved = True
                break
            lam *= 10
        if not improved or np.abs(step).max() < 1e-7:
            break
    return poses, points, err


def _mean_depth(poses: np.ndarray, points: np.ndarray) -> float:
    """Mean camera depth (m) of the points' centroid over the views. poses (F, 4, 4)
    camera_from_part, points (P, 3)."""
    c = points.mean(axis=0)
    return float(np.mean(poses[:, 2, :3] @ c + poses[:, 2, 3]))


class PartStructure:
    """Keyframes of one part and the adjustment over them (module docstring)."""

    def __init__(self, config: SfmConfig) -> None:
        self.cfg = config
        self.keyframes: deque[Keyframe] = deque()
        self.prior: dict[int, np.ndarray] = {}  # track id -> relief guess (3,), part frame
        self.solid: set[int] = set()  # track ids triangulated by an adjustment (>= 2 views)
        self.frames_since = 0

    def reset(self) -> None:
        self.keyframes.clear()
        self.prior.clear()
        self.solid.clear()
        self.frames_since = 0

    def span_deg(self) -> float:
        """Largest rotation (degrees) between two keyframes: the structure's parallax."""
        if len(self.keyframes) < 2:
            return 0.0
        r = np.stack([kf.camera_from_part[:3, :3] for kf in self.keyframes])  # (F, 3, 3)
        tr = np.einsum("aji,bji->ab", r, r)  # trace(R_a^T R_b): the smallest, the widest pair
        return float(np.degrees(np.arccos(np.clip((tr.min() - 1) / 2, -1.0, 1.0))))

    @property
    def confident(self) -> bool:
        return self.span_deg() >= self.cfg.confident_deg

    def remember_priors(self, ids: np.ndarray, anchors: np.ndarray) -> None:
        """Record the relief guess of tracks seen for the first time. ids (N,), anchors (N, 3)."""
        for i, a in zip(ids.tolist(), anchors, strict=True):
            if i not in self.prior and np.all(np.isfinite(a)):
                self.prior[i] = a.copy()

    def transform(self, new_from_old: np.ndarray) -> None:
        """Re-express everything in a new part frame (new_from_old (4, 4) rigid)."""
        old_from_new = np.linalg.inv(new_from_old)
        for kf in self.keyframes:
            kf.camera_from_part = kf.camera_from_part @ old_from_new
        r, t = new_from_old[:3, :3], new_from_old[:3, 3]
        self.prior = {i: r @ p + t for i, p in self.prior.items()}

    def observe(self, frame: int, camera_from_part: np.ndarray, ids: np.ndarray,
                pixels: np.ndarray) -> bool:
        """Offer this frame's pose and tracks; True when it became a keyframe."""
        self.frames_since += 1
        c = self.cfg
        if len(ids) < c.min_points:
            return False
        if self.keyframes:
            last = self.keyframes[-1]
            turned = _angle_deg(last.camera_from_part[:3, :3], camera_from_part[:3, :3])
            if turned < c.keyframe_deg and self.frames_since < c.keyframe_every:
                return False
        self.keyframes.append(Keyframe(frame, camera_from_part.copy(), ids.copy(),
                                       np.asarray(pixels, np.float64).copy()))
        self.frames_since = 0
        if len(self.keyframes) > c.max_keyframes:
            self._drop_one()
        return True

    def _drop_one(self) -> None:
        """Drop a keyframe (never the newest): of those whose removal keeps the span (the
        largest rotation between two views), the one closest in rotation to another."""
        kfs = list(self.keyframes)
        n = len(kfs)
        rs = [kf.camera_from_part[:3, :3] for kf in kfs]
        ang = np.zeros((n, n))
        for i in range(n):
            for j in range(i + 1, n):
                ang[i, j] = ang[j, i] = _angle_deg(rs[i], rs[j])
        span = ang.max()
        best_i, best = 0, (np.inf, np.inf)
        for i in range(n - 1):
            rest = np.delete(np.delete(ang, i, 0), i, 1)
            near = np.delete(ang[i], i).min()
            key = (round(span - rest.max(), 6), near)
            if key < best:
                best_i, best = i, key
        del kfs[best_i]
        self.keyframes = deque(kfs)

    def adjust(self, k: np.ndarray, ids: np.ndarray, anchors: np.ndarray
               ) -> tuple[np.ndarray, np.ndarray, np.ndarray] | None:
        """Bundle adjustment over the keyframes for the live tracks ids (N,) with anchors
        (N, 3) (the current structure). Returns (anchors (N, 3) updated where observed in
        >= 2 keyframes, outliers (N,) bool, newest keyframe's refined camera_from_part (4, 4))
        or None when there is not enough to adjust. Keyframe poses are updated in place."""
        c = self.cfg
        kfs = [kf for kf in self.keyframes if np.isin(kf.ids, ids).sum() >= 4]
        if len(kfs) < 2 or kfs[-1] is not self.keyframes[-1]:
            return None
        order = np.argsort(ids)
        sorted_ids = ids[order]
        f_idx, p_idx, px = [], [], []
        for f, kf in enumerate(kfs):
            pos = np.searchsorted(sorted_ids, kf.ids)
            pos = np.minimum(pos, len(ids) - 1)
            hit = sorted_ids[pos] == kf.ids
            f_idx.append(np.full(int(hit.sum()), f))
            p_idx.append(order[pos[hit]])
            px.append(kf.pixels[hit])
        obs_f, obs_p, obs_px = np.concatenate(f_idx), np.concatenate(p_idx), np.concatenate(px)
        seen = np.bincount(obs_p, minlength=len(ids))
        use = (seen >= 2) & np.all(np.isfinite(anchors), axis=1)
        if use.sum() < c.min_points:
            return None
        remap = np.full(len(ids), -1)
        remap[use] = np.arange(int(use.sum()))
        keep = use[obs_p]
        obs_f, obs_p, obs_px = obs_f[keep], remap[obs_p[keep]], obs_px[keep]
        pts = anchors[use]
        prior = np.stack([self.prior.get(int(i), a) for i, a in zip(ids[use], pts, strict=True)])
        poses = np.stack([kf.camera_from_part for kf in kfs])
        before = _mean_depth(poses, pts)
        poses, pts, err = bundle_adjust(k, poses, pts, prior, obs_f, obs_p, obs_px, c)
        # the images cannot tell size from distance: hold the scale (set by the ground contact
        # at the prompt) by undoing any change of the views' mean depth, a pure gauge move
        # (X -> X / s, t -> t / s about each camera centre leaves every pixel where it is)
        s_gauge = _mean_depth(poses, pts) / max(before, 1e-9)
        pts = pts / s_gauge
        poses[:, :3, 3] /= s_gauge
        for kf, p in zip(kfs, poses, strict=True):
            kf.camera_from_part = p
        worst = np.zeros(int(use.sum()))
        np.maximum.at(worst, obs_p, err)
        out = anchors.copy()
        out[use] = pts
        outlier = np.zeros(len(ids), bool)
        outlier[use] = worst > c.outlier_px
        self.solid = set(ids[use & ~outlier].tolist())
        return out, outlier, poses[-1]
