"""Publish stage: the graph's outputs to the outside world.

Publishers here, each enabled by a param: a BVH file of the skeleton stream (``bvh``: path,
written when the stage closes, at ``fps``, default 20); VMC for game engines (``vmc``:
``HOST:PORT``, ``vmc_rate`` Hz, default 60, ``vmc_mode``: interpolate / extrapolate / hold;
:mod:`rt.publishers.vmc`); the ZeroMQ PUB API (``api``: endpoint, ``allow_remote``;
:mod:`rt.publishers.zmq_api`). Other publishers (the web preview) slot in as further
:class:`Publisher` objects. A publisher that fails on a frame is logged and skipped; the
others, and the graph, go on. Inputs: ``skeleton`` (every frame, in order).
"""

from __future__ import annotations

from collections.abc import Iterable
from pathlib import Path
from typing import Any, ClassVar, Protocol

from rt.messages import DataMessage, SkeletonFrame
from rt.worker import Emit, Input, Worker, WorkerContext

#: Longest BVH kept in memory (30 min at 20 fps); older frames are dropped from the file.
MAX_BVH_FRAMES = 36000


class Publisher(Protocol):
    def send(self, msg: SkeletonFrame) -> None: ...

    def close(self) -> None: ...


class BvhPublisher:
    """Collects skeleton frames; writes the BVH on close."""

    def __init__(self, path: str | Path, fps: float) -> None:
        self.path = Path(path)
        self.fps = fps
        self.frames: list[SkeletonFrame] = []

    def send(self, msg: SkeletonFrame) -> None:
        self.frames.append(msg)
        if len(self.frames) > MAX_BVH_FRAMES:
            del self.frames[: len(self.frames) - MAX_BVH_FRAMES]

    def close(self) -> None:
        if self.frames:
            from rt.outputs import write_skeleton_bvh

            write_skeleton_bvh(self.path, self.frames, self.fps)


class PublishWorker(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"skeleton": Input("all")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ()

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.publishers: list[Publisher] = []
        self.sent = 0
        self.failed = 0

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        if self.params.get("bvh"):
            self.publishers.append(BvhPublisher(self.params["bvh"],
                                                float(self.params.get("fps", 20.0))))
        if self.params.get("vmc"):
            from rt.publishers.vmc import DEFAULT_RATE_HZ, VmcPublisher

            self.publishers.append(VmcPublisher(
                self.params["vmc"], float(self.params.get("vmc_rate", DEFAULT_RATE_HZ)),
                self.params.get("vmc_mode", "interpolate"), log=ctx.log))
        if self.params.get("api"):
            from rt.publishers.zmq_api import ZmqApiPublisher

            curve = None
            if self.params.get("curve_keys"):
                from rt.transport import CurveKeys

                curve = CurveKeys.load_or_create(self.params["curve_keys"])
            self.publishers.append(ZmqApiPublisher(
                self.params["api"], bool(self.params.get("allow_remote", False)), curve=curve))

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if isinstance(msg, SkeletonFrame):
            for p in self.publishers:
                try:
                    p.send(msg)
                except (OSError, ValueError) as e:
                    self.failed += 1
                    if self.failed in (1, 10, 100, 1000):
                        self.log(f"{type(p).__name__}: {type(e).__name__}: {e}")
            self.sent += 1
        return ()

    def close(self) -> None:
        for p in self.publishers:
            p.close()

    def counters(self) -> dict[str, int]:
        out = {"published": self.sent, "publish_errors": self.failed}
        for p in self.publishers:
            out.update(getattr(p, "stats", {}))
        return out
