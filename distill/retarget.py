"""Retargeting any source skeleton onto the canonical 22-joint skeleton.

Method (per clip, vectorised over frames; all frames are the source's world frame, +Y up):

1. **Map** (:func:`map_points`): the joint map places each canonical joint on the source,
   giving positions ``Q`` (T, 22, 3) and, per joint, the world rotation ``F`` (T, 22, 3, 3) of
   the source joint that carries it (source FK, rotations relative to the source rest pose).
2. **Scale** (:func:`source_height`): ``Q`` is scaled so that the summed bone lengths from the
   ankles through the pelvis and spine to the head equal the canonical skeleton's.
3. **World rotation per canonical joint** (:func:`world_rotations`), turning its rest bone
   direction(s) into the source's:

   * joints with several children (pelvis, spine3): Kabsch on the child directions;
   * single-child joints: the source's own rotation ``F @ C`` (twist included), then the
     smallest rotation that puts the bone exactly on the source bone ("swing fix");
   * leaves (head, toes, wrists): ``F @ C``.

   ``C`` (22, 3, 3) is the per-source **rest-pose correction**: where the canonical T-pose
   sits in each source joint's frame. ``"rest"`` maps (:func:`rest_correction`) take it from the
   source rest pose: the smallest rotation from the canonical bone (turned to the source's rest
   facing) onto the source rest bone. ``"motion"`` maps (:func:`motion_stats`) estimate it from
   the motion, for rigs whose rest pose is no pose: per frame, a reference frame for each bone
   is built from positions only (limbs: the bone and the hinge axis of the knee / elbow / ankle
   plane, weighted by how bent it is; spine, neck and collars: the swing from the pelvis or
   spine3 frame; leaves: their parent's reference), and ``C`` is the rotation closest to the
   weighted mean of ``F^T @ reference`` over all training clips of the source.
4. **Local rotations** ``L_j = G_parent^T @ G_j``, root = scaled source pelvis; canonical FK of
   these gives the positions whose distance to the scaled source joints is the reported
   retargeting error (:class:`Retargeted`), which only bone-proportion differences leave.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from distill.joint_maps import JointMap, RetargetError
from distill.readers import SourceMotion
from models.geometry import axis_angle_to_matrix, project_to_rotation
from models.skeleton import CANONICAL, JOINT_NAMES, NUM_JOINTS, PARENTS

_EPS = 1e-9
CHILDREN: tuple[tuple[int, ...], ...] = tuple(tuple(CANONICAL.children(j))
                                              for j in range(NUM_JOINTS))
#: Canonical rest bone vector of each single-child joint (to its child), (22, 3) (0 elsewhere).
_REST_BONE = np.array([CANONICAL.offsets[k[0]] if len(k) == 1 else np.zeros(3)
                       for k in CHILDREN])
#: Hinge references for "motion" corrections: joint -> (a, b, c, rest hinge axis), the hinge
#: axis being cross(b - a, c - b) in the canonical T-pose. Legs (hip, knee, ankle) use the
#: shin-foot plane, defined in every pose (the foot is never in line with the shin); arms use
#: the elbow plane of a bent elbow, the forearm swinging forwards (-Y left, +Y right).
_ANKLE_AXIS = np.cross(CANONICAL.offsets[7], CANONICAL.offsets[10])  # -X
_L_ARM, _R_ARM = (16, 18, 20, np.array([0, -1.0, 0])), (17, 19, 21, np.array([0, 1.0, 0]))
_HINGES: dict[int, tuple[int, int, int, np.ndarray]] = {
    1: (4, 7, 10, _ANKLE_AXIS), 4: (4, 7, 10, _ANKLE_AXIS), 7: (4, 7, 10, _ANKLE_AXIS),
    2: (5, 8, 11, _ANKLE_AXIS), 5: (5, 8, 11, _ANKLE_AXIS), 8: (5, 8, 11, _ANKLE_AXIS),
    16: _L_ARM, 18: _L_ARM, 17: _R_ARM, 19: _R_ARM,
}  # fmt: skip
_ANCHORS = {3: 0, 6: 9, 12: 9, 13: 9, 14: 9}  # swing-from-frame references
_LEAF_REF = {15: 12, 10: 7, 11: 8, 20: 18, 21: 19}
_SPINE_CHAIN = ((15, 12), (12, 9), (9, 6), (6, 3), (3, 0))
_LEG_CHAINS = (((0, 1), (1, 4), (4, 7)), ((0, 2), (2, 5), (5, 8)))


def _unit(v: np.ndarray) -> np.ndarray:
    return v / np.maximum(np.linalg.norm(v, axis=-1, keepdims=True), _EPS)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Smallest rotation turning direction a into b. a, b: (..., 3) -> (..., 3, 3)."""
    a, b = np.broadcast_arrays(_unit(np.asarray(a, float)), _unit(np.asarray(b, float)))
    axis = np.cross(a, b)
    s = np.linalg.norm(axis, axis=-1)
    angle = np.arctan2(s, np.sum(a * b, axis=-1))
    perp = np.cross(a, [1.0, 0.0, 0.0])  # any axis normal to a, for antiparallel a, b
    perp = np.where(np.linalg.norm(perp, axis=-1, keepdims=True) < 1e-3,
                    np.cross(a, [0.0, 1.0, 0.0]), perp)
    axis = np.where(s[..., None] > 1e-9, axis / np.maximum(s, _EPS)[..., None], _unit(perp))
    return axis_angle_to_matrix(axis * angle[..., None])


