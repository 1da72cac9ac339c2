"""Time resampling of canonical motion: any timestamps -> a fixed rate (20 fps for the data).

Rotations are interpolated with :func:`models.geometry.quat_slerp` (shorter arc), the root
linearly. Source timestamps may be irregular (DeepMimic stores a duration per frame); output
frame k is at ``times[0] + k / fps`` for every k that falls inside the clip.
"""

from __future__ import annotations

import numpy as np

from models.geometry import quat_slerp

#: The dataset's frame rate (HumanML3D's; the generator works at this rate).
DATA_FPS = 20.0


def resample(
    quat: np.ndarray, root: np.ndarray, times: np.ndarray, fps: float = DATA_FPS
) -> tuple[np.ndarray, np.ndarray]:
    """Resample a motion to ``fps``.

    quat: (T, J, 4) local rotations (w, x, y, z); root: (T, 3); times: (T,) seconds, strictly
    increasing, T >= 2. Returns quat (T', J, 4) and root (T', 3) with
    T' = floor((times[-1] - times[0]) * fps) + 1.
    """
    quat = np.asarray(quat, dtype=np.float64)
    root = np.asarray(root, dtype=np.float64)
    times = np.asarray(times, dtype=np.float64)
    if len(times) < 2 or quat.shape[0] != len(times) or root.shape != (len(times), 3):
        raise ValueError(f"resample: quat {quat.shape}, root {root.shape}, times {times.shape} "
                         "must share T >= 2 frames")
    if not np.all(np.diff(times) > 0):
        raise ValueError("resample: times must be strictly increasing")
    if fps <= 0:
        raise ValueError(f"resample: fps must be positive, got {fps}")
    n = int(np.floor((times[-1] - times[0]) * fps + 1e-6)) + 1
    t_out = times[0] + np.arange(n) / fps
    i = np.clip(np.searchsorted(times, t_out, side="right") - 1, 0, len(times) - 2)
    a = np.clip((t_out - times[i]) / (times[i + 1] - times[i]), 0.0, 1.0)  # (T',)
    q = quat_slerp(quat[i], quat[i + 1], a[:, None])  # (T', J, 4)
    r = root[i] + a[:, None] * (root[i + 1] - root[i])
    return q, r
