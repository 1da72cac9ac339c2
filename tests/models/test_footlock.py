"""Foot locking: two-bone IK reaches its target; a planted foot stays; pins let go."""

from __future__ import annotations

import numpy as np
import pytest

from models import geometry as g
from models.footlock import LEGS, FootLock, two_bone_ik
from models.metrics import foot_skate
from models.skeleton import CANONICAL, NUM_JOINTS, REST_PELVIS_HEIGHT


def _pose(rng: np.random.Generator, scale: float = 0.3) -> np.ndarray:
    """(22, 3, 3) a random pose near the rest pose (knees slightly bent)."""
    local = g.axis_angle_to_matrix(rng.normal(scale=scale, size=(NUM_JOINTS, 3)))
    for _, knee, _, _ in LEGS:
        local[knee] = g.axis_angle_to_matrix(np.array([0.4, 0.0, 0.0])) @ local[knee]
    return local


@pytest.mark.parametrize("seed", range(6))
@pytest.mark.parametrize("leg", LEGS)
def test_two_bone_ik_reaches_a_reachable_target(seed: int, leg: tuple) -> None:
    rng = np.random.default_rng(seed)
    local, root = _pose(rng), rng.normal(size=3)
    pos, glob = (x[0] for x in CANONICAL.fk(local[None], root[None]))
    # a target the leg can reach: a little nearer the hip than the ankle is, moved sideways
    target = pos[leg[0]] + 0.95 * (pos[leg[2]] - pos[leg[0]]) + rng.normal(scale=0.02, size=3)
    out = two_bone_ik(local, root, leg, target)
    p2, g2 = (x[0] for x in CANONICAL.fk(out[None], root[None]))
    assert np.linalg.norm(p2[leg[2]] - target) < 1e-6
    assert np.allclose(g2[leg[2]], glob[leg[2]], atol=1e-8)  # the foot keeps its orientation
    others = [j for j in range(NUM_JOINTS) if j not in leg]
    assert np.allclose(p2[others], pos[others])  # nothing else moves
    assert np.allclose(np.linalg.det(out), 1.0)


def test_unreachable_target_straightens_the_leg_towards_it() -> None:
    local, root = np.tile(np.eye(3), (NUM_JOINTS, 1, 1)), np.array([0.0, 1.0, 0.0])
    leg = LEGS[0]
    pos = CANONICAL.fk(local[None], root[None])[0][0]
    target = pos[leg[0]] + np.array([0.0, -5.0, 0.0])
    p2 = CANONICAL.fk(two_bone_ik(local, root, leg, target)[None], root[None])[0][0]
    d = p2[leg[2]] - p2[leg[0]]
    assert d[1] < 0 and abs(d[0]) < 1e-3 and abs(d[2]) < 1e-3


def _walk_in_place(t: int = 40) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The rest pose sliding forward 0.6 m/s with both feet 'planted' (a skating motion)."""
    root = np.stack([np.array([0.0, REST_PELVIS_HEIGHT, 0.03 * i]) for i in range(t)])
    local = np.tile(np.eye(3), (t, NUM_JOINTS, 1, 1))
    for _, knee, _, _ in LEGS:  # knees bent, so the leg can reach
        local[:, knee] = g.axis_angle_to_matrix(np.array([0.5, 0.0, 0.0]))
    return root, local, np.ones((t, 4), bool)


def test_a_planted_foot_stays_until_the_body_carries_it_off() -> None:
    root, local, contacts = _walk_in_place()
    lock = FootLock(release_m=0.12)
    out = lock.run(root, local, contacts)
    before = CANONICAL.fk(local, root)[0]
    after = CANONICAL.fk(out, root)[0]
    ankle = LEGS[0][2]
    step = np.linalg.norm(np.diff(after[:, ankle], axis=0), axis=-1)  # (T-1,) m per frame
    # pinned: the first frames do not move; the pin lets go once the body is 12 cm past it
    assert step[:3].max() < 1e-6
    assert step.max() > 0.01  # it is released at some point, not dragged forever
    assert np.linalg.norm(after[:, ankle] - before[:, ankle], axis=-1).max() < 0.13
    assert foot_skate(after) < foot_skate(before)


def test_no_contact_changes_nothing_and_reset_forgets_pins() -> None:
    root, local, contacts = _walk_in_place(3)
    lock = FootLock()
    assert np.allclose(lock.run(root, local, ~contacts), local)
    lock.run(root, local, contacts)
    assert lock.pins[0] is not None
    lock.reset()
    assert lock.pins == [None, None]
