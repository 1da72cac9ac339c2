"""Library player: a switch between clips eases in (inertialization); the player itself is
exercised on a library in tests/models/test_motion_library.py."""

from __future__ import annotations

import numpy as np

from models.library_player import inertial_offset


def test_a_switch_eases_in_from_where_the_stream_was_going() -> None:
    """The inertialization offset starts at x0 with velocity v0 and acceleration a0 and is 0,
    at rest, from t1 on; in between its jerk stays bounded (no kink)."""
    x0, v0, a0 = np.array([0.3, -0.2]), np.array([0.02, 0.05]), np.array([0.001, -0.002])
    t = np.arange(0.0, 15.0, 1e-3)
    x = inertial_offset(x0, v0, a0, t, 10.0)
    dt = 1e-3
    assert np.allclose(x[0], x0)
    assert np.allclose((x[1] - x[0]) / dt, v0, atol=1e-3)
    assert np.allclose((x[2] - 2 * x[1] + x[0]) / dt**2, a0, atol=1e-2)
    assert np.allclose(x[t >= 10.0], 0.0, atol=1e-9)
    jerk = np.diff(x, 3, axis=0) / dt**3
    assert np.abs(jerk).max() < 60 * np.abs(x0).max() / 10.0**3 * 3
