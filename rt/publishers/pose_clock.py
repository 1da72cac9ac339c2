"""Re-time the 20 fps skeleton stream to a receiver's rate (e.g. 60 Hz) for VMC.

Frames arrive ``latency`` after the instant they depict (``capture_ns``), one per 50 ms, with
jitter. A receiver wants a pose every 1/60 s, so at wall time ``now`` the clock shows the motion
at the instant ``t = now - offset - delay``, where ``offset`` is the median of the last
:data:`OFFSET_WINDOW` arrival-minus-capture times (the pipeline's own latency, which the clock
cannot remove) and ``delay`` depends on the mode:

``interpolate`` (default)
    ``delay`` = one input period (50 ms): ``t`` lies between the two newest frames, the pose is
    the slerp of every local rotation and the lerp of the root between them. Smooth, exact at
    the frames, and costs one period of latency; a frame that comes later than the slack
    extrapolates (below) until it arrives.
``extrapolate``
    ``delay`` = 0: ``t`` lies past the newest frame; the pose continues the last two frames'
    motion at constant angular and linear velocity (slerp/lerp with alpha > 1), at most
    ``max_extrapolate_s`` past the newest frame, then holds. No added latency; overshoots at
    every change of direction.
``hold``
    the newest frame as it is: on average half a period of added latency, and the receiver sees
    20 fps steps.

``bench/vmc_rate.py`` measures the latency and error of each mode. Poses: ``root`` (3,) world
metres, ``rotations`` (22, 4) local unit quaternions (w, x, y, z), as in
:class:`rt.messages.SkeletonFrame`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass

import numpy as np

from models.geometry import quat_slerp
from rt.messages import SkeletonFrame

MODES = ("interpolate", "extrapolate", "hold")
OFFSET_WINDOW = 20  # frames (1 s at 20 fps) for the median latency: robust to a few late ones
RESET_GAP_S = 0.5  # a jump in capture time longer than this starts a new timeline


@dataclass(frozen=True)
class Pose:
    """A sampled pose: root (3,) and rotations (22, 4) (w, x, y, z); ``motion_ns`` is the
    capture-clock instant it depicts; ``alpha`` how it was made (0..1 interpolated, >1
    extrapolated, None held)."""

    root: np.ndarray
    rotations: np.ndarray
    motion_ns: int
    alpha: float | None


class PoseClock:
    """Skeleton frames in (with their arrival time), poses at any wall time out."""

    def __init__(self, mode: str = "interpolate", period_s: float = 0.05,
                 max_extrapolate_s: float = 0.1) -> None:
        if mode not in MODES:
            raise ValueError(f"pose clock mode {mode!r}: expected one of {', '.join(MODES)}")
        self.mode = mode
        self.period_ns = int(period_s * 1e9)
        self.max_extra_ns = int(max_extrapolate_s * 1e9)
        self.frames: deque[tuple[int, np.ndarray, np.ndarray]] = deque(maxlen=4)
        self.offsets: deque[int] = deque(maxlen=OFFSET_WINDOW)

    def push(self, frame: SkeletonFrame, arrival_ns: int) -> None:
        t = frame.capture_ns
        if self.frames and t <= self.frames[-1][0]:
            if self.frames[-1][0] - t < RESET_GAP_S * 1e9:
                return  # out of order or repeated: ignore
            self.reset()  # the capture clock went back a lot: a new session
        if self.frames and t - self.frames[-1][0] > RESET_GAP_S * 1e9:
            self.reset()
        self.frames.append((t, np.asarray(frame.root_translation, np.float64),
                            np.asarray(frame.rotations, np.float64)))
        self.offsets.append(arrival_ns - t)

    def reset(self) -> None:
        self.frames.clear()
        self.offsets.clear()

    @property
    def offset_ns(self) -> int:
        """Median arrival-minus-capture time of the recent frames (0 before the first)."""
        return int(np.median(self.offsets)) if self.offsets else 0

    def delay_ns(self) -> int:
        """Added delay of this mode: one input period for ``interpolate``, else 0."""
        return self.period_ns if self.mode == "interpolate" else 0

    def sample(self, now_ns: int) -> Pose | None:
        """The pose to show at wall time ``now_ns`` (None before the first frame)."""
        if not self.frames:
            return None
        t_new, root_new, rot_new = self.frames[-1]
        if self.mode == "hold" or len(self.frames) == 1:
            return Pose(root_new, rot_new, t_new, None)
        t = now_ns - self.offset_ns - self.delay_ns()
        frames = list(self.frames)
        if t <= frames[0][0]:
            return Pose(frames[0][1], frames[0][2], frames[0][0], 0.0)
        for (ta, ra, qa), (tb, rb, qb) in zip(frames[:-1], frames[1:], strict=True):
            if t <= tb:
                return self._blend(ta, ra, qa, tb, rb, qb, t)
        ta, ra, qa = frames[-2]
        return self._blend(ta, ra, qa, t_new, root_new, rot_new,
                           min(t, t_new + self.max_extra_ns))

    @staticmethod
    def _blend(ta: int, ra: np.ndarray, qa: np.ndarray, tb: int, rb: np.ndarray,
               qb: np.ndarray, t: int) -> Pose:
        alpha = (t - ta) / (tb - ta)
        root = ra + alpha * (rb - ra)
        rot = quat_slerp(qa, qb, alpha)  # alpha > 1 continues along the same arc
        return Pose(root, rot, int(t), float(alpha))