def align_vectors(src: np.ndarray, dst: np.ndarray) -> np.ndarray:
    """Rotation R minimising sum |R @ src_n - dst_n|^2 over unit directions (no centring).

    src: (N, 3) or (..., N, 3); dst: (..., N, 3) -> (..., 3, 3) (Kabsch on vectors).
    """
    cov = np.einsum("...ni,...nj->...ij", _unit(dst), _unit(np.broadcast_to(src, dst.shape)))
    return project_to_rotation(cov)


def _frame(bone: np.ndarray, hinge: np.ndarray) -> np.ndarray:
    """Orthonormal frame (..., 3, 3), columns (bone, hinge made normal to bone, their cross)."""
    e1 = _unit(bone)
    e2 = _unit(hinge - np.sum(hinge * e1, axis=-1, keepdims=True) * e1)
    return np.stack([e1, e2, np.cross(e1, e2)], axis=-1)


def map_points(motion: SourceMotion, jmap: JointMap, clip: str = "",
               rest: bool = False) -> tuple[np.ndarray, np.ndarray]:
    """Canonical joints on the source: Q (T, 22, 3) source units, F (T, 22, 3, 3) rotations of
    the carrying source joints (``rest=True``: the rest pose, Q (22, 3), F (22, 3, 3))."""
    sk = motion.skeleton
    jmap.check(sk.names, clip)
    pos, rot = motion.rest_fk() if rest else motion.fk()
    q = np.empty(pos.shape[:-2] + (NUM_JOINTS, 3))
    f = np.empty(pos.shape[:-2] + (NUM_JOINTS, 3, 3))
    for c, name in enumerate(JOINT_NAMES):
        p = jmap.points[name]
        a = sk.index(p.joint)
        q[..., c, :] = pos[..., a, :]
        if p.toward:
            q[..., c, :] += p.alpha * (pos[..., sk.index(p.toward), :] - pos[..., a, :])
        if p.offset is not None:
            q[..., c, :] += rot[..., a, :, :] @ np.asarray(p.offset, float)
        f[..., c, :, :] = rot[..., a, :, :]
    return q, f


def source_height(q: np.ndarray) -> float:
    """Summed bone lengths ankle -> knee -> hip -> pelvis -> spine -> head (legs averaged).
    q: (T, 22, 3) or (22, 3); the median over frames (bones of real mocap stretch a little)."""
    q = np.asarray(q, float).reshape(-1, NUM_JOINTS, 3)

    def chain(bones: tuple[tuple[int, int], ...]) -> np.ndarray:
        return sum(np.linalg.norm(q[:, a] - q[:, b], axis=-1) for a, b in bones)

    h = chain(_SPINE_CHAIN) + 0.5 * (chain(_LEG_CHAINS[0]) + chain(_LEG_CHAINS[1]))
    return float(np.median(h))


CANONICAL_CHAIN_HEIGHT = source_height(CANONICAL.rest_positions())


def rest_correction(motion: SourceMotion, jmap: JointMap, clip: str = "") -> np.ndarray:
    """(22, 3, 3) correction from the source rest pose (``"rest"`` maps)."""
    q, _ = map_points(motion, jmap, clip, rest=True)
    g0 = align_vectors(CANONICAL.offsets[list(CHILDREN[0])], q[list(CHILDREN[0])] - q[0])
    fwd = g0[:, 2]
    yaw = np.arctan2(fwd[0], fwd[2])
    facing = axis_angle_to_matrix(np.array([0.0, yaw, 0.0]))  # canonical +Z -> source facing
    c = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    for j in range(NUM_JOINTS):
        if len(CHILDREN[j]) == 1:
            a = facing @ _REST_BONE[j]
            b = q[CHILDREN[j][0]] - q[j]
            ang = np.degrees(np.arccos(np.clip(_unit(a) @ _unit(b), -1, 1)))
            if ang > 120.0:
                raise RetargetError(f"{clip}: joint map {jmap.name!r}: the source rest bone "
                                    f"{JOINT_NAMES[j]} points {ang:.0f} deg away from the "
                                    "T-pose; use correction='motion' for this rig")
            c[j] = rotation_between(a, b) @ facing
        elif not CHILDREN[j]:
            c[j] = c[PARENTS[j]]
    return c


