"""Box-joint spatial guidance (the paper's inference-time guidance), analytic, numpy only.

Goal: every valid box contains at least one joint. Each box b is softly associated with all
joints j, with weights decaying exponentially with the joint's distance to the box,
``w_bj = softmax_j(-d_bj / tau)``; the loss ``L = 1/2 sum_b sum_j w_bj d_bj^2`` (weights held
fixed per iteration) is reduced by gradient steps on the predicted clean motion.

The gradient is analytic, so the same code serves the torch teacher and the torch-free live
path: with ``g_j = dL/dp_j`` (the weighted vector from each box to the joint), a root
translation step moves every joint (``sum_j g_j``), and a small world-frame rotation ``omega``
at joint a moves its descendants by ``omega x (p_j - p_a)``, so ``dL/domega_a = sum_{j in
desc(a)} (p_j - p_a) x g_j`` - the Jacobian-transpose step of inverse kinematics. Rotations are
updated on SO(3) and re-expressed as local rotations.

Shapes: positions (T, 22, 3) world or window-frame metres; boxes as corners (T, K, 8, 3) with
valid (T, K).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.geometry import axis_angle_to_matrix, corners_to_box
from models.skeleton import CANONICAL, NUM_JOINTS


@dataclass(frozen=True)
class GuidanceConfig:
    tau_m: float = 0.10  # softness of the box-joint association; ~ a limb's thickness
    iterations: int = 4  # Jacobian-transpose steps per call; each costs one FK
    step_translation: float = 0.5  # fraction of the mean box-to-joint gap closed by the root
    step_rotation: float = 2.0  # rad per (m^2) of torque; small enough to stay stable
    max_rotation_rad: float = 0.03  # per joint and iteration, bounds the change. Session 5:
    # 0.15 let each frame's joints swing to wherever that frame's (noisy) boxes pulled them: on
    # the demo's box stream 0.03 cut joint jerk 262 -> 195 m/s^3 with the same coverage
    # (`dancingbox eval` 6 boxes 98.4 vs 98.5 %, bench streaming 98.4 vs 98.7 %)
    inset_m: float = 0.02  # aim this far inside a box (capped at half its size) so joints
    # end up inside rather than creeping towards the surface


def _descendants() -> list[list[int]]:
    desc: list[list[int]] = [[j] for j in range(NUM_JOINTS)]
    for j in range(NUM_JOINTS - 1, 0, -1):
        desc[CANONICAL.parents[j]].extend(desc[j])
    return desc


_DESC = _descendants()
# (22, 22) 1 where joint j is a descendant of (or is) joint a
_DESC_MASK = np.zeros((NUM_JOINTS, NUM_JOINTS))
for _a, _ds in enumerate(_DESC):
    _DESC_MASK[_a, _ds] = 1.0


def box_joint_gaps(positions: np.ndarray, corners: np.ndarray, valid: np.ndarray,
                   tau_m: float, inset_m: float = 0.0,
                   ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Per box and joint: the vector from the box to the joint and the association weights.

    ``inset_m`` shrinks each box (by at most half its size) before measuring.

    positions (T, J, 3); corners (T, K, 8, 3); valid (T, K) ->
    gap (T, K, J, 3) (zero inside the box), dist (T, K, J), weight (T, K, J) (0 for invalid boxes).
    """
    center, axes, half = corners_to_box(corners)  # (T,K,3), (T,K,3,3), (T,K,3)
    half = half - np.minimum(inset_m, 0.5 * half)
    rel = positions[:, None] - center[:, :, None]  # (T, K, J, 3)
    local = np.einsum("tkji,tkid->tkjd", rel, axes)  # box-frame coordinates
    outside = np.sign(local) * np.maximum(np.abs(local) - half[:, :, None], 0.0)
    gap = np.einsum("tkjd,tkid->tkji", outside, axes)  # back to the world frame
    dist = np.linalg.norm(gap, axis=-1)
    logits = -dist / tau_m
    w = np.exp(logits - logits.max(axis=-1, keepdims=True))
    w = w / w.sum(axis=-1, keepdims=True) * valid[..., None]
    return gap, dist, w


def guide_motion(root: np.ndarray, local_rot: np.ndarray, corners: np.ndarray,
                 valid: np.ndarray, cfg: GuidanceConfig = GuidanceConfig(),
                 frame_weight: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """Pull a motion towards its boxes. root (T, 3), local_rot (T, 22, 3, 3), corners
    (T, K, 8, 3), valid (T, K); frame_weight (T,) in [0, 1] (0 = leave the frame alone, e.g.
    published history). Returns the guided (root, local_rot)."""
    root = np.array(root, dtype=np.float64)
    local = np.array(local_rot, dtype=np.float64)
    fw = np.ones(len(root)) if frame_weight is None else np.asarray(frame_weight, np.float64)
    if not np.any(valid):
        return root, local
    for _ in range(cfg.iterations):
        pos, glob = CANONICAL.fk(local, root)
        gap, _, w = box_joint_gaps(pos, corners, valid, cfg.tau_m, cfg.inset_m)
        g = np.einsum("tkj,tkjd->tjd", w, gap)  # (T, J, 3) dL/dp_j
        n_boxes = np.maximum(valid.sum(axis=1), 1)[:, None]
        root -= cfg.step_translation * fw[:, None] * g.sum(axis=1) / n_boxes
        # torque at each joint a: sum over descendants j of (p_j - p_a) x g_j
        lever = pos[:, None, :, :] - pos[:, :, None, :]  # (T, a, j, 3)
        torque = np.einsum("aj,tajd->tad", _DESC_MASK, np.cross(lever, g[:, None]))
        omega = -cfg.step_rotation * torque * fw[:, None, None]
        norm = np.linalg.norm(omega, axis=-1, keepdims=True)
        omega *= np.minimum(1.0, cfg.max_rotation_rad / np.maximum(norm, 1e-12))
        new_glob = axis_angle_to_matrix(omega) @ glob  # (T, J, 3, 3)
        par = np.array(CANONICAL.parents[1:])
        local[:, 0] = new_glob[:, 0]
        local[:, 1:] = np.swapaxes(new_glob[:, par], -1, -2) @ new_glob[:, 1:]
    return root, local


def coverage(positions: np.ndarray, corners: np.ndarray, valid: np.ndarray,
             tol: float = 1e-6) -> float:
    """Share of valid (frame, box) pairs with at least one joint inside the box."""
    _, dist, _ = box_joint_gaps(positions, corners, valid, 1.0)
    inside = (dist <= tol).any(axis=-1)  # (T, K)
    n = valid.sum()
    return float((inside & valid).sum() / n) if n else float("nan")
