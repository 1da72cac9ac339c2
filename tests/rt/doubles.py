"""Test doubles for the runtime tests (fake stages and an explicitly fake generator).

Nothing here is used outside tests: the real stages are in rt/stages/, and the real
generator is models.inference.StreamingGenerator.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np

from models.inference import SkeletonOut
from rt.messages import NUM_JOINTS, BoxFrame, DataMessage
from rt.worker import Emit, Input, Worker


def box_frame(frame_id: int, capture_ns: int | None = None, x: float = 0.0,
              k: int = 1) -> BoxFrame:
    """K unit-ish boxes at x (world metres), valid, confidence 1."""
    from models.geometry import box_to_corners

    centers = np.array([[x + 0.3 * i, 0.1, 0.0] for i in range(k)])
    corners = box_to_corners(centers, np.broadcast_to(np.eye(3), (k, 3, 3)),
                             np.full((k, 3), 0.05))
    return BoxFrame(frame_id=frame_id,
                    capture_ns=time.monotonic_ns() if capture_ns is None else capture_ns,
                    corners=corners.astype(np.float32), part_ids=np.arange(k, dtype=np.uint8),
                    valid=np.ones(k, bool), confidence=np.ones(k, np.float32))


class TickSource(Worker):
    """A source of BoxFrames on stream ``boxes_cam`` at ``rate`` Hz (params: rate, ``open_s``:
    seconds its open takes, a source slow to start such as a camera or an import on a busy
    machine)."""

    OUTPUTS: ClassVar[tuple[str, ...]] = ("boxes_cam",)
    SOURCE: ClassVar[bool] = True

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.period = 1.0 / float(params.get("rate", 50.0))
        self.n = 0
        self.next = time.monotonic()

    def open(self, ctx) -> None:  # noqa: ANN001
        super().open(ctx)
        time.sleep(float(self.params.get("open_s", 0.0)))
        self.next = time.monotonic()

    def produce(self, timeout_s: float) -> Iterable[Emit]:
        wait = self.next - time.monotonic()
        if wait > timeout_s:
            time.sleep(timeout_s)
            return ()
        time.sleep(max(0.0, wait))
        self.next += self.period
        self.n += 1
        return [("boxes_cam", box_frame(self.n, x=0.001 * self.n))]


class SlowRelay(Worker):
    """Relays ``boxes`` -> ``relayed`` after sleeping ``delay_s`` (a busy stage)."""

    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("latest")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ("relayed",)

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        time.sleep(float(self.params.get("delay_s", 0.0)))
        return [("relayed", msg)]


class CrashOnOpen(Worker):
    """Fails in open(): exercises the supervisor's crash-loop back-off."""

    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("latest")}

    def open(self, ctx) -> None:  # noqa: ANN001
        raise RuntimeError("this test stage always fails to open")


class MissingModelOnOpen(Worker):
    """Fails in open() the way a stage with a missing model file does (not worth a retry)."""

    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("latest")}

    def open(self, ctx) -> None:  # noqa: ANN001
        from models.inference import ModelFileError

        raise ModelFileError("generator model /nowhere/generator.onnx: file not found")


class EchoTestGenerator:
    """TEST DOUBLE, not a motion model: answers every box frame with the rest pose placed at
    the mean box centre, ``hop`` frames at a time (exercises the generator stage's plumbing)."""

    def __init__(self, hop: int = 2) -> None:
        self.hop = hop
        self.pending: list[tuple[int, int, np.ndarray]] = []
        self.text: np.ndarray | None = None
        self.resets = 0
        self.sides: list[np.ndarray] = []  # every set_sides call

    def set_sides(self, sides: np.ndarray | None) -> None:
        self.sides.append(sides)

    @classmethod
    def load(cls, model_dir: Any = None) -> EchoTestGenerator:
        return cls()

    def push(self, frame_id: int, capture_ns: int, corners: np.ndarray,
             valid: np.ndarray) -> list[SkeletonOut]:
        self.pending.append((frame_id, capture_ns, corners.reshape(-1, 3).mean(0)))
        if len(self.pending) < self.hop:
            return []
        return self._answer()

    def _answer(self) -> list[SkeletonOut]:
        """Every pending frame, in order, as the rest pose at its box centre."""
        out = []
        for fid, ns, c in self.pending:
            rot = np.zeros((NUM_JOINTS, 4), np.float32)
            rot[:, 0] = 1
            out.append(SkeletonOut(fid, ns, np.tile(c, (NUM_JOINTS, 1)).astype(np.float32), rot,
                             c.astype(np.float32), np.zeros(4, bool)))
        self.pending = []
        return out

    def set_text(self, embedding: np.ndarray | None) -> None:
        self.text = embedding

    def reset(self) -> None:
        self.resets += 1
        self.pending = []


class FlushingTestGenerator(EchoTestGenerator):
    """TEST DOUBLE with StreamingGenerator's queue-then-flush interface: ``push(...,
    generate=False)`` queues, ``flush()`` answers every queued frame as one window (counted
    in ``windows``) once ``hop`` wait."""

    def __init__(self, hop: int = 1) -> None:
        super().__init__(hop)
        self.windows = 0

    @classmethod
    def load(cls, model_dir: Any = None) -> FlushingTestGenerator:
        return cls()

    def push(self, frame_id: int, capture_ns: int, corners: np.ndarray,  # type: ignore[override]
             valid: np.ndarray, generate: bool = True) -> list[SkeletonOut]:
        if generate:
            return super().push(frame_id, capture_ns, corners, valid)
        self.pending.append((frame_id, capture_ns, corners.reshape(-1, 3).mean(0)))
        return []

    def flush(self) -> list[SkeletonOut]:
        if len(self.pending) < self.hop:
            return []
        self.windows += 1
        return self._answer()


def tick_graph_config(run_dir: str, rate: float = 50.0, relay_delay_s: float = 0.0,
                      **graph: Any):  # noqa: ANN201
    """TickSource -> BoxWorker (real resampler, 20 fps) -> SlowRelay; observed: boxes, relayed."""
    from rt.config import GraphConfig, StageConfig

    return GraphConfig(stages=[
        StageConfig("tick", "tests.rt.doubles:TickSource", {"rate": rate}),
        StageConfig("box", "box", {"fps": 20.0}),
        StageConfig("relay", "tests.rt.doubles:SlowRelay", {"delay_s": relay_delay_s}),
    ], run_dir=run_dir, observe=["boxes", "relayed"], **graph)


def main() -> None:
    """A supervisor running the tick graph until SIGINT/SIGTERM (for the shutdown tests)."""
    import signal

    from rt.supervisor import Supervisor

    sup = Supervisor(tick_graph_config(sys.argv[1]), outputs=["relayed"], status=False)
    for s in (signal.SIGINT, signal.SIGTERM):
        signal.signal(s, lambda *_: sup.stop_event.set())
    sup.start()
    print("started", flush=True)
    sup.run()
    print("stopped", flush=True)


if __name__ == "__main__":
    main()
