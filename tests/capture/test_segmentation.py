"""Incremental segmentation: the classical default and the ONNX backend with a tiny model."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from capture.onnx_models import ModelError
from capture.segmentation import make_segmenter
from capture.segmentation.appearance import AppearanceConfig, AppearanceSegmenter
from capture.segmentation.onnx_segmenter import OnnxSegmenter
from tests.capture import onnx_fixtures
from tests.capture.scenes import MovingRects, iou

RECTS = [(100, 120, 160, 120, (40, 60, 200), (4, 2)),
         (380, 220, 100, 150, (200, 120, 40), (-3, 1))]


def _seeds(scene: MovingRects) -> dict[int, np.ndarray]:
    return {k: np.array([scene.centre(k)]) for k in range(len(scene.rects))}


def test_stays_on_moving_textured_shapes() -> None:
    scene = MovingRects(RECTS)
    seg = AppearanceSegmenter()
    img, truth = scene.frame(0)
    labels = seg.prompt(img, _seeds(scene))
    assert labels.shape == truth.shape and labels.dtype == np.uint8
    for k in range(2):
        assert iou(labels == k + 1, truth == k + 1) > 0.85
    for t in range(1, 30):
        img, truth = scene.frame(t)
        labels = seg.update(img, {})
    for k in range(2):
        assert iou(labels == k + 1, truth == k + 1) > 0.85, k


def test_partial_occlusion_is_cut_out_not_absorbed() -> None:
    # a skin-coloured box slides across rect 0 and leaves it again
    scene = MovingRects(RECTS[:1], occluder=(20, 150, 80, 60, (12, 0.5)))
    seg = AppearanceSegmenter()
    img, truth = scene.frame(0)
    seg.prompt(img, _seeds(scene))
    worst = 1.0
    for t in range(1, 40):
        img, truth = scene.frame(t)
        labels = seg.update(img, {})
        occ = np.zeros_like(truth, bool)
        x, y, w, h, (vx, vy) = scene.occluder
        x0, y0 = int(round(x + vx * t)), int(round(y + vy * t))
        occ[max(y0, 0):y0 + h, max(x0, 0):x0 + w] = True
        if occ.any():  # pixels of the occluder are not labelled as the part
            assert (labels[occ] == 1).mean() < 0.2, t
        worst = min(worst, iou(labels == 1, truth == 1))
    assert worst > 0.6
    assert iou(labels == 1, truth == 1) > 0.85  # back to the whole rect once it has passed


def test_update_before_prompt_is_an_error() -> None:
    with pytest.raises(RuntimeError, match="prompt"):
        AppearanceSegmenter().update(np.zeros((20, 20, 3), np.uint8), {})


def _two_squares(offset: int = 0) -> tuple[np.ndarray, np.ndarray]:
    img = np.full((128, 128, 3), 20, np.uint8)
    truth = np.zeros((128, 128), np.uint8)
    for k, (x, y) in enumerate([(16 + offset, 20), (76, 70 - offset)]):
        img[y:y + 30, x:x + 30] = 230
        truth[y:y + 30, x:x + 30] = k + 1
    return img, truth


def test_tiny_onnx_segmenter_segments_each_prompted_part(tmp_path: Path) -> None:
    model = onnx_fixtures.segmenter(tmp_path / "seg.onnx")  # fixed 64x64 input: frames resized
    seg = make_segmenter(str(model))
    assert isinstance(seg, OnnxSegmenter)
    img, truth = _two_squares()
    labels = seg.prompt(img, {0: np.array([[31.0, 35.0]]), 1: np.array([[91.0, 85.0]])})
    assert labels.shape == (128, 128)
    for k in range(2):
        assert iou(labels == k + 1, truth == k + 1) > 0.8
    # next frame: the squares moved; the tracked points (hints) prompt the model
    img, truth = _two_squares(offset=6)
    labels = seg.update(img, {0: np.array([[37.0, 35.0], [40.0, 30.0]]),
                              1: np.array([[91.0, 79.0]])})
    for k in range(2):
        assert iou(labels == k + 1, truth == k + 1) > 0.8
    # a part without points this frame is missing, not frozen
    labels = seg.update(img, {0: np.array([[37.0, 35.0]])})
    assert not (labels == 2).any() and (labels == 1).any()


def test_bad_models_give_clear_errors(tmp_path: Path) -> None:
    with pytest.raises(ModelError, match="file not found"):
        OnnxSegmenter(str(tmp_path / "missing.onnx"))
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00not an onnx file")
    with pytest.raises(ModelError, match="not a valid ONNX model"):
        OnnxSegmenter(str(junk))
    with pytest.raises(ModelError, match=r"lacks input 'image'.*\['img', 'pts'\]"):
        OnnxSegmenter(str(onnx_fixtures.renamed_segmenter(tmp_path / "names.onnx")))
    with pytest.raises(ModelError, match=r"output 'masks' has rank 3"):
        OnnxSegmenter(str(onnx_fixtures.rank3_segmenter(tmp_path / "rank3.onnx")))


def test_negative_clicks_keep_a_same_coloured_neighbour_out() -> None:
    # a hand-coloured patch touching the part: with a 'bg' click on it, it stays background
    rects = [(200, 150, 150, 120, (120, 150, 190), (0.0, 0.0)),
             (350, 170, 60, 80, (110, 140, 200), (0.0, 0.0))]
    scene = MovingRects(rects)
    img, truth = scene.frame(0)
    plain = AppearanceSegmenter().prompt(img, {0: np.array([scene.centre(0)])})
    assert (plain[truth == 2] == 1).mean() > 0.5  # colours alike: the patch leaks in unprompted
    seg = AppearanceSegmenter()
    told = seg.prompt(img, {0: np.array([scene.centre(0)])},
                      background=np.array([scene.centre(1)]))
    first = iou(told == 1, truth == 1)
    for _ in range(8):
        told = seg.update(img, {})
        assert (told[truth == 2] == 1).mean() < 0.05
    assert iou(told == 1, truth == 1) > max(0.55, first)  # the part itself keeps growing back


def test_projected_box_outline_takes_back_a_region_cut_off_by_an_occluder() -> None:
    # a thin bar covers the middle of the part, then leaves: the top half, cut off from the
    # rest, comes back through the outline prior
    scene = MovingRects([(200, 100, 120, 200, (40, 60, 200), (0.0, 0.0))],
                        occluder=(150, 180, 220, 40, (0.0, 0.0)))
    cut, truth_cut = scene.frame(0)
    whole = MovingRects([(200, 100, 120, 200, (40, 60, 200), (0.0, 0.0))])
    img, truth = whole.frame(0)
    outline = np.array([[200, 100], [319, 100], [319, 299], [200, 299]], np.float64)
    results = []
    for use in (False, True):
        seg = AppearanceSegmenter()
        seg.prompt(cut, {0: np.array([[260.0, 250.0]])})  # clicked below the bar
        labels = seg.update(cut, {})
        assert (labels[100:170] == 1).mean() < 0.2  # the top half is cut off
        for _ in range(3):
            labels = seg.update(img, {}, {0: outline} if use else None)
        results.append(iou(labels == 1, truth == 1))
    assert results[1] > 0.9 > results[0]


def test_same_coloured_parts_keep_the_border_the_flow_gives_them() -> None:
    # two touching rects of one texture colour moving together: no image border between them
    rects = [(150, 150, 120, 140, (90, 140, 190), (3, 1)), (270, 150, 120, 140, (90, 140, 190),
                                                            (3, 1))]
    scene = MovingRects(rects, seed=4)
    seg = AppearanceSegmenter()
    img, truth = scene.frame(0)
    labels = seg.prompt(img, _seeds(scene))
    first = [iou(labels == k + 1, truth == k + 1) for k in range(2)]
    assert min(first) > 0.7  # the prompt can only guess where one ends and the other begins
    for t in range(1, 25):
        img, truth = scene.frame(t)
        labels = seg.update(img, {})
    for k in range(2):  # ... and that guess is kept: no border walks (it did, by half a work
        # pixel a frame, while labels were resized with OpenCV's off-centre nearest)
        assert iou(labels == k + 1, truth == k + 1) > first[k] - 0.03, k


def test_a_part_uncovered_again_comes_back_by_its_colour() -> None:
    # rect 0 (blue) slides behind rect 1 (orange, drawn over it) and out again: hidden for
    # several frames, it has no mask to propagate; its colour re-seeds it once it shows again
    # (the feature search is off: as for a part too plain for ORB features)
    rects = [(120, 180, 90, 90, (200, 80, 40), (9, 0)), (260, 150, 200, 150, (40, 120, 220),
                                                          (0, 0))]
    results = []
    for reseed in (False, True):
        scene = MovingRects(rects, seed=2)
        seg = AppearanceSegmenter(AppearanceConfig(reseed=reseed, search_every=10**9))
        img, truth = scene.frame(0)
        seg.prompt(img, _seeds(scene))
        hidden = False
        for t in range(1, 40):
            img, truth = scene.frame(t)
            labels = seg.update(img, {})
            hidden |= not (truth == 1).any()
        assert hidden  # the scene did hide it
        results.append(iou(labels == 1, truth == 1))
        assert iou(labels == 2, truth == 2) > 0.85  # the front part is not eaten meanwhile
    assert results[1] > 0.8 > results[0]


def test_same_coloured_parts_moving_apart_keep_their_own_motion() -> None:
    # two touching rects of one colour: the left one stays, the right one moves right and
    # down; a dense flow smooths across their border, each part's own motion does not
    rects = [(150, 150, 120, 140, (90, 140, 190), (0, 0)), (270, 150, 120, 140, (90, 140, 190),
                                                            (4, 2))]
    results = []
    for part_motion in (False, True):
        scene = MovingRects(rects, seed=4)
        seg = AppearanceSegmenter(AppearanceConfig(part_motion=part_motion))
        img, truth = scene.frame(0)
        seg.prompt(img, _seeds(scene))
        for t in range(1, 25):
            img, truth = scene.frame(t)
            labels = seg.update(img, {})
        results.append(min(iou(labels == k + 1, truth == k + 1) for k in range(2)))
    assert results[1] > 0.85 > results[0]


def test_a_colour_the_part_only_learnt_later_does_not_join_it() -> None:
    # a skin-coloured patch touches the part (a hand holding it); the part's adapted colour
    # model has taken in some of the patch's colour (as a slow leak teaches it): colours far
    # rarer in its prompt-time model than its own stay out
    from capture.segmentation.appearance import _colour_index, _histogram

    rects = [(200, 150, 150, 120, (40, 60, 200), (0.0, 0.0))]
    scene = MovingRects(rects, occluder=(340, 170, 80, 60, (0.0, 0.0)))
    img, truth = scene.frame(0)
    patch = np.zeros(truth.shape, bool)
    patch[170:230, 350:420] = True
    leaks = []
    for rare_frac in (0.0, 0.5):
        seg = AppearanceSegmenter(AppearanceConfig(rare_frac=rare_frac))
        labels = seg.prompt(img, {0: np.array([scene.centre(0)])})
        assert (labels[patch] == 1).mean() < 0.05  # the prompt keeps it out
        seg.fg[0] = 0.6 * seg.fg0[0] + 0.4 * _histogram(_colour_index(img), patch)
        for _ in range(15):
            labels = seg.update(img, {})
        leaks.append(float((labels[patch] == 1).mean()))
        if rare_frac:
            assert iou(labels == 1, truth == 1) > 0.9
    assert leaks[1] < 0.05 < 0.5 < leaks[0]
