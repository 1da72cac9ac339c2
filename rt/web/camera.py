"""Camera mode: the page's camera (``getUserMedia``) over WebRTC into the live graph.

Signalling follows aiortc's server example: the page POSTs its offer ``{"sdp", "type":
"offer"}`` to ``/offer`` and gets the answer; the browser then streams its camera to the
server. :class:`CameraRelay` hands the received video track to
:class:`capture.sources.webrtc.WebRTCTrackSource` (read-latest, on the server's event loop)
and a relay thread publishes each frame as a :class:`rt.messages.VideoFrame` on a PUB
socket; the graph's capture stage (:class:`rt.web.relay_stage.RelayCaptureWorker`) reads
that socket. One camera at a time: a new offer replaces the previous peer connection.

Frames wider than ``max_width`` are downscaled (the classical tracker is real-time on two
cores at 640x480; phones often send 1280x720).
"""

from __future__ import annotations

import asyncio
import dataclasses
import logging
import threading
from concurrent.futures import ThreadPoolExecutor
from typing import Any

import zmq

from rt.messages import encode
from rt.transport import open_socket
from rt.web.protocol import MAX_REQUEST_BYTES, RequestError

log = logging.getLogger(__name__)
MAX_WIDTH = 640  # see the module docstring


class CameraRelay:
    """endpoint: where the relay binds its PUB socket (loopback: ipc:// or tcp 127.0.0.1)."""

    def __init__(self, endpoint: str, *, ctx: zmq.Context | None = None,
                 max_width: int = MAX_WIDTH) -> None:
        self.endpoint = endpoint
        self.ctx = ctx or zmq.Context.instance()
        self.pub = open_socket(self.ctx, zmq.PUB, endpoint, bind=True)
        self.max_width = max_width
        self.pcs: set[Any] = set()
        self.source: Any = None
        self.thread: threading.Thread | None = None
        self.stop_event = threading.Event()
        self.sent = 0
        self.tracks = 0
        self.lock = threading.RLock()  # attach / detach run on the attach thread
        self.closed = False
        # One thread of its own: queued attaches each join the previous relay (~0.2 s) and
        # must not starve the loop's default executor (DNS lookups of ICE gathering run there).
        self.attacher = ThreadPoolExecutor(1, thread_name_prefix="webrtc-attach")

    # ------------------------------------------------------------------ signalling

    async def offer(self, body: dict[str, Any]) -> dict[str, str]:
        """A page's offer -> the answer (RequestError when the offer is unusable)."""
        from aiortc import RTCPeerConnection, RTCSessionDescription

        sdp, kind = body.get("sdp"), body.get("type")
        if kind != "offer":
            raise RequestError(f"type: expected 'offer', got {kind!r:.60}")
        if not isinstance(sdp, str) or not sdp.startswith("v=0"):
            raise RequestError("sdp: expected an SDP offer (text starting with 'v=0')")
        if len(sdp) > MAX_REQUEST_BYTES:
            raise RequestError(f"sdp: {len(sdp)} characters; the limit is {MAX_REQUEST_BYTES}")
        pc = RTCPeerConnection()
        self.pcs.add(pc)
        loop = asyncio.get_running_loop()

        @pc.on("track")
        def on_track(track: Any) -> None:
            if track.kind == "video":
                # Not on the loop: attach joins the previous relay and source threads, which
                # wait for this very loop (the server would stall for their 0.2 s polls).
                loop.run_in_executor(self.attacher, self.attach, track, loop)

        @pc.on("connectionstatechange")
        async def on_state() -> None:
            if pc.connectionState in ("failed", "closed"):
                await self._drop(pc)

        try:
            await pc.setRemoteDescription(RTCSessionDescription(sdp=sdp, type="offer"))
            if not any(t.kind == "video" for t in pc.getTransceivers()):
                raise RequestError("the offer has no video track: allow the camera and retry")
            await pc.setLocalDescription(await pc.createAnswer())
        except RequestError:
            await self._drop(pc)
            raise
        except Exception as e:  # noqa: BLE001 - aiortc raises many kinds on a bad SDP
            await self._drop(pc)
            raise RequestError(f"bad SDP offer: {type(e).__name__}: {e}") from None
        for old in [p for p in self.pcs if p is not pc]:
            await self._drop(old)  # one camera at a time
        return {"sdp": pc.localDescription.sdp, "type": pc.localDescription.type}

    async def _drop(self, pc: Any) -> None:
        self.pcs.discard(pc)
        await pc.close()

    # ------------------------------------------------------------------ frames

    def attach(self, track: Any, loop: asyncio.AbstractEventLoop | None) -> None:
        """Relay ``track``'s frames (replacing any previous track). loop: the loop that owns
        the track (None: a standalone track; the source runs its own loop)."""
        from capture.sources.webrtc import WebRTCTrackSource

        with self.lock:
            if self.closed:  # an attach still queued when the relay closed
                return
            self.detach()
            self.source = WebRTCTrackSource(track, loop=loop)
            self.source.open()
            self.tracks += 1
            self.stop_event.clear()
            self.thread = threading.Thread(target=self._pump, args=(self.source,),
                                           name="webrtc-relay", daemon=True)
            self.thread.start()

    def _pump(self, source: Any) -> None:
        import cv2

        from rt.stages.convert import frame_to_message

        while not self.stop_event.is_set():
            frame = source.read_latest(timeout=0.2)
            if frame is None:
                if source.ended or source.error:
                    log.info("camera track ended (%s)", source.error or "end of stream")
                    return
                continue
            h, w = frame.image.shape[:2]
            if w > self.max_width:
                size = (self.max_width, max(1, round(h * self.max_width / w)))
                frame = dataclasses.replace(
                    frame, image=cv2.resize(frame.image, size, interpolation=cv2.INTER_AREA))
            try:
                self.pub.send_multipart(encode(frame_to_message(frame, depth=False)),
                                        flags=zmq.NOBLOCK, copy=False)
                self.sent += 1
            except zmq.Again:
                pass  # no subscriber keeping up: PUB drops, like every stream

    def detach(self) -> None:
        """Stop relaying (joins the relay and source threads: call it off the event loop)."""
        with self.lock:
            self.stop_event.set()
            if self.thread is not None:
                self.thread.join(timeout=2.0)
                self.thread = None
            if self.source is not None:
                self.source.close()
                self.source = None

    async def close(self) -> None:
        with self.lock:
            self.closed = True
        for pc in list(self.pcs):
            await self._drop(pc)
        await asyncio.get_running_loop().run_in_executor(self.attacher, self.detach)
        self.attacher.shutdown(wait=False)
        self.pub.close(0)
