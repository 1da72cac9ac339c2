"""The page's wire schema and overlays: control parsing (property test: any JSON gives control
messages or a RequestError, never another exception), frame packing, occlusion warnings,
the composed JPEG."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.messages import GROUND_PART, MAX_PART_ID, BoxFrame, Click, ControlMessage, PartMasks
from rt.messages import PointTracks as Tracks
from rt.web.overlay import OcclusionMonitor, compose_jpeg
from rt.web.protocol import RequestError, pack_frame, parse_control, unpack_frame

from .conftest import boxes, video

json_values = st.recursive(
    st.none() | st.booleans() | st.integers(-10**6, 10**6) | st.floats(allow_nan=True)
    | st.text(max_size=20),
    lambda inner: st.lists(inner, max_size=4) | st.dictionaries(st.text(max_size=8), inner,
                                                                max_size=4),
    max_leaves=20)
point = st.fixed_dictionaries({"part": st.integers(-2, 9) | st.just("ground") | json_values,
                               "x": st.floats(-10, 700) | json_values,
                               "y": st.floats(-10, 500) | json_values})
requests = st.one_of(
    st.dictionaries(st.text(max_size=8), json_values, max_size=5),
    st.fixed_dictionaries({"type": st.sampled_from(["prompt", "text", "reset", "record",
                                                    "keyframe", "other"]),
                           "frame_id": st.integers(-2, 10) | json_values,
                           "points": st.lists(point, max_size=3) | json_values,
                           "text": st.text(max_size=30) | json_values,
                           "action": st.sampled_from(["start", "stop", "x"]),
                           "name": st.text(max_size=10) | json_values}))


def size(_fid: int) -> tuple[int, int]:
    return 640, 480


@settings(max_examples=120, deadline=None)
@given(requests)
def test_any_request_gives_messages_or_a_request_error(body: dict) -> None:
    try:
        msgs = parse_control(body, size)
    except RequestError as e:
        assert str(e)
        return
    assert msgs and all(isinstance(m, ControlMessage) for m in msgs)
    for m in msgs:
        if isinstance(m, Click):
            assert 0 <= m.x < 640 and 0 <= m.y < 480
            assert m.part == GROUND_PART or 0 <= m.part <= MAX_PART_ID


def test_prompt_before_any_frame_is_refused() -> None:
    body = {"type": "prompt", "frame_id": 0, "points": [{"part": 0, "x": 1, "y": 1}]}
    try:
        parse_control(body, lambda _f: None)
    except RequestError as e:
        assert "no video frame" in str(e)
    else:
        raise AssertionError("a prompt with no frame seen was accepted")


@given(st.dictionaries(st.sampled_from(["frame_id", "width", "height"]),
                       st.integers(0, 2**40)), st.binary(max_size=64))
def test_frame_packing_round_trips(header: dict, jpeg: bytes) -> None:
    head, data = unpack_frame(pack_frame(header, jpeg))
    assert head == {"type": "frame", **header} and data == jpeg


def test_occlusion_monitor_follows_the_window_rule() -> None:
    mon = OcclusionMonitor(["head", "body"])
    for i in range(14):
        mon.on_boxes(boxes(i, valid=False))
    assert mon.warnings() == []  # 14 frames: not yet
    mon.on_boxes(boxes(14, valid=False))
    assert mon.warnings() == ["head occluded: not seen for 15 frames"]
    mon.on_boxes(boxes(15, valid=True))
    assert mon.warnings() == []
    vis = np.array([True, False, False, True, True, True])
    mon.on_tracks(Tracks(frame_id=1, capture_ns=1, points=np.zeros((6, 2), np.float32),
                         part_ids=np.array([0, 0, 0, 1, 1, 1], np.uint8), visible=vis))
    assert mon.warnings() == ["head partly hidden: 33% of its points visible"]
    mon.reset()
    assert mon.warnings() == []


def test_composed_frame_shows_masks_tracks_and_projected_boxes() -> None:
    from capture.types import CameraIntrinsics

    frame = video(3)
    raw = cv2.imdecode(np.frombuffer(compose_jpeg(frame, None, None, None), np.uint8), 1)
    labels = np.zeros((480, 640), np.uint8)
    labels[100:200, 100:200] = 1
    masks = PartMasks(frame_id=3, capture_ns=1, labels=labels)
    tracks = Tracks(frame_id=3, capture_ns=1, points=np.array([[400, 400]], np.float32),
                    part_ids=np.array([1], np.uint8), visible=np.array([True]))
    intr = CameraIntrinsics.from_fov(640, 480, 60.0)
    wfc = np.eye(4)
    wfc[:3, 3] = [0.0, 0.1, -1.0]  # camera 1 m behind the box, looking along +Z
    box: BoxFrame = boxes(3)
    out = cv2.imdecode(np.frombuffer(compose_jpeg(frame, masks, tracks, box, (intr, wfc),
                                                  ["head"]), np.uint8), 1)
    diff = np.abs(out.astype(int) - raw.astype(int)).sum(axis=2) > 40
    assert diff[110:190, 110:190].mean() > 0.9  # the mask is tinted
    assert diff[397:404, 397:404].any()  # the track dot
    assert diff[200:280, 290:350].any()  # box edges around the image centre
    assert diff[300:380, 450:600].mean() < 0.01  # elsewhere the picture is unchanged
    no_cam = cv2.imdecode(np.frombuffer(compose_jpeg(frame, None, None, box), np.uint8), 1)
    assert np.abs(no_cam.astype(int) - raw.astype(int)).max() < 10  # no camera: no boxes


async def test_hub_survives_bad_stream_messages_and_a_failing_frame() -> None:
    import asyncio

    from rt.messages import encode
    from rt.web.streams import Client, StreamHub

    class Sock:  # a SUB socket double: two bad messages, then a good one, then nothing
        def __init__(self) -> None:
            self.items = [[b"\x93junk"], [b"\x81\xa1v\x02"], encode(boxes(1))]

        async def recv_multipart(self, copy: bool = False) -> list:
            if not self.items:
                await asyncio.sleep(3600)
            import zmq

            return [zmq.Frame(bytes(p)) for p in self.items.pop(0)]

    class WS:
        closed = False

        def __init__(self) -> None:
            self.sent: list = []

        async def send_str(self, text: str) -> None:
            self.sent.append(text)

        async def send_bytes(self, data: bytes) -> None:
            self.sent.append(data)

    hub = StreamHub(["head"], frame_fps=50)
    ws = WS()
    client = Client(ws)
    hub.clients.add(client)
    calls = {"n": 0}
    real = hub.compose

    def flaky(*args):  # noqa: ANN002, ANN202
        calls["n"] += 1
        if calls["n"] == 1:
            raise ValueError("boom")
        return real(*args)

    hub.compose = flaky  # type: ignore[method-assign]
    tasks = [asyncio.create_task(hub.read(Sock(), "boxes")), asyncio.create_task(hub.frame_loop()),
             asyncio.create_task(client.pump())]
    try:
        hub.on_message("video", video(1))
        for _ in range(200):  # until frame 1 failed (a busy machine may take a while)
            await asyncio.sleep(0.05)
            if hub.failures:
                break
        hub.on_message("video", video(2))
        for _ in range(200):
            await asyncio.sleep(0.05)
            if any(isinstance(m, bytes) for m in ws.sent):
                break
    finally:
        for t in tasks:
            t.cancel()
    assert hub.rejected == 2 and hub.failures == 1
    assert any(isinstance(m, str) and '"boxes"' in m for m in ws.sent)  # the good message
    assert any(isinstance(m, bytes) for m in ws.sent)  # frame 2 after frame 1 failed


def test_a_prompt_of_ground_clicks_only_is_refused_with_the_reason() -> None:
    body = {"type": "prompt", "frame_id": 3,
            "points": [{"part": "ground", "x": 10, "y": 20}, {"part": "ground", "x": 30, "y": 5}]}
    with pytest.raises(RequestError, match="only ground-board clicks; click at least one part"):
        parse_control(body, lambda _fid: (640, 480))
    body["points"].append({"part": 0, "x": 100, "y": 100})
    assert len(parse_control(body, lambda _fid: (640, 480))) == 3
