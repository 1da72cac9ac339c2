"""Camera mode at the track/frame level: an aiortc track into the relay, the relay's frames
into the capture stage, and the /offer signalling (aioice skips 127.0.0.1, so a loopback
peer connection cannot complete everywhere; the frame path is tested by feeding a
MediaStreamTrack directly)."""

from __future__ import annotations

import asyncio
import fractions
import time
from pathlib import Path

import numpy as np
import pytest
import zmq
from aiohttp.test_utils import TestClient, TestServer

from rt.messages import VideoFrame, decode, encode
from rt.web.camera import CameraRelay
from rt.web.relay_stage import RelayCaptureWorker
from rt.web.server import WebContext, make_app
from rt.web.streams import StreamHub
from rt.worker import WorkerContext

from .conftest import TOKEN, video


def pattern(i: int, w: int, h: int) -> np.ndarray:
    img = np.zeros((h, w, 3), np.uint8)
    img[..., 0] = (np.arange(w)[None, :] * 255 // w).astype(np.uint8)
    img[..., 1] = (i * 4) % 256  # unique for the 60 frames of a test track
    img[h // 4: h // 2, w // 4: w // 2, 2] = 255
    return img


def fake_track(n: int, w: int = 320, h: int = 240):  # noqa: ANN201 - aiortc track
    from aiortc.mediastreams import MediaStreamError, MediaStreamTrack
    from av import VideoFrame as AvFrame

    class Track(MediaStreamTrack):
        kind = "video"

        def __init__(self) -> None:
            super().__init__()
            self.i = 0

        async def recv(self) -> AvFrame:
            if self.i >= n:
                raise MediaStreamError
            await asyncio.sleep(1 / 30)
            frame = AvFrame.from_ndarray(pattern(self.i, w, h), format="bgr24")
            frame.pts, frame.time_base = self.i * 3000, fractions.Fraction(1, 90000)
            self.i += 1
            return frame

    return Track()


def receive(sock: zmq.Socket, n: int, timeout_s: float = 15.0) -> list[VideoFrame]:
    out: list[VideoFrame] = []
    deadline = time.monotonic() + timeout_s
    while len(out) < n and time.monotonic() < deadline:
        if sock.poll(100):
            out.append(decode(sock.recv_multipart()))
    return out


@pytest.mark.parametrize("size,expect", [((320, 240), (320, 240)), ((1280, 720), (640, 360))])
def test_relay_publishes_the_tracks_frames(short_dir: Path, size, expect) -> None:  # noqa: ANN001
    endpoint = f"ipc://{short_dir}/camera.sock"
    ctx = zmq.Context()
    relay = CameraRelay(endpoint, ctx=ctx)
    sub = ctx.socket(zmq.SUB)
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(endpoint)
    time.sleep(0.2)  # the subscription reaches the PUB
    try:
        relay.attach(fake_track(60, *size), loop=None)  # 2 s: ample for the slow joiner
        frames = receive(sub, 3)
        assert len(frames) >= 3
        for f in frames:
            assert (f.width, f.height) == expect and f.pixel_format == "bgr8"
            assert f.depth is None and f.capture_ns <= time.monotonic_ns()
        if size == expect:  # lossless path: the exact pixels of one of the track's frames
            i = [k for k in range(60) if np.array_equal(frames[0].pixels, pattern(k, *size))]
            assert len(i) == 1
        else:  # downscaled: the red square keeps its place
            red = frames[0].pixels[..., 2] > 128
            ys, xs = np.nonzero(red)
            assert abs(xs.mean() - expect[0] * 3 / 8) < 4 and abs(ys.mean() - expect[1] * 3 / 8) < 4
        deadline = time.monotonic() + 15
        while relay.thread.is_alive() and time.monotonic() < deadline:
            time.sleep(0.05)  # the track ends -> the relay thread ends
        assert not relay.thread.is_alive() and relay.sent >= 3
    finally:
        relay.detach()
        relay.pub.close(0)
        sub.close(0)
        ctx.destroy(linger=0)


def test_relay_capture_stage_renumbers_and_keeps_the_newest(short_dir: Path) -> None:
    endpoint = f"ipc://{short_dir}/camera.sock"
    ctx = zmq.Context()
    pub = ctx.socket(zmq.XPUB)  # a PUB that tells when the stage has subscribed
    pub.bind(endpoint)
    worker = RelayCaptureWorker(endpoint=endpoint)
    worker.restore({"next_frame_id": 100})  # a restarted stage continues the numbering
    worker.open(WorkerContext("capture"))
    try:
        assert pub.poll(15000) and pub.recv()[:1] == b"\x01"  # subscribed
        assert list(worker.produce(0.05)) == []  # no camera yet: nothing, no error
        sent = [video(5, 64, 48), video(6, 64, 48), video(7, 64, 48)]
        pub.send_multipart([b"\x93garbage"])
        for m in sent:
            pub.send_multipart(encode(m))
        time.sleep(0.5)  # all four are in the stage's queue
        out = list(worker.produce(1.0))
        assert len(out) == 1
        stream, msg = out[0]
        assert stream == "video" and msg.frame_id == 100 and msg.stamps == ()
        assert msg.capture_ns == sent[-1].capture_ns
        assert np.array_equal(msg.pixels, sent[-1].pixels)
        assert worker.counters() == {"captured": 1, "source_dropped": 2, "rejected": 1}
        assert worker.snapshot() == {"next_frame_id": 101}
    finally:
        worker.close()
        pub.close(0)
        ctx.destroy(linger=0)
    with pytest.raises(ValueError, match="endpoint"):
        RelayCaptureWorker()


async def _offer_sdp(with_video: bool = True) -> tuple[object, str]:
    from aiortc import RTCPeerConnection

    pc = RTCPeerConnection()
    if with_video:
        pc.addTrack(fake_track(1000))
    else:
        pc.addTransceiver("audio", direction="sendonly")
    await pc.setLocalDescription(await pc.createOffer())
    return pc, pc.localDescription.sdp


async def test_offer_gets_an_answer_and_bad_offers_get_errors(short_dir: Path) -> None:
    from aiortc import RTCSessionDescription

    relay = CameraRelay(f"ipc://{short_dir}/camera.sock", ctx=zmq.Context())
    ctx = WebContext("s3cret-token", StreamHub(), None, source="webrtc",  # type: ignore[arg-type]
                     offer=relay.offer)
    client = TestClient(TestServer(make_app(ctx)))
    await client.start_server()
    pcs = []
    try:
        pc, sdp = await _offer_sdp()
        pcs.append(pc)
        r = await client.post("/offer", json={"sdp": sdp, "type": "offer"}, headers=TOKEN)
        answer = await r.json()
        assert r.status == 200 and answer["type"] == "answer"
        assert "m=video" in answer["sdp"] and "a=recvonly" in answer["sdp"]
        await pc.setRemoteDescription(RTCSessionDescription(**answer))  # a valid answer
        assert len(relay.pcs) == 1
        hello = (await (await client.get("/api/state", headers=TOKEN)).json())["hello"]
        assert hello["camera"] is True and hello["source"] == "webrtc"
        pc2, sdp2 = await _offer_sdp(with_video=False)
        pcs.append(pc2)
        for body, why in (({"sdp": sdp, "type": "answer"}, "expected 'offer'"),
                          ({"sdp": "hello", "type": "offer"}, "expected an SDP offer"),
                          ({"sdp": "v=0\r\nm=nonsense\r\n", "type": "offer"}, "bad SDP offer"),
                          ({"sdp": sdp2, "type": "offer"}, "no video track")):
            r = await client.post("/offer", json=body, headers=TOKEN)
            assert r.status == 400, body
            assert why in (await r.json())["error"]
        assert len(relay.pcs) == 1  # refused offers leave no peer connection behind
    finally:
        for pc in pcs:
            await pc.close()
        await relay.close()
        await client.close()
        relay.ctx.destroy(linger=0)

