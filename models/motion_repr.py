"""Motion representation of the generator (numpy; torch twins for training losses).

One frame is a vector of ``MOTION_DIM = 139`` features:

======  =====  ==========================================================================
slice   size   meaning
======  =====  ==========================================================================
0:3     3      root (pelvis) position, metres, in the window frame (see below)
3:135   132    22 x 6D rotations (:func:`models.geometry.matrix_to_rot6d`): joint 0 is the
               pelvis' world rotation, joints 1..21 are local rotations about the rest pose
135:139 4      foot contacts in :data:`models.skeleton.FOOT_JOINTS` order, 0 or 1
======  =====  ==========================================================================

The **window frame** is the world frame (Y up, ground at y = 0) translated in x and z so that a
window's anchor sits at the origin; no rotation is applied, so heading is part of the motion and
must be read from the boxes. Training picks the anchor as the root's xz at the window's first
frame plus noise; the runtime uses the last published root (streaming) or the boxes' centroid.

Features are standardised with a per-feature mean and std stored beside the weights
(:class:`Normalizer`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from models.geometry import matrix_to_rot6d, rot6d_to_matrix, rot6d_to_matrix_torch
from models.skeleton import CANONICAL, NUM_JOINTS

if TYPE_CHECKING:  # pragma: no cover
    import torch

ROOT = slice(0, 3)
ROT = slice(3, 3 + NUM_JOINTS * 6)
CONTACT = slice(3 + NUM_JOINTS * 6, 3 + NUM_JOINTS * 6 + 4)
MOTION_DIM = 3 + NUM_JOINTS * 6 + 4


def box_anchor_xz(corners: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
    """Window anchor (2,) = mean x/z of the valid box centres at the first frame that has a
    valid box; None when no frame has one. corners (T, K, 8, 3) metres, valid (T, K) bool."""
    has = np.asarray(valid).any(axis=1)  # (T,)
    if not has.any():
        return None
    f = int(np.argmax(has))
    centres = np.asarray(corners[f], np.float64).mean(axis=1)[np.asarray(valid[f])]  # (k, 3)
    return centres[:, [0, 2]].mean(axis=0)


def motion_to_features(root: np.ndarray, local_rot: np.ndarray,
                       contacts: np.ndarray) -> np.ndarray:
    """Pack a motion. root (T, 3), local_rot (T, 22, 3, 3), contacts (T, 4) -> (T, 139) float32."""
    t = len(root)
    out = np.empty((t, MOTION_DIM), dtype=np.float32)
    out[:, ROOT] = root
    out[:, ROT] = matrix_to_rot6d(local_rot).reshape(t, NUM_JOINTS * 6)  # (T, 22, 6) -> (T, 132)
    out[:, CONTACT] = contacts
    return out


def features_to_motion(x: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unpack (..., T, 139) -> root (..., T, 3), local_rot (..., T, 22, 3, 3), contacts (..., T, 4)
    (contacts thresholded at 0.5)."""
    x = np.asarray(x, dtype=np.float64)
    rot = rot6d_to_matrix(x[..., ROT].reshape(x.shape[:-1] + (NUM_JOINTS, 6)))
    return x[..., ROOT], rot, x[..., CONTACT] > 0.5


def features_to_positions(x: np.ndarray) -> np.ndarray:
    """FK joint positions of features. (..., T, 139) -> (..., T, 22, 3) metres."""
    root, rot, _ = features_to_motion(x)
    return CANONICAL.fk(rot, root)[0]


def features_to_positions_torch(x: torch.Tensor) -> torch.Tensor:
    """Torch twin of :func:`features_to_positions`. (..., T, 139) -> (..., T, 22, 3)."""
    rot = rot6d_to_matrix_torch(x[..., ROT].reshape(*x.shape[:-1], NUM_JOINTS, 6))
    return CANONICAL.fk_torch(rot, x[..., ROOT])[0]


@dataclass(frozen=True)
class Normalizer:
    """Per-feature standardisation: ``z = (x - mean) / std``. mean, std: (139,) float32."""

    mean: np.ndarray
    std: np.ndarray

    @staticmethod
    def fit(features: np.ndarray, min_std: float = 1e-2) -> Normalizer:
        """From (N, 139) training features. Rotation and contact stds are floored at
        ``min_std`` so near-constant features do not blow up."""
        mean = features.mean(axis=0).astype(np.float32)
        std = np.maximum(features.std(axis=0), min_std).astype(np.float32)
        # root x/z are window-relative and unbounded: share one scale across x and z
        std[[0, 2]] = std[[0, 2]].mean()
        mean[[0, 2]] = 0.0
        return Normalizer(mean, std)

    def normalize(self, x: np.ndarray) -> np.ndarray:
        return ((x - self.mean) / self.std).astype(np.float32)

    def denormalize(self, z: np.ndarray) -> np.ndarray:
        return (z * self.std + self.mean).astype(np.float32)

    def save(self, path: str | Path) -> None:
        np.savez(path, mean=self.mean, std=self.std)

    @staticmethod
    def load(path: str | Path) -> Normalizer:
        with np.load(path) as f:
            return Normalizer(f["mean"].astype(np.float32), f["std"].astype(np.float32))
