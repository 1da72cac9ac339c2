"""Bad inputs through the stages (issue #10, "Hardening"): each gets a clear message and the
stage keeps running. Camera missing / unplugged / hung, broken video files, bad clicks,
NaN or infinite boxes, bad ONNX model files, an over-long text prompt."""

from __future__ import annotations

import re
import threading
import time
from pathlib import Path

import cv2
import numpy as np
import pytest

import capture.sources.webcam as webcam
from rt.stages.capture_stage import CaptureWorker
from rt.worker import WorkerContext

# ------------------------------------------------------------------ helpers


def open_logged(worker, name: str, offline: bool = True):  # noqa: ANN001, ANN201
    """Open ``worker`` with a context whose log lines are kept in ``worker.lines``."""
    worker.lines = []
    ctx = WorkerContext(name, dict(worker.params), offline=offline)
    ctx.log = worker.lines.append
    worker.open(ctx)
    return worker


class FakeDevice:
    """A camera that can be unplugged and plugged back: every open makes a FakeCam of it.

    hang_first: the first camera's read blocks until ``release`` is set (a hung driver)."""

    def __init__(self, plugged: bool = True, hang_first: bool = False) -> None:
        self.plugged = plugged
        self.opens = 0
        self.hang_first = hang_first
        self.release = threading.Event()

    def factory(self, index: int | str) -> FakeCam:
        self.opens += 1
        return FakeCam(self, hang=self.hang_first and self.opens == 1)


class FakeCam:
    """cv2.VideoCapture stand-in: frames while the device is plugged, failed reads when not."""

    def __init__(self, dev: FakeDevice, hang: bool) -> None:
        self.dev, self.hang, self.n = dev, hang, 0

    def isOpened(self) -> bool:  # noqa: N802 - OpenCV's name
        return self.dev.plugged

    def set(self, prop: int, value: float) -> bool:
        return True

    def read(self):  # noqa: ANN201
        time.sleep(0.003)
        if self.hang and self.n >= 3:
            self.dev.release.wait()
        if not self.dev.plugged:
            return False, None
        self.n += 1
        return True, np.full((48, 64, 3), self.n % 250, np.uint8)

    def release(self) -> None:
        pass


def increasing(msgs: list) -> bool:
    """Frame ids strictly increase (read-latest may skip ids of frames it dropped)."""
    ids = [m.frame_id for m in msgs]
    return all(b > a for a, b in zip(ids, ids[1:], strict=False))


def run_until(worker, cond, timeout_s: float = 5.0) -> list:  # noqa: ANN001
    """produce() like the stage loop until cond(messages so far) holds; -> the messages."""
    got: list = []
    deadline = time.monotonic() + timeout_s
    while not cond(got):
        assert time.monotonic() < deadline, f"timed out; log: {worker.lines}"
        got += [m for _, m in worker.produce(0.02)]
    return got


@pytest.fixture
def device(monkeypatch: pytest.MonkeyPatch):  # noqa: ANN201
    dev = FakeDevice()
    monkeypatch.setattr(webcam, "open_capture", dev.factory)
    yield dev
    dev.release.set()


def camera_worker(**kw) -> CaptureWorker:  # noqa: ANN003
    return CaptureWorker(source="webcam", device=97, retry_s=0.05, retry_max_s=0.2, **kw)


# ------------------------------------------------------------------ camera


def test_camera_missing_at_start_is_retried_then_found(device: FakeDevice,
                                                       monkeypatch: pytest.MonkeyPatch) -> None:
    import rt.stages.capture_stage as capture_stage

    monkeypatch.setattr(capture_stage, "LOG_EVERY_S", 0.5)  # 30 s in use
    device.plugged = False
    w = open_logged(camera_worker(), "capture")  # does not raise: the stage keeps running
    assert w.counters()["source_down"] == 1 and not w.ended
    why = webcam.why_not_open(97)
    stop = " " if why.endswith("?") else ". "
    assert w.lines == [f"webcam 97: {why}{stop}Retrying in 0.05 s (then every 0.2 s at most); the "
                       "rest of the pipeline keeps running"]
    if Path("/dev").is_dir() and not Path("/dev/video97").exists():
        assert why == "no such camera (/dev/video97 does not exist): is it plugged in?"
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.8:  # several attempts, backing off; a reminder at 0.5 s
        assert list(w.produce(0.02)) == []
    assert 3 <= w.counters()["source_retries"] <= 8 and len(w.lines) == 2
    assert re.fullmatch(rf"webcam 97 still unavailable after \d s \(\d attempts; last: webcam "
                        rf"97: {re.escape(why)}\); retrying every 0.2 s", w.lines[1])
    device.plugged = True
    got = run_until(w, lambda g: len(g) >= 3)
    w.close()
    assert got[0].frame_id < 3 and increasing(got)
    c = w.counters()
    assert c["source_down"] == 0 and c["source_reconnects"] == 1 and c["captured"] >= 3
    assert re.fullmatch(r"webcam 97 is back after \d\.\d s \(\d attempts in all\); frame "
                        r"numbering goes on at 0", w.lines[-1])


