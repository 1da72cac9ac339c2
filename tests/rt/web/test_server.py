"""The web app with aiohttp's test client and a real control hub: token, endpoints, errors,
the WebSocket schema, BVH downloads."""

from __future__ import annotations

import asyncio
import json

import aiohttp
import cv2
import numpy as np

from rt.messages import GROUND_PART, Click, RecordStart, Reset, TextPrompt
from rt.recording import RecordingWriter
from rt.web.protocol import MAX_REQUEST_BYTES, unpack_frame

from .conftest import TOKEN, boxes, skeleton, video


def accepted(hub_thread, n: int, timeout_s: float = 2.0) -> list:  # noqa: ANN001
    import time

    deadline = time.monotonic() + timeout_s
    while len(hub_thread.hub.accepted) < n and time.monotonic() < deadline:
        time.sleep(0.01)
    return list(hub_thread.hub.accepted)


async def test_token_is_required_on_every_control_and_data_endpoint(web) -> None:  # noqa: ANN001
    client, _ = web
    bad = {"X-Dancingbox-Token": "wrong"}
    for method, path in (("POST", "/api/control"), ("GET", "/api/state"),
                         ("GET", "/api/bvh"), ("POST", "/offer"), ("GET", "/ws")):
        for headers in ({}, bad):
            r = await client.request(method, path, headers=headers, data=b"{}")
            assert r.status == 403, (method, path, headers)
            assert "token" in (await r.json())["error"]
    r = await client.get("/api/state?token=s3cret-token")  # the query form works too
    assert r.status == 200


async def test_page_and_vendored_three_are_served_without_a_token(web) -> None:  # noqa: ANN001
    client, _ = web
    page = await (await client.get("/")).text()
    assert '"three": "/static/vendor/three.module.js"' in page and "cdn" not in page.lower()
    for path in ("/static/app.js", "/static/view3d.js", "/static/camera.js",
                 "/static/vendor/three.module.js", "/static/vendor/three.core.js",
                 "/static/vendor/OrbitControls.js", "/static/style.css"):
        r = await client.get(path)
        assert r.status == 200, path
        assert "http://" not in (await r.text())[:2000] or path.endswith("core.js")
    assert (await client.get("/static/../server.py")).status in (403, 404)


async def test_prompt_reaches_the_control_hub_as_clicks(web, control_hub) -> None:  # noqa: ANN001
    client, ctx = web
    body = {"type": "prompt", "frame_id": 7, "points": [
        {"part": 0, "x": 100, "y": 50.5}, {"part": 1, "x": 200, "y": 300, "positive": False},
        {"part": "ground", "x": 320, "y": 400}]}
    r = await client.post("/api/control", json=body, headers=TOKEN)
    reply = await r.json()
    assert r.status == 200 and reply == {"ok": True, "control_ids": [1, 2, 3]}
    clicks = accepted(control_hub, 3)
    assert [type(c) for c in clicks] == [Click] * 3
    assert [(c.part, c.x, c.y, c.frame_id, c.positive) for c in clicks] == [
        (0, 100.0, 50.5, 7, True), (1, 200.0, 300.0, 7, False), (GROUND_PART, 320.0, 400.0, 7,
                                                                  True)]
    for body in ({"type": "text", "text": " a person waves "}, {"type": "reset"},
                 {"type": "record", "action": "start", "name": "take1"}):
        assert (await (await client.post("/api/control", json=body, headers=TOKEN)).json())["ok"]
    msgs = accepted(control_hub, 6)[3:]
    assert isinstance(msgs[0], TextPrompt) and msgs[0].text == "a person waves"
    assert isinstance(msgs[1], Reset) and isinstance(msgs[2], RecordStart)
    assert ctx.hub.recording == "take1"