def motion_stats(q: np.ndarray, f: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Sufficient statistics for a ``"motion"`` correction: (M (22, 3, 3) = sum of
    w * F^T @ reference, weights (22,)). Sum them over clips, then :func:`correction_from_stats`.
    q: (T, 22, 3) any units; f: (T, 22, 3, 3)."""
    t = len(q)
    g0 = align_vectors(CANONICAL.offsets[list(CHILDREN[0])], q[:, CHILDREN[0]] - q[:, [0]])
    g9 = align_vectors(CANONICAL.offsets[list(CHILDREN[9])], q[:, CHILDREN[9]] - q[:, [9]])
    ref = np.broadcast_to(np.eye(3), (t, NUM_JOINTS, 3, 3)).copy()
    w = np.zeros((t, NUM_JOINTS))
    for j, (a, b, c, h0) in _HINGES.items():
        d1, d2 = q[:, b] - q[:, a], q[:, c] - q[:, b]
        h = np.cross(d1, d2)
        bend = np.linalg.norm(h, axis=-1) / np.maximum(
            np.linalg.norm(d1, axis=-1) * np.linalg.norm(d2, axis=-1), _EPS)
        bone = q[:, CHILDREN[j][0]] - q[:, j]
        ref[:, j] = _frame(bone, h) @ _frame(_REST_BONE[j], h0).T
        w[:, j] = np.where(bend > 0.2, bend, 0.0)  # ignore near-straight limbs (< 12 deg)
    for j, anchor in _ANCHORS.items():
        ga = g0 if anchor == 0 else g9
        bone = q[:, CHILDREN[j][0]] - q[:, j]
        ref[:, j] = rotation_between(ga @ _REST_BONE[j], bone) @ ga
        w[:, j] = 1.0
    for leaf, parent in _LEAF_REF.items():
        ref[:, leaf], w[:, leaf] = ref[:, parent], w[:, parent]
    m = np.einsum("tc,tcji,tcjk->cik", w, f, ref)
    return m, w.sum(axis=0)


def correction_from_stats(m: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """(22, 3, 3) correction from summed :func:`motion_stats` (identity where unweighted)."""
    c = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3)).copy()
    ok = weight > 0
    c[ok] = project_to_rotation(m[ok])
    return c


def world_rotations(q: np.ndarray, f: np.ndarray,
                    correction: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Canonical world rotations (T, 22, 3, 3) and the swing fix angle (T, 22) in degrees."""
    g = np.empty(f.shape)
    swing = np.zeros(q.shape[:-1])
    for j in range(NUM_JOINTS):
        kids = CHILDREN[j]
        if len(kids) > 1:
            g[:, j] = align_vectors(CANONICAL.offsets[list(kids)], q[:, kids] - q[:, [j]])
            continue
        g_twist = f[:, j] @ correction[j]
        if not kids:
            g[:, j] = g_twist
            continue
        a = g_twist @ _REST_BONE[j]
        b = q[:, kids[0]] - q[:, j]
        g[:, j] = rotation_between(a, b) @ g_twist
        swing[:, j] = np.degrees(np.arccos(np.clip(np.sum(_unit(a) * _unit(b), -1), -1, 1)))
    return g, swing


def local_from_world(g: np.ndarray) -> np.ndarray:
    """Local rotations (..., 22, 3, 3) from world rotations: L_j = G_parent^T @ G_j."""
    loc = np.empty_like(g)
    loc[..., 0, :, :] = g[..., 0, :, :]
    par = np.asarray(PARENTS[1:])
    loc[..., 1:, :, :] = np.swapaxes(g[..., par, :, :], -1, -2) @ g[..., 1:, :, :]
    return loc


@dataclass
class Retargeted:
    """A clip on the canonical skeleton at the source frame rate, source facing.

    local_rot: (T, 22, 3, 3); root: (T, 3) metres; times: (T,) s; err_m: (T, 22) distance
    between the canonical FK joints and the scaled source joints; swing_deg: (T, 22) swing fix;
    scale: source units -> metres.
    """

    local_rot: np.ndarray
    root: np.ndarray
    times: np.ndarray
    err_m: np.ndarray
    swing_deg: np.ndarray
    scale: float


def retarget_points(q: np.ndarray, f: np.ndarray, correction: np.ndarray,
                    times: np.ndarray) -> Retargeted:
    """Steps 2-4 on mapped points Q (T, 22, 3) source units and frames F (T, 22, 3, 3)."""
    h = source_height(q)
    if not h > _EPS:
        raise RetargetError("mapped source skeleton has zero height")
    scale = CANONICAL_CHAIN_HEIGHT / h
    qs = q * scale
    g, swing = world_rotations(qs, f, correction)
    loc = local_from_world(g)
    pos, _ = CANONICAL.fk(loc, qs[:, 0])
    err = np.linalg.norm(pos - qs, axis=-1)
    return Retargeted(loc, qs[:, 0].copy(), np.asarray(times, float), err, swing, scale)


def retarget(motion: SourceMotion, jmap: JointMap, correction: np.ndarray | None = None,
             clip: str = "") -> Retargeted:
    """Retarget one clip. correction: (22, 3, 3), default from the map's method (a
    ``"motion"`` map then estimates it from this clip alone)."""
    q, f = map_points(motion, jmap, clip)
    if correction is None:
        if jmap.correction == "rest":
            correction = rest_correction(motion, jmap, clip)
        else:
            correction = correction_from_stats(*motion_stats(q, f))
    return retarget_points(q, f, correction, motion.times)
