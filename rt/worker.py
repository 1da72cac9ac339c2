"""The one contract every stage follows (like a MediaPipe calculator).

A worker declares its inputs (stream name -> :class:`Input`: policy ``latest`` or ``all``) and
its outputs (stream names), and implements ``open -> process -> close``:

* ``open(ctx)``: load models, open devices. Raise to fail the stage (the supervisor restarts
  it, with back-off when it keeps failing).
* ``process(stream, msg)``: one input message -> zero or more ``(output stream, message)``.
  The runner stamps each output with the stage name when it publishes it.
* ``produce(timeout_s)``: sources only (``SOURCE = True``): block up to ``timeout_s`` for the
  next output(s).
* ``on_control(msg)``: a UI control message (click, text, reset, keyframe, record start/stop);
  every worker sees every one, exactly once per process (replays are filtered by id).
* ``tick()``: called every turn of the loop (at least every 50 ms), e.g. to fsync a file.
* ``flush()``: end of a finite stream (offline mode): emit whatever is still held.
* ``close()``: release everything; called once, also after a failed ``process``.
* ``snapshot()`` / ``restore(state)``: optional crash recovery. ``snapshot`` returns a small
  msgpack-able dict (sent to the supervisor every report); a restarted worker gets the last
  one in ``restore`` before its first message.
* ``counters()``: extra integers for the report (e.g. a source's own drops).
* ``take_steps()``: the worker's per-step wall times (ms) since the last call, by step name
  (the track stage: its pipeline's ``stage_ms``), for the report's breakdown of where a
  stage's processing time goes; the runner calls it once per report.

The same worker object runs in a stage process (:mod:`rt.runner`, over ZeroMQ) and in-process
for offline replay (:mod:`rt.offline`), so live and offline share one code path.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, field
from typing import Any, ClassVar

from rt.messages import ControlMessage, DataMessage

Emit = tuple[str, DataMessage]


@dataclass(frozen=True)
class Input:
    """One declared input. policy: ``latest`` (newest wins, stale ones dropped and counted) or
    ``all`` (every message in order; for low-rate or must-not-lose streams)."""

    policy: str = "latest"

    def __post_init__(self) -> None:
        if self.policy not in ("latest", "all"):
            raise ValueError(f"input policy must be 'latest' or 'all', got {self.policy!r}")


@dataclass
class WorkerContext:
    """What the runner gives a worker: its stage name, params and a logger-ish ``log``."""

    stage: str
    params: dict[str, Any] = field(default_factory=dict)
    offline: bool = False  # True in in-process replay: lossless, no pacing

    def log(self, text: str) -> None:
        import sys

        print(f"[{self.stage}] {text}", file=sys.stderr, flush=True)


class Worker:
    """Base class: declare INPUTS / OUTPUTS, override what you need (module docstring)."""

    INPUTS: ClassVar[dict[str, Input]] = {}
    OUTPUTS: ClassVar[tuple[str, ...]] = ()
    SOURCE: ClassVar[bool] = False

    def __init__(self, **params: Any) -> None:
        self.params = params
        self.ctx: WorkerContext | None = None

    def open(self, ctx: WorkerContext) -> None:
        self.ctx = ctx

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        return ()

    def produce(self, timeout_s: float) -> Iterable[Emit]:
        return ()

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        return ()

    def tick(self) -> Iterable[Emit]:
        return ()

    def flush(self) -> Iterable[Emit]:
        return ()

    def close(self) -> None:
        pass

    def snapshot(self) -> dict[str, Any] | None:
        return None

    def restore(self, state: dict[str, Any]) -> None:
        pass

    def counters(self) -> dict[str, int]:
        return {}

    def take_steps(self) -> dict[str, list[float]]:
        return {}

    @property
    def ended(self) -> bool:
        """Sources: True once a finite stream is exhausted (the stage then idles)."""
        return False

    def log(self, text: str) -> None:
        if self.ctx is not None:
            self.ctx.log(text)


def load_worker(kind: str) -> type[Worker]:
    """The worker class named ``module:Class`` or a short name from :data:`STAGE_KINDS`."""
    import importlib

    path = STAGE_KINDS.get(kind, kind)
    module, sep, attr = path.partition(":")
    if not sep:
        raise ValueError(f"stage kind {kind!r}: expected one of {sorted(STAGE_KINDS)} or "
                         "'module:Class'")
    cls = getattr(importlib.import_module(module), attr, None)
    if not (isinstance(cls, type) and issubclass(cls, Worker)):
        raise ValueError(f"stage kind {kind!r}: {path} is not a Worker subclass")
    return cls


#: The built-in stages of the live graph, by short name.
STAGE_KINDS: dict[str, str] = {
    "capture": "rt.stages.capture_stage:CaptureWorker",
    "track": "rt.stages.track_stage:TrackWorker",
    "track_boxes": "rt.stages.track_stage:TrackBoxWorker",
    "box": "rt.stages.box_stage:BoxWorker",
    "generator": "rt.stages.generator_stage:GeneratorWorker",
    "publish": "rt.stages.publish_stage:PublishWorker",
    "record": "rt.stages.record_stage:RecordWorker",
}
