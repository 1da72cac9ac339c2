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


def test_a_switch_keeps_the_figure_facing_where_it_faced() -> None:
    """A search whose cheapest match faces the other way (a heading is known up to pi) does
    not spin the figure round: the cheapest match facing within MAX_TURN is taken, unless the
    other is FLIP_GAIN times cheaper."""
    from distill.library_build import build_arrays
    from models.library_player import FLIP_GAIN, MAX_TURN, LibraryPlayer, _Playing
    from models.motion_repr import WindowFrame
    from tests.models.test_motion_library import _clips, _library, _world_boxes

    lib = _library(build_arrays(_clips()))
    lib.prepare()
    player = LibraryPlayer(lib)
    b, _ = _world_boxes(1, 70, 0.4, np.zeros(3))
    frame, k = WindowFrame.from_boxes(b, np.ones(b.shape[:2], bool), True), 6
    entry = lib.entry_ending(lib.clip_start[1] + 70, 6)
    last, turn, shift = lib.alignment(entry, False, k)  # placed by the window frames alone
    playing = _Playing(last, k, turn, shift, frame)
    faced = player._yaw(playing)

    def place(found):  # noqa: ANN001, ANN202 - placed without the fit (which could turn a
        # match round again): turned by pi is then the other facing exactly
        return player._pick(found, playing, k, None, None, frame, 0)

    # the same entry matched at both facings: the one facing the other way a bit cheaper
    picked, cost = place([(entry, True, 1.0), (entry, False, 1.2)])
    assert cost == 1.2 and abs(np.angle(np.exp(1j * (player._yaw(picked) - faced)))) < 0.1
    # ... or FLIP_GAIN times cheaper: it is taken (a figure that faced the wrong way turns)
    picked, cost = place([(entry, True, 1.0), (entry, False, 1.01 * FLIP_GAIN)])
    assert cost == 1.0 and abs(np.angle(np.exp(1j * (player._yaw(picked) - faced)))) > MAX_TURN
