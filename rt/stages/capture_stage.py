"""Capture stage: a frame source -> ``video`` (VideoFrame, pixels as a zero-copy part).

Params: the source map of :func:`rt.sources.build_source` (``source``, ``path``, ...), plus
``depth`` (send the source's depth when it has one; default true) and ``realtime`` (pace
files and the synthetic scene at their frame rate; default true in the live graph).

The source's reader thread keeps only the newest frame (read-latest); frames it dropped
before this stage took them are reported as ``source_dropped``. ``capture_ns`` is the
source's stamp, taken right after the read, and is never changed downstream. A restarted
capture stage continues the frame numbering (its snapshot holds the next ``frame_id``), so
frame ids stay unique within a run.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar

from rt.stages.convert import frame_to_message
from rt.worker import Emit, Worker, WorkerContext


class CaptureWorker(Worker):
    OUTPUTS: ClassVar[tuple[str, ...]] = ("video",)
    SOURCE: ClassVar[bool] = True

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.source = None
        self.depth = bool(params.get("depth", True))
        self._failed = ""
        self._done = False
        self.offset = 0  # frame ids of a previous life
        self.next_id = 0

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        from rt.sources import build_source

        self.source = build_source(self.params, realtime=bool(self.params.get("realtime", True)))
        self.source.open()

    def produce(self, timeout_s: float) -> Iterable[Emit]:
        frame = self.source.read_latest(timeout=timeout_s)
        if frame is None:
            self._done = self.source.ended  # ended and nothing left to read
            if self.source.error and self.source.error != self._failed:
                self._failed = self.source.error
                self.log(f"source failed: {self.source.error}")
            return ()
        msg = frame_to_message(frame, self.depth)
        if self.offset:
            import dataclasses

            msg = dataclasses.replace(msg, frame_id=msg.frame_id + self.offset)
        self.next_id = msg.frame_id + 1
        return [("video", msg)]

    def snapshot(self) -> dict[str, Any] | None:
        return {"next_frame_id": self.next_id} if self.next_id else None

    def restore(self, state: dict[str, Any]) -> None:
        self.offset = int(state.get("next_frame_id", 0))

    @property
    def ended(self) -> bool:
        return self._done

    def counters(self) -> dict[str, int]:
        if self.source is None:
            return {}
        st = self.source.stats
        return {"captured": st.captured, "source_dropped": st.dropped,
                "source_failures": st.failures, "ended": int(self._done)}

    def close(self) -> None:
        if self.source is not None:
            self.source.close()
