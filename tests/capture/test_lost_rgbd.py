"""RGB-D: a lost part in view is found again -- even while most of its tracks live on without
anchors, its box left behind where it was lost, and only part of it showing."""

from __future__ import annotations

import numpy as np

from capture.pipeline import CapturePipeline, PipelineConfig
from capture.types import CameraIntrinsics, CapturedFrame
from tests.capture.scenes import MovingRects

INTR = CameraIntrinsics.from_fov(640, 480)
RECT = (250, 180, 140, 110, (40, 60, 200), (3.0, 1.0))


def _frame(scene: MovingRects, t: int) -> CapturedFrame:
    img, _ = scene.frame(t)
    return CapturedFrame(t, t * 33_000_000, img, depth=np.full(img.shape[:2], 1.0, np.float32),
                         intrinsics=INTR)


def _centre(pipe: CapturePipeline) -> np.ndarray:
    box = pipe.parts[0]
    return (box.world_from_part @ np.append((box.lo + box.hi) / 2, 1.0))[:3]


def test_a_lost_part_with_unanchored_tracks_and_a_stale_box_is_found_again() -> None:
    """The part was lost 5 frames ago: its box stayed 0.3 m away, its tracks live on but
    none is anchored (tracks are anchored only while the part is measured). Its mask and
    depth still show it: the next frame it has a fresh box where it is, is valid at once,
    and its tracks are resampled and anchored."""
    scene = MovingRects([RECT])
    pipe = CapturePipeline(PipelineConfig())
    pipe.prompt(f"card:{scene.centre(0)[0]},{scene.centre(0)[1]}", _frame(scene, 0))
    for t in range(1, 6):
        res = pipe.process(_frame(scene, t))
        assert res.boxes.valid[0]
    truth = _centre(pipe)
    tr, fit = pipe.tracker, pipe.fitter
    assert (tr.part == 0).sum() >= 8  # most tracks alive: no 70 % resampling
    tr.anchor[tr.part == 0] = np.nan
    pipe.parts[0].world_from_part[:3, 3] += np.array([0.3, 0.0, 0.0])
    fit._seen[0] = fit.frame_no - 5
    pipe.window.set_part(0, "card", pipe.parts[0].lo, pipe.parts[0].hi)  # no past poses
    res = pipe.process(_frame(scene, 6))
    assert res.boxes.valid[0]
    moved = np.array([3.0, 1.0]) / INTR.fx  # a frame of motion at 1 m
    assert np.linalg.norm(_centre(pipe)[:2] - truth[:2]) < 0.02 + np.linalg.norm(moved)
    assert np.isfinite(tr.anchor[tr.part == 0, 0]).sum() >= 8
    for t in range(7, 10):  # and it is tracked on from its new tracks
        assert pipe.process(_frame(scene, t)).boxes.valid[0]


def test_relocation_wants_a_box_that_explains_the_view() -> None:
    """The surface lock finds the lost card again where its mask is; a mask that leaked over
    three times the card's area (its box cannot explain it), or one too far from where the
    card was lost for the frames it was missing, is not it."""
    scene = MovingRects([RECT])
    pipe = CapturePipeline(PipelineConfig())
    pipe.prompt(f"card:{scene.centre(0)[0]},{scene.centre(0)[1]}", _frame(scene, 0))
    for t in range(1, 4):
        pipe.process(_frame(scene, t))
    fit, box = pipe.fitter, pipe.parts[0]
    f = _frame(scene, 4)
    _, labels = scene.frame(4)
    truth = _centre(pipe)
    pose = box.world_from_part.copy()
    fit.frame_no += 1

    def lost(shift: float, missing: int) -> None:
        box.world_from_part = pose.copy()
        box.world_from_part[:3, 3] += np.array([shift, 0.0, 0.0])
        fit._seen[0] = fit.frame_no - 1 - missing

    lost(0.3, 5)
    assert fit.relocate(0, labels, f.depth) is not None
    assert np.linalg.norm(_centre(pipe) - truth) < 0.03
    lost(0.3, 0)  # lost a frame ago: it cannot have gone 0.3 m
    assert fit.relocate(0, labels, f.depth) is None
    leaked = labels.copy()
    leaked[100:420, 150:560] = 1  # the mask ran over the wall around it
    lost(0.3, 5)
    assert fit.relocate(0, leaked, f.depth) is None
    assert np.allclose(box.world_from_part[:3, 3], pose[:3, 3] + [0.3, 0.0, 0.0])  # unchanged