def test_camera_unplugged_mid_run_reconnects_and_numbering_goes_on(device: FakeDevice) -> None:
    w = open_logged(camera_worker(), "capture")
    before = run_until(w, lambda g: len(g) >= 5)
    device.plugged = False  # reads fail -> the source's failure cap -> reconnecting
    before += run_until(w, lambda g: w.counters()["source_down"] == 1)
    last = before[-1].frame_id
    assert increasing(before)
    t0 = time.monotonic()
    while time.monotonic() - t0 < 0.5:
        assert list(w.produce(0.02)) == []
    device.plugged = True
    after = run_until(w, lambda g: len(g) >= 3)
    w.close()
    assert last < after[0].frame_id < last + 5 and increasing(after)  # numbering goes on
    assert after[0].capture_ns > before[-1].capture_ns
    c = w.counters()
    assert c["source_reconnects"] == 1 and c["source_down"] == 0 and not w.ended
    assert c["captured"] >= len(before) + len(after)  # both lives of the source counted
    assert w.lines[0] == (f"webcam 97 lost after frame {last}: webcam 97: 30 consecutive failed "
                          "reads (last: read returned no frame). Retrying in 0.05 s (then every "
                          "0.2 s at most); the rest of the pipeline keeps running")
    assert w.lines[1].startswith("webcam 97: ")  # the reopen fails: said once, not per attempt
    assert len(w.lines) == 3 and w.lines[2].startswith("webcam 97 is back after ")


def test_hung_camera_is_dropped_after_the_stall_time(device: FakeDevice) -> None:
    device.hang_first = True  # the first camera's read blocks after 3 frames
    w = open_logged(camera_worker(stall_s=0.3), "capture")
    got = run_until(w, lambda g: w.counters()["source_reconnects"] == 1 and len(g) >= 6)
    w.close()
    assert increasing(got)
    assert re.match(r"webcam 97 lost after frame \d: no frame for 0\.3 s\. Retrying", w.lines[0])
    device.release.set()  # the stuck read returns; that reader thread releases its camera


def test_finite_source_that_cannot_open_is_not_retried(tmp_path: Path) -> None:
    bad = tmp_path / "notes.mp4"
    bad.write_text("a shopping list\n")
    w = open_logged(CaptureWorker(source="file", path=str(bad), realtime=False), "capture")
    assert w.ended and list(w.produce(0.02)) == []
    assert w.lines == [f"cannot open the source: video {bad}: it is a text file, not a video "
                       "(not retried)"]
    w.close()
    w = open_logged(CaptureWorker(source="file", path=str(tmp_path / "gone.mp4")), "capture")
    assert w.ended and w.lines == [f"cannot start: source file: {tmp_path / 'gone.mp4'} does not "
                                   "exist"]


def _numbered_video(path: Path, n: int = 20) -> Path:
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"MJPG"), 25.0, (64, 48))
    for i in range(n):
        img = np.full((48, 64, 3), 20 + 9 * i, np.uint8)
        img[:12, :16] = 255
        writer.write(img)
    writer.release()
    return path


