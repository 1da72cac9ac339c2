"""Left/right parts pick the facing (models.sides): names, agreement, the streaming choice."""

from __future__ import annotations

import numpy as np
import pytest

from models import geometry as g
from models.inference import StreamingConfig, StreamingGenerator
from models.motion_repr import MOTION_DIM, Normalizer
from models.sides import LEFT, RIGHT, UNKNOWN, has_sides, side_agreement, side_of, sides_of
from models.skeleton import CANONICAL, NUM_JOINTS, REST_PELVIS_HEIGHT


@pytest.mark.parametrize(("name", "side"), [
    ("arm_l", LEFT), ("l_arm", LEFT), ("left arm", LEFT), ("LeftLeg", LEFT), ("arm.L", LEFT),
    ("leg_r", RIGHT), ("RightHand", RIGHT), ("r-foot", RIGHT), ("right", RIGHT),
    ("head", UNKNOWN), ("lamp", UNKNOWN), ("torso", UNKNOWN), ("large", UNKNOWN),
    ("l_r", UNKNOWN), ("", UNKNOWN),
])
def test_side_of(name: str, side: int) -> None:
    assert side_of(name) == side


def _rest(t: int = 4) -> np.ndarray:
    """(t, 22, 3) the rest pose standing at the origin (faces +Z, its left at +X)."""
    local = np.tile(np.eye(3), (t, NUM_JOINTS, 1, 1))
    return CANONICAL.fk(local, np.tile([0.0, REST_PELVIS_HEIGHT, 0.0], (t, 1)))[0]


def _two_boxes(left_x: float) -> np.ndarray:
    """(1, 2, 8, 3): a box at x = left_x (named left) and one at -left_x (named right)."""
    return np.stack([g.box_to_corners(np.array([x, 1.0, 0.0]), np.eye(3), np.full(3, 0.1))
                     for x in (left_x, -left_x)])[None]


def test_side_agreement_sign() -> None:
    pos, valid, sides = _rest(1), np.ones((1, 2), bool), np.array([LEFT, RIGHT])
    assert side_agreement(pos, _two_boxes(0.3), valid, sides) > 0.5  # 0.3 m each side
    assert side_agreement(pos, _two_boxes(-0.3), valid, sides) < -0.5
    assert side_agreement(pos, _two_boxes(0.3), valid, np.zeros(2)) == 0.0
    assert has_sides(sides_of(["arm_l", "head"]), valid)
    assert not has_sides(sides_of(["head", "torso"]), valid)
    assert not has_sides(sides, ~valid)


def _rest_den(x_t, t, history, hist_mask, text, keep, corners, valid):  # noqa: ANN001, ANN202
    """A 'model' that always answers the rest pose facing +Z of its window frame."""
    out = np.zeros_like(x_t)
    out[..., 1] = REST_PELVIS_HEIGHT
    out[..., 3:3 + 6 * NUM_JOINTS] = np.tile([1.0, 0, 0, 0, 1.0, 0], NUM_JOINTS)
    return out


@pytest.mark.parametrize("named", [False, True])
def test_named_sides_turn_the_body_to_them(named: bool) -> None:
    """Boxes named left at -X: facing +Z would put them on the body's right, so with the names
    the runtime samples the other facing too and publishes the body facing -Z."""
    norm = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    gen = StreamingGenerator(_rest_den, norm, StreamingConfig(
        history=0, context=3, steps=1, sampler="consistency", guidance=False), heading=True)
    if named:
        gen.set_sides(sides_of(["arm_l", "arm_r"]))
    corners = _two_boxes(-0.3)[0].astype(np.float32)
    out = [o for i in range(4) for o in gen.push(i, i, corners, np.ones(2, bool))]
    left = out[-1].positions[1] - out[-1].positions[2]  # the body's left hip - right hip
    assert (left[0] < 0) == named  # named: the body's left is where the left boxes are


def test_a_model_that_reads_sides_gets_them_from_the_streamer() -> None:
    """A denoiser with ``takes_sides`` gets the named sides per box slot (B, K) as a ninth
    argument; one without gets eight arguments."""
    seen: list[np.ndarray] = []

    def sided(*args: np.ndarray) -> np.ndarray:
        assert len(args) == 9
        seen.append(args[8])
        return _rest_den(*args[:8])

    sided.takes_sides = True  # type: ignore[attr-defined]
    norm = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    gen = StreamingGenerator(sided, norm, StreamingConfig(
        history=0, context=3, steps=1, sampler="consistency", guidance=False), heading=True)
    gen.set_sides(sides_of(["head", "arm_l", "arm_r"]))
    corners = np.concatenate([_two_boxes(0.3)[0][:1], _two_boxes(0.3)[0]]).astype(np.float32)
    for i in range(3):
        gen.push(i, i, corners, np.ones(3, bool))
    assert seen and all(s.shape[1] == 8 for s in seen)
    assert seen[-1][:, :3].tolist() == [[0, 1, -1]] * len(seen[-1])
    assert not seen[-1][:, 3:].any()