async def test_bad_requests_get_clear_errors_and_the_server_survives(web) -> None:  # noqa: ANN001
    client, _ = web
    cases = [
        (b"{not json", "bad JSON"),
        (b"[1, 2]", "expected a JSON object"),
        (b'{"type": "fly"}', "type: expected one of prompt"),
        (b'{"type": "prompt", "frame_id": 7, "points": [{"part": 0, "x": 640, "y": 10}]}',
         "(640, 10) is outside the 640x480 frame"),
        (b'{"type": "prompt", "frame_id": 7, "points": [{"part": 0, "x": -1, "y": 10}]}',
         "outside the 640x480 frame"),
        (b'{"type": "prompt", "frame_id": 7, "points": [{"part": 9, "x": 1, "y": 1}]}',
         "points[0].part: expected 0..7 or 'ground'"),
        (b'{"type": "prompt", "frame_id": -3, "points": []}', "frame_id"),
        (b'{"type": "prompt", "frame_id": 7, "points": [{"part": 0, "x": "a", "y": 1}]}',
         "points[0].x: expected a finite number"),
        (json.dumps({"type": "prompt", "frame_id": 7, "points": [
            {"part": 0, "x": 1, "y": 1}] * 65}).encode(), "at most 64"),
        (b'{"type": "record", "action": "start", "name": "../etc"}', "rec_start.name"),
        (b'{"type": "record", "action": "pause"}', "action"),
        (b'{"type": "text", "text": 5}', "text: expected a string"),
    ]
    for data, why in cases:
        r = await client.post("/api/control", data=data, headers=TOKEN)
        assert r.status == 400, data
        assert why in (await r.json())["error"], (data, await r.text())
    r = await client.post("/api/control", data=b"x" * (MAX_REQUEST_BYTES + 10), headers=TOKEN)
    assert r.status == 413 and "limit" in (await r.json())["error"]
    assert (await client.get("/api/state", headers=TOKEN)).status == 200


async def test_controls_before_the_graph_runs_are_refused(web) -> None:  # noqa: ANN001
    client, ctx = web
    ctx.send_control.endpoint = None
    r = await client.post("/api/control", json={"type": "reset"}, headers=TOKEN)
    assert r.status == 503 and "not started" in (await r.json())["error"]


async def _next(ws, kind: str, timeout_s: float = 15.0):  # noqa: ANN001, ANN202
    while True:
        msg = await asyncio.wait_for(ws.receive(), timeout_s)
        if kind == "frame" and msg.type == aiohttp.WSMsgType.BINARY:
            return unpack_frame(msg.data)
        if msg.type == aiohttp.WSMsgType.TEXT and json.loads(msg.data)["type"] == kind:
            return json.loads(msg.data)


async def test_websocket_streams_hello_frames_boxes_skeleton_and_stats(web) -> None:  # noqa: ANN001
    client, ctx = web
    hub = ctx.hub
    tasks = [asyncio.create_task(hub.frame_loop()),
             asyncio.create_task(hub.stats_loop(period_s=0.1))]
    try:
        async with client.ws_connect("/ws", headers=TOKEN) as ws:
            hello = await _next(ws, "hello")
            assert hello["v"] == 1 and hello["parts"][:2] == ["head", "body"]
            assert len(hello["parts"]) == 8 and len(hello["colors"]) == 8
            assert len(hello["joints"]) == 22 and hello["parents"][0] == -1
            assert len(hello["box_edges"]) == 12 and hello["camera"] is False
            hub.on_message("video", video(8))
            head, jpeg = await _next(ws, "frame")
            assert head == {"type": "frame", "frame_id": 8, "width": 640, "height": 480,
                            "overlay": False}
            img = cv2.imdecode(np.frombuffer(jpeg, np.uint8), cv2.IMREAD_COLOR)
            assert img.shape == (480, 640, 3) and img.std() > 20
            hub.on_message("boxes", boxes(3))
            b = await _next(ws, "boxes")
            assert np.asarray(b["corners"]).shape == (1, 8, 3) and b["valid"] == [True]
            hub.on_message("skeleton", skeleton(3))
            s = await _next(ws, "skeleton")
            assert np.asarray(s["positions"]).shape == (22, 3) and s["frame_id"] == 3
            assert 0 < s["latency_ms"] < 1000
            st = await _next(ws, "stats")
            assert {"fps", "latency_ms", "stages_ms", "warnings", "skeleton_frames",
                    "frames_skipped", "recording"} <= set(st)
            assert st["skeleton_frames"] == 1 and "generator" in st["stages_ms"]
    finally:
        for t in tasks:
            t.cancel()


