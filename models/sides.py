"""Left and right parts: which way a body faces, from the names a user gave the parts.

A heading-framed generator (:class:`models.motion_repr.WindowFrame` with ``heading``) sees
boxes whose principal horizontal axis is turned onto +X, so it must still tell facing +Z from
facing -Z; from box geometry alone it often cannot (a standing puppet is nearly front-back
symmetric: session 4 measured 33-59 % of val windows generated facing backwards). The user's
clicks name the parts (``arm_l``, ``left leg``, ``R_hand``...), and a left and a right part
settle it: the runtime and ``dancingbox eval`` sample both facings of the window (the frame
and the frame turned by pi, one batch of two) and keep the one whose body's left side holds
the left boxes (:func:`side_agreement`). Without a named side, the single frame is used.

Convention: +1 left, -1 right, 0 unknown; the body's left is the skeleton's ``left_*`` side
(:mod:`models.skeleton`).
"""

from __future__ import annotations

import re
from collections.abc import Sequence

import numpy as np

LEFT, RIGHT, UNKNOWN = 1, -1, 0
_LEFT_WORDS = {"l", "left", "lft"}
_RIGHT_WORDS = {"r", "right", "rgt", "rt"}
_LEFT_HIP, _RIGHT_HIP, _PELVIS = 1, 2, 0


def side_of(name: str) -> int:
    """+1 for a left part, -1 for a right one, 0 when the name says neither: ``arm_l``,
    ``l_arm``, ``left arm``, ``LeftArm`` and ``arm.L`` are left; ``hand_r``, ``RightLeg`` right;
    ``head``, ``lamp`` unknown. Words are split at ``_ - . space`` and lower/upper-case joins."""
    words = re.sub(r"([a-z])([A-Z])", r"\1 \2", str(name))
    tokens = {t for t in re.split(r"[\s_.\-]+", words.lower()) if t}
    left, right = bool(tokens & _LEFT_WORDS), bool(tokens & _RIGHT_WORDS)
    return LEFT if left and not right else RIGHT if right and not left else UNKNOWN


def sides_of(names: Sequence[str]) -> np.ndarray:
    """(K,) int8 sides of part names (:func:`side_of`)."""
    return np.array([side_of(n) for n in names], dtype=np.int8)


def has_sides(sides: np.ndarray | None, valid: np.ndarray) -> bool:
    """Whether any valid box of (T, K) ``valid`` has a known side."""
    if sides is None:
        return False
    s = np.asarray(sides)[: valid.shape[-1]]
    return bool(np.any((s != 0)[None, : len(s)] & np.asarray(valid)[..., : len(s)]))


def side_agreement(positions: np.ndarray, corners: np.ndarray, valid: np.ndarray,
                   sides: np.ndarray) -> float:
    """How far the named boxes lie on the body's own side (metres, summed over boxes; > 0 when
    left boxes are left of the body and right boxes right). positions (T, 22, 3), corners
    (T, K, 8, 3), valid (T, K) bool, sides (K,) in {-1, 0, 1}; all in one frame."""
    k = corners.shape[1]
    s = np.zeros(k)
    s[: min(k, len(sides))] = np.asarray(sides, np.float64)[:k]
    left = positions[:, _LEFT_HIP] - positions[:, _RIGHT_HIP]  # (T, 3) the body's left
    left[:, 1] = 0.0
    left /= np.maximum(np.linalg.norm(left, axis=-1, keepdims=True), 1e-9)
    rel = corners.mean(axis=2) - positions[:, None, _PELVIS]  # (T, K, 3) box centres
    lateral = np.einsum("tkd,td->tk", rel, left)  # (T, K) + on the body's left
    w = valid * (s != 0)[None]
    return float((lateral * s[None] * w).sum() / max(w.sum(), 1) * max((s != 0).sum(), 1))


def pick_facing(positions: np.ndarray, corners: np.ndarray, valid: np.ndarray,
                sides: np.ndarray) -> int:
    """Which of two candidate facings to keep: 0 or 1. positions (2, T, 22, 3) and corners
    (2, T, K, 8, 3) each in its own window frame, valid (T, K), sides (K,); the second wins
    only when its sides agree strictly better (:func:`side_agreement`)."""
    return int(side_agreement(positions[1], corners[1], valid, sides)
               > side_agreement(positions[0], corners[0], valid, sides))
