"""The live web app: the real aiohttp app (:func:`rt.web.server.make_app`) on aiohttp's test
server with a real ControlHub and CameraRelay behind it (:class:`_Web`), and its schemas:
``POST /api/control`` (``http.control``), control messages on ``GET /ws``
(``http.websocket``) and WebRTC SDP offers on ``POST /offer`` (``http.offer``).
"""

from __future__ import annotations

import asyncio
import json
import shutil
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
from hypothesis import strategies as st

from bench.fuzz_schemas.common import (
    ACCEPTED,
    ANY_JSON,
    HANG_S,
    REJECTED,
    TOKEN,
    Crash,
    Schema,
    short,
)
from bench.fuzz_schemas.web_json import JsonCase, json_cases
from rt import messages as m


class _Web:
    """The real aiohttp app (:func:`rt.web.server.make_app`) with aiohttp's test server on a
    private event-loop thread, a real ControlHub (polled on its own thread) behind it, and a
    real :class:`rt.web.camera.CameraRelay` for ``/offer``."""

    def __init__(self) -> None:
        import zmq

        from rt.control import ControlHub

        self.dir = Path(tempfile.mkdtemp(prefix="dbxf-"))
        self.zctx = zmq.Context()
        self.control = ControlHub(self.zctx, f"ipc://{self.dir}/control-in.sock",
                                  f"ipc://{self.dir}/control.sock")
        self.stop = threading.Event()
        self.hub_thread = threading.Thread(target=self._hub_loop, name="fuzz-hub", daemon=True)
        self.hub_thread.start()
        self.loop = asyncio.new_event_loop()
        self.loop_thread = threading.Thread(target=self.loop.run_forever, name="fuzz-web",
                                            daemon=True)
        self.loop_thread.start()
        self.call(self._start())

    def _hub_loop(self) -> None:
        import zmq

        poller = zmq.Poller()
        for s in self.control.sockets:
            poller.register(s, zmq.POLLIN)
        while not self.stop.is_set():
            if poller.poll(20):
                self.control.poll_in()

    async def _start(self) -> None:
        from aiohttp.test_utils import TestClient, TestServer

        from rt.web.camera import CameraRelay
        from rt.web.launch import ControlSender
        from rt.web.server import WebContext, make_app
        from rt.web.streams import StreamHub

        self.sender = ControlSender()
        self.sender.endpoint = self.control.endpoint
        streams = StreamHub(["head", "body"])
        streams.on_message("video", m.VideoFrame(
            frame_id=7, capture_ns=time.monotonic_ns(), width=640, height=480,
            pixel_format="bgr8", pixels=np.zeros((480, 640, 3), np.uint8)))
        self.relay = CameraRelay(f"ipc://{self.dir}/camera.sock", ctx=self.zctx)
        self.ctx = ctx = WebContext(TOKEN, streams, self.sender, source="webrtc",
                                    record_root=self.dir / "recordings", offer=self.relay.offer)
        self.client = TestClient(TestServer(make_app(ctx)))
        await self.client.start_server()

    def call(self, coro: Any, timeout_s: float = HANG_S) -> Any:
        fut = asyncio.run_coroutine_threadsafe(coro, self.loop)
        try:
            return fut.result(timeout_s)
        except TimeoutError:
            fut.cancel()
            raise Crash(f"hang: no answer within {timeout_s:g} s") from None

    async def post(self, path: str, data: bytes, token: str) -> tuple[int, Any]:
        headers = {"X-Dancingbox-Token": TOKEN if token != "wrong" else "nope"}
        if token in ("query", "none"):
            headers = {}
        url = f"{path}?token={TOKEN}" if token == "query" else path
        async with self.client.post(url, data=data, headers=headers) as r:
            body = await r.read()
        try:
            return r.status, json.loads(body)
        except ValueError:
            raise Crash(f"HTTP {r.status} with a body that is not JSON: {short(body)}") from None

    async def _stop(self) -> None:
        await self.client.close()
        await self.relay.close()
        self.sender.close()

    def close(self) -> None:
        try:
            self.call(self._stop())
        finally:
            self.loop.call_soon_threadsafe(self.loop.stop)
            self.loop_thread.join(5.0)
            self.stop.set()
            self.hub_thread.join(5.0)
            self.zctx.destroy(linger=0)
            shutil.rmtree(self.dir, ignore_errors=True)


