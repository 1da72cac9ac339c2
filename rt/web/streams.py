"""The graph's ZeroMQ streams -> what each open page receives (schema: :mod:`rt.web.protocol`).

:class:`StreamHub` subscribes (``zmq.asyncio`` SUB sockets, on the server's event loop) to
``video``, ``masks``, ``tracks``, ``boxes_cam``, ``boxes`` and ``skeleton``; it keeps a ring of
recent video frames so overlays are drawn on the very frame they were computed for (the
newest tracked frame; the raw newest frame while nothing is tracked), composes JPEGs at most
``frame_fps`` times a second (in a worker thread: OpenCV releases the GIL), and forwards box
and skeleton frames as JSON. Every page has a :class:`Client` with a one-frame slot (a slow
page skips frames, counted in ``frames_skipped``, instead of lagging) and a bounded JSON
queue. Latency figures are glass-to-server (``recv_ns - capture_ns``), like the
supervisor's observers. The skeleton frames since the last ``Reset`` are the live take
(``take``, for the BVH download).

Camera state on the page: while no video frame has arrived for more than :data:`NO_VIDEO_S`
(since the last one, or since the hub started), ``stats()["warnings"]`` says so -- the capture
stage is meanwhile reopening the camera (:mod:`rt.stages.capture_stage`).
"""

from __future__ import annotations

import asyncio
import json
import logging
import time
from collections import OrderedDict, deque
from collections.abc import Sequence
from typing import Any

import numpy as np

from rt.messages import (
    BoxFrame,
    ControlMessage,
    DataMessage,
    MessageError,
    PartMasks,
    PointTracks,
    RecordStart,
    RecordStop,
    Reset,
    SkeletonFrame,
    VideoFrame,
    decode,
)
from rt.web.overlay import OcclusionMonitor, compose_jpeg
from rt.web.protocol import boxes_json, pack_frame, skeleton_json

log = logging.getLogger(__name__)
STREAMS = ("video", "masks", "tracks", "boxes_cam", "boxes", "skeleton")
RECENT = 8  # masks and tracks kept by frame id, to pair them with each other
RING = 45  # video frames kept for overlays (1.5 s at 30 fps: the tracker's lag fits easily)
STATS_WINDOW_S = 5.0  # as rt.latency.LIVE_WINDOW_S
MAX_STAGES = 32  # per-stage latency series kept (a graph has ~6 stages)
MAX_TAKE_FRAMES = 36000  # 30 min at 20 fps, as the publish stage's BVH
MAX_QUEUE = 256  # JSON messages queued per page before the oldest are dropped
FRESH_S = 1.0  # tracks older than this: show the raw video instead of stale overlays
NO_VIDEO_S = 2.0  # no camera frame for this long: warn on the page (a camera runs >= 5 fps)


class Client:
    """One open page: the newest JPEG frame (slot) and queued JSON texts, sent by pump()."""

    def __init__(self, ws: Any) -> None:
        self.ws = ws
        self.frame: bytes | None = None
        self.texts: deque[str] = deque(maxlen=MAX_QUEUE)
        self.event = asyncio.Event()
        self.skipped = 0

    def offer_frame(self, data: bytes) -> None:
        if self.frame is not None:
            self.skipped += 1
        self.frame = data
        self.event.set()

    def offer_text(self, text: str) -> None:
        self.texts.append(text)
        self.event.set()

    async def pump(self) -> None:
        """Send until the socket closes or the page goes away (then return)."""
        try:
            while not self.ws.closed:
                await self.event.wait()
                self.event.clear()
                while self.texts:
                    await self.ws.send_str(self.texts.popleft())
                if self.frame is not None:
                    data, self.frame = self.frame, None
                    await self.ws.send_bytes(data)
        except (ConnectionError, RuntimeError):  # closed under us: the handler cleans up
            return


def _percentiles(values: Sequence[float]) -> dict[str, float]:
    p50, p95 = np.percentile(np.asarray(values, np.float64), [50, 95])
    return {"p50": round(float(p50), 1), "p95": round(float(p95), 1)}


