"""The whole incremental chain: CapturePipeline on drawn scenes and on the synthetic puppet."""

from __future__ import annotations

import numpy as np
import pytest

from capture.eval import Scenario, run_scenario
from capture.pipeline import CapturePipeline, PipelineConfig
from capture.prompts import PromptError
from capture.types import CameraIntrinsics, CapturedFrame
from capture.window import WindowConfig
from tests.capture.scenes import MovingRects, iou

INTR = CameraIntrinsics.from_fov(640, 480)
RECT = (250, 180, 140, 110, (40, 60, 200), (4.0, 2.0))


def _frame(scene: MovingRects, t: int, depth: bool = True) -> tuple[CapturedFrame, np.ndarray]:
    img, labels = scene.frame(t)
    d = np.full(labels.shape, 1.0, np.float32) if depth else None  # a wall 1 m away
    return CapturedFrame(t, t * 33_000_000, img, depth=d, intrinsics=INTR), labels


def test_rgbd_boxes_follow_a_moving_shape() -> None:
    scene = MovingRects([RECT])
    pipe = CapturePipeline(PipelineConfig(window=WindowConfig(delay=2)))
    f0, _ = _frame(scene, 0)
    res = pipe.prompt(f"card:{scene.centre(0)[0]},{scene.centre(0)[1]}", f0)
    assert pipe.names == ["card"] and res.labels.dtype == np.uint8
    boxes = []
    for t in range(1, 25):
        f, truth = _frame(scene, t)
        res = pipe.process(f)
        assert set(res.stage_ms) >= {"track", "segment", "lift", "boxes", "window", "total"}
        assert res.tracks.points.shape[1] == 2 and len(res.tracks.part_ids) == len(
            res.tracks.visible)
        if res.boxes is not None:
            assert res.boxes.frame_id == t - 2  # the stated delay
            boxes.append(res.boxes)
    assert iou(res.labels == 1, truth == 1) > 0.85
    boxes += pipe.flush()
    assert boxes[-1].frame_id == 24
    assert all(b.valid[0] for b in boxes) and boxes[0].corners.shape == (1, 8, 3)
    # the card moved 4 px right and 2 px down per frame at 1 m depth
    moved = boxes[-1].world_from_box[0, :3, 3] - boxes[0].world_from_box[0, :3, 3]
    cam_moved = pipe.world_from_camera[:3, :3].T @ moved
    expect = np.array([4.0, 2.0]) * (boxes[-1].frame_id - boxes[0].frame_id) / INTR.fx
    np.testing.assert_allclose(cam_moved[:2], expect, atol=0.004)
    assert abs(cam_moved[2]) < 0.004


def test_monocular_states_its_assumptions_and_tracks() -> None:
    scene = MovingRects([RECT])
    pipe = CapturePipeline()
    f0, _ = _frame(scene, 0, depth=False)
    f0 = CapturedFrame(0, 0, f0.image)  # no intrinsics, no pose, no depth
    pipe.prompt(f"card:{scene.centre(0)[0]},{scene.centre(0)[1]}", f0)
    assert any("60 deg" in a for a in pipe.assumptions)
    assert any("ground" in a for a in pipe.assumptions)
    valid = []
    for t in range(1, 15):
        img, _ = scene.frame(t)
        res = pipe.process(CapturedFrame(t, t, img))
        if res.boxes is not None:
            valid.append(bool(res.boxes.valid[0]))
    assert valid and all(valid)


def test_fully_occluded_part_is_missing_and_warned() -> None:
    rects = [RECT[:5] + ((0.0, 0.0),), (60, 60, 100, 100, (200, 120, 40), (0.0, 0.0))]
    pipe = CapturePipeline(PipelineConfig(window=WindowConfig(delay=1, warn_frames=8)))
    # a hand slides over p0 (covering it wholly for frames ~27-45) and on, clipping p1's corner
    scene = MovingRects(rects, occluder=(-200, 140, 320, 200, (10.0, 0.0)))
    warned, truths, boxes = [], {}, []
    f0, truths[0] = _frame(scene, 0)
    clicks = " ".join(f"p{k}:{scene.centre(k)[0]},{scene.centre(k)[1]}" for k in range(2))
    pipe.prompt(clicks, f0)
    for t in range(1, 50):
        f, truths[t] = _frame(scene, t)
        res = pipe.process(f)
        warned += [e for e in res.events if e.kind == "occluded"]
        boxes += [res.boxes] if res.boxes is not None else []
    hidden = [not b.valid[0] for b in boxes if (truths[b.frame_id] == 1).sum() == 0]
    assert len(hidden) > 10 and np.mean(hidden) > 0.9  # marked missing, not frozen
    assert all(b.valid[1] for b in boxes)  # the other part carries on
    assert [e.part for e in warned] == ["p0"]