def test_video_broken_midway_ends_the_capture_stage_naming_the_frame(tmp_path: Path) -> None:
    data = _numbered_video(tmp_path / "full.avi").read_bytes()
    cut = tmp_path / "cut.avi"
    cut.write_bytes(data[: int(len(data) * 0.6)])
    w = open_logged(CaptureWorker(source="file", path=str(cut), realtime=False), "capture")
    got = run_until(w, lambda g: w.ended)
    w.close()
    n = len(got)
    assert 1 <= n <= 15 and [m.frame_id for m in got] == list(range(n))
    assert w.lines == [f"source ended: video {cut}: frames {n}-19 of 20 cannot be decoded (the "
                       f"file is truncated or corrupt from frame {n} on); the stream ended after "
                       f"frame {n - 1}"]
    full = open_logged(CaptureWorker(source="file", path=str(tmp_path / "full.avi"),
                                     realtime=False), "capture")
    assert len(run_until(full, lambda g: full.ended)) == 20
    full.close()
    assert full.lines == [f"source ended: video {tmp_path / 'full.avi'}, 20 frames"]


def test_build_source_probes_video_files(tmp_path: Path) -> None:
    from rt.sources import SourceConfigError, build_source

    junk = tmp_path / "clip.xyz"
    junk.write_bytes(bytes(range(256)) * 8)
    with pytest.raises(SourceConfigError, match=re.escape(
            f"source file: video {junk}: not a video OpenCV/FFmpeg can decode (the extension "
            "'.xyz' is not a video format")):
        build_source({"source": "file", "path": str(junk)})
    good = _numbered_video(tmp_path / "ok.avi", 3)
    assert not build_source({"source": "file", "path": str(good)}).is_open


# ------------------------------------------------------------------ clicks and parts

RECT = (250, 180, 140, 110, (40, 60, 200), (3.0, 0.0))


def rect_video(scene, t: int):  # noqa: ANN001, ANN201 - MovingRects -> VideoFrame with depth
    from capture.types import CapturedFrame
    from rt.stages.convert import frame_to_message

    img, labels = scene.frame(t)
    f = CapturedFrame(t, 10**9 + t * 33_333_333, img, depth=np.full(labels.shape, 1.0, np.float32))
    return frame_to_message(f).with_stamp("capture")


def test_bad_clicks_are_refused_with_the_reason_and_tracking_goes_on() -> None:
    from rt.messages import GROUND_PART, Click
    from rt.stages.track_stage import TrackWorker
    from tests.capture.scenes import MovingRects

    scene = MovingRects([RECT])
    w = open_logged(TrackWorker(part_names=["card"]), "track")
    x, y = scene.centre(0)
    w.on_control(Click(control_id=1, x=x, y=y, part=0, frame_id=0))
    w.on_control(Click(control_id=2, x=900, y=10, part=1, frame_id=1))  # beyond 640x480
    w.on_control(Click(control_id=3, x=320, y=470, part=GROUND_PART, frame_id=2))  # no part
    boxes = []
    for t in range(6):
        boxes += [m for s, m in w.process("video", rect_video(scene, t)) if s == "boxes_cam"]
    assert w.lines == [
        "clicks on frame 1 refused: part 'part1': point (900, 10) lies outside the 640x480 "
        "image (x in [0, 639], y in [0, 479])",
        "clicks on frame 2 refused: only a ground click: click at least one part too (the "
        "ground click is used with the parts' clicks)"]
    c = w.counters()
    assert c["bad_clicks"] == 2 and c["prompts"] == 1
    # card tracked; the causal window sends each of the 6 frames' boxes with the frame
    assert len(boxes) == 6 and all(b.valid.tolist() == [True] for b in boxes)


def test_more_than_eight_parts_is_refused_everywhere() -> None:
    from capture.pipeline import CapturePipeline
    from capture.prompts import PromptError, parse_clicks
    from capture.types import CapturedFrame
    from rt.control import CommandError, parse_command
    from rt.messages import Click, MessageError
    from rt.web.protocol import RequestError, parse_control
    from tests.capture.scenes import MovingRects

    nine = " ".join(f"p{i}:{20 + 60 * i},40" for i in range(9))
    with pytest.raises(PromptError, match=r"^9 parts clicked; at most 8 are allowed$"):
        parse_clicks(nine)  # --clicks of every command
    with pytest.raises(MessageError, match=re.escape(
            "click.part: expected an integer in [-1, 7], got 8")):
        Click(control_id=0, x=1.0, y=1.0, part=8, frame_id=0)  # the control wire
    with pytest.raises(CommandError, match=re.escape(
            "click: click.part: expected an integer in [-1, 7], got 8")):
        parse_command("click 8 10 10")  # --stdin console
    with pytest.raises(RequestError, match=re.escape(
            "points[0].part: expected 0..7 or 'ground', got 8")):  # the web page
        parse_control({"type": "prompt", "frame_id": 0,
                       "points": [{"part": 8, "x": 1, "y": 1}]}, lambda f: (640, 480))
    # prompting 8 parts, then one more later: refused, the 8 carry on
    rects = [(10 + 70 * i, 200, 60, 60, (40 + 20 * i, 200 - 15 * i, 90), (0.0, 0.0))
             for i in range(9)]
    scene = MovingRects(rects)
    img, _ = scene.frame(0)
    pipe = CapturePipeline()
    frame = CapturedFrame(0, 0, img, depth=np.full(img.shape[:2], 1.0, np.float32))
    pipe.prompt(" ".join(f"p{i}:{40 + 70 * i},230" for i in range(8)), frame)
    with pytest.raises(PromptError, match=r"^9 parts in all; at most 8$"):
        pipe.prompt(f"p8:{40 + 70 * 8},230", frame)
    assert pipe.names == [f"p{i}" for i in range(8)]
    res = pipe.process(CapturedFrame(1, 1, img, depth=frame.depth))
    assert set(np.unique(res.labels)) >= set(range(1, 9))


