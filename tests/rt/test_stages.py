"""The stages' workers in-process: capture, track (clicks, snapshot/restore), box, generator
plumbing (with an explicit test double), record."""

from __future__ import annotations

import numpy as np
import pytest

from rt.messages import BoxFrame, Click, PartMasks, PointTracks, Reset, TextPrompt, VideoFrame
from rt.stages.box_stage import BoxWorker
from rt.stages.capture_stage import CaptureWorker
from rt.stages.generator_stage import GeneratorWorker, availability
from rt.stages.record_stage import RecordWorker
from rt.stages.track_stage import TrackWorker
from rt.worker import WorkerContext
from tests.rt.doubles import EchoTestGenerator, box_frame


@pytest.fixture(scope="module")
def scene():
    from rt.sources import synthetic_scene

    return synthetic_scene({"source": "synthetic"})


@pytest.fixture(scope="module")
def clicks_text(scene) -> str:
    from rt.demo import scripted_clicks

    return scripted_clicks(scene)


def video(scene, i: int, depth: bool = True) -> VideoFrame:
    from rt.stages.convert import frame_to_message

    return frame_to_message(scene.render(i, capture_ns=10**9 + i * 33_333_333), depth) \
        .with_stamp("capture", 10**9 + i * 33_333_333 + 1000)


def open_worker(w, name: str, offline: bool = True):
    w.open(WorkerContext(name, dict(w.params), offline=offline))
    return w


def camera(scene):
    from rt.sources import camera_to_dict

    return camera_to_dict(scene.intrinsics, scene.world_from_camera)


def test_capture_stage_sends_frames_with_depth_in_mm(scene) -> None:
    w = open_worker(CaptureWorker(source="synthetic", frames=3, realtime=False), "capture")
    got = []
    for _ in range(50):
        got += [m for _, m in w.produce(0.5)]
        if w.ended:
            break
    w.close()
    assert [m.frame_id for m in got] == [0, 1, 2] and w.ended
    assert got[0].depth.dtype == np.uint16 and got[0].pixels.shape == (480, 640, 3)
    z = scene.render(0).depth
    np.testing.assert_allclose(got[0].depth[240, 320], z[240, 320] * 1000, atol=1)
    assert w.counters()["captured"] == 3
    again = CaptureWorker(source="synthetic", frames=2, realtime=False)
    again.restore(w.snapshot())  # a restarted stage goes on numbering
    open_worker(again, "capture")
    ids = []
    for _ in range(50):
        ids += [m.frame_id for _, m in again.produce(0.5)]
        if again.ended:
            break
    again.close()
    assert ids == [3, 4]


def test_capture_stage_rate_cap_leaves_frames_out_at_the_source() -> None:
    """max_fps: a 60 fps scene capped at 30 publishes every other frame and counts the rest
    as source_limited (not rendered: source_skipped); the standard graph caps at 30 unless
    --capture-max-fps says otherwise."""
    import time

    from rt.graph import CAPTURE_MAX_FPS, standard_stages

    w = open_worker(CaptureWorker(source="synthetic", preset="box1", width=160, height=120,
                                  fps=60, max_fps=30, realtime=True), "capture", offline=False)
    got = []
    deadline = time.monotonic() + 0.6
    while time.monotonic() < deadline:
        got += [m for _, m in w.produce(0.05)]
    c = w.counters()
    w.close()
    assert len(got) >= 8 and set(np.diff([m.frame_id for m in got])) == {2}
    assert c["source_limited"] == c["source_skipped"] >= len(got) - 1
    stage = standard_stages({"source": "synthetic"}, camera=None, part_names=["a"],
                            generator=False)[0]
    assert stage.params["max_fps"] == CAPTURE_MAX_FPS == 30
    off = standard_stages({"source": "synthetic"}, camera=None, part_names=["a"],
                          generator=False, max_fps=0)[0]
    assert off.params["max_fps"] == 0


def test_depth_goes_to_mm_and_back_with_unknown_pixels_as_zero() -> None:
    from rt.stages.convert import depth_m_to_mm, depth_mm_to_m

    m = np.array([[0.5, 1.0004, 1.0006, np.nan], [np.inf, -1.0, 0.0, 65.536],
                  [65.5, 0.0004, 2.0, 3.25]], np.float32)
    mm = depth_m_to_mm(m)
    assert mm.dtype == np.uint16
    assert mm.tolist() == [[500, 1000, 1001, 0], [0, 0, 0, 0], [65500, 0, 2000, 3250]]
    back = depth_mm_to_m(mm)
    assert back.dtype == np.float32 and np.isnan(back[0, 3]) and np.isnan(back[1]).all()
    np.testing.assert_allclose(back[2, [0, 2, 3]], [65.5, 2.0, 3.25], rtol=1e-6)


