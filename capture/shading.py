"""Face shading: which box orientation's visible faces split a part's pixels into evenly lit
regions.

A box's faces turn different ways, so light makes each visible face a different shade (a
matte box under one light: Lambert shading; a plush's sides likewise, less sharply). The
edges between two visible faces lie *inside* the part's silhouette, where its outline says
nothing: for a box standing on a table (only its heading free) the silhouette of heading h
and of its mirror -h are nearly the same, but the inner edge is on the other side.

:func:`shading_cost` scores box hypotheses (poses and half extents, camera frame) by the share
of the colour variance of the part's mask pixels that is left *within* the visible faces the
hypothesis projects (pixels no visible face covers count as one more region): 1 when its
faces explain nothing (they cut across the shades), lower when they follow them.
Frames: camera OpenCV; pixels (x, y) of the image or crop that ``k`` (3, 3) belongs to.
"""

from __future__ import annotations

import numpy as np

from models.geometry import BOX_CORNER_SIGNS


def _faces() -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(axis (6,), sign (6,), corner indices (6, 4) in cyclic order) of the box faces."""
    axes, signs, idx = [], [], []
    for a in range(3):
        b, c = (a + 1) % 3, (a + 2) % 3
        for s in (-1, 1):
            ring = []
            for sb, sc in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                want = np.zeros(3)
                want[a], want[b], want[c] = s, sb, sc
                ring.append(int(np.flatnonzero(np.all(BOX_CORNER_SIGNS == want, axis=1))[0]))
            axes.append(a)
            signs.append(s)
            idx.append(ring)
    return np.array(axes), np.array(signs, np.float64), np.array(idx)


_AXES, _SIGNS, _RINGS = _faces()


def face_of_pixels(k: np.ndarray, poses: np.ndarray, halves: np.ndarray,
                   pixels: np.ndarray) -> np.ndarray:
    """For box hypotheses poses (N, 4, 4) camera_from_part (the box centred on its frame) with
    half extents halves (N, 3), the visible face (0..5, :data:`_RINGS` order) each pixel
    (P, 2) falls on, or -1 where no visible face covers it: (N, P) int."""
    poses = np.asarray(poses, np.float64)
    halves = np.asarray(halves, np.float64)
    if poses.ndim != 3 or poses.shape[1:] != (4, 4) or halves.shape != (len(poses), 3):
        raise ValueError(f"face_of_pixels: poses (N, 4, 4) and halves (N, 3), got "
                         f"{poses.shape} and {halves.shape}")
    rot, t = poses[:, :3, :3], poses[:, :3, 3]
    corners = np.einsum("nij,ncj->nci", rot, BOX_CORNER_SIGNS[None] * halves[:, None]) \
        + t[:, None]  # (N, 8, 3)
    z = np.maximum(corners[..., 2], 1e-6)
    uv = np.stack([k[0, 0] * corners[..., 0] / z + k[0, 2],
                   k[1, 1] * corners[..., 1] / z + k[1, 2]], axis=-1)  # (N, 8, 2)
    normals = rot[:, :, _AXES] * _SIGNS  # (N, 3, 6) face normals, camera frame
    centres = corners[:, _RINGS].mean(axis=2)  # (N, 6, 3)
    facing = np.einsum("nif,nfi->nf", normals, centres)  # (N, 6) < 0: visible
    # a box shows at most 3 faces (one of each opposite pair): test only those
    pick = np.argsort(facing, axis=1)[:, :3]  # (N, 3)
    rows = np.arange(len(poses))[:, None]
    visible = facing[rows, pick] < 0.0  # (N, 3)
    quad = uv[rows[..., None], _RINGS[pick]].astype(np.float32)  # (N, 3, 4, 2)
    edge = np.roll(quad, -1, axis=2) - quad
    px = pixels[:, 0].astype(np.float32)
    py = pixels[:, 1].astype(np.float32)
    off = edge[..., 0] * quad[..., 1] - edge[..., 1] * quad[..., 0]  # (N, 3, 4)
    cross = (edge[..., 0, None] * py - edge[..., 1, None] * px
             - off[..., None])  # (N, 3, 4, P): which side of each edge
    inside = np.all(cross >= 0, axis=2) | np.all(cross <= 0, axis=2)  # (N, 3, P)
    inside &= visible[..., None]
    first = np.argmax(inside, axis=1)  # (N, P)
    face = np.where(inside.any(axis=1), np.take_along_axis(pick, first, axis=1), -1)
    return face


def shading_cost(k: np.ndarray, poses: np.ndarray, halves: np.ndarray, pixels: np.ndarray,
                 colours: np.ndarray) -> np.ndarray:
    """Share (N,) of the colour variance of the part's pixels (P, 2) with colours (P, C) left
    within the visible faces of each box hypothesis (:func:`face_of_pixels`; uncovered pixels
    are one more region): 1 = the faces explain none of it (module docstring)."""
    colours = np.asarray(colours, np.float64)
    if colours.ndim == 1:
        colours = colours[:, None]
    if len(colours) != len(pixels):
        raise ValueError(f"shading_cost: {len(pixels)} pixels but {len(colours)} colours")
    if len(pixels) < 2:
        return np.ones(len(poses))
    face = face_of_pixels(k, poses, halves, pixels) + 1  # (N, P) 0 = uncovered
    n_hyp = len(poses)
    idx = (face + 7 * np.arange(n_hyp)[:, None]).ravel()  # (hypothesis, region) bins
    n = np.bincount(idx, minlength=7 * n_hyp).reshape(n_hyp, 7)
    s = np.stack([np.bincount(idx, weights=np.tile(colours[:, c], n_hyp), minlength=7 * n_hyp)
                  for c in range(colours.shape[1])], axis=-1).reshape(n_hyp, 7, -1)
    total = float(np.sum((colours - colours.mean(axis=0)) ** 2))
    if total <= 1e-9:
        return np.ones(len(poses))
    between = np.sum(s ** 2 / np.maximum(n, 1.0)[..., None], axis=(1, 2)) \
        - float(np.sum(colours.sum(axis=0) ** 2)) / len(colours)
    return np.clip(1.0 - between / total, 0.0, 1.0)