# ------------------------------------------------------------------ NaN and infinite boxes


def test_nonfinite_boxes_are_sent_as_missing_counted_and_logged() -> None:
    import dataclasses

    from rt.stages.track_stage import TrackWorker
    from tests.capture.scenes import MovingRects

    scene = MovingRects([RECT, (60, 60, 100, 100, (200, 120, 40), (0.0, 0.0))])
    w = open_logged(TrackWorker(part_names=["card", "lid"]), "track")
    clicks = " ".join(f"{n}:{scene.centre(k)[0]},{scene.centre(k)[1]}"
                      for k, n in enumerate(["card", "lid"]))
    from rt.control import clicks_to_messages

    for c in clicks_to_messages(clicks, 0):
        w.on_control(c)
    real = w.pipe.process

    def poisoned(frame):  # noqa: ANN001, ANN202 - a fit that diverged: NaN, inf
        res = real(frame)
        if res.boxes is not None:
            corners = res.boxes.corners.copy()
            conf = res.boxes.confidence.astype(float).copy()
            if res.boxes.frame_id % 2:
                corners[0, 3] = np.nan
            else:
                corners[0, 0, 0] = np.inf
                conf[1] = np.nan
            res.boxes = dataclasses.replace(res.boxes, corners=corners, confidence=conf)
        return res

    w.pipe.process = poisoned
    boxes = []
    for t in range(12):
        boxes += [m for s, m in w.process("video", rect_video(scene, t)) if s == "boxes_cam"]
    # the causal window: every frame's boxes leave with it (12 frames, 12 box frames); frame
    # 0's come from the prompt, which the poisoned process() does not touch
    assert len(boxes) == 12 and all(np.isfinite(b.corners).all() for b in boxes)
    assert boxes[0].frame_id == 0 and boxes[0].valid.tolist() == [True, True]
    boxes = boxes[1:]
    assert [b.valid.tolist() for b in boxes] == [[False, b.frame_id % 2 == 1] for b in boxes]
    assert all(b.confidence[0] == 0 for b in boxes)
    assert w.counters()["nonfinite_boxes"] == 16  # 11 frames: part 0 each, part 1 on even ones
    assert w.lines[0] == ("frame 1: part 'card' has a non-finite box (NaN or inf "
                          "corners/confidence): sent as missing (#1)")
    assert len(w.lines) == 5  # the first five, then every 100th


def test_box_stage_marks_far_boxes_missing() -> None:
    from rt.messages import BoxFrame
    from rt.stages.box_stage import BoxWorker
    from tests.rt.doubles import box_frame

    w = open_logged(BoxWorker(), "box")
    out = []
    for i in range(6):
        b = box_frame(i, capture_ns=10**9 + i * 50_000_000, k=2)
        if i >= 3:  # part 1 diverges to 1e6 m (finite, so the wire lets it through)
            corners = b.corners.copy()
            corners[1] *= 1e7
            b = BoxFrame(frame_id=i, capture_ns=b.capture_ns, corners=corners,
                         part_ids=b.part_ids, valid=b.valid, confidence=b.confidence)
        out += [m for _, m in w.process("boxes_cam", b)]
    assert [m.valid.tolist() for m in out] == [[True, True]] * 3 + [[True, False]] * 3
    assert w.counters()["implausible_boxes"] == 3
    assert w.lines[0] == ("frame 3: part 1 box lies 3.5e+06 m out (more than 100 m): marked "
                          "missing (#1)")


