"""Capture stage of camera mode: VideoFrames from the web server's camera relay -> ``video``.

The page's camera reaches the web server over WebRTC (:mod:`rt.web.camera`), which publishes
each frame on a loopback PUB socket; this stage (``kind = "rt.web.relay_stage:
RelayCaptureWorker"``, params ``endpoint``) subscribes to it and is the graph's ``video``
producer, like :class:`rt.stages.capture_stage.CaptureWorker` for the other sources:
newest wins (older unread frames are counted in ``source_dropped``), frame ids are its own
and continue across restarts, ``capture_ns`` is the server's receive stamp (same host, same
monotonic clock). Before the page's camera starts, the stage simply produces nothing.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Iterable
from typing import Any, ClassVar

import zmq

from rt.messages import MessageError, VideoFrame, decode
from rt.transport import open_socket
from rt.worker import Emit, Worker, WorkerContext


class RelayCaptureWorker(Worker):
    OUTPUTS: ClassVar[tuple[str, ...]] = ("video",)
    SOURCE: ClassVar[bool] = True

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        if not params.get("endpoint"):
            raise ValueError("relay capture: params.endpoint (the camera relay's socket) "
                             "is required")
        self.zctx: zmq.Context | None = None
        self.sock: zmq.Socket | None = None
        self.next_id = 0
        self.stats = {"captured": 0, "source_dropped": 0, "rejected": 0}

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        self.zctx = zmq.Context()
        self.sock = open_socket(self.zctx, zmq.SUB, str(self.params["endpoint"]), bind=False,
                                hwm=4)

    def produce(self, timeout_s: float) -> Iterable[Emit]:
        assert self.sock is not None
        if not self.sock.poll(int(timeout_s * 1000)):
            return ()
        newest: VideoFrame | None = None
        while True:
            try:
                parts = self.sock.recv_multipart(zmq.NOBLOCK, copy=False)
            except zmq.Again:
                break
            try:
                msg = decode([p.buffer for p in parts])
            except MessageError as e:
                self.stats["rejected"] += 1
                if self.stats["rejected"] <= 5:
                    self.log(f"rejected a camera frame: {e}")
                continue
            if isinstance(msg, VideoFrame):
                if newest is not None:
                    self.stats["source_dropped"] += 1
                newest = msg
        if newest is None:
            return ()
        msg = dataclasses.replace(newest, frame_id=self.next_id, stamps=())
        self.next_id += 1
        self.stats["captured"] += 1
        return [("video", msg)]

    def snapshot(self) -> dict[str, Any] | None:
        return {"next_frame_id": self.next_id} if self.next_id else None

    def restore(self, state: dict[str, Any]) -> None:
        self.next_id = int(state.get("next_frame_id", 0))

    def counters(self) -> dict[str, int]:
        return dict(self.stats)

    def close(self) -> None:
        if self.sock is not None:
            self.sock.close(0)
            self.sock = None
        if self.zctx is not None:
            self.zctx.term()
            self.zctx = None
