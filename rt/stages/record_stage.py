"""Record stage: writes the session into a crash-safe recording (:mod:`rt.recording`).

Records ``video`` (as JPEG; newest wins, so a busy disk drops frames rather than lagging),
``masks`` (newest wins), ``tracks``, ``boxes_cam``, ``boxes``, ``skeleton`` (every message)
and every control message (stream ``control``) while a recording is open.

Params: ``root`` (folder holding recordings; default ``recordings``), ``name`` (start
recording into ``root/name`` at once; else wait for a ``RecordStart``), ``session`` (a map
written to ``session.json``: source, camera, part names), ``streams`` (the streams to keep;
default all). ``RecordStart(name)`` closes any open recording and opens ``root/name``
(names that are not one safe path component are refused and counted); ``RecordStop``
closes it. A restarted recorder continues the same recording in a new segment file.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar

from rt.messages import ControlMessage, DataMessage, RecordStart, RecordStop
from rt.recording import RecordingError, RecordingWriter
from rt.worker import Emit, Input, Worker, WorkerContext

ALL_STREAMS = ("video", "masks", "tracks", "boxes_cam", "boxes", "skeleton")


class RecordWorker(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {
        "video": Input("latest"), "masks": Input("latest"), "tracks": Input("all"),
        "boxes_cam": Input("all"), "boxes": Input("all"), "skeleton": Input("all")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.writer: RecordingWriter | None = None
        self.streams = set(params.get("streams") or ALL_STREAMS)
        self.stats = {"records": 0, "refused": 0, "write_errors": 0}
        self._disk_error = ""

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        if self.params.get("name"):
            self._start(str(self.params["name"]))

    def _start(self, name: str) -> None:
        self._stop()
        try:
            self.writer = RecordingWriter(self.params.get("root", "recordings"), name,
                                          session=self.params.get("session") or {})
            self.log(f"recording into {self.writer.dir}")
        except RecordingError as e:  # a bad name, or a folder that cannot be written
            self.stats["refused"] += 1
            self.log(f"recording refused: {e}")

    def _stop(self) -> None:
        if self.writer is not None:
            self.writer.close()
            self.writer = None

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        if isinstance(msg, RecordStart):
            if self.writer is None or self.writer.dir.name != msg.name:
                self._start(msg.name)
        elif isinstance(msg, RecordStop):
            self._stop()
        elif self.writer is not None:
            self._write("control", msg)
        return ()

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if self.writer is not None and stream in self.streams:
            self._write(stream, msg)
        return ()

    def _write(self, stream: str, msg: Any) -> None:
        try:
            self.writer.write(stream, msg)
            self.stats["records"] += 1
        except (OSError, RecordingError) as e:
            self.stats["write_errors"] += 1
            if self.stats["write_errors"] <= 5:
                self.log(f"write failed: {e}")
        self._disk_state()

    def _disk_state(self) -> None:
        """Say once when the disk starts refusing writes and once when it takes them again."""
        error = self.writer.error if self.writer is not None else ""
        if error == self._disk_error:
            return
        if error:
            self.log(f"{error}: holding records in memory and retrying every second "
                     "(free some space or make the folder writable; nothing is lost until "
                     "256 MB are held, then the oldest video frames go first)")
        else:
            self.log(f"the disk takes writes again: {self.writer.records} records written, "
                     f"{self.writer.dropped} given up")
        self._disk_error = error

    def tick(self) -> Iterable[Emit]:
        if self.writer is not None:
            self.writer.tick()
            self._disk_state()
        return ()

    def close(self) -> None:
        self._stop()

    def counters(self) -> dict[str, int]:
        w = self.writer
        return {**self.stats, "held_in_memory": w.pending if w else 0,
                "given_up": w.dropped if w else 0, "disk_refusing": int(bool(w and w.error))}