def _http_outcome(status: int, body: Any) -> str:
    if 400 <= status < 500:
        if not (isinstance(body, dict) and body.get("ok") is False
                and isinstance(body.get("error"), str) and body["error"]):
            raise Crash(f"HTTP {status} without an error text: {short(body)}")
        return REJECTED
    if status != 200:
        raise Crash(f"HTTP {status}: {short(body)}")
    return ACCEPTED


class HttpControlSchema(Schema):
    name = "http.control"
    what = "POST /api/control through aiohttp's test server and a real ControlHub"

    def open(self) -> None:
        self.web = _Web()

    def close(self) -> None:
        self.web.close()

    def strategy(self) -> st.SearchStrategy:
        from rt.web.protocol import MAX_REQUEST_BYTES

        return json_cases(MAX_REQUEST_BYTES)

    def check(self, case: JsonCase) -> str:
        from rt.web.protocol import RequestError, parse_control, parse_json

        status, body = self.web.call(self.web.post("/api/control", case.data, case.token))
        outcome = _http_outcome(status, body)
        if outcome == ACCEPTED:
            try:
                want = parse_control(parse_json(case.data), lambda _fid: (640, 480))
            except RequestError as e:
                raise Crash(f"HTTP 200 for a request parse_control refuses ({e})") from None
            if body.get("ok") is not True or len(body.get("control_ids", ())) != len(want):
                raise Crash(f"HTTP 200 with {short(body)} for {len(want)} messages")
        elif status == 403 and case.token in ("header", "query"):
            raise Crash("403 with the right token")
        return outcome


class WebSocketSchema(Schema):
    name = "http.websocket"
    what = "control messages (text and binary) on GET /ws through aiohttp's test server"

    def open(self) -> None:
        self.web = _Web()
        self.ws: Any = None

    def close(self) -> None:
        if self.ws is not None:
            self.web.call(self.ws.close())
        self.web.close()

    def strategy(self) -> st.SearchStrategy:
        from rt.web.protocol import MAX_REQUEST_BYTES

        return st.tuples(json_cases(MAX_REQUEST_BYTES), st.sampled_from(["text"] * 5 + ["bin"]))

    async def _exchange(self, case: JsonCase, kind: str) -> tuple[str, Any]:
        from aiohttp import WSMsgType

        if self.ws is None or self.ws.closed:
            self.ws = await self.web.client.ws_connect("/ws", headers={
                "X-Dancingbox-Token": TOKEN})
            hello = await self.ws.receive_json(timeout=5)
            if hello.get("type") != "hello":
                raise Crash(f"the WebSocket began with {short(hello)}")
        if kind == "text":
            await self.ws.send_str(case.text)
        else:
            await self.ws.send_bytes(case.data)
        while True:
            msg = await self.ws.receive(timeout=5)
            if msg.type == WSMsgType.TEXT:
                obj = json.loads(msg.data)
                if obj.get("type") == "reply":
                    return "reply", obj
            elif msg.type in (WSMsgType.CLOSE, WSMsgType.CLOSING, WSMsgType.CLOSED):
                return "closed", msg.data
            elif msg.type == WSMsgType.ERROR:
                return "error", msg.data

    def check(self, case: tuple[JsonCase, str]) -> str:
        from aiohttp import WSCloseCode

        from rt.web.protocol import MAX_REQUEST_BYTES

        jc, kind = case
        sent = len(jc.text.encode()) if kind == "text" else len(jc.data)
        what, reply = self.web.call(self._exchange(jc, kind))
        if what != "reply":
            if sent > MAX_REQUEST_BYTES and reply == WSCloseCode.MESSAGE_TOO_BIG:
                return REJECTED  # refused by the size limit: the server closes with 1009
            raise Crash(f"the server ended the WebSocket ({what}: {short(reply)})")
        if reply.get("ok") is True:
            if kind != "text":
                raise Crash("a binary message was accepted")
            return ACCEPTED
        if reply.get("ok") is False and isinstance(reply.get("error"), str) and reply["error"]:
            return REJECTED
        raise Crash(f"reply {short(reply)}")


# ===================================================================== WebRTC offer

