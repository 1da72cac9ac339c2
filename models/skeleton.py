"""The project's one skeleton / forward-kinematics module.

:class:`Skeleton` describes any joint hierarchy (names, parents, rest offsets); its ``fk``
(numpy) and ``fk_torch`` (torch) compute world joint positions from local rotations. The
**canonical skeleton** :data:`CANONICAL` is the 22-joint HumanML3D order used everywhere in
dancingbox (data, generator, runtime, publishers):

====  ==============  ======  ====  ==============  ======
 idx  joint           parent   idx  joint           parent
====  ==============  ======  ====  ==============  ======
   0  pelvis          -          11  right_foot      8
   1  left_hip        0          12  neck            9
   2  right_hip       0          13  left_collar     9
   3  spine1          0          14  right_collar    9
   4  left_knee       1          15  head            12
   5  right_knee      2          16  left_shoulder   13
   6  spine2          3          17  right_shoulder  14
   7  left_ankle      4          18  left_elbow      16
   8  right_ankle     5          19  right_elbow     17
   9  spine3          6          20  left_wrist      18
  10  left_foot       7          21  right_wrist     19
====  ==============  ======  ====  ==============  ======

Rest pose: a T-pose in metres (world frame of :mod:`models.geometry`: +Y up, facing +Z, left
hip at +X), legs straight, arms horizontal along +/-X. With the pelvis at
:data:`REST_PELVIS_HEIGHT` the feet (toe joints) touch y = 0.

Local rotations are rotations of each joint's frame relative to its parent's frame, *about the
rest pose*: identity rotations everywhere reproduce the rest pose. A joint's world rotation is
``G_j = G_parent(j) @ L_j`` and its position ``p_j = p_parent + G_parent(j) @ offset_j``; the root
(pelvis) has ``p_0 = root_translation`` and ``G_0 = L_0``.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING

import numpy as np

if TYPE_CHECKING:  # pragma: no cover
    import torch

JOINT_NAMES: tuple[str, ...] = (
    "pelvis", "left_hip", "right_hip", "spine1", "left_knee", "right_knee", "spine2",
    "left_ankle", "right_ankle", "spine3", "left_foot", "right_foot", "neck", "left_collar",
    "right_collar", "head", "left_shoulder", "right_shoulder", "left_elbow", "right_elbow",
    "left_wrist", "right_wrist",
)  # fmt: skip
PARENTS: tuple[int, ...] = (
    -1, 0, 0, 0, 1, 2, 3, 4, 5, 6, 7, 8, 9, 9, 9, 12, 13, 14, 16, 17, 18, 19,
)
NUM_JOINTS = 22

#: (22, 3) rest offsets of each joint from its parent, metres (proportions of an adult ~1.75 m).
REST_OFFSETS: np.ndarray = np.array(
    [
        [0.000, 0.000, 0.000],   # pelvis (root; placed by root_translation)
        [0.080, -0.080, 0.000],  # left_hip
        [-0.080, -0.080, 0.000], # right_hip
        [0.000, 0.110, -0.010],  # spine1
        [0.000, -0.390, 0.000],  # left_knee
        [0.000, -0.390, 0.000],  # right_knee
        [0.000, 0.135, 0.000],   # spine2
        [0.000, -0.400, -0.020], # left_ankle
        [0.000, -0.400, -0.020], # right_ankle
        [0.000, 0.055, 0.010],   # spine3
        [0.000, -0.070, 0.130],  # left_foot (toe base)
        [0.000, -0.070, 0.130],  # right_foot
        [0.000, 0.210, -0.020],  # neck
        [0.075, 0.125, -0.005],  # left_collar
        [-0.075, 0.125, -0.005], # right_collar
        [0.000, 0.095, 0.045],   # head
        [0.115, 0.035, -0.010],  # left_shoulder
        [-0.115, 0.035, -0.010], # right_shoulder
        [0.265, 0.000, 0.000],   # left_elbow
        [-0.265, 0.000, 0.000],  # right_elbow
        [0.250, 0.000, 0.000],   # left_wrist
        [-0.250, 0.000, 0.000],  # right_wrist
    ]
)  # fmt: skip

#: Pelvis height above the ground in the rest pose (feet at y = 0).
REST_PELVIS_HEIGHT: float = float(-(REST_OFFSETS[1, 1] + REST_OFFSETS[4, 1] + REST_OFFSETS[7, 1]
                                    + REST_OFFSETS[10, 1]))

#: Joint index groups used by losses and metrics.
FOOT_JOINTS: tuple[int, ...] = (7, 10, 8, 11)  # left ankle, left foot, right ankle, right foot
LEFT_RIGHT_PAIRS: tuple[tuple[int, int], ...] = (
    (1, 2), (4, 5), (7, 8), (10, 11), (13, 14), (16, 17), (18, 19), (20, 21),
)  # fmt: skip


@dataclass(frozen=True)
class Skeleton:
    """A joint hierarchy: names (J,), parents (J,) (-1 for the root, parents before children),
    rest offsets (J, 3) from each parent in its parent's frame, any length unit."""

    names: tuple[str, ...]
    parents: tuple[int, ...]
    offsets: np.ndarray

    def __post_init__(self) -> None:
        n = len(self.names)
        if len(self.parents) != n or np.shape(self.offsets) != (n, 3):
            raise ValueError(
                f"Skeleton: {n} names, {len(self.parents)} parents, "
                f"offsets {np.shape(self.offsets)}"
            )
        for j, p in enumerate(self.parents):
            if (j == 0) != (p == -1) or p >= j:
                raise ValueError(f"Skeleton: joint {j} ({self.names[j]}) has parent {p}; "
                                 "the root must be joint 0 and parents must precede children")

    @property
    def num_joints(self) -> int:
        return len(self.names)

    def index(self, name: str) -> int:
        """Index of a joint by name (ValueError naming the joint if absent)."""
        try:
            return self.names.index(name)
        except ValueError:
            raise ValueError(f"joint {name!r} not in skeleton ({', '.join(self.names)})") from None

    def children(self, j: int) -> list[int]:
        return [c for c, p in enumerate(self.parents) if p == j]

    def fk(
        self,
        local_rot: np.ndarray,
        root_translation: np.ndarray,
        offsets: np.ndarray | None = None,
    ) -> tuple[np.ndarray, np.ndarray]:
        """Forward kinematics in numpy.

        local_rot: (..., J, 3, 3) local rotation matrices; root_translation: (..., 3) world
        position of joint 0; offsets: optional (..., J, 3) per-frame offsets (e.g. BVH joints with
        position channels), default the rest offsets.
        Returns (world positions (..., J, 3), world rotations (..., J, 3, 3)).
        """
        local_rot = np.asarray(local_rot, dtype=np.float64)
        off = np.asarray(self.offsets if offsets is None else offsets, dtype=np.float64)
        off = np.broadcast_to(off, local_rot.shape[:-1])
        glob = np.empty_like(local_rot)
        pos = np.empty(local_rot.shape[:-1])
        glob[..., 0, :, :] = local_rot[..., 0, :, :]
        pos[..., 0, :] = root_translation
        for j in range(1, self.num_joints):
            p = self.parents[j]
            glob[..., j, :, :] = glob[..., p, :, :] @ local_rot[..., j, :, :]
            pos[..., j, :] = pos[..., p, :] + (glob[..., p, :, :] @ off[..., j, :, None])[..., 0]
        return pos, glob

    def fk_torch(
        self, local_rot: torch.Tensor, root_translation: torch.Tensor
    ) -> tuple[torch.Tensor, torch.Tensor]:
        """Forward kinematics in torch (differentiable). Same shapes as :meth:`fk`."""
        import torch

        off = torch.as_tensor(self.offsets, dtype=local_rot.dtype, device=local_rot.device)
        globs = [local_rot[..., 0, :, :]]
        poss = [root_translation]
        for j in range(1, self.num_joints):
            p = self.parents[j]
            globs.append(globs[p] @ local_rot[..., j, :, :])
            poss.append(poss[p] + (globs[p] @ off[j, :, None])[..., 0])
        return torch.stack(poss, dim=-2), torch.stack(globs, dim=-3)

    def rest_positions(self) -> np.ndarray:
        """(J, 3) joint positions of the rest pose with the root at the origin."""
        eye = np.broadcast_to(np.eye(3), (self.num_joints, 3, 3))
        return self.fk(eye, np.zeros(3))[0]

    def bone_lengths(self) -> np.ndarray:
        """(J,) length of each joint's offset (0 for the root)."""
        return np.linalg.norm(self.offsets, axis=-1)


CANONICAL = Skeleton(JOINT_NAMES, PARENTS, REST_OFFSETS)


def canonical_height() -> float:
    """Height of the canonical rest pose from the toes (y = 0) to the head joint, metres."""
    rest = CANONICAL.rest_positions()
    return float(rest[15, 1] - rest[10, 1])


def foot_contacts(positions: np.ndarray, fps: float, height_m: float = 0.05,
                  speed_m_s: float = 0.5) -> np.ndarray:
    """Foot contact labels from motion. positions: (T, 22, 3) world metres -> bool (T, 4).

    A foot joint (:data:`FOOT_JOINTS` order) is in contact when it is lower than ``height_m``
    and slower than ``speed_m_s`` (central difference; the last frame repeats).
    """
    feet = np.asarray(positions)[:, FOOT_JOINTS]  # (T, 4, 3)
    vel = np.zeros(feet.shape[:2])
    if len(feet) > 1:
        v = np.linalg.norm(np.diff(feet, axis=0), axis=-1) * fps
        vel[:-1] = v
        vel[-1] = v[-1]
    return (feet[..., 1] < height_m) & (vel < speed_m_s)