@pytest.fixture(scope="module")
def generator():  # noqa: ANN201 - the committed generator (models/weights/generator)
    from models.inference import StreamingGenerator
    from rt.stages.generator_stage import availability, default_model_dir

    if availability() is not None:
        pytest.skip(f"no committed generator: {availability()}")
    return lambda: StreamingGenerator.load(default_model_dir())


def test_generator_treats_nan_and_inf_boxes_as_missing(generator) -> None:  # noqa: ANN001
    from tests.rt.doubles import box_frame

    a, b = generator(), generator()
    for i in range(4):
        good = box_frame(i, x=0.01 * i, k=3)
        bad = good.corners.copy()
        bad[1, 2] = np.inf
        bad[2] = np.nan
        out_a = a.push(i, i * 50_000_000, bad, np.ones(3, bool))  # valid, but not finite
        clean = good.corners.copy()
        clean[1:] = 0.0
        out_b = b.push(i, i * 50_000_000, clean, np.array([True, False, False]))
        assert len(out_a) == len(out_b) == 1
        np.testing.assert_array_equal(out_a[0].positions, out_b[0].positions)
        assert np.isfinite(out_a[0].positions).all()
    assert a.masked_boxes == 8 and b.masked_boxes == 0


def test_generator_never_publishes_a_nonfinite_window(generator, caplog) -> None:  # noqa: ANN001
    from tests.rt.doubles import box_frame

    gen = generator()
    real = gen.den
    broken = {"on": False}

    def den(*args):  # noqa: ANN002, ANN202 - the real model, or NaN while "broken"
        x0 = real(*args)
        return np.full_like(x0, np.nan) if broken["on"] else x0

    gen.den = den
    # 7 boxes: a count the motion library does not serve, so every window is the denoiser's
    # (the library serves 1-6 boxes from the stream's first frame)
    k = 7
    pushed = [gen.push(i, i, box_frame(i, k=k).corners, np.ones(k, bool)) for i in range(3)]
    broken["on"] = True
    assert gen.push(3, 3, box_frame(3, k=k).corners, np.ones(k, bool)) == []
    assert gen.dropped_frames == 1 and len(gen.published) == 0  # history restarted
    assert "a window came out non-finite" in caplog.text
    broken["on"] = False
    again = gen.push(4, 4, box_frame(4, k=k).corners, np.ones(k, bool))
    assert [len(p) for p in pushed] == [1, 1, 1] and len(again) == 1
    assert np.isfinite(again[0].positions).all() and again[0].frame_id == 4


class NaNTestGenerator:
    """TEST DOUBLE (not a model): answers each box frame at once; frames whose id is odd come
    out NaN, as from a model that diverged."""

    @staticmethod
    def load(model_dir) -> NaNTestGenerator:  # noqa: ANN001
        return NaNTestGenerator()

    def push(self, frame_id, capture_ns, corners, valid, generate: bool = True) -> list:  # noqa: ANN001
        from models.inference import SkeletonOut
        from models.skeleton import CANONICAL, NUM_JOINTS

        rot = np.broadcast_to(np.eye(3), (NUM_JOINTS, 3, 3))
        pos = CANONICAL.fk(rot, np.array([0.0, 0.9, 0.0]))[0]
        if frame_id % 2:
            pos = pos * np.nan
        q = np.tile([1.0, 0, 0, 0], (NUM_JOINTS, 1))
        return [SkeletonOut(frame_id, capture_ns, pos, q, np.zeros(3), np.zeros(4, bool))]

    def set_text(self, embedding) -> None:  # noqa: ANN001
        self.text = embedding

    def reset(self) -> None:
        pass


def test_generator_stage_drops_nonfinite_skeletons() -> None:
    from rt.stages.generator_stage import GeneratorWorker
    from tests.rt.doubles import box_frame

    w = open_logged(GeneratorWorker(factory="tests.rt.test_bad_inputs:NaNTestGenerator.load"),
                    "generator")
    out = []
    for i in range(4):
        out += [m for _, m in w.process("boxes", box_frame(i))]
    assert [m.frame_id for m in out] == [0, 2]
    assert w.counters()["nonfinite_skeletons"] == 2
    assert w.lines[0] == ("frame 1: the generator's skeleton is not finite (NaN/inf): not "
                          "published (#1)")


