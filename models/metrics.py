"""Motion quality metrics shared by ``dancingbox eval``, distillation and benchmarks (numpy).

Shapes: positions (T, 22, 3) world metres at ``fps``; corners (T, K, 8, 3); valid (T, K).
"""

from __future__ import annotations

import numpy as np

from models.geometry import corners_to_box
from models.guidance import coverage
from models.skeleton import FOOT_JOINTS

FPS = 20.0


def center_distance(positions: np.ndarray, corners: np.ndarray, valid: np.ndarray) -> float:
    """Mean distance (m) from each valid box centre to its nearest joint."""
    center = corners_to_box(corners)[0]  # (T, K, 3)
    d = np.linalg.norm(positions[:, None] - center[:, :, None], axis=-1).min(-1)  # (T, K)
    return float(d[valid].mean()) if valid.any() else float("nan")


def mpjpe(pred: np.ndarray, gt: np.ndarray) -> float:
    """Mean per-joint position error (m), no alignment."""
    return float(np.linalg.norm(pred - gt, axis=-1).mean())


def foot_skate(positions: np.ndarray, fps: float = FPS, window: int = 5,
               speed_m_s: float = 0.5, height_m: float = 0.05) -> float:
    """Share of frames in which a foot joint moves faster than ``speed_m_s`` while staying
    lower than ``height_m``, over ``window``-frame windows (displacement across the window)."""
    feet = positions[:, list(FOOT_JOINTS)]  # (T, 4, 3)
    n = len(feet) - window + 1
    if n <= 0:
        return float("nan")
    disp = np.linalg.norm(feet[window - 1:] - feet[:n], axis=-1)  # (n, 4)
    speed = disp / ((window - 1) / fps)
    low = np.stack([feet[i:i + window, :, 1].max(0) for i in range(n)]) < height_m
    return float(np.any((speed > speed_m_s) & low, axis=1).mean())


def jitter(positions: np.ndarray, fps: float = FPS) -> float:
    """Mean joint jerk magnitude (m/s^3): third finite difference times fps^3."""
    if len(positions) < 4:
        return float("nan")
    jerk = np.diff(positions, n=3, axis=0) * fps**3
    return float(np.linalg.norm(jerk, axis=-1).mean())


def motion_metrics(pred: np.ndarray, gt: np.ndarray, corners: np.ndarray,
                   valid: np.ndarray) -> dict[str, float]:
    """All figures of one window (pred and gt positions (T, 22, 3))."""
    return {
        "coverage": coverage(pred, corners, valid),
        "center_dist_m": center_distance(pred, corners, valid),
        "mpjpe_m": mpjpe(pred, gt),
        "foot_skate": foot_skate(pred),
        "foot_skate_gt": foot_skate(gt),
        "jitter": jitter(pred),
        "jitter_gt": jitter(gt),
    }
