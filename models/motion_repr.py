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
window's anchor sits at the origin (:func:`box_anchor_xz`: the boxes' centroid at the first
frame with a box; the root plus noise when there are no boxes). Models trained with
``"frame": "heading"`` in their ``teacher.json`` (session 4 on) also turn the window about +Y
so the boxes' principal horizontal axis at that frame lies along +X (:func:`box_heading`):
heading then need not be read from the boxes' absolute orientation, only its two-way
ambiguity. :class:`WindowFrame` maps between the world and the window frame.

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


def box_heading(corners: np.ndarray, valid: np.ndarray) -> float:
    """Heading angle (radians, about +Y) of the boxes' principal horizontal axis at the first
    frame with a valid box: the major axis of the x/z scatter of that frame's corners,
    ``0.5 atan2(2 c_xz, c_xx - c_zz)`` in (-pi/2, pi/2]; 0 when no frame has a box or the
    scatter is round. For a body that is the shoulder line (6 boxes: the arm boxes either
    side; 1 box: its width). corners (T, K, 8, 3), valid (T, K) bool."""
    has = np.asarray(valid).any(axis=1)
    if not has.any():
        return 0.0
    f = int(np.argmax(has))
    pts = np.asarray(corners[f], np.float64)[np.asarray(valid[f])].reshape(-1, 3)[:, [0, 2]]
    d = pts - pts.mean(axis=0)
    cxx, czz, cxz = (d[:, 0] ** 2).mean(), (d[:, 1] ** 2).mean(), (d[:, 0] * d[:, 1]).mean()
    if abs(cxx - czz) + abs(cxz) < 1e-9:
        return 0.0
    # the angle a of the major axis (cos a, sin a) in (x, z); a rotation by +theta about +Y
    # maps x to (cos theta, -sin theta) in (x, z), so the heading is theta = -a
    return float(-0.5 * np.arctan2(2.0 * cxz, cxx - czz))


def yaw_matrix(angle: float) -> np.ndarray:
    """(3, 3) rotation by ``angle`` radians about +Y (right-handed: +X turns towards -Z)."""
    c, s = np.cos(angle), np.sin(angle)
    return np.array([[c, 0.0, s], [0.0, 1.0, 0.0], [-s, 0.0, c]])


@dataclass(frozen=True)
class WindowFrame:
    """The window frame of one window: ``p_window = R_y(-yaw) (p_world - (x, 0, z))``.

    shift (3,) = (anchor x, 0, anchor z), world metres; yaw: radians about +Y (0 for models
    trained without heading)."""

    shift: np.ndarray
    yaw: float = 0.0

    @staticmethod
    def from_boxes(corners: np.ndarray, valid: np.ndarray, heading: bool,
                   fallback_xz: np.ndarray | None = None) -> WindowFrame:
        """The frame the boxes define (anchor, and heading when ``heading``); with no valid
        box, ``fallback_xz`` (or the origin) and no turn. corners (T, K, 8, 3), valid (T, K)."""
        a = box_anchor_xz(corners, valid)
        if a is None:
            a = np.zeros(2) if fallback_xz is None else np.asarray(fallback_xz, np.float64)
            return WindowFrame(np.array([a[0], 0.0, a[1]]), 0.0)
        return WindowFrame(np.array([a[0], 0.0, a[1]]),
                           box_heading(corners, valid) if heading else 0.0)

    def flipped(self) -> WindowFrame:
        """The same frame turned by pi: the body's other facing (:mod:`models.sides`)."""
        return WindowFrame(self.shift, float(np.angle(np.exp(1j * (self.yaw + np.pi)))))

    @property
    def window_from_world(self) -> np.ndarray:
        """(3, 3) rotation part of world -> window."""
        return yaw_matrix(-self.yaw)

    def points_to_window(self, p: np.ndarray) -> np.ndarray:
        """World points (..., 3) -> window frame (..., 3)."""
        return (np.asarray(p, np.float64) - self.shift) @ self.window_from_world.T

    def points_to_world(self, p: np.ndarray) -> np.ndarray:
        """Window-frame points (..., 3) -> world (..., 3)."""
        return np.asarray(p, np.float64) @ self.window_from_world + self.shift

    def corners_to_window(self, corners: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """World box corners (T, K, 8, 3) -> window frame, float32; invalid slots stay as
        they are (zeros)."""
        out = np.where(np.asarray(valid)[..., None, None], self.points_to_window(corners),
                       corners)
        return out.astype(np.float32)

    def features_to_window(self, x: np.ndarray) -> np.ndarray:
        """World-frame features (..., 139) -> window frame: root moved and turned, the
        pelvis' world rotation turned; local rotations and contacts unchanged."""
        return _turn_features(x, self.window_from_world, -self.shift @ self.window_from_world.T)

    def features_to_world(self, x: np.ndarray) -> np.ndarray:
        """Window-frame features (..., 139) -> world frame (inverse of
        :meth:`features_to_window`)."""
        return _turn_features(x, self.window_from_world.T, self.shift)


def _turn_features(x: np.ndarray, r: np.ndarray, t: np.ndarray) -> np.ndarray:
    """Features (..., 139) under the rigid map ``p -> r p + t`` (r a turn about +Y, t (3,))."""
    out = np.array(x, dtype=np.float32, copy=True)
    f = out.astype(np.float64)
    out[..., 0:3] = f[..., 0:3] @ r.T + t
    # the pelvis 6D is the first two columns of its world rotation: both turn with the world
    out[..., 3:6] = f[..., 3:6] @ r.T
    out[..., 6:9] = f[..., 6:9] @ r.T
    return out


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