#: An offer from aiortc's createOffer (a recvonly video transceiver), the fuzz template.
SDP_OFFER = "\r\n".join([
    "v=0", "o=- 4006060234 4006060234 IN IP4 0.0.0.0", "s=-", "t=0 0", "a=group:BUNDLE 0",
    "a=msid-semantic:WMS *", "m=video 9 UDP/TLS/RTP/SAVPF 97 98 99 100", "c=IN IP4 0.0.0.0",
    "a=sendonly", "a=extmap:1 urn:ietf:params:rtp-hdrext:sdes:mid", "a=mid:0",
    "a=msid:fbdddaa1-8167-41ea-918e-201cfd3436c2 84903c64-1297-484a-bd1b-c6ef3de31a49",
    "a=rtcp:9 IN IP4 0.0.0.0", "a=rtcp-mux", "a=ssrc-group:FID 2822243349 2730562506",
    "a=ssrc:2822243349 cname:ceea7912-c19a-41fa-b2f9-14a9c54b3792",
    "a=ssrc:2730562506 cname:ceea7912-c19a-41fa-b2f9-14a9c54b3792",
    "a=rtpmap:97 VP8/90000", "a=rtcp-fb:97 nack", "a=rtcp-fb:97 nack pli",
    "a=rtcp-fb:97 goog-remb", "a=rtpmap:98 rtx/90000", "a=fmtp:98 apt=97",
    "a=rtpmap:99 H264/90000", "a=rtcp-fb:99 nack pli",
    "a=fmtp:99 level-asymmetry-allowed=1;packetization-mode=1;profile-level-id=42001f",
    "a=rtpmap:100 rtx/90000", "a=fmtp:100 apt=99", "a=end-of-candidates",
    "a=ice-ufrag:IeG1", "a=ice-pwd:NLjw7fg10TFb348LgKP8yr",
    "a=fingerprint:sha-256 19:DD:B5:BE:72:43:E6:AB:9B:3B:26:E0:B1:DC:E8:98:F9:82:0A:84:8F:"
    "51:4B:B7:C4:37:93:23:B5:F0:2C:F7",
    "a=setup:actpass", ""])
_SDP_WORDS = st.sampled_from(["0", "-1", "99999999999999999999", "video", "audio",
                              "application", "UDP/TLS/RTP/SAVPF", "a=", "m=", "IN IP6 ::1",
                              "sha-999 00", "recvonly", "inactive", "x" * 300, "\x00", ""])


@st.composite
def sdp_bodies(draw: st.DrawFn) -> bytes:
    """/offer bodies: the template offer with lines dropped, repeated, rewritten or cut,
    other ``type`` values, wrong JSON types, random and over-size bodies."""
    lines = SDP_OFFER.split("\r\n")
    for _ in range(draw(st.integers(0, 4))):
        if not lines:
            break
        i = draw(st.integers(0, len(lines) - 1))
        op = draw(st.sampled_from(["drop", "dup", "word", "line", "cut"]))
        if op == "drop":
            del lines[i]
        elif op == "dup":
            lines.insert(i, lines[i])
        elif op == "word":
            words = lines[i].split(" ")
            words[draw(st.integers(0, len(words) - 1))] = draw(_SDP_WORDS | st.text(max_size=8))
            lines[i] = " ".join(words)
        elif op == "line":
            lines[i] = draw(st.text(max_size=40))
        else:
            lines = lines[:i]
    sdp: Any = "\r\n".join(lines)
    how = draw(st.sampled_from(["sdp"] * 6 + ["type", "value", "random", "size"]))
    kind: Any = "offer"
    if how == "type":
        kind = draw(st.sampled_from(["answer", "pranswer", "", "OFFER"]) | ANY_JSON)
    elif how == "value":
        sdp = draw(ANY_JSON)
    elif how == "random":
        return draw(st.binary(max_size=64))
    elif how == "size":
        sdp = "v=0\r\n" + "a=x\r\n" * draw(st.sampled_from([10, 13000, 14000]))
    return json.dumps({"sdp": sdp, "type": kind}, allow_nan=True).encode()


class OfferSchema(Schema):
    name = "http.offer"
    what = "POST /offer (WebRTC SDP) through aiohttp's test server into a real CameraRelay"

    def open(self) -> None:
        self.web = _Web()

    def close(self) -> None:
        self.web.close()

    def strategy(self) -> st.SearchStrategy:
        return sdp_bodies()

    def check(self, data: bytes) -> str:
        status, body = self.web.call(self.web.post("/offer", data, "header"))
        outcome = _http_outcome(status, body)
        if outcome == ACCEPTED and not (body.get("type") == "answer" and isinstance(
                body.get("sdp"), str) and body["sdp"].startswith("v=0")):
            raise Crash(f"HTTP 200 without an SDP answer: {short(body)}")
        if len(self.web.relay.pcs) > 1:
            raise Crash(f"{len(self.web.relay.pcs)} peer connections kept (one camera at a time)")
        return outcome
