"""The track stage with the box stage's resampling in its process (kind ``track_boxes``):
the 20 fps grid, skipping the camera frames the grid does not need, the order its outputs
leave in (the generator's boxes first), and the per-step times it reports."""

from __future__ import annotations

import numpy as np
import pytest

from rt.messages import BoxFrame, Click, Reset
from rt.resample import Resampler
from rt.stages.box_stage import BoxWorker
from rt.stages.track_stage import TrackBoxWorker, TrackWorker
from tests.rt.doubles import box_frame
from tests.rt.test_stages import camera, open_worker, video

FRAME_NS = 33_333_333


@pytest.fixture(scope="module")
def scene():
    from rt.sources import synthetic_scene

    return synthetic_scene({"source": "synthetic"})


@pytest.fixture(scope="module")
def clicks(scene) -> list[Click]:
    from rt.control import clicks_to_messages
    from rt.demo import scripted_clicks

    return clicks_to_messages(scripted_clicks(scene), 0)


def test_resampler_due_is_exactly_when_push_emits_something_new() -> None:
    r = Resampler(20.0, lead_s=0.025)
    due = []
    for i in range(12):
        b = box_frame(i)
        b = BoxFrame(frame_id=i, capture_ns=10**9 + i * FRAME_NS, stamps=(),
                     corners=b.corners, part_ids=b.part_ids, valid=b.valid,
                     confidence=b.confidence)
        d = r.due(b.capture_ns)
        if d:
            assert r.push(b), i  # a due frame emits at least one instant
        due.append(d)
    # 30 fps in, 20 out, 25 ms lead: frames 0, 1, 3, 4, 6, 7, ... (two in three)
    assert due == [True, True, False] * 4
    assert not r.due(10**9)  # older than the last pushed frame: push would ignore it
    assert r.due(10**9 + 11 * FRAME_NS + 10**9)  # after a gap the grid restarts: due


def test_live_track_boxes_skips_one_frame_in_three_and_keeps_the_20fps_grid(
        scene, clicks) -> None:
    w = open_worker(TrackBoxWorker(camera=camera(scene), part_names=list(scene.part_names)),
                    "track", offline=False)
    for c in clicks:
        w.on_control(c)
    outs = []
    for i in range(13):
        got = list(w.process("video", video(scene, i)))
        streams = [s for s, _ in got]
        if i > 0 and streams:  # the generator's boxes leave first, the masks' encoding last
            assert streams[0] == "boxes" and streams[-1] == "masks", streams
            assert streams.index("boxes_cam") < streams.index("tracks"), streams
        outs += got
    cam = [m.frame_id for s, m in outs if s == "boxes_cam"]
    assert cam == [0, 1, 3, 4, 6, 7, 9, 10, 12]
    assert w.counters()["skipped"] == 4
    assert len([m for s, m in outs if s == "tracks"]) == len(cam)
    grid = [m.capture_ns for s, m in outs if s == "boxes"]
    assert np.allclose(np.diff(grid), 50e6, atol=1) and grid[0] == 10**9
    assert grid[-1] == 10**9 + 8 * 50_000_000  # frame 12 (400 ms) is the 9th instant
    # the same frames through the old two-stage chain (offline: every frame processed) give
    # the same grid instants
    t = open_worker(TrackWorker(camera=camera(scene), part_names=list(scene.part_names)),
                    "track")
    b = open_worker(BoxWorker(), "box")
    for c in clicks:
        t.on_control(c)
    old = []
    for i in range(13):
        for s, m in t.process("video", video(scene, i)):
            if s == "boxes_cam":
                old += [x.capture_ns for _, x in b.process(s, m)]
    assert old == grid
    assert w.take_steps().keys() >= {"track", "segment", "boxes", "window", "total"}
    assert w.take_steps() == {}  # taken: the next report carries only newer frames


def test_a_skipped_frame_with_clicks_is_processed_and_offline_skips_nothing(
        scene, clicks) -> None:
    w = open_worker(TrackBoxWorker(camera=camera(scene), part_names=list(scene.part_names)),
                    "track", offline=False)
    for c in clicks:
        w.on_control(c)
    for i in range(2):
        list(w.process("video", video(scene, i)))
    labels = scene.render(2).gt.labels
    ys, xs = np.nonzero(labels == 1)
    w.on_control(Click(control_id=99, x=float(np.median(xs)), y=float(np.median(ys)), part=0,
                       frame_id=2))  # frame 2 is one the grid does not need
    outs = list(w.process("video", video(scene, 2)))
    assert [m.frame_id for s, m in outs if s == "boxes_cam"] == [2]
    assert w.counters()["skipped"] == 0 and w.counters()["prompts"] == 2
    w.on_control(Reset(control_id=100))
    assert list(w.process("video", video(scene, 3))) == []  # no parts after a reset

    off = open_worker(TrackBoxWorker(camera=camera(scene), part_names=list(scene.part_names)),
                      "track")
    for c in clicks:
        off.on_control(c)
    outs = []
    for i in range(6):
        outs += list(off.process("video", video(scene, i)))
    assert [m.frame_id for s, m in outs if s == "boxes_cam"] == list(range(6))
    assert off.counters()["skipped"] == 0


def test_skip_false_or_a_window_delay_processes_every_frame(scene, clicks) -> None:
    for params in ({"skip": False}, {"window_delay": 1}):
        w = open_worker(TrackBoxWorker(camera=camera(scene), part_names=list(scene.part_names),
                                       **params), "track", offline=False)
        for c in clicks:
            w.on_control(c)
        for i in range(6):
            list(w.process("video", video(scene, i)))
        assert w.counters()["skipped"] == 0, params


def test_live_frames_is_the_skip_pattern_of_the_live_stage() -> None:
    from rt.resample import live_frames

    times = [i * FRAME_NS for i in range(9)]
    assert live_frames(times) == [True, True, False] * 3
    assert live_frames(times, fps=30.0) == [True] * 9  # the grid as fast as the camera
    assert live_frames([0, 10**9]) == [True, True]  # a gap restarts the grid


def test_the_summary_shows_where_the_track_stage_spends_its_time() -> None:
    import io

    from rt.graph import print_summary

    s = {"p50": 10.0, "p95": 20.0, "p99": 30.0, "max": 40.0, "n": 5}
    rep = {"glass_to_skeleton_ms": s, "stages_ms": {"track": s},
           "proc_ms": {"track": {**s, "p50": 60.0}}, "cpu_ms": {"track": {**s, "p50": 40.0}},
           "wait_ms": {"track": {**s, "p50": 16.0}},
           "steps_ms": {"track": {"segment": s, "boxes": {**s, "p50": 25.0}}},
           "fps": {"skeleton": 20.0}, "drops": {"track": {"dropped": 3}},
           "skipped": {"track": 100}}
    out = io.StringIO()
    print_summary(rep, ["skeleton"], {}, out)
    text = out.getvalue()
    assert "processing per message ms, wall (CPU) p50/p95: track 60.0/20.0 (40.0/20.0)" in text
    assert "track steps ms (p50/p95): segment 10.0/20.0, boxes 25.0/20.0" in text
    assert "queued before processing ms (p50/p95; from the stage before's publication): " \
           "track 16.0/20.0" in text
    assert "not processed): track 100" in text and "drops: track {'dropped': 3}" in text
