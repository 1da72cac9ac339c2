"""The live track stage tracks frames above ``max_side`` downscaled: what it publishes stays in
the camera's pixels (tracks, masks, snapshot) and its boxes in the world, as at the native
size; offline replay keeps the native frames."""

from __future__ import annotations

import numpy as np
import pytest

from rt.worker import WorkerContext

W, H = 1280, 720


def _run(max_side: int, offline: bool = False, frames: int = 12) -> tuple:
    from capture.prompts import parse_clicks
    from rt.control import clicks_to_messages
    from rt.demo import scripted_clicks
    from rt.sources import camera_to_dict, synthetic_scene
    from rt.stages.convert import frame_to_message
    from rt.stages.track_stage import TrackBoxWorker

    scene = synthetic_scene({"preset": "humanoid6", "width": W, "height": H, "fps": 30})
    clicks = scripted_clicks(scene)
    f0 = scene.render(0)
    w = TrackBoxWorker(camera=camera_to_dict(f0.intrinsics, f0.world_from_camera),
                       part_names=parse_clicks(clicks).names, fps=20, skip=False,
                       max_side=max_side)
    w.open(WorkerContext("track", dict(w.params), offline=offline))
    for c in clicks_to_messages(clicks, 0):
        w.on_control(c)
    out: dict[str, list] = {}
    errors = []
    for i in range(frames):
        frame = scene.render(i)
        for stream, msg in w.process("video", frame_to_message(frame, True)):
            out.setdefault(stream, []).append(msg)
            if stream == "boxes_cam" and msg.valid.any():
                gt = frame.gt.corners[msg.part_ids[msg.valid]]
                errors.append(np.linalg.norm(msg.corners[msg.valid] - gt, axis=-1).mean())
    return w, out, float(np.mean(errors))


@pytest.fixture(scope="module")
def runs() -> dict:
    return {"native": _run(0), "scaled": _run(640)}


def test_scaled_frames_publish_camera_pixels(runs: dict) -> None:
    w, out, _ = runs["scaled"]
    assert w.scale == pytest.approx(0.5)
    assert all(m.labels.shape == (H, W) for m in out["masks"])
    _, native, _ = runs["native"]
    tracks, masks = out["tracks"][-1], out["masks"][-1]
    assert tracks.points[:, 0].max() < W and tracks.points[:, 1].max() < H
    # the points lie on their own part's mask, both in camera pixels
    seen = tracks.visible
    x, y = np.round(tracks.points[seen]).astype(int).T
    on_own = masks.labels[y, x] == tracks.part_ids[seen] + 1
    assert on_own.mean() > 0.6, on_own.mean()
    # the same parts in the same places as tracked at the native size
    ref = native["masks"][-1].labels
    for label in set(np.unique(ref)) - {0}:
        a, b = ref == label, masks.labels == label
        assert (a & b).sum() / max((a | b).sum(), 1) > 0.5, label
    snap = w.snapshot()
    assert snap["camera"]["width"] == W and snap["camera"]["height"] == H
    pts = np.array([p for pts in snap["parts"].values() for p in pts])
    assert pts[:, 0].max() < W and pts[:, 1].max() < H and pts[:, 0].max() > 640


def test_scaled_boxes_are_as_good_as_native(runs: dict) -> None:
    native, scaled = runs["native"][2], runs["scaled"][2]
    assert scaled < max(1.25 * native, native + 0.02), (scaled, native)


def test_offline_and_small_frames_stay_native() -> None:
    w, out, _ = _run(640, offline=True, frames=2)
    assert w.scale == 1.0
    from rt.stages.track_stage import TrackWorker

    small = TrackWorker(max_side=640)
    small.open(WorkerContext("track", {}, offline=False))
    assert small._scale_for(640, 480) == 1.0
    assert small._scale_for(1920, 1080) == pytest.approx(1 / 3)