def test_track_stage_clicks_before_frame_zero_give_boxes(scene, clicks_text) -> None:
    from rt.control import clicks_to_messages

    w = open_worker(TrackWorker(camera=camera(scene), part_names=list(scene.part_names)), "track")
    for c in clicks_to_messages(clicks_text, 0):
        w.on_control(c)
    outs = []
    for i in range(8):
        outs += list(w.process("video", video(scene, i)))
    boxes = [m for s, m in outs if s == "boxes_cam"]
    masks = [m for s, m in outs if s == "masks"]
    tracks = [m for s, m in outs if s == "tracks"]
    assert len(tracks) == 8 and len(masks) == 8
    # the causal window (delay 0): every frame's boxes leave with the frame itself
    assert [b.frame_id for b in boxes] == list(range(0, 8))
    b = boxes[-1]
    assert isinstance(b, BoxFrame) and list(b.part_ids) == list(range(scene.num_parts))
    assert b.stamps[0][0] == "capture" and b.capture_ns == 10**9 + 7 * 33_333_333
    gt = scene.render(b.frame_id).gt.corners
    err = np.linalg.norm(b.corners[b.valid].mean(1) - gt[b.valid].mean(1), axis=1)
    assert b.valid.sum() >= scene.num_parts // 2 and np.median(err) < 0.05
    assert isinstance(masks[0], PartMasks) and set(np.unique(masks[0].labels)) <= set(range(7))
    assert isinstance(tracks[0], PointTracks) and len(tracks[0].points) > 20
    assert w.counters()["prompts"] == 1


def test_track_stage_maps_ui_part_ids_and_survives_bad_clicks(scene) -> None:
    labels = scene.render(0).gt.labels
    ys, xs = np.nonzero(labels == 1)  # part 0 (torso), clicked as UI part 5
    w = open_worker(TrackWorker(camera=camera(scene)), "track")
    w.on_control(Click(control_id=1, x=float(np.median(xs)), y=float(np.median(ys)), part=5,
                       frame_id=0))
    w.on_control(Click(control_id=2, x=10, y=10, part=1, frame_id=0, positive=False))
    outs = []
    for i in range(4):
        outs += list(w.process("video", video(scene, i)))
    b = [m for s, m in outs if s == "boxes_cam"][-1]
    assert list(b.part_ids) == [5]
    m = [m for s, m in outs if s == "masks"][-1]
    assert set(np.unique(m.labels)) <= {0, 6}
    assert w.counters()["negative_clicks"] == 1
    w.on_control(Click(control_id=3, x=4000, y=10, part=2, frame_id=3))  # outside 640x480
    list(w.process("video", video(scene, 4)))
    assert w.counters()["bad_clicks"] == 1
    w.on_control(Click(control_id=4, x=300, y=200, part=2, frame_id=0))  # frame 0 left the ring?
    w.ring_size = 2
    list(w.process("video", video(scene, 5)))
    list(w.process("video", video(scene, 6)))
    w.on_control(Reset(control_id=5))
    assert list(w.process("video", video(scene, 7))) == []  # no parts after a reset


def test_track_stage_snapshot_restores_tracking_without_clicks(scene, clicks_text) -> None:
    from rt.control import clicks_to_messages

    first = open_worker(TrackWorker(camera=camera(scene), part_names=list(scene.part_names)),
                        "track")
    for c in clicks_to_messages(clicks_text, 0):
        first.on_control(c)
    for i in range(10):
        list(first.process("video", video(scene, i)))
    state = first.snapshot()
    assert set(state["parts"]) <= set(scene.part_names) and len(state["parts"]) >= 3
    again = TrackWorker(camera=None)  # the camera comes back from the snapshot
    open_worker(again, "track")
    again.restore(state)
    outs = []
    for i in range(10, 16):
        outs += list(again.process("video", video(scene, i)))
    boxes = [m for s, m in outs if s == "boxes_cam"]
    assert boxes and boxes[-1].valid.sum() >= 3
    names = [again.name_of(int(p)) for p in boxes[-1].part_ids]
    assert set(names) <= set(scene.part_names)


def test_box_stage_resamples_to_20_fps() -> None:
    w = open_worker(BoxWorker(fps=20.0), "box")
    out = []
    for i in range(31):
        out += list(w.process("boxes_cam", box_frame(i, capture_ns=10**9 + round(i * 1e9 / 30))))
    assert len(out) == 21 and all(s == "boxes" for s, _ in out)


