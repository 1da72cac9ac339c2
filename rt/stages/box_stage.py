"""Box stage: ``boxes_cam`` (camera rate) -> ``boxes`` at the generator's fixed rate.

The standard live graph runs this work inside the track stage's process (kind ``track_boxes``,
:class:`rt.stages.track_stage.TrackBoxWorker`, through :class:`BoxResampling`); this separate
stage is what offline replay (:mod:`rt.offline`) and graphs configured with a ``box`` stage run.

The per-part pose/extent estimation (robust sliding window) runs inside the capture pipeline
(:mod:`capture.window`, in the track stage); this stage resamples its output onto a fixed
20 fps grid (:class:`rt.resample.Resampler`) so the generator sees evenly spaced frames
whatever the camera delivers (30, 25, 60 fps, or an uneven webcam). The input policy is
``all``: interpolation needs consecutive frames, and the work per frame is microseconds.

Params: ``fps`` (20), ``max_gap_s`` (0.25), ``lead_ms`` (25: a grid instant up to this long
after the newest camera frame is predicted from the last two instead of waited for, see
:mod:`rt.resample`; 0 interpolates only). ``Reset`` restarts the grid.

Implausible boxes: a BoxFrame's corners are finite (the message checks that), but a box marked
valid whose corners lie further than :data:`MAX_COORD_M` from the world origin is no puppet
part (a diverged fit): it is marked missing before resampling, counted in
``implausible_boxes`` and logged (the first few times, then every 100th), so it never reaches
the generator.
"""

from __future__ import annotations

import dataclasses
from collections.abc import Callable, Iterable
from typing import Any, ClassVar

import numpy as np

from rt.messages import BoxFrame, ControlMessage, DataMessage, Reset
from rt.resample import DEFAULT_FPS, DEFAULT_LEAD_S, MAX_GAP_S, Resampler
from rt.worker import Emit, Input, Worker

MAX_COORD_M = 100.0  # the capture world is a room around the camera; further = a diverged fit
LOG_FIRST = 5  # log the first few implausible boxes, then every 100th

class BoxResampling:
    """The box stage's work, for whichever stage runs it (this one, or the track stage's
    ``track_boxes`` kind, which resamples in its own process): implausible boxes marked
    missing (module docstring), then :class:`rt.resample.Resampler`.

    params: ``fps``, ``max_gap_s``, ``lead_ms`` (module docstring); ``log``: a line logger."""

    def __init__(self, params: dict[str, Any], log: Callable[[str], None]) -> None:
        self.resampler = Resampler(float(params.get("fps", DEFAULT_FPS)),
                                   float(params.get("max_gap_s", MAX_GAP_S)),
                                   float(params.get("lead_ms", DEFAULT_LEAD_S * 1e3)) / 1e3)
        self.log = log
        self.implausible = 0

    def push(self, msg: BoxFrame) -> list[BoxFrame]:
        return self.resampler.push(self._plausible(msg))

    def _plausible(self, msg: BoxFrame) -> BoxFrame:
        """msg with valid boxes beyond MAX_COORD_M marked missing (module docstring)."""
        far = msg.valid & (np.abs(msg.corners).max(axis=(1, 2), initial=0.0) > MAX_COORD_M)
        if not far.any():
            return msg
        for k in np.flatnonzero(far):
            self.implausible += 1
            if self.implausible <= LOG_FIRST or self.implausible % 100 == 0:
                self.log(f"frame {msg.frame_id}: part {int(msg.part_ids[k])} box lies "
                         f"{float(np.abs(msg.corners[k]).max()):.3g} m out (more than "
                         f"{MAX_COORD_M:g} m): marked missing (#{self.implausible})")
        return dataclasses.replace(msg, valid=msg.valid & ~far)

    def reset(self) -> None:
        self.resampler.reset()

    def counters(self) -> dict[str, int]:
        r = self.resampler
        return {"out_of_order": r.ignored, "gaps": r.gaps, "implausible_boxes": self.implausible,
                "predicted": r.predicted}


class BoxWorker(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"boxes_cam": Input("all")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ("boxes",)

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.boxes = BoxResampling(params, self.log)

    @property
    def resampler(self) -> Resampler:
        return self.boxes.resampler

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if not isinstance(msg, BoxFrame):
            return ()
        return [("boxes", b) for b in self.boxes.push(msg)]

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        if isinstance(msg, Reset):
            self.boxes.reset()
        return ()

    def counters(self) -> dict[str, int]:
        return self.boxes.counters()