# ------------------------------------------------------------------ a part whose mask vanishes


def test_covered_part_is_missing_then_comes_back_and_the_page_says_so() -> None:
    from capture.pipeline import CapturePipeline, PipelineConfig
    from capture.types import CapturedFrame
    from capture.window import WindowConfig
    from rt.stages.convert import estimate_to_boxes
    from rt.web.overlay import OcclusionMonitor
    from tests.capture.scenes import MovingRects

    rects = [(250, 180, 140, 110, (40, 60, 200), (0.0, 0.0)),
             (60, 60, 100, 100, (200, 120, 40), (0.0, 0.0))]
    # a hand sweeps over "card" (wholly covered for frames 14-22) and off it again
    scene = MovingRects(rects, occluder=(-200, 140, 320, 200, (20.0, 0.0)))
    pipe = CapturePipeline(PipelineConfig(window=WindowConfig(delay=1, warn_frames=5)))
    monitor = OcclusionMonitor(["card", "lid"], warn_frames=5)

    def frame(t: int) -> tuple[CapturedFrame, np.ndarray]:
        img, labels = scene.frame(t)
        return CapturedFrame(t, t * 33_000_000, img, depth=np.full(labels.shape, 1.0,
                                                                     np.float32)), labels

    f0, _ = frame(0)
    pipe.prompt(" ".join(f"{n}:{scene.centre(k)[0]},{scene.centre(k)[1]}"
                         for k, n in enumerate(["card", "lid"])), f0)
    seen, boxes, events, page = {}, [], [], {}
    for t in range(1, 45):
        f, seen[t] = frame(t)
        res = pipe.process(f)
        events += [(e.kind, e.part, e.frame_id) for e in res.events
                   if e.kind in ("occluded", "recovered")]
        if res.boxes is not None:
            boxes.append(res.boxes)
            monitor.on_boxes(estimate_to_boxes(res.boxes))
            page[res.boxes.frame_id] = monitor.warnings()
    assert all(np.isfinite(b.corners).all() for b in boxes)  # never garbage
    hidden = [b for b in boxes if b.frame_id in seen and (seen[b.frame_id] == 1).sum() == 0]
    assert len(hidden) >= 8 and not any(b.valid[0] for b in hidden)  # missing, not frozen
    assert all(b.valid[1] for b in boxes)  # the other part carries on
    assert [k for k, p, _ in events] == ["occluded", "recovered"] and {p for _, p, _ in
                                                                         events} == {"card"}
    back = [b for b in boxes if b.frame_id > events[1][2]]
    assert len(back) >= 5 and all(b.valid[0] for b in back)  # it came back ...
    before = boxes[0].world_from_box[0, :3, 3]
    assert np.linalg.norm(back[-1].world_from_box[0, :3, 3] - before) < 0.03  # ... where it is
    warned = [w for ws in page.values() for w in ws]
    assert "card occluded: not seen for 5 frames" in warned
    assert page[boxes[-1].frame_id] == []  # and the page's warning went away


# ------------------------------------------------------------------ ONNX model files


def _graph(path: Path, inputs: dict, outputs: dict, node) -> Path:  # noqa: ANN001
    import onnx
    from onnx import helper

    graph = helper.make_graph(
        [node], "g", [helper.make_tensor_value_info(n, t, s) for n, (t, s) in inputs.items()],
        [helper.make_tensor_value_info(n, t, s) for n, (t, s) in outputs.items()])
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), path)
    return path


def _generator_graph(path: Path, **changes) -> Path:  # noqa: ANN003
    """A graph with the generator's inputs (x0 = x_t); ``changes`` replace an input's or the
    output's (type, shape)."""
    from onnx import TensorProto as T
    from onnx import helper

    f = T.FLOAT
    inputs = {"x_t": (f, ["B", "T", 139]), "t": (T.INT64, ["B"]),
              "history": (f, ["B", "T", 139]), "hist_mask": (f, ["B", "T"]),
              "text": (f, ["B", 384]), "text_keep": (f, ["B"]),
              "corners": (f, ["B", "T", "K", 8, 3]), "valid": (T.BOOL, ["B", "T", "K"])}
    outputs = {"x0": (f, ["B", "T", 139])}
    for name, spec in changes.items():
        (outputs if name == "x0" else inputs)[name] = spec
    source = "x_t" if outputs["x0"] == inputs["x_t"] else "hist_mask"
    return _graph(path, inputs, outputs, helper.make_node("Identity", [source], ["x0"]))


