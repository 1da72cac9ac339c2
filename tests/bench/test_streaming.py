"""The streaming bench's seam measure (the CLI run needs a dataset and a model: see README)."""

from __future__ import annotations

import numpy as np

from bench.streaming import seam_jerk


def _smooth(t: int) -> np.ndarray:
    s = np.linspace(0, 1, t)[:, None, None]
    return np.broadcast_to(np.concatenate([s, s**2, 0 * s], -1), (t, 22, 3)).copy()


def test_a_pop_at_a_seam_shows_in_the_seam_figure_only() -> None:
    pos = _smooth(40)
    seam0, within0 = seam_jerk(pos, 8)
    popped = pos.copy()
    popped[16:] += 0.05  # a step between the 2nd and 3rd window (frames 15 | 16)
    seam1, within1 = seam_jerk(popped, 8)
    assert seam1 > seam0 + 100
    assert np.isclose(within1, within0)


def test_no_stencil_fits_inside_short_hops() -> None:
    seam, within = seam_jerk(_smooth(20), 3)
    assert np.isfinite(seam) and np.isnan(within)
    seam, within = seam_jerk(_smooth(20), 4)
    assert np.isfinite(within)
