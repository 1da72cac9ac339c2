"""Tiny mocap fixtures the distill tests write themselves (no ../shared needed).

* :func:`canonical_motion`: a smooth canonical motion whose limbs bend as hinges (knees and
  ankles about X, elbows about -/+Y), spine/neck/collars swing without twist and leaves stay
  straight: exactly what the "motion" correction's references assume, so it is recovered.
* :data:`TEST_SKELETON` / :data:`TEST_MAP`: the canonical hierarchy with other joint names,
  other proportions (legs longer, arms shorter) written in centimetres.
* :func:`odd_rig`: the same motion on a rig whose rest pose is no pose (every joint frame
  turned by a random constant rotation, like Bandai-Namco's bones-along-X rig).
* :func:`deepmimic_json`: a DeepMimic-format motion with irregular frame durations.
"""

from __future__ import annotations

import io
import json
import tarfile
from pathlib import Path

import numpy as np

from distill.joint_maps import JointMap, Point
from models import geometry as g
from models.skeleton import CANONICAL, JOINT_NAMES, PARENTS, Skeleton


def _about(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    axis = np.asarray(axis, float) / np.linalg.norm(axis)
    return g.axis_angle_to_matrix(np.asarray(angle)[..., None] * axis)


def canonical_motion(t: int = 40, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """(local_rot (T, 22, 3, 3), root (T, 3) metres) on the canonical skeleton."""
    rng = np.random.default_rng(seed)
    s = np.linspace(0, 2 * np.pi, t)
    ph = rng.uniform(0, 2 * np.pi, 32)
    loc = np.broadcast_to(np.eye(3), (t, 22, 3, 3)).copy()

    def wave(i: int, lo: float, hi: float) -> np.ndarray:
        return lo + (hi - lo) * 0.5 * (1 + np.sin(s + ph[i]))

    loc[:, 0] = g.axis_angle_to_matrix(np.stack([wave(0, -.3, .3), wave(1, -1, 1),
                                                 wave(2, -.2, .2)], -1))
    for k, j in enumerate((1, 2, 16, 17)):  # hips and shoulders: free 3-DoF
        loc[:, j] = g.axis_angle_to_matrix(np.stack([wave(3 + 3 * k, -.6, .6),
                                                     wave(4 + 3 * k, -.5, .5),
                                                     wave(5 + 3 * k, -.6, .6)], -1))
    loc[:, 4] = _about([1, 0, 0], wave(16, 0.3, 1.4))  # knees flex the shin backwards
    loc[:, 5] = _about([1, 0, 0], wave(17, 0.3, 1.4))
    loc[:, 7] = _about([1, 0, 0], wave(18, -.4, .4))  # ankles
    loc[:, 8] = _about([1, 0, 0], wave(19, -.4, .4))
    loc[:, 18] = _about([0, -1, 0], wave(20, 0.3, 1.6))  # elbows swing the forearm forwards
    loc[:, 19] = _about([0, 1, 0], wave(21, 0.3, 1.6))
    for k, j in enumerate((3, 6, 9, 12)):  # spine and neck: swing about X (normal to bone)
        loc[:, j] = _about([1, 0, 0], wave(22 + k, -.25, .25))
    for k, j in enumerate((13, 14)):  # collars: swing about an axis normal to the bone
        loc[:, j] = _about(np.cross(CANONICAL.offsets[16 + k], [0, 1, 0]), wave(26 + k, -.2, .2))
    root = np.stack([wave(28, -.5, .5), wave(29, .85, .95), np.linspace(0, 2, t)], -1)
    return loc, root


TEST_NAMES = tuple(f"J_{n.title().replace('_', '')}" for n in JOINT_NAMES)
_STRETCH = np.ones(22)
_STRETCH[[4, 5, 7, 8]] = 1.15  # longer legs
_STRETCH[[18, 19, 20, 21]] = 0.9  # shorter arms
TEST_SKELETON = Skeleton(TEST_NAMES, PARENTS, CANONICAL.offsets * _STRETCH[:, None] * 1.1)
TEST_MAP = JointMap("testrig", {n: Point(t) for n, t in zip(JOINT_NAMES, TEST_NAMES,
                                                            strict=True)}, "rest", "CC0")
RENAMED_CANONICAL = Skeleton(TEST_NAMES, PARENTS, CANONICAL.offsets * 1.1)


def odd_rig(loc: np.ndarray, seed: int = 1) -> tuple[Skeleton, np.ndarray, np.ndarray]:
    """Put a canonical motion on a rig with random constant frame offsets Q_j.

    World rotations W_j = G_j @ Q_j, offsets Q_parent^T @ offset, so positions are unchanged;
    returns (skeleton, local_rot (T, 22, 3, 3), Q (22, 3, 3))."""
    q = g.random_rotation(np.random.default_rng(seed), (22,))
    par = np.array([max(p, 0) for p in PARENTS])
    off = np.einsum("jki,jk->ji", q[par], CANONICAL.offsets)  # Q_parent^T @ offset
    off[0] = 0.0
    sk = Skeleton(tuple(f"odd{j}" for j in range(22)), PARENTS, off)
    new = np.swapaxes(q[par], -1, -2)[None] @ loc @ q[None]
    new[:, 0] = loc[:, 0] @ q[0]
    return sk, new, q


def deepmimic_json(t: int = 12, seed: int = 0) -> tuple[str, np.ndarray]:
    """A DeepMimic motion text and its frame durations (irregular, last one 0)."""
    rng = np.random.default_rng(seed)
    dur = rng.choice([1 / 30, 1 / 60, 1 / 24], size=t)
    dur[-1] = 0.0
    frames = []
    for k in range(t):
        row = [float(dur[k]), 0.1 * k, 0.85, 0.0]
        for n in (4, 4, 4, 4, 1, 4, 4, 1, 4, 1, 4, 4, 1):  # root quat, then the 12 joints
            if n == 4:
                q = g.matrix_to_quat(g.axis_angle_to_matrix(rng.normal(scale=0.3, size=3)))
                row += q.tolist()
            else:
                row.append(float(rng.uniform(-1.0, -0.1)))
        frames.append(row)
    return json.dumps({"Loop": "none", "Frames": frames}), dur


def bvh_text(skeleton: Skeleton, loc: np.ndarray, root: np.ndarray, fps: float = 30.0,
             order: str = "YXZ") -> str:
    """BVH in centimetres with the project's writer."""
    from models.bvh import write_bvh

    buf = io.StringIO()
    write_bvh(buf, loc, root, fps, skeleton=skeleton, units="cm", order=order)
    return buf.getvalue()


def write_archive(path: Path, files: dict[str, bytes]) -> Path:
    """A .tar.xz holding ``files`` (name -> bytes), in the given order."""
    with tarfile.open(path, "w:xz") as tf:
        for name, data in files.items():
            info = tarfile.TarInfo(name)
            info.size = len(data)
            tf.addfile(info, io.BytesIO(data))
    return path