def test_generator_model_files_missing_invalid_or_wrong_shaped(tmp_path: Path) -> None:
    from onnx import TensorProto as T

    from models.inference import ModelFileError, OnnxDenoiser, StreamingGenerator
    from rt.stages.generator_stage import GeneratorWorker, availability

    junk = tmp_path / "junk.onnx"
    junk.write_text("this is a README, not a model\n")
    cases = [
        (tmp_path / "missing.onnx", "does not exist"),
        (junk, "cannot be loaded (not a valid ONNX file?): "),
        (_generator_graph(tmp_path / "dim.onnx", x_t=(T.FLOAT, ["B", "T", 100])),
         "input 'x_t' has shape (B, T, 100), expected (B, T, 139)"),
        (_generator_graph(tmp_path / "text.onnx", text=(T.FLOAT, [1, 512])),
         "input 'text' has shape (1, 512), expected (B, 384)"),
        (_generator_graph(tmp_path / "rank.onnx", corners=(T.FLOAT, ["B", "T", 8, 3])),
         "input 'corners' has shape (B, T, 8, 3), expected (B, T, K, 8, 3)"),
        (_generator_graph(tmp_path / "type.onnx", valid=(T.FLOAT, ["B", "T", "K"])),
         "input 'valid' is tensor(float), expected tensor(bool)"),
        (_generator_graph(tmp_path / "out.onnx", x0=(T.FLOAT, ["B", "T"])),
         "output 'x0' has shape (B, T), expected (B, T, 139)"),
    ]
    for path, why in cases:
        with pytest.raises(ModelFileError, match=re.escape(f"generator model {path}")
                           + ".*" + re.escape(why)):
            OnnxDenoiser(path)
    # in a model folder: availability says why (the graph then runs without the generator),
    # and a generator stage started anyway fails at open, naming the file
    folder = tmp_path / "gen"
    folder.mkdir()
    _generator_graph(folder / "generator.onnx", x_t=(T.FLOAT, ["B", "T", 100]))
    np.savez(folder / "normalizer.npz", mean=np.zeros(139, np.float32),
             std=np.ones(139, np.float32))
    assert availability(folder) == (
        f"generator model unusable: generator model {folder / 'generator.onnx'}: input 'x_t' "
        "has shape (B, T, 100), expected (B, T, 139)")
    with pytest.raises(ModelFileError, match="input 'x_t' has shape"):
        GeneratorWorker(model_dir=str(folder)).open(WorkerContext("generator"))
    _generator_graph(folder / "generator.onnx")  # a good graph; a bad normaliser
    (folder / "normalizer.npz").write_bytes(b"PK\x03\x04 broken")
    with pytest.raises(ModelFileError, match=re.escape(
            f"generator normaliser {folder / 'normalizer.npz'} cannot be read")):
        StreamingGenerator.load(folder)
    np.savez(folder / "normalizer.npz", mean=np.zeros(100), std=np.ones(100))
    assert "'mean' has shape (100,)" in availability(folder)
    np.savez(folder / "normalizer.npz", mean=np.zeros(139), std=np.ones(139))
    (folder / "generator.json").write_text('{"streaming": {"stepz": 2}}')
    assert "generator settings" in availability(folder) and "stepz" in availability(folder)
    (folder / "generator.json").unlink()
    assert availability(folder) is None


def test_plugin_model_files_fail_the_track_stage_at_open_naming_the_file(tmp_path: Path) -> None:
    import onnx

    from capture.onnx_models import ModelError
    from rt.stages.track_stage import TrackWorker
    from tests.capture import onnx_fixtures

    gray = onnx_fixtures.segmenter(tmp_path / "gray.onnx")
    model = onnx.load(gray)  # the same segmenter declared for 1-channel images
    model.graph.input[0].type.tensor_type.shape.dim[1].dim_value = 1
    onnx.save(model, gray)
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"\x00\x01 not protobuf")
    cases = [
        ({"segmenter_model": str(tmp_path / "nope.onnx")},
         f"segmenter model '{tmp_path / 'nope.onnx'}': file not found"),
        ({"tracker_model": str(junk)}, f"point tracker model '{junk}' is not a valid ONNX model"),
        ({"segmenter_model": str(gray)},
         f"segmenter model '{gray}': input 'image' has shape (1, 1, 64, 64), expected "
         "(1, 3, H, W)"),
    ]
    for params, why in cases:
        with pytest.raises(ModelError, match="^" + re.escape(why)):
            TrackWorker(**params).open(WorkerContext("track"))


