"""Editing generated motion: playback speed and one joint's rotation at one moment.

A motion here is ``root`` (T, 3) world metres and ``rotations`` (T, 22, 4) local unit
quaternions (w, x, y, z) of the canonical skeleton (:mod:`models.skeleton`), at a fixed frame
rate; positions follow by FK (:func:`motion_positions`).

* :func:`change_speed`: ``factor`` 2 plays twice as fast (half the frames at the same frame
  rate), 0.5 half as fast. The motion is resampled in time: frame i of the result shows the
  original at time ``i * factor`` frames, rotations slerped and the root lerped between the
  two original frames around it. The first pose is kept; the result ends at the last output
  frame that falls within the original (``T' = floor((T - 1) / factor) + 1``).
* :func:`edit_joint`: turn one joint by a rotation vector (degrees, about its *parent's* axes,
  which at the T-pose rest are the world axes: +X the character's left, +Y up, +Z forward)
  at one moment, blended in and out over ``width_s`` on each side with a raised cosine, so
  the edit has no jump; ``L' = R(w(t) * r) @ L``.
* :func:`parse_edit`: ``JOINT@SECONDS=RX,RY,RZ`` (e.g. ``left_elbow@1.5=0,0,-40``).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.geometry import axis_angle_to_matrix, matrix_to_quat, quat_slerp, quat_to_matrix
from models.skeleton import CANONICAL, JOINT_NAMES, NUM_JOINTS

MIN_SPEED, MAX_SPEED = 0.1, 10.0


def _check(root: np.ndarray, rotations: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    root = np.asarray(root, np.float64)
    rot = np.asarray(rotations, np.float64)
    if root.ndim != 2 or root.shape[1] != 3 or rot.shape != (len(root), NUM_JOINTS, 4):
        raise ValueError(f"motion: root {root.shape}, rotations {rot.shape}; expected (T, 3) "
                         f"and (T, {NUM_JOINTS}, 4)")
    if len(root) == 0:
        raise ValueError("motion: no frames")
    if not (np.isfinite(root).all() and np.isfinite(rot).all()):
        bad = int(np.flatnonzero(~(np.isfinite(root).all(1) & np.isfinite(rot).all((1, 2))))[0])
        raise ValueError(f"motion: frame {bad} is not finite (NaN or inf)")
    return root, rot


def change_speed(root: np.ndarray, rotations: np.ndarray,
                 factor: float) -> tuple[np.ndarray, np.ndarray]:
    """Resample a motion to play ``factor`` times as fast at the same frame rate.

    root (T, 3), rotations (T, 22, 4) -> root (T', 3), rotations (T', 22, 4) with
    ``T' = floor((T - 1) / factor) + 1``; output frame i is the original at ``i * factor``.
    """
    root, rot = _check(root, rotations)
    if not MIN_SPEED <= factor <= MAX_SPEED:
        raise ValueError(f"speed {factor:g}: expected {MIN_SPEED:g} to {MAX_SPEED:g}")
    n = len(root)
    t_out = int(np.floor((n - 1) / factor + 1e-9)) + 1
    src = np.minimum(np.arange(t_out) * factor, n - 1)  # (T',) source frame of each output
    i0 = np.minimum(np.floor(src).astype(int), max(n - 2, 0))
    i1 = np.minimum(i0 + 1, n - 1)
    a = src - i0  # (T',) in [0, 1]
    new_root = root[i0] + a[:, None] * (root[i1] - root[i0])
    new_rot = quat_slerp(rot[i0], rot[i1], np.broadcast_to(a[:, None], (t_out, NUM_JOINTS)))
    return new_root, new_rot


@dataclass(frozen=True)
class JointEdit:
    """Turn ``joint`` by ``rotvec_deg`` (3,) about its parent's axes at ``time_s``."""

    joint: int
    time_s: float
    rotvec_deg: tuple[float, float, float]
    width_s: float = 0.5


def parse_edit(text: str, width_s: float = 0.5) -> JointEdit:
    """``JOINT@SECONDS=RX,RY,RZ`` -> JointEdit; ValueError naming the bad part."""
    name, at, rest = text.partition("@")
    when, eq, vec = rest.partition("=")
    if not (at and eq):
        raise ValueError(f"edit {text!r}: expected JOINT@SECONDS=RX,RY,RZ, "
                         "e.g. left_elbow@1.5=0,0,-40")
    joint = CANONICAL.index(name.strip())
    try:
        t = float(when)
        values = tuple(float(v) for v in vec.split(","))
    except ValueError:
        raise ValueError(f"edit {text!r}: SECONDS and RX,RY,RZ must be numbers") from None
    if len(values) != 3 or not all(np.isfinite((t, *values))) or t < 0:
        raise ValueError(f"edit {text!r}: expected a time >= 0 and three finite degrees")
    return JointEdit(joint, t, (values[0], values[1], values[2]), width_s)


def edit_joint(rotations: np.ndarray, edit: JointEdit, fps: float) -> np.ndarray:
    """Apply ``edit`` to rotations (T, 22, 4) at ``fps``; returns a new (T, 22, 4)."""
    rot = np.array(rotations, np.float64)
    t = np.arange(len(rot)) / fps
    if not 0 <= edit.time_s <= t[-1] + 0.5 / fps:
        raise ValueError(f"edit of {JOINT_NAMES[edit.joint]} at {edit.time_s:g} s: the motion "
                         f"lasts {t[-1]:.2f} s")
    u = np.clip(np.abs(t - edit.time_s) / max(edit.width_s, 1e-6), 0.0, 1.0)
    w = 0.5 * (1.0 + np.cos(np.pi * u))  # (T,) 1 at the moment, 0 beyond width_s
    turn = axis_angle_to_matrix(w[:, None] * np.radians(edit.rotvec_deg))  # (T, 3, 3)
    rot[:, edit.joint] = matrix_to_quat(turn @ quat_to_matrix(rot[:, edit.joint]))
    return rot


def motion_positions(root: np.ndarray, rotations: np.ndarray) -> np.ndarray:
    """(T, 22, 3) world joint positions by the canonical FK."""
    return CANONICAL.fk(quat_to_matrix(rotations), root)[0]