def test_generator_stage_plumbing_with_a_test_double(tmp_path) -> None:
    w = GeneratorWorker(factory="tests.rt.doubles:EchoTestGenerator.load", max_age_ms=10_000)
    open_worker(w, "generator", offline=False)
    assert isinstance(w.gen, EchoTestGenerator)
    b1 = box_frame(1).with_stamp("track").with_stamp("box")
    assert list(w.process("boxes", b1)) == []  # the double holds 2 frames (its hop)
    b2 = box_frame(2).with_stamp("track").with_stamp("box")
    out = list(w.process("boxes", b2))
    assert [m.frame_id for _, m in out] == [1, 2]
    assert out[0][1].stamps == b1.stamps and out[1][1].capture_ns == b2.capture_ns
    old = box_frame(3, capture_ns=1)  # captured long ago: dropped, counted
    assert list(w.process("boxes", old)) == [] and w.counters()["dropped_stale"] == 1
    queued = box_frame(4, capture_ns=1).with_stamp("track", ns=2)  # waited long here too
    assert list(w.process("boxes", queued)) == [] and w.counters()["dropped_stale"] == 2
    late = box_frame(5, capture_ns=1).with_stamp("track")  # a slow track stage's newest
    w.process("boxes", late)
    assert w.counters()["dropped_stale"] == 2 and w.counters()["pushed"] == 3
    w.on_control(TextPrompt(control_id=1, text="a person walks forward"))
    assert w.gen.text.shape == (384,)
    w.on_control(TextPrompt(control_id=2, text=""))
    assert w.gen.text is None
    w.on_control(Reset(control_id=3))
    assert w.gen.resets == 1


def test_generator_stage_answers_a_backlog_with_one_window() -> None:
    from tests.rt.doubles import FlushingTestGenerator

    w = GeneratorWorker(factory="tests.rt.doubles:FlushingTestGenerator.load",
                        max_age_ms=10_000)
    open_worker(w, "generator", offline=False)
    assert isinstance(w.gen, FlushingTestGenerator)
    frames = [box_frame(i).with_stamp("box") for i in range(1, 4)]
    for b in frames:  # three frames arrive in one drained batch: queued, nothing yet
        assert list(w.process("boxes", b)) == []
    out = list(w.tick())  # the loop's turn: one window answers all three, in order
    assert [m.frame_id for _, m in out] == [1, 2, 3]
    assert [m.stamps for _, m in out] == [b.stamps for b in frames]
    assert w.gen.windows == 1 and w.counters()["windows"] == 1
    assert list(w.tick()) == []  # nothing waits: no window


def test_generator_availability_names_the_missing_files(tmp_path) -> None:
    why = availability(tmp_path)
    assert why is not None and "generator.onnx" in why and str(tmp_path) in why


def test_record_stage_writes_a_readable_recording(tmp_path, scene) -> None:
    from rt.messages import RecordStart, RecordStop
    from rt.recording import read_recording

    w = open_worker(RecordWorker(root=str(tmp_path), session={"x": 1}), "record")
    list(w.process("boxes", box_frame(0)))  # not recording yet
    w.on_control(RecordStart(control_id=1, name="take"))
    w.process("video", video(scene, 1, depth=False))
    w.process("boxes", box_frame(1))
    w.on_control(Click(control_id=2, x=1, y=1, part=0, frame_id=1))
    w.tick()
    w.on_control(RecordStop(control_id=3))
    w.process("boxes", box_frame(2))  # stopped: not written
    w.close()
    recs = list(read_recording(tmp_path / "take"))
    assert [r.stream for r in recs] == ["video", "boxes", "control"]
    bad = open_worker(RecordWorker(root=str(tmp_path), name="../escape"), "record")
    assert bad.counters()["refused"] == 1 and bad.writer is None


def test_generator_stage_tells_the_generator_the_named_sides() -> None:
    """Part names like arm_l / arm_r reach the generator as box-slot sides (models.sides),
    by each box frame's part ids, once per change."""
    w = GeneratorWorker(factory="tests.rt.doubles:EchoTestGenerator.load", max_age_ms=10_000,
                        part_names=["head", "arm_l", "arm_r"])
    w.open(WorkerContext("generator", dict(w.params), offline=True))
    f = box_frame(0, k=3)
    f = type(f)(frame_id=0, capture_ns=f.capture_ns, corners=f.corners,
                part_ids=np.array([2, 0, 1], np.uint8), valid=f.valid, confidence=f.confidence)
    list(w.process("boxes", f))
    list(w.process("boxes", f))  # the same parts: not told again
    assert len(w.gen.sides) == 1
    assert w.gen.sides[0].tolist() == [-1, 0, 1]
    plain = GeneratorWorker(factory="tests.rt.doubles:EchoTestGenerator.load")
    plain.open(WorkerContext("generator", dict(plain.params), offline=True))
    list(plain.process("boxes", box_frame(0, k=2)))
    assert plain.gen.sides == []  # no names: nothing to tell