def test_prompt_errors_and_reprompt_adds_a_part() -> None:
    scene = MovingRects([RECT, (60, 60, 100, 100, (200, 120, 40), (0.0, 0.0))])
    pipe = CapturePipeline()
    f0, _ = _frame(scene, 0)
    with pytest.raises(RuntimeError, match="prompt"):
        pipe.process(f0)
    with pytest.raises(PromptError, match="outside the 640x480 image"):
        pipe.prompt("card:900,10", f0)
    pipe.prompt(f"card:{scene.centre(0)[0]},{scene.centre(0)[1]}", f0)
    f1, _ = _frame(scene, 1)
    pipe.process(f1)
    f2, _ = _frame(scene, 2)
    res = pipe.prompt(f"lid:{scene.centre(1)[0]},{scene.centre(1)[1]}", f2)
    assert pipe.names == ["card", "lid"]
    assert set(np.unique(res.labels)) >= {1, 2}
    for t in range(3, 8):
        res = pipe.process(_frame(scene, t)[0])
    assert res.boxes is not None and res.boxes.corners.shape == (2, 8, 3)


@pytest.mark.parametrize("parts, frames", [(1, 60), (6, 30)])
def test_synthetic_scene_rotation_error_under_5_degrees(parts: int, frames: int) -> None:
    row = run_scenario(Scenario(parts, "none", "walk", "rgbd"), frames=frames)
    assert row["rot_err_deg"] < 5.0
    assert row["trans_err_cm"] < 2.0
    assert row["mask_iou"] > (0.9 if parts == 1 else 0.75)
    assert row["tracked_frac"] > (0.95 if parts == 1 else 0.85)


def test_onnx_depth_model_turns_a_plain_video_into_rgbd(tmp_path) -> None:  # noqa: ANN001
    from tests.capture import onnx_fixtures

    model = onnx_fixtures.depth(tmp_path / "depth.onnx", metres=0.8)  # a wall 0.8 m away
    scene = MovingRects([RECT])
    pipe = CapturePipeline(PipelineConfig(depth_model=str(model)))
    f0, _ = _frame(scene, 0, depth=False)
    pipe.prompt(f"card:{scene.centre(0)[0]},{scene.centre(0)[1]}", f0)
    box0 = pipe.parts[0]
    depth_cam = (np.linalg.inv(pipe.world_from_camera) @ np.append(
        box0.world_from_part[:3, 3], 1.0))[2]
    assert abs(depth_cam - 0.8) < 0.01  # the model's metres, not the 1 m mono assumption
    for t in range(1, 8):
        res = pipe.process(_frame(scene, t, depth=False)[0])
    assert res.boxes is not None and res.boxes.valid[0]


def test_capture_show_and_eval_commands(tmp_path, capsys) -> None:  # noqa: ANN001
    import json

    import cv2

    from rt.cli import main

    scene = MovingRects([RECT[:2] + (80, 60) + RECT[4:]], size=(240, 320))
    video = tmp_path / "clip.mp4"
    writer = cv2.VideoWriter(str(video), cv2.VideoWriter_fourcc(*"mp4v"), 20, (320, 240))
    for t in range(12):
        writer.write(scene.frame(t)[0])
    writer.release()
    cx, cy = scene.centre(0)
    out = tmp_path / "show"
    assert main(["capture", "show", str(video), "--clicks", f"card:{cx},{cy}",
                 "--out", str(out), "--strip", "3", "--json", str(tmp_path / "st.json")]) == 0
    stab = json.loads((tmp_path / "st.json").read_text())
    (card,) = stab["parts"]
    assert card["name"] == "card" and card["tracked_frac"] == 1.0 and card["lost_frames"] == 0
    assert 0 < card["area_ratio_min"] <= card["area_ratio_max"] and 0 <= card["leak_frac"] <= 1
    assert stab["ms_per_frame"] > 0 and stab["frames"] == 12
    strip = cv2.imread(str(out) + "_strip.png")
    assert strip is not None and strip.shape[1] > 3 * 320
    assert (tmp_path / "show.mp4").stat().st_size > 0
    assert "assumed intrinsics: 60 deg" in capsys.readouterr().out
    assert main(["capture", "show", str(video), "--clicks", "card:900,10",
                 "--out", str(out)]) == 2
    assert "outside the 320x240 image" in capsys.readouterr().err

    rows_path = tmp_path / "rows.json"
    assert main(["capture", "eval", "--parts", "1", "--occlusion", "none", "--motions", "walk",
                 "--depth", "rgbd", "--frames", "12", "--camera", "fixed",
                 "--looks", "toy,plush", "--json", str(rows_path)]) == 0
    rows = json.loads(rows_path.read_text())
    assert [r["look"] for r in rows] == ["toy", "plush"]
    assert {"parts", "occlusion", "rot_err_deg", "trans_err_cm", "mask_iou", "tracked_frac",
            "ms_per_frame"} <= set(rows[0])
    assert main(["capture", "eval", "--parts", "5"]) == 2