class StreamHub:
    """names: the part names (UI part index -> name); camera: (intrinsics, world_from_camera)
    of the session when known (projected boxes), else None."""

    def __init__(self, names: Sequence[str] = (), camera: Any = None,
                 frame_fps: float = 15.0) -> None:
        self.names = list(names)
        self.camera = camera
        self.frame_period = 1.0 / frame_fps
        self.clients: set[Client] = set()
        self.ring: OrderedDict[int, VideoFrame] = OrderedDict()
        self.latest: dict[str, tuple[float, DataMessage]] = {}
        self.recent: dict[str, OrderedDict[int, DataMessage]] = {}  # masks/tracks by frame
        self.take: deque[SkeletonFrame] = deque(maxlen=MAX_TAKE_FRAMES)
        self.recv: dict[str, deque[tuple[float, float]]] = {s: deque() for s in STREAMS}
        self.stage_ms: dict[str, deque[tuple[float, float]]] = {}
        self.monitor = OcclusionMonitor(self.names)
        self.recording: str | None = None
        self.rejected = 0  # undecodable messages on the streams
        self.failures = 0  # messages or frames the hub failed on (logged)
        self.shown_id = -1
        self.composed = 0
        self.started = time.monotonic()

    # ------------------------------------------------------------------ input

    def on_message(self, stream: str, msg: DataMessage, recv_ns: int | None = None) -> None:
        """One decoded message from ``stream`` (called by the readers; tests call it too)."""
        recv_ns = time.monotonic_ns() if recv_ns is None else recv_ns
        now = recv_ns / 1e9
        ms = (recv_ns - msg.capture_ns) / 1e6
        series = self.recv.setdefault(stream, deque())
        series.append((now, ms))
        while series and series[0][0] < now - STATS_WINDOW_S:
            series.popleft()
        self.latest[stream] = (now, msg)
        if isinstance(msg, VideoFrame):
            self.ring[msg.frame_id] = msg
            while len(self.ring) > RING:
                self.ring.popitem(last=False)
        elif isinstance(msg, PointTracks | PartMasks):
            recent = self.recent.setdefault(stream, OrderedDict())
            recent[msg.frame_id] = msg
            while len(recent) > RECENT:
                recent.popitem(last=False)
            if isinstance(msg, PointTracks):
                self.monitor.on_tracks(msg)
        elif isinstance(msg, BoxFrame) and stream == "boxes_cam":
            self.monitor.on_boxes(msg)
        elif isinstance(msg, BoxFrame):
            self.broadcast(boxes_json(msg))
        elif isinstance(msg, SkeletonFrame):
            self.take.append(msg)
            self._stages(msg, now)
            self.broadcast(skeleton_json(msg, ms))

    def _stages(self, msg: DataMessage, now: float) -> None:
        prev = msg.capture_ns
        for stage, ns in msg.stamps:
            if stage not in self.stage_ms and len(self.stage_ms) >= MAX_STAGES:
                break  # stamps name the graph's stages: more names than that is not a graph
            q = self.stage_ms.setdefault(stage, deque())
            q.append((now, (ns - prev) / 1e6))
            prev = ns
            while q and q[0][0] < now - STATS_WINDOW_S:
                q.popleft()

    def on_control(self, msgs: Sequence[ControlMessage]) -> None:
        """Control messages the page sent and the graph accepted."""
        for m in msgs:
            if isinstance(m, Reset):
                self.take.clear()
                self.monitor.reset()
            elif isinstance(m, RecordStart):
                self.recording = m.name
            elif isinstance(m, RecordStop):
                self.recording = None

    def frame_size(self, frame_id: int) -> tuple[int, int] | None:
        """(width, height) of frame ``frame_id``, else of the newest frame; None before any."""
        msg = self.ring.get(frame_id) or (next(reversed(self.ring.values())) if self.ring
                                          else None)
        return None if msg is None else (msg.width, msg.height)

    async def read(self, sock: Any, stream: str) -> None:
        """Reader task: decode every message of one SUB socket (bad ones are counted)."""
        while True:
            parts = await sock.recv_multipart(copy=False)
            try:
                msg = decode([p.buffer for p in parts])
            except MessageError as e:
                self.rejected += 1
                if self.rejected <= 5 or self.rejected % 100 == 0:
                    log.warning("web: rejected a %s message #%d: %s", stream, self.rejected, e)
                continue
            if isinstance(msg, DataMessage):
                try:
                    self.on_message(stream, msg)
                except Exception:  # noqa: BLE001 - one bad message must not stop the stream
                    self.failures += 1
                    log.exception("web: %s message %s not handled", stream, msg.frame_id)

    # ------------------------------------------------------------------ output

    def broadcast(self, obj: dict[str, Any]) -> None:
        if self.clients:
            text = json.dumps(obj, separators=(",", ":"))
            for c in self.clients:
                c.offer_text(text)

    def pick_frame(self) -> tuple[VideoFrame, bool] | None:
        """(the frame to show, overlays?) or None when there is nothing new: the newest
        frame with tracks (and its masks) while tracking is live, else the newest frame."""
        tr = self.latest.get("tracks")
        tracked = [f for f in self.recent.get("tracks", {}) if f in self.ring]
        if tr is not None and time.monotonic() - tr[0] < FRESH_S and tracked:
            both = [f for f in tracked if f in self.recent.get("masks", {})]
            frame, overlay = self.ring[max(both or tracked)], True
        elif self.ring:
            frame, overlay = next(reversed(self.ring.values())), False
        else:
            return None
        if frame.frame_id == self.shown_id:
            return None
        return frame, overlay

    def layers(self, frame: VideoFrame, overlay: bool) -> tuple[Any, Any, Any]:
        """(masks, tracks, boxes_cam) to draw on ``frame`` (Nones without overlays)."""
        if not overlay:
            return None, None, None
        fid = frame.frame_id
        return (self.recent.get("masks", {}).get(fid), self.recent.get("tracks", {}).get(fid),
                self.latest.get("boxes_cam", (0, None))[1])

    def compose(self, frame: VideoFrame, overlay: bool,
                layers: tuple[Any, Any, Any] = (None, None, None)) -> bytes:
        """The binary page message of ``frame`` with ``layers`` drawn (any thread)."""
        jpeg = compose_jpeg(frame, *layers, camera=self.camera, names=self.names)
        return pack_frame({"frame_id": frame.frame_id, "width": frame.width,
                           "height": frame.height, "overlay": overlay}, jpeg)

    async def frame_loop(self) -> None:
        loop = asyncio.get_running_loop()
        while True:
            t0 = loop.time()
            picked = self.pick_frame() if self.clients else None
            if picked is not None:
                self.shown_id = picked[0].frame_id
                try:
                    data = await loop.run_in_executor(None, self.compose, *picked,
                                                      self.layers(*picked))
                except Exception:  # noqa: BLE001 - skip the frame, keep the loop
                    self.failures += 1
                    log.exception("web: frame %d not composed", self.shown_id)
                    data = None
                if data is not None:
                    self.composed += 1
                    for c in self.clients:
                        c.offer_frame(data)
            await asyncio.sleep(max(0.0, self.frame_period - (loop.time() - t0)))

    def camera_warning(self, now: float | None = None) -> str | None:
        """The page's camera warning when no video arrived for over NO_VIDEO_S, else None."""
        now = time.monotonic() if now is None else now
        last = self.latest.get("video")
        if last is None:
            waited = now - self.started
            if waited > NO_VIDEO_S:
                return (f"camera: no frames yet after {waited:.1f} s — is it plugged in? "
                        "the capture stage keeps retrying")
            return None
        age = now - last[0]
        if age > NO_VIDEO_S:
            return (f"camera: no frames for {age:.1f} s — disconnected? the capture stage is "
                    "retrying")
        return None

    def stats(self) -> dict[str, Any]:
        now = time.monotonic()
        camera = self.camera_warning(now)
        fps, lat = {}, {}
        for s, q in self.recv.items():
            recent = [ms for t, ms in q if t >= now - STATS_WINDOW_S]
            fps[s] = round(len(recent) / STATS_WINDOW_S, 1)
            if recent:
                lat[s] = _percentiles(recent)
        stages = {s: _percentiles([ms for _, ms in q]) for s, q in self.stage_ms.items() if q}
        return {"type": "stats", "fps": fps, "latency_ms": lat, "stages_ms": stages,
                "warnings": ([camera] if camera else []) + self.monitor.warnings(),
                "skeleton_frames": len(self.take),
                "frames_skipped": sum(c.skipped for c in self.clients),
                "rejected": self.rejected, "failures": self.failures,
                "recording": self.recording}

    async def stats_loop(self, period_s: float = 0.5) -> None:
        while True:
            await asyncio.sleep(period_s)
            self.broadcast(self.stats())