async def test_websocket_control_replies_and_bad_messages(web, control_hub) -> None:  # noqa: ANN001
    client, _ = web
    async with client.ws_connect("/ws", headers=TOKEN) as ws:
        await _next(ws, "hello")
        await ws.send_str(json.dumps({"id": 5, "type": "keyframe", "label": "jump"}))
        assert await _next(ws, "reply") == {"type": "reply", "id": 5, "ok": True,
                                            "control_ids": [1]}
        await ws.send_str("{oops")
        r = await _next(ws, "reply")
        assert r["ok"] is False and "bad JSON" in r["error"]
        await ws.send_bytes(b"\x00\x01")
        assert "binary" in (await _next(ws, "reply"))["error"]
        await ws.send_str(json.dumps({"type": "text", "text": "x" * (MAX_REQUEST_BYTES + 1)}))
        msg = await asyncio.wait_for(ws.receive(), 15)
        assert msg.type in (aiohttp.WSMsgType.CLOSE, aiohttp.WSMsgType.CLOSED)
        assert ws.close_code == 1009  # message too big
    async with client.ws_connect("/ws?token=s3cret-token") as ws:  # still serving
        assert (await _next(ws, "hello"))["v"] == 1


async def test_bvh_of_the_live_take_and_of_a_recording(web, control_hub, tmp_path) -> None:  # noqa: ANN001
    client, ctx = web
    r = await client.get("/api/bvh?take=live", headers=TOKEN)
    assert r.status == 404 and "no skeleton frames" in (await r.json())["error"]
    for i in range(12):
        ctx.hub.on_message("skeleton", skeleton(i, x=0.01 * i))
    r = await client.get("/api/bvh", headers=TOKEN)
    text = await r.text()
    assert r.status == 200 and "live-take.bvh" in r.headers["Content-Disposition"]
    assert text.startswith("HIERARCHY") and "Frames: 12" in text
    writer = RecordingWriter(ctx.record_root, "take2", session={})
    for i in range(5):
        writer.write("skeleton", skeleton(i))
    writer.close()
    assert (await (await client.get("/api/state", headers=TOKEN)).json())["hello"]["takes"] == [
        "take2"]
    r = await client.get("/api/bvh?take=take2", headers=TOKEN)
    assert r.status == 200 and "Frames: 5" in await r.text()
    r = await client.get("/api/bvh?take=..", headers=TOKEN)
    assert r.status == 400
    r = await client.get("/api/bvh?take=nope", headers=TOKEN)
    assert r.status == 404 and "no recording named 'nope'" in (await r.json())["error"]
    # a Reset from the page starts a new live take
    await client.post("/api/control", json={"type": "reset"}, headers=TOKEN)
    assert (await client.get("/api/bvh", headers=TOKEN)).status == 404


async def test_page_warns_while_the_camera_sends_no_frames(web) -> None:  # noqa: ANN001
    import time

    from rt.web.streams import StreamHub

    client, ctx = web
    hub = ctx.hub
    fresh = StreamHub(["head"])  # nothing arrived yet: quiet at first, then a warning
    assert fresh.stats()["warnings"] == []
    fresh.started -= 3.0
    assert fresh.stats()["warnings"][0].startswith(
        "camera: no frames yet after 3.0 s — is it plugged in? the capture stage keeps retrying")
    def camera(st: dict) -> list[str]:
        return [w for w in st["warnings"] if w.startswith("camera")]

    async def stats_until(ws, ok) -> dict:  # noqa: ANN001 - stats queued earlier are skipped
        for _ in range(40):
            st = await _next(ws, "stats")
            if ok(st):
                return st
        raise AssertionError(f"no such stats message; last: {st}")

    task = asyncio.create_task(hub.stats_loop(period_s=0.05))
    try:
        async with client.ws_connect("/ws", headers=TOKEN) as ws:
            await _next(ws, "hello")
            assert camera(await _next(ws, "stats")) == []  # frames flow
            # the last frame came 4 s ago: the camera was unplugged
            hub.on_message("video", video(8), recv_ns=time.monotonic_ns() - 4_000_000_000)
            st = await stats_until(ws, camera)
            assert st["warnings"][0].startswith("camera: no frames for 4.")
            assert st["warnings"][0].endswith(" s — disconnected? the capture stage is retrying")
            hub.on_message("video", video(9))  # it is back: the warning goes
            await stats_until(ws, lambda st: not camera(st))
    finally:
        task.cancel()
