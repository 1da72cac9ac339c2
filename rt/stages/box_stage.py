"""Box stage: ``boxes_cam`` (camera rate) -> ``boxes`` at the generator's fixed rate.

The per-part pose/extent estimation (robust sliding window) runs inside the capture pipeline
(:mod:`capture.window`, in the track stage); this stage resamples its output onto a fixed
20 fps grid (:class:`rt.resample.Resampler`) so the generator sees evenly spaced frames
whatever the camera delivers (30, 25, 60 fps, or an uneven webcam). The input policy is
``all``: interpolation needs consecutive frames, and the work per frame is microseconds.

Params: ``fps`` (20), ``max_gap_s`` (0.25). ``Reset`` restarts the grid.
"""

from __future__ import annotations

from collections.abc import Iterable
from typing import Any, ClassVar

from rt.messages import BoxFrame, ControlMessage, DataMessage, Reset
from rt.resample import DEFAULT_FPS, MAX_GAP_S, Resampler
from rt.worker import Emit, Input, Worker


class BoxWorker(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"boxes_cam": Input("all")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ("boxes",)

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.resampler = Resampler(float(params.get("fps", DEFAULT_FPS)),
                                   float(params.get("max_gap_s", MAX_GAP_S)))

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if not isinstance(msg, BoxFrame):
            return ()
        return [("boxes", b) for b in self.resampler.push(msg)]

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        if isinstance(msg, Reset):
            self.resampler.reset()
        return ()

    def counters(self) -> dict[str, int]:
        return {"out_of_order": self.resampler.ignored, "gaps": self.resampler.gaps}
