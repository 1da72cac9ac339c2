"""Spatial normalisation of canonical motion: grounding, facing, left/right mirroring.

All functions take local rotations (T, 22, 3, 3) about the canonical rest pose and the root
translation (T, 3) in metres, world frame of :mod:`models.geometry` (+Y up, facing +Z).
"""

from __future__ import annotations

import numpy as np

from models.geometry import axis_angle_to_matrix
from models.skeleton import CANONICAL, FOOT_JOINTS, LEFT_RIGHT_PAIRS, NUM_JOINTS

#: Joint permutation that swaps every left joint with its right twin.
MIRROR_PERM: np.ndarray = np.arange(NUM_JOINTS)
for _a, _b in LEFT_RIGHT_PAIRS:
    MIRROR_PERM[_a], MIRROR_PERM[_b] = _b, _a
_MIRROR_X = np.diag([-1.0, 1.0, 1.0])


def heading(positions: np.ndarray) -> np.ndarray:
    """Yaw (radians) of the facing direction per frame. positions: (..., 22, 3) -> (...).

    Facing = cross(across, up) with across = (left hip - right hip) + (left shoulder - right
    shoulder), so it stays defined when the body bends forward or lies down; yaw 0 = +Z.
    """
    p = np.asarray(positions)
    across = (p[..., 1, :] - p[..., 2, :]) + (p[..., 16, :] - p[..., 17, :])
    fwd = np.cross(across, np.array([0.0, 1.0, 0.0]))
    return np.arctan2(fwd[..., 0], fwd[..., 2])


def ground_and_face(
    local_rot: np.ndarray, root: np.ndarray
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Rotate about Y so frame 0 faces +Z, put frame 0's pelvis above the origin, and shift
    vertically so the lowest foot joint (ankles, toes) over the clip is at y = 0.

    Returns (local_rot (T, 22, 3, 3), root (T, 3), positions (T, 22, 3)) after the change.
    """
    local_rot = np.array(local_rot, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    pos, _ = CANONICAL.fk(local_rot, root)
    yaw = heading(pos[0])
    world_from_src = axis_angle_to_matrix(np.array([0.0, -yaw, 0.0]))
    origin = np.array([root[0, 0], 0.0, root[0, 2]])
    pos = (pos - origin) @ world_from_src.T
    pos[..., 1] -= pos[:, list(FOOT_JOINTS), 1].min()
    local_rot[:, 0] = world_from_src @ local_rot[:, 0]
    return local_rot, pos[:, 0].copy(), pos


def mirror(local_rot: np.ndarray, root: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Left/right mirror image (x -> -x, left joints <-> right joints).

    With M = diag(-1, 1, 1): L'_j = M L_perm(j) M and root' = M root; FK of the result is the
    mirrored positions with swapped joints because the canonical rest offsets are symmetric.
    """
    loc = np.asarray(local_rot)[:, MIRROR_PERM]
    return _MIRROR_X @ loc @ _MIRROR_X, np.asarray(root) * np.array([-1.0, 1.0, 1.0])
