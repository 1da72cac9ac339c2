"""The plush scene: one fabric for every part, soft edges, a moving busy background."""

from __future__ import annotations

import numpy as np

from capture.scene.plush import PlushScene
from capture.sources.synthetic import SyntheticScene


def test_parts_share_one_colour_over_a_moving_background() -> None:
    scene = PlushScene("upper4", width=320, height=240, seed=1)
    toy = SyntheticScene("upper4", width=320, height=240, seed=1)
    f0, f1 = scene.render(0), scene.render(12)
    lab = f0.gt.labels
    k = scene.num_parts
    assert set(np.unique(lab)) - {0} == set(range(1, k + 1))  # ground truth as the toy scene
    np.testing.assert_array_equal(lab, toy.render(0).gt.labels)
    means = np.array([f0.image[lab == i + 1].mean(axis=0) for i in range(k)])
    toy_means = np.array([toy.render(0).image[lab == i + 1].mean(axis=0) for i in range(k)])
    spread = np.ptp(means, axis=0).max()  # parts differ only by shading
    assert spread < 0.5 * np.ptp(toy_means, axis=0).max()
    bg = (f0.gt.labels == 0) & (f1.gt.labels == 0)
    diff = np.abs(f0.image.astype(int) - f1.image.astype(int))[bg].mean()
    assert diff > 10  # the background moved
    assert f0.image[lab == 0].std() > 30  # and it is busy, not a plain wall
