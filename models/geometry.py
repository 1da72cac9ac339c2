"""The project's one geometry module: rotations, rigid transforms, Kabsch-Umeyama, boxes, SE(3).

Conventions (stated once, used everywhere in dancingbox):

* **World frame**: right-handed, metres, +Y up, origin on the ground plane (y = 0). A character
  at rest faces +Z and its left side is +X (so left hip has x > 0).
* **Camera frame** (OpenCV): +X right, +Y down, +Z forward into the scene, metres.
* **Quaternions**: ``(w, x, y, z)`` order, unit norm, Hamilton product, active rotations:
  ``v' = q * v * conj(q)``. ``q`` and ``-q`` are the same rotation; canonical form has w >= 0
  only where a function says so.
* **Rotation matrices** act on column vectors: ``v' = R @ v``. Batched arrays put the matrix in
  the last two axes: shape ``(..., 3, 3)``.
* **6D rotations** (Zhou et al. 2019): the first two *columns* of the matrix, concatenated:
  ``(R[:, 0], R[:, 1])`` -> shape ``(..., 6)``. Decoding re-orthonormalises with Gram-Schmidt.
* **Rigid transforms** are 4x4 homogeneous matrices named ``dst_from_src``: a point expressed in
  frame ``src`` maps to frame ``dst`` by ``p_dst = dst_from_src @ p_src``. Compose as
  ``a_from_c = a_from_b @ b_from_c``.
* **Oriented boxes** are ``(center (3,), axes (3, 3), half_extents (3,))``: ``axes`` columns are
  the box's local x, y, z directions in the world (a proper rotation, det = +1). The 8 corners
  are ordered by the sign pattern of the local coordinates, bit 0 -> x, bit 1 -> y, bit 2 -> z:
  corner ``i`` = center + axes @ (half * s) with ``s = ((-1, +1)[i & 1], (-1, +1)[(i >> 1) & 1],
  (-1, +1)[(i >> 2) & 1])``. See :data:`BOX_CORNER_SIGNS`.

Functions ending in ``_torch`` take and return torch tensors and import torch lazily, so that the
runtime (onnxruntime, no torch) can import this module.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import torch

_EPS = 1e-9

#: (8, 3) corner sign pattern: corner i has signs (bit0 -> x, bit1 -> y, bit2 -> z).
BOX_CORNER_SIGNS: np.ndarray = np.array(
    [[(-1, 1)[i & 1], (-1, 1)[(i >> 1) & 1], (-1, 1)[(i >> 2) & 1]] for i in range(8)],
    dtype=np.float64,
)
#: (12, 2) corner index pairs forming the box edges (for drawing).
BOX_EDGES: np.ndarray = np.array(
    [(i, i | (1 << b)) for i in range(8) for b in range(3) if not i & (1 << b)], dtype=np.int64
)


# --------------------------------------------------------------------------- quaternions


def quat_normalize(q: np.ndarray) -> np.ndarray:
    """Unit quaternions. q: (..., 4) (w, x, y, z) -> (..., 4)."""
    q = np.asarray(q, dtype=np.float64)
    return q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), _EPS)


def quat_conjugate(q: np.ndarray) -> np.ndarray:
    """Conjugate (= inverse for unit quaternions). q: (..., 4) -> (..., 4)."""
    return np.asarray(q) * np.array([1.0, -1.0, -1.0, -1.0])


def quat_multiply(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product ``a * b`` (apply b first, then a). a, b: (..., 4) -> (..., 4)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    aw, ax, ay, az = np.moveaxis(a, -1, 0)
    bw, bx, by, bz = np.moveaxis(b, -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def quat_to_matrix(q: np.ndarray) -> np.ndarray:
    """Rotation matrices from quaternions. q: (..., 4) (w, x, y, z) -> (..., 3, 3)."""
    w, x, y, z = np.moveaxis(quat_normalize(q), -1, 0)
    m = np.stack(
        [
            1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y),
            2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x),
            2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y),
        ],
        axis=-1,
    )  # fmt: skip
    return m.reshape(m.shape[:-1] + (3, 3))


def matrix_to_quat(m: np.ndarray) -> np.ndarray:
    """Quaternions (w >= 0) from rotation matrices. m: (..., 3, 3) -> (..., 4) (w, x, y, z).

    Uses the numerically stable branch on the largest diagonal term (Shepperd's method).
    """
    m = np.asarray(m, dtype=np.float64)
    batch = m.shape[:-2]
    m = m.reshape(-1, 3, 3)
    q = np.empty((m.shape[0], 4))
    tr = m[:, 0, 0] + m[:, 1, 1] + m[:, 2, 2]
    d = np.stack([tr, m[:, 0, 0], m[:, 1, 1], m[:, 2, 2]], axis=-1)
    k = np.argmax(d, axis=-1)
    for case in range(4):
        s = k == case
        if not np.any(s):
            continue
        r = m[s]
        if case == 0:
            t = np.sqrt(np.maximum(1.0 + tr[s], _EPS)) * 2
            q[s] = np.stack([0.25 * t, (r[:, 2, 1] - r[:, 1, 2]) / t,
                             (r[:, 0, 2] - r[:, 2, 0]) / t, (r[:, 1, 0] - r[:, 0, 1]) / t], -1)
        elif case == 1:
            t = np.sqrt(np.maximum(1.0 + r[:, 0, 0] - r[:, 1, 1] - r[:, 2, 2], _EPS)) * 2
            q[s] = np.stack([(r[:, 2, 1] - r[:, 1, 2]) / t, 0.25 * t,
                             (r[:, 0, 1] + r[:, 1, 0]) / t, (r[:, 0, 2] + r[:, 2, 0]) / t], -1)
        elif case == 2:
            t = np.sqrt(np.maximum(1.0 + r[:, 1, 1] - r[:, 0, 0] - r[:, 2, 2], _EPS)) * 2
            q[s] = np.stack([(r[:, 0, 2] - r[:, 2, 0]) / t, (r[:, 0, 1] + r[:, 1, 0]) / t,
                             0.25 * t, (r[:, 1, 2] + r[:, 2, 1]) / t], -1)
        else:
            t = np.sqrt(np.maximum(1.0 + r[:, 2, 2] - r[:, 0, 0] - r[:, 1, 1], _EPS)) * 2
            q[s] = np.stack([(r[:, 1, 0] - r[:, 0, 1]) / t, (r[:, 0, 2] + r[:, 2, 0]) / t,
                             (r[:, 1, 2] + r[:, 2, 1]) / t, 0.25 * t], -1)
    q = quat_normalize(q)
    q = np.where(q[:, :1] < 0, -q, q)
    return q.reshape(batch + (4,))


def quat_slerp(q0: np.ndarray, q1: np.ndarray, t: np.ndarray | float) -> np.ndarray:
    """Spherical linear interpolation along the shorter arc.

    q0, q1: (..., 4) (w, x, y, z); t: scalar or broadcastable to (...) in [0, 1] -> (..., 4).
    """
    q0 = quat_normalize(q0)
    q1 = quat_normalize(q1)
    t = np.asarray(t, dtype=np.float64)[..., None]
    dot = np.sum(q0 * q1, axis=-1, keepdims=True)
    q1 = np.where(dot < 0, -q1, q1)
    dot = np.abs(dot)
    theta = np.arccos(np.clip(dot, -1.0, 1.0))
    sin = np.sin(theta)
    near = sin < 1e-6
    safe = np.where(near, 1.0, sin)
    w0 = np.where(near, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    w1 = np.where(near, t, np.sin(t * theta) / safe)
    return quat_normalize(w0 * q0 + w1 * q1)


# --------------------------------------------------------------------------- matrices


def axis_angle_to_matrix(v: np.ndarray) -> np.ndarray:
    """Rodrigues. v: (..., 3) rotation vector (axis * angle in radians) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    theta = np.linalg.norm(v, axis=-1)[..., None, None]
    k = skew(v / np.maximum(theta[..., 0], _EPS))
    eye = np.broadcast_to(np.eye(3), k.shape)
    return eye + np.sin(theta) * k + (1 - np.cos(theta)) * (k @ k)


def matrix_to_axis_angle(m: np.ndarray) -> np.ndarray:
    """Rotation vector from matrices. m: (..., 3, 3) -> (..., 3), angle in [0, pi]."""
    q = matrix_to_quat(m)
    s = np.linalg.norm(q[..., 1:], axis=-1, keepdims=True)
    angle = 2 * np.arctan2(s, q[..., :1])
    return q[..., 1:] / np.maximum(s, _EPS) * angle


def skew(v: np.ndarray) -> np.ndarray:
    """Cross-product matrices: skew(a) @ b == cross(a, b). v: (..., 3) -> (..., 3, 3)."""
    v = np.asarray(v, dtype=np.float64)
    z = np.zeros(v.shape[:-1])
    x, y, w = v[..., 0], v[..., 1], v[..., 2]
    m = np.stack([z, -w, y, w, z, -x, -y, x, z], axis=-1)
    return m.reshape(v.shape[:-1] + (3, 3))


def euler_to_matrix(angles_deg: np.ndarray, order: str) -> np.ndarray:
    """Matrices from intrinsic Euler angles as BVH writes them.

    angles_deg: (..., 3) degrees, one per axis letter of ``order`` (e.g. "ZXY"), in that order.
    Returns (..., 3, 3) ``R = R_order[0] @ R_order[1] @ R_order[2]`` (the BVH convention).
    """
    a = np.deg2rad(np.asarray(angles_deg, dtype=np.float64))
    out = np.broadcast_to(np.eye(3), a.shape[:-1] + (3, 3))
    for i, ax in enumerate(order.upper()):
        vec = np.zeros(a.shape[:-1] + (3,))
        vec[..., "XYZ".index(ax)] = a[..., i]
        out = out @ axis_angle_to_matrix(vec)
    return out


def matrix_to_euler(m: np.ndarray, order: str) -> np.ndarray:
    """Inverse of :func:`euler_to_matrix` (six Tait-Bryan orders). (..., 3, 3) -> (..., 3) deg.

    With ``R = R_a(t0) R_b(t1) R_c(t2)`` and (a, b, c) a permutation of axes with sign ``p`` of
    the permutation, the middle angle is ``asin(p * R[a, c])``.
    """
    m = np.asarray(m, dtype=np.float64)
    i, j, k = ("XYZ".index(c) for c in order.upper())
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    t1 = np.arcsin(np.clip(sign * m[..., i, k], -1.0, 1.0))
    t0 = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    t2 = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    return np.rad2deg(np.stack([t0, t1, t2], axis=-1))


def matrix_to_rot6d(m: np.ndarray) -> np.ndarray:
    """6D rotation: first two columns. m: (..., 3, 3) -> (..., 6) = (R[:,0], R[:,1])."""
    m = np.asarray(m)
    return np.concatenate([m[..., :, 0], m[..., :, 1]], axis=-1)


def rot6d_to_matrix(d6: np.ndarray) -> np.ndarray:
    """Gram-Schmidt decode of 6D rotations. d6: (..., 6) -> (..., 3, 3) proper rotations."""
    d6 = np.asarray(d6, dtype=np.float64)
    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = a1 / np.maximum(np.linalg.norm(a1, axis=-1, keepdims=True), _EPS)
    b2 = a2 - np.sum(b1 * a2, axis=-1, keepdims=True) * b1
    b2 = b2 / np.maximum(np.linalg.norm(b2, axis=-1, keepdims=True), _EPS)
    b3 = np.cross(b1, b2)
    return np.stack([b1, b2, b3], axis=-1)


def rot6d_to_matrix_torch(d6: torch.Tensor) -> torch.Tensor:
    """Torch twin of :func:`rot6d_to_matrix`. d6: (..., 6) -> (..., 3, 3)."""
    import torch

    a1, a2 = d6[..., :3], d6[..., 3:]
    b1 = torch.nn.functional.normalize(a1, dim=-1, eps=_EPS)
    b2 = a2 - (b1 * a2).sum(-1, keepdim=True) * b1
    b2 = torch.nn.functional.normalize(b2, dim=-1, eps=_EPS)
    b3 = torch.linalg.cross(b1, b2, dim=-1)
    return torch.stack([b1, b2, b3], dim=-1)


def matrix_to_rot6d_torch(m: torch.Tensor) -> torch.Tensor:
    """Torch twin of :func:`matrix_to_rot6d`. m: (..., 3, 3) -> (..., 6)."""
    import torch

    return torch.cat([m[..., :, 0], m[..., :, 1]], dim=-1)


def random_rotation(rng: np.random.Generator, shape: tuple[int, ...] = ()) -> np.ndarray:
    """Uniformly random rotation matrices, (*shape, 3, 3)."""
    q = rng.normal(size=shape + (4,))
    return quat_to_matrix(q)


def project_to_rotation(m: np.ndarray) -> np.ndarray:
    """Nearest proper rotation (SVD). m: (..., 3, 3) -> (..., 3, 3) with det = +1."""
    u, _, vt = np.linalg.svd(np.asarray(m, dtype=np.float64))
    d = np.sign(np.linalg.det(u @ vt))
    u = u.copy()
    u[..., :, 2] *= d[..., None]
    return u @ vt


# --------------------------------------------------------------------------- rigid transforms


def make_transform(rotation: np.ndarray, translation: np.ndarray) -> np.ndarray:
    """dst_from_src from R (..., 3, 3) and t (..., 3) -> (..., 4, 4)."""
    rotation = np.asarray(rotation, dtype=np.float64)
    t = np.zeros(rotation.shape[:-2] + (4, 4))
    t[..., :3, :3] = rotation
    t[..., :3, 3] = translation
    t[..., 3, 3] = 1.0
    return t


def invert_transform(dst_from_src: np.ndarray) -> np.ndarray:
    """src_from_dst. (..., 4, 4) rigid -> (..., 4, 4)."""
    r = dst_from_src[..., :3, :3]
    t = dst_from_src[..., :3, 3]
    rt = np.swapaxes(r, -1, -2)
    return make_transform(rt, -(rt @ t[..., None])[..., 0])


def transform_points(dst_from_src: np.ndarray, points_src: np.ndarray) -> np.ndarray:
    """Apply a rigid transform. dst_from_src: (4, 4) or (..., 4, 4); points_src: (..., N, 3)."""
    r = dst_from_src[..., :3, :3]
    t = dst_from_src[..., None, :3, 3]
    return points_src @ np.swapaxes(r, -1, -2) + t


def kabsch_umeyama(
    src: np.ndarray,
    dst: np.ndarray,
    weights: np.ndarray | None = None,
    with_scale: bool = False,
) -> tuple[np.ndarray, float]:
    """Least-squares similarity/rigid fit ``dst ~ s * R @ src + t`` (Umeyama 1991).

    src, dst: (N, 3) corresponding points (N >= 3 for a unique rotation); weights: (N,) >= 0.
    Returns ``(dst_from_src (4, 4), scale)``; the 4x4 holds R and t (scale not folded in).
    """
    src = np.asarray(src, dtype=np.float64)
    dst = np.asarray(dst, dtype=np.float64)
    if src.shape != dst.shape or src.ndim != 2 or src.shape[1] != 3:
        raise ValueError(f"kabsch_umeyama: src {src.shape} and dst {dst.shape} must be (N, 3)")
    w = np.ones(len(src)) if weights is None else np.asarray(weights, dtype=np.float64)
    w = w / max(w.sum(), _EPS)
    mu_s = w @ src
    mu_d = w @ dst
    xs = src - mu_s
    xd = dst - mu_d
    cov = (xd * w[:, None]).T @ xs
    u, sig, vt = np.linalg.svd(cov)
    d = np.eye(3)
    if np.linalg.det(u) * np.linalg.det(vt) < 0:
        d[2, 2] = -1.0
    r = u @ d @ vt
    scale = 1.0
    if with_scale:
        var_s = float(w @ np.sum(xs * xs, axis=1))
        scale = float(np.trace(np.diag(sig) @ d) / max(var_s, _EPS))
    t = mu_d - scale * r @ mu_s
    return make_transform(r, t), scale


# --------------------------------------------------------------------------- oriented boxes


def box_to_corners(center: np.ndarray, axes: np.ndarray, half_extents: np.ndarray) -> np.ndarray:
    """Corners of oriented boxes. center (..., 3), axes (..., 3, 3), half (..., 3) -> (..., 8, 3).

    Corner order: :data:`BOX_CORNER_SIGNS` (bit 0 -> local x, bit 1 -> y, bit 2 -> z).
    """
    local = BOX_CORNER_SIGNS * np.asarray(half_extents)[..., None, :]  # (..., 8, 3)
    return np.asarray(center)[..., None, :] + local @ np.swapaxes(np.asarray(axes), -1, -2)


def corners_to_box(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of :func:`box_to_corners`. corners: (..., 8, 3) in the documented order.

    Returns center (..., 3), axes (..., 3, 3) (projected to a proper rotation), half (..., 3).
    """
    c = np.asarray(corners, dtype=np.float64)
    center = c.mean(axis=-2)
    # Each local axis direction: mean of (+ side) minus mean of (- side), over 4 corners each.
    edges = np.einsum("ks,...kd->...ds", BOX_CORNER_SIGNS, c) / 8.0  # (..., 3 world, 3 local)
    half = np.linalg.norm(edges, axis=-2)
    axes = project_to_rotation(edges / np.maximum(half[..., None, :], _EPS))
    return center, axes, half


def pca_box(
    points: np.ndarray, margin: float = 0.0, min_half: float = 1e-3
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented box around points along their principal axes.

    points: (N, 3) in any frame (N >= 1); margin: added to every half extent (same units).
    Returns center (3,), axes (3, 3) (columns sorted by decreasing variance, det +1, each axis
    sign chosen so that its largest-magnitude component is positive — deterministic), half (3,).
    The center is the middle of the extent along each axis (not the centroid).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"pca_box: points must be (N>=1, 3), got {p.shape}")
    mu = p.mean(axis=0)
    if len(p) >= 3:
        _, vec = np.linalg.eigh(np.cov((p - mu).T) + 1e-12 * np.eye(3))
        axes = vec[:, ::-1].copy()
    else:
        axes = np.eye(3)
    for i in range(3):
        if axes[np.argmax(np.abs(axes[:, i])), i] < 0:
            axes[:, i] *= -1
    if np.linalg.det(axes) < 0:
        axes[:, 2] *= -1
    local = (p - mu) @ axes
    lo, hi = local.min(axis=0), local.max(axis=0)
    center = mu + axes @ ((lo + hi) / 2)
    half = np.maximum((hi - lo) / 2 + margin, min_half)
    return center, axes, half


def points_in_box(
    points: np.ndarray, center: np.ndarray, axes: np.ndarray, half: np.ndarray, tol: float = 0.0
) -> np.ndarray:
    """Which points lie inside an oriented box. points (..., N, 3) -> bool (..., N).

    center (..., 3), axes (..., 3, 3), half (..., 3) broadcast over the leading axes.
    """
    local = (np.asarray(points) - np.asarray(center)[..., None, :]) @ np.asarray(axes)
    return np.all(np.abs(local) <= np.asarray(half)[..., None, :] + tol, axis=-1)



def surface_box(
    points: np.ndarray, axes: np.ndarray | None = None, iters: int = 2, margin: float = 0.0,
    min_half: float = 1e-3,
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Oriented box whose faces best fit points sampled on an object's visible surface.

    PCA axes are arbitrary for near-isotropic sets (a cube's visible faces) and for partial
    views (two faces of a leg); this turns the box about each of its axes in turn to the angle
    where the points projected on the orthogonal plane lie closest to the edges of their
    bounding rectangle (the L-shape "closeness" criterion of laser box fitting: mean distance to
    the nearest edge), searched at 1 degree then 0.05 degree.

    points: (N, 3) (N >= 1); axes: (3, 3) starting axes (columns; default :func:`pca_box`'s).
    Returns center (3,), axes (3, 3) (det +1, columns sorted by decreasing extent, signs as in
    :func:`pca_box`), half (3,) (+ margin, at least min_half).
    """
    p = np.asarray(points, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 3 or len(p) == 0:
        raise ValueError(f"surface_box: points must be (N>=1, 3), got {p.shape}")
    a = pca_box(p)[1] if axes is None else np.asarray(axes, dtype=np.float64).copy()
    mu = p.mean(axis=0)
    for _ in range(iters):
        for i in range(3):
            j, k = (i + 1) % 3, (i + 2) % 3
            uv = (p - mu) @ a[:, [j, k]]  # (N, 2) in the plane orthogonal to axis i
            best = 0.0
            for span, step in ((45.0, 1.0), (1.0, 0.05)):
                th = np.deg2rad(best + np.arange(-span, span + step / 2, step))
                c, s = np.cos(th), np.sin(th)
                u = uv[:, 0:1] * c + uv[:, 1:2] * s  # (N, T)
                v = -uv[:, 0:1] * s + uv[:, 1:2] * c
                du = np.minimum(u - u.min(axis=0), u.max(axis=0) - u)
                dv = np.minimum(v - v.min(axis=0), v.max(axis=0) - v)
                closeness = np.minimum(du, dv).mean(axis=0)
                best = float(np.rad2deg(th[int(np.argmin(closeness))]))
            t = np.deg2rad(best)
            aj, ak = a[:, j].copy(), a[:, k].copy()
            a[:, j] = np.cos(t) * aj + np.sin(t) * ak
            a[:, k] = -np.sin(t) * aj + np.cos(t) * ak
    local = (p - mu) @ a
    lo, hi = local.min(axis=0), local.max(axis=0)
    order = np.argsort(-(hi - lo), kind="stable")
    a, lo, hi = a[:, order], lo[order], hi[order]
    flip = np.ones(3)
    for i in range(3):
        if a[np.argmax(np.abs(a[:, i])), i] < 0:
            flip[i] = -1.0
    if np.linalg.det(a * flip) < 0:
        flip[2] *= -1.0
    a = a * flip
    lo, hi = np.where(flip > 0, lo, -hi), np.where(flip > 0, hi, -lo)
    center = mu + a @ ((lo + hi) / 2)
    half = np.maximum((hi - lo) / 2 + margin, min_half)
    return center, a, half



def box_symmetries() -> np.ndarray:
    """(24, 3, 3) proper rotations mapping an axis-aligned box frame onto itself (signed axis
    permutations with det +1). A box ``(center, axes, half)`` equals ``(center, axes @ S,
    |S.T @ half|)`` for each S (same corners, reordered)."""
    out = []
    for perm in ((0, 1, 2), (0, 2, 1), (1, 0, 2), (1, 2, 0), (2, 0, 1), (2, 1, 0)):
        for bits in range(8):
            m = np.zeros((3, 3))
            for i, p in enumerate(perm):
                m[p, i] = -1.0 if bits >> i & 1 else 1.0
            if np.linalg.det(m) > 0:
                out.append(m)
    return np.stack(out)


# --------------------------------------------------------------------------- SE(3)


def se3_log(dst_from_src: np.ndarray) -> np.ndarray:
    """Twist (omega (3), v (3)) of a rigid transform. (4, 4) -> (6,)."""
    r = dst_from_src[:3, :3]
    t = dst_from_src[:3, 3]
    omega = matrix_to_axis_angle(r)
    theta = float(np.linalg.norm(omega))
    w = skew(omega)
    if theta < 1e-8:
        v_inv = np.eye(3) - 0.5 * w
    else:
        a = (1 - theta / 2 * np.cos(theta / 2) / np.sin(theta / 2)) / theta**2
        v_inv = np.eye(3) - 0.5 * w + a * (w @ w)
    return np.concatenate([omega, v_inv @ t])


def se3_exp(twist: np.ndarray) -> np.ndarray:
    """Rigid transform from a twist (omega (3), v (3)). (6,) -> (4, 4)."""
    omega, v = np.asarray(twist[:3], dtype=np.float64), np.asarray(twist[3:], dtype=np.float64)
    theta = float(np.linalg.norm(omega))
    w = skew(omega)
    if theta < 1e-8:
        vm = np.eye(3) + 0.5 * w
    else:
        vm = (np.eye(3) + (1 - np.cos(theta)) / theta**2 * w
              + (theta - np.sin(theta)) / theta**3 * (w @ w))
    return make_transform(axis_angle_to_matrix(omega), vm @ v)


def se3_interpolate(a: np.ndarray, b: np.ndarray, alpha: float) -> np.ndarray:
    """Geodesic (screw-motion) interpolation between rigid transforms.

    a, b: (4, 4) world_from_box at alpha = 0 and 1. Returns (4, 4) = a @ exp(alpha * log(a^-1 b)):
    the rotation is slerped and the translation follows the screw motion.
    """
    rel = invert_transform(a) @ b
    return a @ se3_exp(alpha * se3_log(rel))


# --------------------------------------------------------------------------- cameras


def look_at(eye: np.ndarray, target: np.ndarray, up: np.ndarray | None = None) -> np.ndarray:
    """world_from_camera (4, 4) of an OpenCV camera at ``eye`` looking at ``target``.

    eye, target: (3,) world metres; up: (3,) world direction that should appear up in the image
    (default world +Y). Camera +Z points at the target, +X right, +Y down in the image.
    """
    eye = np.asarray(eye, dtype=np.float64)
    up_w = np.array([0.0, 1.0, 0.0]) if up is None else np.asarray(up, dtype=np.float64)
    z = np.asarray(target, dtype=np.float64) - eye
    z = z / max(float(np.linalg.norm(z)), _EPS)
    x = np.cross(z, up_w)
    if np.linalg.norm(x) < 1e-9:
        raise ValueError("look_at: viewing direction is parallel to up")
    x = x / np.linalg.norm(x)
    y = np.cross(z, x)
    return make_transform(np.stack([x, y, z], axis=-1), eye)


def project_points(camera_matrix: np.ndarray, points_cam: np.ndarray) -> np.ndarray:
    """Pinhole projection without distortion. camera_matrix: (3, 3) K; points_cam: (..., 3)
    camera-frame metres (z > 0) -> (..., 2) pixels (x right, y down; pixel centres at integers).
    """
    p = np.asarray(points_cam, dtype=np.float64) @ np.asarray(camera_matrix).T
    return p[..., :2] / p[..., 2:3]


# --------------------------------------------------------------------------- handedness


def world_to_unity_points(p: np.ndarray) -> np.ndarray:
    """World points/vectors (..., 3) -> Unity's left-handed frame (..., 3): ``(-x, y, z)``.

    Unity: +Y up, +Z forward, +X right, left-handed. The world frame (module docstring) has a
    character facing +Z with its *left* at +X, so mirroring X keeps up and forward and puts the
    character's right at Unity's +X. The map is its own inverse (see :func:`unity_to_world_points`).
    """
    return np.asarray(p) * np.array([-1.0, 1.0, 1.0])


def world_to_unity_quat(q: np.ndarray) -> np.ndarray:
    """World rotations (..., 4) (w, x, y, z) -> the same rotations in Unity's frame (..., 4).

    With the mirror ``M = diag(-1, 1, 1)`` of :func:`world_to_unity_points`, a rotation R
    becomes ``M R M``: the axis ``a`` maps to ``M a`` and, the mirror reversing orientation, the
    angle changes sign, so ``(w, v) -> (w, -M v) = (w, x, -y, -z)``. Unity computes a rotation's
    matrix with the same (w, x, y, z) formula as :func:`quat_to_matrix`, so
    ``quat_to_matrix(world_to_unity_quat(q)) == M @ quat_to_matrix(q) @ M``. Its own inverse.
    """
    return np.asarray(q) * np.array([1.0, 1.0, -1.0, -1.0])


unity_to_world_points = world_to_unity_points
unity_to_world_quat = world_to_unity_quat
