"""Right-handed world <-> Unity's left-handed frame (models.geometry, used by VMC output)."""

from __future__ import annotations

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from models.geometry import (
    matrix_to_quat,
    quat_to_matrix,
    random_rotation,
    unity_to_world_points,
    unity_to_world_quat,
    world_to_unity_points,
    world_to_unity_quat,
)
from models.skeleton import CANONICAL


@settings(max_examples=50, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_mirror_conjugates_rotations(seed: int) -> None:
    rng = np.random.default_rng(seed)
    r = random_rotation(rng)
    m = np.diag([-1.0, 1.0, 1.0])
    got = quat_to_matrix(world_to_unity_quat(matrix_to_quat(r)))
    np.testing.assert_allclose(got, m @ r @ m, atol=1e-9)
    v = rng.standard_normal(3)
    np.testing.assert_allclose(world_to_unity_points(r @ v), got @ world_to_unity_points(v),
                               atol=1e-9)
    assert np.linalg.det(m) < 0  # a change of handedness


def test_left_side_lands_on_unity_left() -> None:
    rest = CANONICAL.rest_positions()
    # Unity: avatar faces +Z, its right is +X: the left hip must have x < 0 there
    assert world_to_unity_points(rest[1])[0] < 0 < world_to_unity_points(rest[2])[0]



def test_conversions_are_involutions() -> None:
    rng = np.random.default_rng(0)
    p, q = rng.standard_normal((5, 3)), rng.standard_normal((5, 4))
    np.testing.assert_array_equal(unity_to_world_points(world_to_unity_points(p)), p)
    np.testing.assert_array_equal(unity_to_world_quat(world_to_unity_quat(q)), q)