# ------------------------------------------------------------------ a 10,000-character prompt


def test_long_text_prompt_is_refused_at_every_entry_point() -> None:
    from models.text_encoder import TextEncoder
    from rt.control import CommandError, parse_command
    from rt.messages import MAX_TEXT_CHARS, MessageError, TextPrompt
    from rt.web.protocol import RequestError, parse_control

    text = ("a person waves " * 667)[:9_999] + "!"  # 10,000 characters
    limit = "is 10000 characters long; the limit is 1000"
    assert MAX_TEXT_CHARS == 1000
    with pytest.raises(MessageError, match=f"^text.text: {limit}$"):
        TextPrompt(control_id=0, text=text)
    with pytest.raises(RequestError, match=f"^text.text: {limit}$"):  # the web page
        parse_control({"type": "text", "text": text}, lambda f: None)
    with pytest.raises(CommandError, match=f"^text: text.text: {limit[:-5]}"):  # --stdin
        parse_command("text " + text)
    with pytest.raises(ValueError, match=re.escape(
            "texts[0] is 10000 characters long; the limit is MAX_TEXT_CHARS=1000 (a prompt is "
            "a sentence, e.g. 'a person waves with the left hand')")):
        TextEncoder.load().encode([text])  # takes / export / keyframe commands


def test_generator_stage_says_when_a_prompt_is_cut_or_refused(monkeypatch) -> None:  # noqa: ANN001
    import models.text_encoder as te
    from rt.messages import TextPrompt
    from rt.stages.generator_stage import GeneratorWorker

    w = open_logged(GeneratorWorker(factory="tests.rt.doubles:EchoTestGenerator.load"),
                    "generator")
    long = "a person walks forward then turns around " * 24  # 984 characters, ~200 tokens
    w.on_control(TextPrompt(control_id=1, text=long))
    assert w.gen.text.shape == (384,) and np.isfinite(w.gen.text).all()
    cut = w.text_encoder.cut_at(long)
    assert 500 < cut < len(long)
    assert w.lines == [f"text prompt is longer than the text model reads: only its first {cut} "
                       f"characters are used ({long[:cut][-40:]!r} is the last part read)"]
    assert w.text_encoder.cut_at("a person waves") is None
    w.text_encoder = None  # the text model's files are gone: refused, the stage goes on

    def missing(*a, **k):  # noqa: ANN002, ANN003, ANN202
        raise FileNotFoundError("text-encoder weights not found: /x/minilm_l6_int8.npz")

    monkeypatch.setattr(te.TextEncoder, "load", staticmethod(missing))
    before = w.gen.text
    w.on_control(TextPrompt(control_id=2, text="a person jumps"))
    assert w.gen.text is before and w.counters()["text_refused"] == 1
    assert w.lines[-1] == ("text prompt refused (14 characters): text-encoder weights not "
                           "found: /x/minilm_l6_int8.npz; the previous prompt stays")


def test_estimate_to_boxes_sends_nonfinite_parts_as_missing() -> None:
    """The shared conversion itself never sends a NaN, inf or float32-overflowing box as valid
    (whoever calls it; the track stage only counts and logs them)."""
    from types import SimpleNamespace

    from rt.stages.convert import estimate_to_boxes

    corners = np.ones((4, 8, 3))
    corners[1, 2, 0] = np.nan
    corners[2, 0, 1] = 1e300  # finite in float64, inf in the message's float32
    est = SimpleNamespace(frame_id=3, capture_ns=7, corners=corners,
                          valid=np.ones(4, bool), confidence=np.array([0.9, 0.8, 0.7, np.inf]))
    b = estimate_to_boxes(est)
    assert b.valid.tolist() == [True, False, False, False]
    assert np.isfinite(b.corners).all() and (b.corners[1:] == 0).all()
    assert b.confidence.tolist() == pytest.approx([0.9, 0.0, 0.0, 0.0])
