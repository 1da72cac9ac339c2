"""Recovery of a lost part by the ORB features of its first-frame region."""

from __future__ import annotations

import cv2
import numpy as np

from capture.segmentation.recovery import PartRecovery
from tests.capture.scenes import MovingRects, iou, texture


def _gray(img: np.ndarray) -> np.ndarray:
    return cv2.cvtColor(img, cv2.COLOR_BGR2GRAY)


def test_a_part_is_found_again_where_it_moved_and_not_where_it_is_not() -> None:
    scene = MovingRects([(100, 120, 140, 110, (40, 60, 200), (9, 4))], seed=3)
    img, labels = scene.frame(0)
    rec = PartRecovery()
    rec.remember(_gray(img), labels, [0])
    assert 0 in rec.templates
    img, truth = scene.frame(15)  # 135 px to the right, 60 px down
    found = rec.search(_gray(img), [0])
    assert 0 in found and iou(found[0], truth == 1) > 0.8
    other = texture(np.random.default_rng(9), *labels.shape, (90, 100, 95), spread=25)
    assert rec.search(_gray(other), [0]) == {}  # a scene without it: not found
    assert rec.search(_gray(img), [5]) == {}  # a part without a template
