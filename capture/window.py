"""Sliding-window box estimator: robust pose and extent per part with a bounded, stated delay.

Input per frame and part: a raw :class:`capture.boxes.Measurement` (pose or None, quality, seen
face coordinates). Frame ``t`` is emitted when frame ``t + delay`` arrives (``delay`` frames of
latency, a parameter, 0 by default: the filter is causal, it predicts rather than waits;
:meth:`SlidingWindow.flush` emits the rest at the end of a stream).

Pose of part k at the emitted frame e: over the frames ``e - past .. e + delay`` that measured
it, rotations are taken in the tangent space of the medoid pose and translations as they are;
a constant-velocity line is fitted, frames whose residual exceeds the tolerances are dropped
(outlier frames) and the line refitted; the emitted pose is the line at e. A frame without a
measurement inside a gap bridged on both sides is interpolated (brief track loss, lower
confidence); one with measurements only before it is predicted from the line for
``predict_frames`` frames when the window's past is consistent (every frame an inlier);
otherwise a part with no measurement at e and none after it in the window is *missing*:
``valid`` False, corners kept at the last estimate (finite, never silently frozen as valid).
A part missing for ``warn_frames`` frames in a row raises one ``occluded`` warning event; its
return raises ``recovered``.

Extent: each face coordinate is the median of its last ``extent_frames`` observations (faces
never seen keep their initial value).

Output :class:`BoxEstimate`: corners (K, 8, 3) world metres in BOX_CORNER_SIGNS order, valid
(K,), confidence (K,) in [0, 1] -- what rt.messages.BoxFrame carries.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import numpy as np

from capture.boxes import Measurement
from models.geometry import (
    axis_angle_to_matrix,
    box_to_corners,
    make_transform,
    matrix_to_axis_angle,
)


@dataclass
class WindowConfig:
    """Defaults, with the reason for each value."""

    delay: int = 0  # frames of look-ahead (latency; 33 ms each at 30 fps): none, the filter is
    # causal. Measured by replaying the same measurements of the synthetic capture eval (36
    # scenarios: 1/4/6 parts, hand/none, walk/fast/late, RGB-D/mono) through both: delay 0
    # (past 3, predict 1) against the former delay 1 (past 4): mean rotation error 18.25 vs
    # 18.26 deg, p95 34.4 vs 34.5, motion 19.3 vs 19.6 deg, centre 6.23 vs 6.28 cm, tracked
    # 0.802 vs 0.803 (delay 0 used to be far worse only because its buffer was never trimmed)
    past: int = 3  # frames behind the emitted one: smooths LK jitter without lagging motion
    predict_frames: int = 1  # a part unmeasured at the emitted frame, with no later frame in
    # the window (always so at delay 0), is predicted from the window's line for this many
    # frames after its last measurement (brief track loss), then missing
    predict_min_share: float = 1.0  # ... and only when at least 3 frames before it, all of
    # them, fit the line (predicting from an inconsistent past made the boxes worse)
    rot_tol_deg: float = 8.0  # a frame further than this from the window's line is an outlier
    trans_tol_m: float = 0.02  # likewise for the translation
    extent_frames: int = 45  # face observations kept per face (1.5 s at 30 fps)
    warn_frames: int = 15  # missing this many frames in a row -> an 'occluded' warning (0.5 s)


@dataclass
class CaptureEvent:
    """Something a user should hear about. level: 'info' | 'warning'; kind: e.g. 'occluded'."""

    frame_id: int
    level: str
    kind: str
    part: str
    message: str


@dataclass
class BoxEstimate:
    """Boxes of one frame (emitted ``delay`` frames late).

    frame_id / capture_ns: of the frame the boxes describe; corners: (K, 8, 3) float64 world
    metres; valid: (K,) bool; confidence: (K,) float in [0, 1]; world_from_part: (K, 4, 4) box
    frames (axes = box axes, origin = box centre); half_extents: (K, 3) metres; names: K names.
    """

    frame_id: int
    capture_ns: int
    corners: np.ndarray
    valid: np.ndarray
    confidence: np.ndarray
    world_from_box: np.ndarray
    half_extents: np.ndarray
    names: tuple[str, ...] = ()


@dataclass
class _Part:
    name: str
    lo: np.ndarray
    hi: np.ndarray
    faces: list[deque] = field(default_factory=list)
    last_box: np.ndarray = field(default_factory=lambda: np.eye(4))
    last_corners: np.ndarray | None = None
    missing_run: int = 0
    warned: bool = False


class SlidingWindow:
    """The estimator (module docstring). Parts are added with :meth:`set_part`."""

    def __init__(self, config: WindowConfig | None = None) -> None:
        self.cfg = config or WindowConfig()
        self.parts: list[_Part] = []
        self._frames: deque = deque()  # (frame_id, capture_ns, [Measurement | None] * K)
        self._emitted: int | None = None  # frame_id of the last emitted frame

    def set_part(self, k: int, name: str, lo: np.ndarray, hi: np.ndarray) -> None:
        """Add part k (k == number of parts) or reset it (re-prompt): its history is forgotten."""
        p = _Part(name, np.asarray(lo, float).copy(), np.asarray(hi, float).copy(),
                  [deque(maxlen=self.cfg.extent_frames) for _ in range(6)])
        if k == len(self.parts):
            self.parts.append(p)
        else:
            p.last_corners = self.parts[k].last_corners
            self.parts[k] = p
        for _, _, ms in self._frames:
            if k < len(ms):
                ms[k] = None

    def push(self, frame_id: int, capture_ns: int, measurements: list[Measurement | None]
             ) -> tuple[list[BoxEstimate], list[CaptureEvent]]:
        """Add one frame; returns the frames now due (0 or 1) and their events."""
        ms = list(measurements) + [None] * (len(self.parts) - len(measurements))
        for k, m in enumerate(ms):
            if m is not None and m.faces is not None:
                for f in range(6):
                    if np.isfinite(m.faces[f]):
                        self.parts[k].faces[f].append(float(m.faces[f]))
        self._frames.append((frame_id, capture_ns, ms))
        return self._emit_due(final=False)

    def flush(self) -> tuple[list[BoxEstimate], list[CaptureEvent]]:
        """Emit every frame still held (end of stream)."""
        return self._emit_due(final=True)

    # ------------------------------------------------------------------ internals

    def _emit_due(self, final: bool) -> tuple[list[BoxEstimate], list[CaptureEvent]]:
        out: list[BoxEstimate] = []
        events: list[CaptureEvent] = []
        while (e := self._next_index()) is not None:
            if not final and len(self._frames) - 1 - e < self.cfg.delay:
                break
            est, ev = self._estimate(e)
            out.append(est)
            events.extend(ev)
            self._emitted = self._frames[e][0]
            self._trim()
        return out, events

    def _trim(self) -> None:
        """Forget frames more than ``past`` before the next frame to emit (with nothing left to
        emit -- always so at ``delay`` 0 -- the next one is the frame still to come)."""
        while True:
            n = self._next_index()
            if (len(self._frames) if n is None else n) <= self.cfg.past:
                break
            self._frames.popleft()

    def _next_index(self) -> int | None:
        """Index in the buffer of the oldest frame not yet emitted (None: all emitted)."""
        for i, f in enumerate(self._frames):
            if self._emitted is None or f[0] > self._emitted:
                return i
        return None

    def _estimate(self, e: int) -> tuple[BoxEstimate, list[CaptureEvent]]:
        frame_id, capture_ns, _ = self._frames[e]
        k_n = len(self.parts)
        corners = np.zeros((k_n, 8, 3))
        valid = np.zeros(k_n, bool)
        conf = np.zeros(k_n)
        boxes = np.tile(np.eye(4), (k_n, 1, 1))
        halves = np.zeros((k_n, 3))
        events: list[CaptureEvent] = []
        for k, part in enumerate(self.parts):
            lo, hi = self._extent(part)
            mid = (lo + hi) / 2
            halves[k] = (hi - lo) / 2
            pose, cf = self._pose(k, e)
            if pose is not None:
                box = pose @ make_transform(np.eye(3), mid)
                part.last_box = box
                valid[k], conf[k] = True, cf
                if part.warned:
                    events.append(CaptureEvent(frame_id, "info", "recovered", part.name,
                                               f"part {part.name!r} is tracked again"))
                part.missing_run, part.warned = 0, False
            else:
                box = part.last_box
                part.missing_run += 1
                if part.missing_run >= self.cfg.warn_frames and not part.warned:
                    part.warned = True
                    events.append(CaptureEvent(
                        frame_id, "warning", "occluded", part.name,
                        f"part {part.name!r} has been occluded or lost for {part.missing_run} "
                        "frames: its box is marked missing (re-prompt it if it does not return)"))
            boxes[k] = box
            corners[k] = box_to_corners(box[:3, 3], box[:3, :3], halves[k])
        return BoxEstimate(frame_id, capture_ns, corners, valid, conf, boxes, halves,
                           tuple(p.name for p in self.parts)), events

    def extent(self, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Part k's current box ``(lo, hi)`` (3,) + (3,) in its part frame (module docstring)."""
        return self._extent(self.parts[k])

    def _extent(self, part: _Part) -> tuple[np.ndarray, np.ndarray]:
        lo, hi = part.lo.copy(), part.hi.copy()
        for i in range(3):
            for s in range(2):
                obs = part.faces[2 * i + s]
                if len(obs) >= 3:
                    (hi if s else lo)[i] = float(np.median(obs))
        bad = hi - lo < 2e-3  # a face observed through the box: keep the initial extent
        lo[bad], hi[bad] = part.lo[bad], part.hi[bad]
        return lo, hi

    def _pose(self, k: int, e: int) -> tuple[np.ndarray | None, float]:
        """Robust constant-velocity fit over the window at index e -> (pose, confidence)."""
        c = self.cfg
        items = [(i, f[2][k]) for i, f in enumerate(self._frames)
                 if k < len(f[2]) and f[2][k] is not None and f[2][k].pose is not None]
        own = self._frames[e][2][k] if k < len(self._frames[e][2]) else None
        has_own = own is not None and own.pose is not None
        before = [i for i, _ in items if i < e]
        after = any(i > e for i, _ in items)
        gap = self._frames[e][0] - self._frames[before[-1]][0] if before else None
        if not has_own and not (before and (after or gap <= c.predict_frames)):
            return None, 0.0
        t = np.array([self._frames[i][0] - self._frames[e][0] for i, _ in items], float)
        poses = np.stack([m.pose for _, m in items])
        q = np.array([m.quality for _, m in items])
        rot_tol, tr_tol = np.deg2rad(c.rot_tol_deg), c.trans_tol_m
        # medoid: the pose closest to all others (robust reference for the tangent space)
        rel = np.einsum("aji,bjk->abik", poses[:, :3, :3], poses[:, :3, :3])
        ang = np.arccos(np.clip((np.trace(rel, axis1=2, axis2=3) - 1) / 2, -1, 1))
        dist = np.linalg.norm(poses[:, None, :3, 3] - poses[None, :, :3, 3], axis=-1)
        ref = int(np.argmin((ang / rot_tol + dist / tr_tol).sum(axis=1)))
        r_ref = poses[ref, :3, :3]
        rel_rot = matrix_to_axis_angle(np.swapaxes(r_ref, 0, 1) @ poses[:, :3, :3])
        y = np.concatenate([rel_rot / rot_tol, poses[:, :3, 3] / tr_tol], axis=1)  # (M, 6)
        inl = np.ones(len(t), bool)
        res_norm = np.linalg.norm(y - np.median(y, axis=0), axis=1)
        inl = res_norm < max(2.0, float(np.median(res_norm)) * 3)  # coarse first cut
        coef = None
        for _ in range(3):
            w = q[inl] + 1e-3
            degree = 1 if len(np.unique(t[inl])) >= 3 else 0
            a = np.stack([np.ones(inl.sum())] + ([t[inl]] if degree else []), axis=1)
            aw = a * w[:, None]
            coef = np.linalg.lstsq(aw.T @ a, aw.T @ y[inl], rcond=None)[0]
            full = np.stack([np.ones(len(t))] + ([t] if degree else []), axis=1)
            res = np.linalg.norm(full @ coef - y, axis=1)
            new = res < 1.0
            if new.sum() == 0:
                return (None, 0.0) if not has_own else (own.pose, 0.1 * own.quality)
            if np.array_equal(new, inl):
                break
            inl = new
        at_e = coef[0]
        r = r_ref @ axis_angle_to_matrix(at_e[:3] * rot_tol)
        pose = make_transform(r, at_e[3:] * tr_tol)
        own_i = [i for i, _ in items].index(e) if has_own else None
        share = float(inl.mean())
        if own_i is None and not after and (share < c.predict_min_share
                                            or inl.sum() < 3):
            return None, 0.0  # predicting from an inconsistent past: rather say missing
        if own_i is None:
            cf = 0.5 * share * float(np.mean(q[inl]))  # bridged (or predicted) over a brief loss
        else:
            cf = share * float(q[own_i] if inl[own_i] else 0.5 * np.mean(q[inl]))
        return pose, float(np.clip(cf, 0.0, 1.0))
