"""Causal foot locking: a planted foot stays where it was put down (numpy, torch-free).

Generated feet slide: the pose is right to a few centimetres, but a few centimetres per frame
on a foot that should stand still is what people see first. :class:`FootLock` runs after the
generator, frame by frame, in the world frame, the same way in the live runtime
(:class:`models.inference.StreamingGenerator`) and in ``dancingbox eval``'s runtime rows:

* a leg is **planted** while the generator's contact feature says its ankle or toe touches the
  ground (features 135:139, :data:`models.skeleton.FOOT_JOINTS` order);
* when a leg becomes planted, its ankle is pinned where it is shown now (so nothing jumps);
  while planted, two-bone IK (:func:`two_bone_ik`: hip and knee, the foot keeping its world
  orientation) holds the ankle on the pin;
* the pin lets go when the generated ankle has moved more than ``release_m`` away from it (the
  body was carried off: a leg must not stretch) or when contact ends; the correction then
  fades with ``fade`` per frame, so the foot eases back to the generated motion.

Shapes: root (3,), local rotations (22, 3, 3) (:mod:`models.skeleton` convention: joint 0 is
the pelvis' world rotation), contacts (4,) bool in FOOT_JOINTS order.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.geometry import axis_angle_to_matrix
from models.skeleton import CANONICAL

#: (hip, knee, ankle, toe) joint indices of the left and the right leg.
LEGS: tuple[tuple[int, int, int, int], ...] = ((1, 4, 7, 10), (2, 5, 8, 11))
_EPS = 1e-9


def _rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """(3, 3) smallest rotation taking direction a (3,) to direction b (3,)."""
    a = a / max(np.linalg.norm(a), _EPS)
    b = b / max(np.linalg.norm(b), _EPS)
    axis = np.cross(a, b)
    s = np.linalg.norm(axis)
    angle = np.arctan2(s, float(np.dot(a, b)))
    if s < 1e-12:
        return np.eye(3)
    return axis_angle_to_matrix(axis / s * angle)


def two_bone_ik(local: np.ndarray, root: np.ndarray, leg: tuple[int, int, int, int],
                target: np.ndarray) -> np.ndarray:
    """Local rotations (22, 3, 3) with the leg's hip and knee turned so its ankle reaches
    ``target`` (3,) world (as near as the leg's length allows), bending in the leg's current
    plane; the ankle keeps its world orientation, so the toe follows rigidly."""
    hip, knee, ankle, _ = leg
    pos, glob = CANONICAL.fk(local[None], root[None])
    pos, glob = pos[0], glob[0]
    a, b, c = pos[hip], pos[knee], pos[ankle]
    l_ab, l_bc = np.linalg.norm(b - a), np.linalg.norm(c - b)
    l_at = np.clip(np.linalg.norm(target - a), 1e-4, l_ab + l_bc - 1e-4)

    def angle(u: np.ndarray, v: np.ndarray) -> float:
        cos = np.dot(u, v) / max(np.linalg.norm(u) * np.linalg.norm(v), _EPS)
        return float(np.arccos(np.clip(cos, -1.0, 1.0)))

    # law of cosines: the hip and knee angles that give the hip-ankle distance l_at
    hip0, knee0 = angle(c - a, b - a), angle(a - b, c - b)
    hip1 = np.arccos(np.clip((l_bc**2 - l_ab**2 - l_at**2) / (-2 * l_ab * l_at), -1, 1))
    knee1 = np.arccos(np.clip((l_at**2 - l_ab**2 - l_bc**2) / (-2 * l_ab * l_bc), -1, 1))
    normal = np.cross(c - a, b - a)
    if np.linalg.norm(normal) < 1e-8:  # a straight leg: bend forward, about the hip's x axis
        normal = glob[hip][:, 0]
    normal = normal / np.linalg.norm(normal)
    r_hip = axis_angle_to_matrix(normal * (hip1 - hip0))
    r_knee = axis_angle_to_matrix(normal * (knee1 - knee0))
    g_hip = r_hip @ glob[hip]
    g_knee = r_knee @ r_hip @ glob[knee]
    # then swing the whole leg about the hip so the ankle points at the target
    c_new = a + r_hip @ (b - a) + r_knee @ r_hip @ (c - b)
    swing = _rotation_between(c_new - a, target - a)
    g_hip, g_knee = swing @ g_hip, swing @ g_knee
    out = np.array(local, dtype=np.float64, copy=True)
    parent = CANONICAL.parents[hip]
    out[hip] = glob[parent].T @ g_hip
    out[knee] = g_hip.T @ g_knee
    out[ankle] = g_knee.T @ glob[ankle]  # the foot keeps its world orientation
    return out


@dataclass
class FootLock:
    """Causal foot locking state for one stream (see the module docstring)."""

    release_m: float = 0.12  # pin released when the generated ankle is this far from it: a
    # planted foot the body has carried further than a short step must follow the body
    fade: float = 0.6  # correction kept per frame after a release (0.6: 90 % gone in 5
    # frames, 0.25 s at 20 fps; a snap back would be a jerk spike)
    min_offset_m: float = 1e-3  # corrections smaller than this are not worth an IK solve
    pins: list[np.ndarray | None] = field(default_factory=lambda: [None, None])
    offsets: list[np.ndarray] = field(default_factory=lambda: [np.zeros(3), np.zeros(3)])

    def reset(self) -> None:
        self.pins = [None, None]
        self.offsets = [np.zeros(3), np.zeros(3)]

    def step(self, root: np.ndarray, local: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """One frame: root (3,) world, local (22, 3, 3), contacts (4,) bool -> locked local
        rotations (22, 3, 3)."""
        pos = CANONICAL.fk(np.asarray(local, np.float64)[None],
                           np.asarray(root, np.float64)[None])[0][0]
        out = np.array(local, dtype=np.float64, copy=True)
        for i, leg in enumerate(LEGS):
            ankle = pos[leg[2]]
            planted = bool(contacts[2 * i] or contacts[2 * i + 1])
            shown = ankle + self.offsets[i]
            if planted and self.pins[i] is None:
                self.pins[i] = shown.copy()  # put down where it is shown: no jump
            pin = self.pins[i]
            if pin is not None and (not planted or np.linalg.norm(pin - ankle) > self.release_m):
                self.pins[i] = pin = None
            desired = pin if pin is not None else ankle + self.fade * self.offsets[i]
            self.offsets[i] = desired - ankle
            if np.linalg.norm(self.offsets[i]) > self.min_offset_m:
                out = two_bone_ik(out, np.asarray(root, np.float64), leg, desired)
        return out

    def run(self, root: np.ndarray, local: np.ndarray, contacts: np.ndarray) -> np.ndarray:
        """A whole motion frame by frame: root (T, 3), local (T, 22, 3, 3), contacts (T, 4)
        -> locked local rotations (T, 22, 3, 3)."""
        return np.stack([self.step(r, q, c) for r, q, c in zip(root, local, contacts,
                                                               strict=True)])
