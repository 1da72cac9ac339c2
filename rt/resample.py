"""Resample a box stream from the camera rate to the generator's fixed rate (20 fps).

Output instants lie on a grid ``t0 + n / fps`` of the capture clock (``t0`` = the first
frame's ``capture_ns``). When a frame b arrives, every grid instant t in ``(a, b]`` (a = the
previous frame) is emitted, interpolated between a and b: per part, the box centre, half
extents and confidence linearly and the box rotation (from
:func:`models.geometry.corners_to_box`) by slerp -- decoupled, so a box that turns while it
moves keeps its centre on the straight line between frames 33 ms apart; a part valid
in only one of a and b takes that side's box when t is nearer to it, else is invalid.
A gap longer than ``max_gap_s`` (lost frames, a paused source) is not bridged: the grid
restarts at b. Frames out of order (not newer than a) are ignored.

Prediction (``lead_s`` > 0, the live box stage's default): grid instants up to ``lead_s``
after b are emitted at once, extrapolated along a -> b (centre and extents linearly, rotation
along the same great circle) instead of waiting for the next frame -- interpolation alone
waits up to one *processed* camera interval (33 ms at 30 fps, more when the tracker drops
frames) for every instant between two frames. Such an instant is not emitted again when the
next frame comes. Its latency is still counted from the instant it depicts, so it is lower
by up to ``lead_s`` than the frame's: the pose shown is the predicted one.

:meth:`Resampler.due` says whether a frame taken at a given instant would emit anything new:
the live track stage skips (does not process) the camera frames that would not, so at 30 fps
in and 20 fps out it processes two frames in three (the one at or after each grid instant, or
up to ``lead_s`` before it) and leaves the CPU time of the third to the other stages.

Each output BoxFrame: ``capture_ns`` = the grid instant (the moment it depicts, so latency is
measured from there); ``frame_id`` = a's frame id (the camera frame at or before the
instant), b's when t >= b; ``stamps`` = b's (the frame whose arrival produced it).
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from models.geometry import (
    box_to_corners,
    corners_to_box,
    matrix_to_quat,
    quat_slerp,
    quat_to_matrix,
)
from rt.messages import BoxFrame

DEFAULT_FPS = 20.0
MAX_GAP_S = 0.25  # bridge at most this much missing time (~7 camera frames at 30 fps)
#: The live box stage's prediction lead: the grid instant between two 30 fps frames (16.7 ms
#: after the first) is extrapolated instead of waited for; 25 ms leaves room for jitter.
DEFAULT_LEAD_S = 0.025


def interpolate_boxes(a: BoxFrame, b: BoxFrame, alpha: float) -> tuple[np.ndarray, ...]:
    """Boxes between a (alpha 0) and b (alpha 1): corners (K, 8, 3) f32, valid (K,),
    confidence (K,) f32, in b's part order (parts missing from a take b's). Every part valid
    on both sides is interpolated in one batch (the box stage's cost per frame is this call)."""
    corners = np.array(b.corners, np.float32)
    valid = np.array(b.valid, bool)
    conf = np.array(b.confidence, np.float32)
    a_index = {int(p): i for i, p in enumerate(a.part_ids)}
    both_b, both_a = [], []
    for k, pid in enumerate(b.part_ids):
        i = a_index.get(int(pid))
        if i is None:
            continue
        if bool(a.valid[i]) and bool(b.valid[k]):
            both_b.append(k)
            both_a.append(i)
        elif alpha < 0.5:  # valid on one side only, nearer to a: a's box and validity
            corners[k] = a.corners[i]
            valid[k] = bool(a.valid[i])
            conf[k] = a.confidence[i]
    if both_b:
        kb, ia = np.array(both_b), np.array(both_a)
        ca, ra, ha = corners_to_box(a.corners[ia])
        cb, rb, hb = corners_to_box(b.corners[kb])
        rot = quat_to_matrix(quat_slerp(matrix_to_quat(ra), matrix_to_quat(rb), alpha))
        center = (1 - alpha) * ca + alpha * cb
        half = np.maximum((1 - alpha) * ha + alpha * hb, 0.0)  # alpha > 1: extrapolated
        corners[kb] = box_to_corners(center, rot, half)
        conf[kb] = (1 - alpha) * a.confidence[ia] + alpha * b.confidence[kb]
    return corners, valid, np.clip(conf, 0.0, 1.0)


class Resampler:
    """Camera-rate BoxFrames in, fixed-rate BoxFrames out (module docstring)."""

    def __init__(self, fps: float = DEFAULT_FPS, max_gap_s: float = MAX_GAP_S,
                 lead_s: float = 0.0) -> None:
        if not fps > 0:
            raise ValueError(f"resample fps must be > 0, got {fps}")
        if not 0.0 <= lead_s <= max_gap_s:
            raise ValueError(f"resample lead must be 0 to {max_gap_s} s, got {lead_s}")
        self.period_ns = 1e9 / fps
        self.lead_ns = lead_s * 1e9
        self.predicted = 0  # grid instants emitted ahead of their frame
        self.max_gap_ns = max_gap_s * 1e9
        self.prev: BoxFrame | None = None
        self.prev_ns: int | None = None  # capture time of the last frame pushed
        self.t0 = 0
        self.n = 0  # index of the next grid instant
        self.ignored = 0
        self.gaps = 0

    def reset(self) -> None:
        self.prev = None
        self.prev_ns = None

    def _instant(self, n: int) -> int:
        return self.t0 + round(n * self.period_ns)

    def due(self, capture_ns: int) -> bool:
        """Would a frame taken at ``capture_ns`` emit a grid instant not emitted yet (or start
        the grid)? False for a frame :meth:`push` would ignore (not newer than the last)."""
        last = self.prev_ns
        if last is None or capture_ns - last > self.max_gap_ns:
            return True
        if capture_ns <= last:
            return False
        return self._instant(self.n) <= capture_ns + self.lead_ns

    def _advance(self, t: int) -> list[int] | None:
        """The grid's bookkeeping for a frame at ``t`` (newer than the last): None when the
        grid (re)starts at t, else the instants to emit, in (last frame, t + lead]."""
        last, self.prev_ns = self.prev_ns, t
        if last is None or t - last > self.max_gap_ns:
            if last is not None:
                self.gaps += 1
            self.t0, self.n = t, 1
            return None
        out = []
        while (ti := self._instant(self.n)) <= t + self.lead_ns:
            self.n += 1
            if ti > last:
                out.append(ti)
        return out

    def push(self, b: BoxFrame) -> list[BoxFrame]:
        a = self.prev
        if a is not None and b.capture_ns <= a.capture_ns:
            self.ignored += 1
            return []
        self.prev = b
        instants = self._advance(b.capture_ns)
        if instants is None:
            return [b]
        out = []
        for t in instants:
            alpha = (t - a.capture_ns) / (b.capture_ns - a.capture_ns)
            if t == b.capture_ns:
                out.append(b)
                continue
            if t > b.capture_ns:
                self.predicted += 1
            corners, valid, conf = interpolate_boxes(a, b, alpha)
            out.append(BoxFrame(frame_id=(a if t < b.capture_ns else b).frame_id,
                                capture_ns=t, stamps=b.stamps, corners=corners,
                                part_ids=b.part_ids, valid=valid, confidence=conf))
        return out


def live_frames(times_ns: Sequence[int], fps: float = DEFAULT_FPS,
                lead_s: float = DEFAULT_LEAD_S, max_gap_s: float = MAX_GAP_S) -> list[bool]:
    """Which of the camera frames taken at ``times_ns`` (in order) the live track stage
    processes when nothing else drops any: each one that is :meth:`Resampler.due` after the
    frames processed before it (``capture eval --live-rate`` scores the capture so)."""
    r = Resampler(fps, max_gap_s, lead_s)
    out = []
    for t in times_ns:
        due = r.due(int(t))
        if due:
            r._advance(int(t))
        out.append(due)
    return out
