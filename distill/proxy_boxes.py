"""Proxy boxes: turn skeleton motion into the motion of 1-8 oriented boxes.

This is what the capture front end produces from a puppet (a pen, a banana, a plush toy), so
the generator can learn boxes -> motion from mocap alone. Each box is rigidly carried by a
*group* of body parts (:data:`GROUPINGS`, drawn on the rest pose in
``distill/figures/proxy_groupings.png``):

* 1 box: ``whole`` body (a pen, a phone, a book);
* 2-4 boxes: ``upper_lower``; ``upper_legs`` / ``body_arms``; ``banana`` (upper body, lower
  body, two arms), ``core_arms_legs``;
* 5-6 boxes: ``core_limbs``; ``puppet`` (head, torso, two arms, two legs: a humanoid puppet);
* 7-8 boxes: upper/lower arm or thigh/shin splits: ``split_arms7``, ``split_legs7``,
  ``split_arms8``, ``split_legs8``.

Fitting (:func:`fit_boxes`, vectorised over frames and boxes): per frame, a least-squares rigid
fit (Kabsch on centred points, weighted: torso/head joints 1, limb joints 0.3) carries the
group's frame-0 configuration onto the current one; the group's joints at *every* frame,
taken into that moving frame, get one PCA box (:func:`models.geometry.pca_box`) plus the
group's thickness margin, so every joint of the group is inside its box at every frame by
construction. With rotations, each bone of the group adds three points along its carrying
joint's axes to the fit (a one-bone group's twist is then defined); without, neighbouring
joints stabilise it with a small weight.

Augmentations (:class:`BoxAugment`, :func:`synthesize_boxes`, all from one
``np.random.Generator``): random global scale, rigid perturbation of a few boxes in ~20 % of
frames (tracking failures), dropped boxes and occluded spans, shuffled slots, and dropping all
boxes or the text for classifier-free guidance. Output: corners (T, M, 8, 3) float32 in
:data:`models.geometry.BOX_CORNER_SIGNS` order and a valid mask (T, M), padded to M slots.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from models.geometry import (
    axis_angle_to_matrix,
    box_to_corners,
    pca_box,
    project_to_rotation,
    random_rotation,
)
from models.skeleton import NUM_JOINTS, PARENTS

# --------------------------------------------------------------------------- body parts
#: Atomic parts: joints and the thickness margin (m) added around them (half a limb's or the
#: trunk's thickness, the head's radius above its joint).
PARTS: dict[str, tuple[tuple[int, ...], float]] = {
    "head": ((12, 15), 0.10),
    "torso": ((0, 1, 2, 3, 6, 9, 13, 14, 16, 17), 0.10),
    "l_upper_arm": ((16, 18), 0.05), "l_forearm": ((18, 20), 0.05),
    "r_upper_arm": ((17, 19), 0.05), "r_forearm": ((19, 21), 0.05),
    "l_thigh": ((1, 4), 0.07), "l_shin": ((4, 7, 10), 0.06),
    "r_thigh": ((2, 5), 0.07), "r_shin": ((5, 8, 11), 0.06),
}  # fmt: skip
_ALL = tuple(PARTS)
_L_ARM, _R_ARM = ("l_upper_arm", "l_forearm"), ("r_upper_arm", "r_forearm")
_L_LEG, _R_LEG = ("l_thigh", "l_shin"), ("r_thigh", "r_shin")
_CORE = ("head", "torso")
_UPPER = _CORE + _L_ARM + _R_ARM
_LOWER = _L_LEG + _R_LEG

#: Groupings: name -> boxes, each box a tuple of parts. Keys are unique; :data:`BY_COUNT`
#: indexes them by number of boxes.
GROUPINGS: dict[str, tuple[tuple[str, ...], ...]] = {
    "whole": (_ALL,),
    "upper_lower": (_UPPER, _LOWER),
    "upper_legs": (_UPPER, _L_LEG, _R_LEG),
    "body_arms": (_CORE + _LOWER, _L_ARM, _R_ARM),
    "banana": (_CORE, _LOWER, _L_ARM, _R_ARM),
    "core_arms_legs": (_CORE, _L_ARM, _R_ARM, _LOWER),
    "core_limbs": (_CORE, _L_ARM, _R_ARM, _L_LEG, _R_LEG),
    "puppet": (("head",), ("torso",), _L_ARM, _R_ARM, _L_LEG, _R_LEG),
    "split_arms7": (_CORE, *((p,) for p in _L_ARM + _R_ARM), _L_LEG, _R_LEG),
    "split_legs7": (_CORE, _L_ARM, _R_ARM, *((p,) for p in _LOWER)),
    "split_arms8": (("head",), ("torso",), *((p,) for p in _L_ARM + _R_ARM), _L_LEG, _R_LEG),
    "split_legs8": (("head",), ("torso",), _L_ARM, _R_ARM, *((p,) for p in _LOWER)),
}
BY_COUNT: dict[int, tuple[str, ...]] = {}
for _name, _g in GROUPINGS.items():
    BY_COUNT[len(_g)] = BY_COUNT.get(len(_g), ()) + (_name,)
MAX_BOXES = 8
#: Fit weight per joint: the trunk leads, flailing limb ends follow.
_CORE_JOINTS = (0, 1, 2, 3, 6, 9, 12, 13, 14, 15, 16, 17)
JOINT_WEIGHT = np.array([1.0 if j in _CORE_JOINTS else 0.3 for j in range(NUM_JOINTS)])
_FRAME_ARM_M = 0.05  # length of the axis points a carrying joint adds to the fit


def grouping_sides(grouping: str | Sequence[Sequence[str]]) -> np.ndarray:
    """(K,) sides (:mod:`models.sides`: +1 left, -1 right, 0 unknown) of a grouping's boxes: a
    box of left-only parts (``l_*``) is left, right-only right, others unknown - what the part
    names of a puppet clicked that way would say."""
    from models.sides import LEFT, RIGHT, UNKNOWN

    def side(parts: Sequence[str]) -> int:
        if all(p.startswith("l_") for p in parts):
            return LEFT
        return RIGHT if all(p.startswith("r_") for p in parts) else UNKNOWN

    boxes = GROUPINGS[grouping] if isinstance(grouping, str) else grouping
    return np.array([side(b) for b in boxes], dtype=np.int8)


def group_joints(parts: Sequence[str]) -> tuple[tuple[int, ...], float]:
    """Sorted joints and margin (max of its parts') of a box made of ``parts``."""
    joints = sorted({j for p in parts for j in PARTS[p][0]})
    return tuple(joints), max(PARTS[p][1] for p in parts)


def _fit_points(positions: np.ndarray, rotations: np.ndarray | None,
                joints: tuple[int, ...]) -> tuple[np.ndarray, np.ndarray]:
    """Points (T, N, 3) and weights (N,) that carry one group in the rigid fit."""
    pts, w = [positions[:, joints]], [JOINT_WEIGHT[list(joints)]]
    inside = set(joints)
    bones = [(PARENTS[j], j) for j in joints if PARENTS[j] in inside]
    if rotations is not None:
        for a, b in bones:
            mid = 0.5 * (positions[:, a] + positions[:, b])  # (T, 3)
            axes = rotations[:, a] * _FRAME_ARM_M  # (T, 3, 3): columns = a's axes
            pts.append(mid[:, None, :] + np.swapaxes(axes, -1, -2))  # (T, 3, 3)
            w.append(np.full(3, JOINT_WEIGHT[b]))
    else:
        nbrs = {PARENTS[j] for j in joints if PARENTS[j] >= 0} | {
            c for c in range(NUM_JOINTS) if PARENTS[c] in inside}
        nbrs = sorted(nbrs - inside)
        if nbrs:
            pts.append(positions[:, nbrs])
            w.append(np.full(len(nbrs), 0.1))
    return np.concatenate(pts, axis=1), np.concatenate(w)


def fit_boxes(positions: np.ndarray, grouping: str | Sequence[Sequence[str]],
              rotations: np.ndarray | None = None) -> np.ndarray:
    """Boxes of one grouping over a clip.

    positions: (T, 22, 3) world metres; grouping: a :data:`GROUPINGS` name or boxes as part
    tuples; rotations: optional (T, 22, 3, 3) world rotations (``Skeleton.fk``'s second output).
    Returns corners (T, K, 8, 3) float32, :data:`~models.geometry.BOX_CORNER_SIGNS` order.
    """
    pos = np.asarray(positions, dtype=np.float64)
    if pos.ndim != 3 or pos.shape[1:] != (NUM_JOINTS, 3):
        raise ValueError(f"fit_boxes: positions must be (T, {NUM_JOINTS}, 3), got {pos.shape}")
    rot = None if rotations is None else np.asarray(rotations, dtype=np.float64)
    boxes = GROUPINGS[grouping] if isinstance(grouping, str) else grouping
    groups = [group_joints(b) for b in boxes]
    fits = [_fit_points(pos, rot, g[0]) for g in groups]
    n_max = max(p.shape[1] for p, _ in fits)
    t, k = len(pos), len(groups)
    pts = np.zeros((t, k, n_max, 3))
    wts = np.zeros((k, n_max))
    for i, (p, w) in enumerate(fits):
        pts[:, i, : p.shape[1]] = p
        wts[i, : len(w)] = w / w.sum()
    mu = np.einsum("kn,tknd->tkd", wts, pts)  # (T, K, 3) weighted centroids
    ref = pts[0] - mu[0][:, None]  # (K, N, 3) frame-0 template, centred
    cov = np.einsum("kn,tkni,knj->tkij", wts, pts - mu[:, :, None], ref)
    world_from_box = project_to_rotation(cov)  # (T, K, 3, 3)
    corners = np.empty((t, k, 8, 3))
    for i, (joints, margin) in enumerate(groups):
        j = pos[:, joints] - mu[:, i, None]  # (T, n, 3)
        local = np.einsum("tji,tnj->tni", world_from_box[:, i], j).reshape(-1, 3)
        c, axes, half = pca_box(local, margin=margin)
        center = mu[:, i] + world_from_box[:, i] @ c  # (T, 3)
        corners[:, i] = box_to_corners(center, world_from_box[:, i] @ axes, half)
    return corners.astype(np.float32)


# --------------------------------------------------------------------------- augmentation


@dataclass(frozen=True)
class BoxAugment:
    """Augmentation settings (defaults follow the DancingBox paper where it gives a value)."""

    #: Boxes scaled by U(1 - s, 1 + s) about the ground point under them: puppets are any size.
    scale_range: float = 0.3
    #: Tracking failures: this share of frames gets a rigid jolt on 1..perturb_boxes boxes.
    perturb_frame_prob: float = 0.2
    perturb_boxes: int = 2
    perturb_deg: float = 15.0  # max jolt rotation
    perturb_m: float = 0.05  # jolt translation std
    #: Per box: the user performs with fewer parts (dropped for the whole clip; >= 1 stays).
    drop_box_prob: float = 0.15
    #: Per box: occluded for one contiguous span of up to occlude_frames frames.
    occlude_prob: float = 0.2
    occlude_frames: int = 20
    shuffle: bool = True  # the box encoder is permutation-invariant: no slot means a part
    drop_all_prob: float = 0.1  # classifier-free guidance: no boxes at all
    drop_text_prob: float = 0.1  # classifier-free guidance: no text


NO_AUGMENT = BoxAugment(0.0, 0.0, 0, 0.0, 0.0, 0.0, 0.0, 0, False, 0.0, 0.0)


@dataclass
class ProxyBoxes:
    """corners (T, M, 8, 3) float32 (zeros where invalid), valid (T, M) bool, slot_groups (M,)
    joints of each slot's box (() for padding), grouping name, scale applied, and the
    classifier-free-guidance flags; sides (M,) int8 each slot's :func:`grouping_sides` (0 for
    padding)."""

    corners: np.ndarray
    valid: np.ndarray
    slot_groups: list[tuple[int, ...]]
    grouping: str
    scale: float
    boxes_dropped: bool
    text_dropped: bool
    sides: np.ndarray | None = None


def _perturb(corners: np.ndarray, rng: np.random.Generator, aug: BoxAugment) -> None:
    """Rigid jolts about box centres, in place. corners (T, K, 8, 3)."""
    t, k = corners.shape[:2]
    frames = np.flatnonzero(rng.random(t) < aug.perturb_frame_prob)
    if not len(frames) or aug.perturb_boxes < 1:
        return
    hit = np.zeros((len(frames), k), dtype=bool)
    n_hit = rng.integers(1, min(aug.perturb_boxes, k) + 1, size=len(frames))
    order = np.argsort(rng.random((len(frames), k)), axis=1)
    hit[np.arange(len(frames))[:, None], order] = np.arange(k)[None] < n_hit[:, None]
    f_idx, b_idx = np.nonzero(hit)
    f_idx = frames[f_idx]
    n = len(f_idx)
    axis = random_rotation(rng, (n,))[:, :, 0]  # uniform random unit axes
    ang = np.radians(rng.uniform(0, aug.perturb_deg, n))
    r = axis_angle_to_matrix(axis * ang[:, None])  # (n, 3, 3)
    c = corners[f_idx, b_idx].mean(axis=1, keepdims=True)  # (n, 1, 3)
    shift = rng.normal(0, aug.perturb_m, (n, 1, 3))
    corners[f_idx, b_idx] = (corners[f_idx, b_idx] - c) @ np.swapaxes(r, -1, -2) + c + shift


def synthesize_boxes(positions: np.ndarray, rng: np.random.Generator,
                     rotations: np.ndarray | None = None, num_boxes: int | None = None,
                     grouping: str | None = None, augment: BoxAugment = BoxAugment(),
                     max_boxes: int = MAX_BOXES) -> ProxyBoxes:
    """Training-time proxy boxes for one clip.

    positions (T, 22, 3) world metres; rotations optional (T, 22, 3, 3) world; the grouping is
    ``grouping``, else a random one with ``num_boxes`` boxes, else a random count 1..8.
    """
    if grouping is None:
        counts = sorted(BY_COUNT) if num_boxes is None else [num_boxes]
        if counts[0] not in BY_COUNT:
            raise ValueError(f"num_boxes must be one of {sorted(BY_COUNT)}, got {num_boxes}")
        names = BY_COUNT[counts[int(rng.integers(len(counts)))]]
        grouping = names[int(rng.integers(len(names)))]
    boxes = GROUPINGS[grouping]
    if len(boxes) > max_boxes:
        raise ValueError(f"grouping {grouping!r} has {len(boxes)} boxes > max_boxes {max_boxes}")
    corners = fit_boxes(positions, grouping, rotations).astype(np.float64)  # (T, K, 8, 3)
    t, k = corners.shape[:2]
    scale = float(rng.uniform(1 - augment.scale_range, 1 + augment.scale_range))
    pivot = corners[0].mean(axis=(0, 1)) * np.array([1.0, 0.0, 1.0])
    corners = (corners - pivot) * scale + pivot
    valid = np.ones((t, k), dtype=bool)
    _perturb(corners, rng, augment)
    keep = rng.random(k) >= augment.drop_box_prob
    if not keep.any():
        keep[rng.integers(k)] = True
    valid[:, ~keep] = False
    for b in np.flatnonzero(rng.random(k) < augment.occlude_prob):
        span = int(rng.integers(1, max(augment.occlude_frames, 1) + 1))
        start = int(rng.integers(0, max(t - span, 0) + 1))
        valid[start:start + span, b] = False
    groups = [group_joints(b)[0] for b in boxes]
    out_c = np.zeros((t, max_boxes, 8, 3), dtype=np.float32)
    out_v = np.zeros((t, max_boxes), dtype=bool)
    slots = rng.permutation(max_boxes) if augment.shuffle else np.arange(max_boxes)
    out_c[:, slots[:k]] = corners
    out_v[:, slots[:k]] = valid
    slot_groups: list[tuple[int, ...]] = [()] * max_boxes
    for i, s in enumerate(slots[:k]):
        slot_groups[s] = groups[i]
    sides = np.zeros(max_boxes, np.int8)
    sides[slots[:k]] = grouping_sides(grouping)
    boxes_dropped = bool(rng.random() < augment.drop_all_prob)
    if boxes_dropped:
        out_v[:] = False
    out_c[~out_v] = 0.0
    return ProxyBoxes(out_c, out_v, slot_groups, grouping, scale, boxes_dropped,
                      bool(rng.random() < augment.drop_text_prob), sides)
