"""Keyframe mode (the paper's application): key poses of the puppet -> in-between boxes.

The user marks key poses (``Keyframe`` control messages during a take, or frame indices of a
boxes file); each key is one box frame, corners (K, 8, 3) with valid (K,). Between two keys
every part's box moves along the SE(3) geodesic from its pose at one key to the next
(:func:`models.geometry.se3_interpolate`: the rotation slerped, the translation on the screw
motion), its half extents linearly. ``inbetween`` frames are inserted between each pair of keys,
so at the generator's 20 fps the number of in-betweens sets the playback speed: a segment
lasts ``(inbetween + 1) / 20`` s. A part invalid at one of two keys takes the valid key's box
in the half of the segment nearer to it and is invalid in the other half.

Box poses: ``world_from_box`` (4, 4) from :func:`models.geometry.corners_to_box` (centre,
axes) and back with :func:`models.geometry.box_to_corners`, in the boxes' own world frame.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models.geometry import box_to_corners, corners_to_box, make_transform, se3_interpolate

MAX_INBETWEEN = 400  # 20 s between two keys at 20 fps


def parse_int_list(text: str, what: str) -> list[int]:
    """``"0,40,80"`` -> [0, 40, 80]; ValueError naming ``what`` when malformed."""
    try:
        values = [int(v) for v in text.split(",") if v.strip()]
    except ValueError:
        raise ValueError(f"{what} {text!r}: expected integers separated by commas") from None
    if not values:
        raise ValueError(f"{what} {text!r}: empty")
    return values


def segment_lengths(inbetween: int | Sequence[int], segments: int) -> list[int]:
    """In-between counts per segment: one value for all, or one per segment."""
    counts = [int(inbetween)] * segments if isinstance(inbetween, int) else list(inbetween)
    if len(counts) == 1 and segments > 1:
        counts = counts * segments
    if len(counts) != segments:
        raise ValueError(f"inbetween: {len(counts)} values for {segments} segments between keys")
    bad = [c for c in counts if not 0 <= c <= MAX_INBETWEEN]
    if bad:
        raise ValueError(f"inbetween {bad[0]}: expected 0 to {MAX_INBETWEEN} frames")
    return counts


def interpolate_keys(key_corners: np.ndarray, key_valid: np.ndarray,
                     inbetween: int | Sequence[int]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Key boxes -> the full box sequence.

    key_corners (N, K, 8, 3) world metres, key_valid (N, K), N >= 2; inbetween: frames between
    each pair of keys (one int, or N - 1 of them). Returns corners (T, K, 8, 3) float32, valid
    (T, K) and key_frames (N,) (each key's index in the sequence; T = key_frames[-1] + 1).
    """
    kc = np.asarray(key_corners, np.float64)
    kv = np.asarray(key_valid, bool)
    if kc.ndim != 4 or kc.shape[2:] != (8, 3) or kv.shape != kc.shape[:2]:
        raise ValueError(f"keys: corners {kc.shape}, valid {kv.shape}; expected (N, K, 8, 3) "
                         "and (N, K)")
    if len(kc) < 2:
        raise ValueError(f"keyframe mode needs at least 2 keys, got {len(kc)}")
    kv = kv & np.isfinite(kc).all(axis=(2, 3))
    empty = np.flatnonzero(~kv.any(axis=1))
    if empty.size:
        raise ValueError(f"key {int(empty[0])} has no valid box (an occluded pose?)")
    counts = segment_lengths(inbetween, len(kc) - 1)
    key_frames = np.concatenate([[0], np.cumsum(np.array(counts) + 1)]).astype(int)
    t, k = key_frames[-1] + 1, kc.shape[1]
    corners = np.zeros((t, k, 8, 3))
    valid = np.zeros((t, k), bool)
    centre, axes, half = corners_to_box(np.nan_to_num(kc))  # (N, K, 3), (N, K, 3, 3), (N, K, 3)
    for i, m in enumerate(counts):
        f0 = key_frames[i]
        for s in range(m + 2 if i == len(counts) - 1 else m + 1):
            alpha = s / (m + 1)
            for p in range(k):
                a, b = kv[i, p], kv[i + 1, p]
                if a and b:
                    pose = se3_interpolate(make_transform(axes[i, p], centre[i, p]),
                                           make_transform(axes[i + 1, p], centre[i + 1, p]),
                                           alpha)
                    h = (1 - alpha) * half[i, p] + alpha * half[i + 1, p]
                    corners[f0 + s, p] = box_to_corners(pose[:3, 3], pose[:3, :3], h)
                    valid[f0 + s, p] = True
                elif a or b:
                    side = i if (a and alpha <= 0.5) else i + 1 if (b and alpha >= 0.5) else -1
                    if side >= 0:
                        corners[f0 + s, p] = kc[side, p]
                        valid[f0 + s, p] = True
    return corners.astype(np.float32), valid, key_frames


def keys_at(corners: np.ndarray, valid: np.ndarray,
            indices: Sequence[int]) -> tuple[np.ndarray, np.ndarray]:
    """The box frames at ``indices`` of a sequence: (N, K, 8, 3), (N, K); ValueError when an
    index is out of range."""
    n = len(corners)
    bad = [i for i in indices if not 0 <= i < n]
    if bad:
        raise ValueError(f"key frame {bad[0]} is outside the take's {n} box frames (0..{n - 1})")
    idx = np.asarray(indices, int)
    return np.asarray(corners)[idx], np.asarray(valid)[idx]
