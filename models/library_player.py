"""Playing the motion library as a stream (numpy, torch-free): motion matching with
inertialized switches, as game engines play a motion database.

:class:`LibraryPlayer` serves one window per box frame (``dancingbox`` streams a 40-frame
window per 20 fps frame, :class:`models.inference.StreamingGenerator`) from
:class:`models.motion_library.MotionLibrary`: a search every few frames, the matched clip
played on frame by frame in between, a switch eased in by :func:`inertial_offset`. Features
are (T, 139) (:mod:`models.motion_repr`); world frame unless stated.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from models.geometry import quat_to_matrix
from models.motion_library import MotionLibrary, motion_features, recent_frame
from models.motion_repr import CONTACT, WindowFrame, yaw_matrix

# Player defaults, measured side by side (session 7) on bench streaming (6 val clips, smooth
# 0.6, guide_smooth 0.5) and on a demo's box stream replayed (15 s, parts lost at times):
# keep 1.25 / fade 6: 5.6 cm, seam jerk 65, demo jerk 309; keep 2 / fade 10: 5.8 cm, 57, 152
# (fade 20: 8.1 cm). The demo's boxes are noisy and come and go: a clip kept longer and
# switches that ease in matter more to a user than 2 mm on clean boxes.
KEEP = 2.0  # a search keeps the playing clip unless a match costs less than 1/KEEP of it
FADE = 10  # frames over which a switch's offset decays (inertialization, 0.5 s at 20 fps)
CANDIDATES = 8  # matches a search weighs when it keeps the facing (both facings, cheapest first)
MAX_TURN = np.pi / 2  # a switch keeps the figure facing within this of where it faced
FLIP_GAIN = 3.0  # unless a match facing elsewhere is this many times cheaper (1000: the same)


def inertial_offset(x0: np.ndarray, v0: np.ndarray, a0: np.ndarray, t: np.ndarray,
                    t1: float) -> np.ndarray:
    """Inertialization (Bollo, GDC 2018): the offset from the old motion to the new one,
    x0 at the switch with velocity v0 and acceleration a0 (per frame, per frame^2; (D,)),
    decayed to 0 by the quintic that reaches 0 with zero velocity and acceleration at ``t1``
    frames, at frames ``t`` (N,) since the switch -> (N, D). (Bollo shortens ``t1`` where a
    component already moves towards 0, against overshoot; at 20 fps that turned the decay into
    a jerk of its own, so the full ``t1`` is kept.)"""
    x0, v0, a0 = (np.asarray(a, np.float64) for a in (x0, v0, a0))
    t1 = np.full(x0.shape, float(t1))
    a = -(a0 * t1**2 + 6 * v0 * t1 + 12 * x0) / (2 * t1**5)
    b = (3 * a0 * t1**2 + 16 * v0 * t1 + 30 * x0) / (2 * t1**4)
    c = -(3 * a0 * t1**2 + 12 * v0 * t1 + 20 * x0) / (2 * t1**3)
    tt = np.clip(np.asarray(t, np.float64)[:, None], 0.0, t1[None])  # (N, D)
    return (((((a * tt + b) * tt + c) * tt + a0 / 2) * tt + v0) * tt + x0)


@dataclass
class _Playing:
    last: int  # library frame the current window ends on
    k: int
    turn: np.ndarray  # library -> search window frame: turn @ (p - shift)
    shift: np.ndarray
    frame: WindowFrame  # the window frame of the search
    age: int = 0  # windows since the search
    entry: int = 0  # the entry the search found (its grouping's block holds the continuations)


class LibraryPlayer:
    """Motion matching for a stream of windows that each move on by one frame (as game
    engines play a motion database): a search every ``search_every`` windows (or when the
    boxes change count or the clip ends); in between, the matched clip plays on frame by frame,
    placed in the world where its search put it. A search keeps the playing clip unless a match
    is cheaper than ``keep`` times its continuation's cost; a switch cross-fades from the old
    clip (playing on) to the new one over ``fade`` windows. When the number of boxes valid
    through the window changes (a part occluded or lost, or back), the clip plays on until its
    search is due. So successive windows start from one continuous motion instead of a new
    match each frame."""

    def __init__(self, library: MotionLibrary, search_every: int = 5, keep: float = KEEP,
                 fade: int = FADE) -> None:
        self.library, self.search_every, self.keep, self.fade = library, search_every, keep, fade
        self.searches = self.switches = 0
        self._playing: _Playing | None = None
        # the last switch's offset (x0, v0, a0: (139,) world features) and frames since it
        self._inert: tuple[np.ndarray, np.ndarray, np.ndarray] | None = None
        self._since = 0

    def reset(self) -> None:
        self._playing, self._inert = None, None

    def _offset(self, since: int, n: int) -> np.ndarray:
        """The switch offset (n, 139) at the window's last n frames, ``since`` frames after the
        switch at the last one (0 before any switch, or once decayed)."""
        if self._inert is None:
            return np.zeros((n, 139))
        t = since - np.arange(n - 1, -1, -1)  # frames since the switch, oldest first
        return inertial_offset(*self._inert, t, self.fade)

    def _plays_on(self, p: _Playing | None, k: int | None = None, ahead: int = 1) -> bool:
        """Whether ``p`` can play ``ahead`` more frames (of its clip; with ``k``, for k
        boxes)."""
        lib = self.library
        return (p is not None and (k is None or p.k == k) and p.last + ahead < len(lib.root)
                and lib.same_clip(p.last - lib.window + 2, p.last + ahead))

    def _world(self, p: _Playing, last: int | None = None) -> np.ndarray:
        """World features (T, 139) of the clip's window ending at library frame ``last``
        (default: where it is)."""
        root, rot = self.library.frames(p.last if last is None else last, p.turn, p.shift)
        return p.frame.features_to_world(motion_features(root, rot))

    def _switch(self, old: _Playing, new: _Playing, step: int, on: bool) -> None:
        """Start the offset from where the stream was going (the old clip played on by
        ``step`` frames, or carried on at its velocity where it cannot, plus what is left of
        an earlier offset) to the new clip, in position, velocity and acceleration."""
        self.switches += 1
        was = self._world(old) + self._offset(self._since - step, self.library.window)
        if on:
            ahead = self._world(old, old.last + step)
            ahead = ahead + self._offset(self._since, len(ahead))
        else:  # the old clip ends: carry it on at its last velocity
            ahead = np.concatenate([was[step:], was[-1:] + (was[-1] - was[-2])
                                    * np.arange(1, step + 1)[:, None]])
        f_new = self._world(new)
        d = ahead[-3:] - f_new[-3:]  # (3, 139) offsets at the last three frames
        self._inert = (d[2], d[2] - d[1], d[2] - 2 * d[1] + d[0])
        self._inert[0][CONTACT] = self._inert[1][CONTACT] = self._inert[2][CONTACT] = 0.0
        self._since = 0

    def _yaw(self, p: _Playing, ahead: int = 0) -> float:
        """World heading (radians) of the pelvis ``ahead`` frames after ``p``'s last frame:
        the angle of its forward (+Z) axis on the ground."""
        lib = self.library
        r = p.frame.window_from_world.T @ p.turn @ quat_to_matrix(
            lib.quat[p.last + ahead, 0].astype(np.float64))
        return float(np.arctan2(r[0, 2], r[2, 2]))

    def _pick(self, found: list[tuple[int, bool, float]], p: _Playing | None, k: int,
              query: np.ndarray, mask: np.ndarray | None, frame: WindowFrame, ahead: int
              ) -> tuple[_Playing, float]:
        """The match to switch to, placed, and its cost: the cheapest of ``found`` whose
        pelvis faces within ``MAX_TURN`` of where the playing clip's faces ``ahead`` frames on,
        unless the cheapest of all (facing elsewhere) costs less than 1/FLIP_GAIN of it, or
        none faces that way. (A heading is known up to pi: with a part missing, or noisy
        boxes, the cheapest match may face the other way, and a switch to it spins the
        figure round in half a second: bench streaming with capture-like boxes, seam jerk 129
        -> 70, MPJPE 7.4 -> 7.1 cm; clean boxes unchanged.)"""
        lib = self.library

        def place(f: tuple[int, bool, float]) -> _Playing:
            last, turn, shift = lib.alignment(f[0], f[1], k, query, mask)
            return _Playing(last, k, turn, shift, frame, entry=f[0])

        best = place(found[0])
        if p is None:
            return best, found[0][2]
        was = self._yaw(p, ahead)
        for i, f in enumerate(found):
            cand = best if i == 0 else place(f)
            if abs(np.angle(np.exp(1j * (self._yaw(cand) - was)))) < MAX_TURN:
                if i == 0 or found[0][2] * FLIP_GAIN > f[2]:
                    return cand, f[2]
                break
        return best, found[0][2]

    def _facing(self, p: _Playing, entry: int, frame: WindowFrame, recent: bool) -> bool:
        """Whether the playing placement shows library entry ``entry`` (of ``p``'s box count;
        the recent index's when ``recent``) turned by pi against a query in ``frame``: the
        ``turned`` its continuation is costed with (a heading is known up to pi, so the
        search's own ``turned`` goes stale as the window frames move on)."""
        r = (frame.window_from_world @ p.frame.window_from_world.T @ p.turn
             @ yaw_matrix(self.library.entry_yaw(entry, p.k, recent)))
        return bool(abs(np.arctan2(r[0, 2], r[0, 0])) > np.pi / 2)

    def start(self, corners: np.ndarray, valid: np.ndarray, frame: WindowFrame,
              slots: int | None = None, step: int = 1) -> np.ndarray | None:
        """Features (T, 139) in ``frame`` (the window's frame) of the library motion for a
        window of world corners (T, K, 8, 3), valid (T, K), ``step`` frames on from the last
        call; None when the library cannot serve it (:meth:`MotionLibrary.served`).
        ``slots``: the puppet's box count. With it, a part missing for a while is matched as
        missing (its slot left free) instead of the window moving to a smaller box count's
        index, a window longer than the library's (frames caught up on) is served by its
        last ``window`` frames, the frames before them holding the first one's pose, and a
        stream's first windows, shorter than the library's, are matched by the library's
        ``recent`` index (every sample back from their last frame, in the frame the boxes give
        there: :func:`models.motion_library.recent_frame`) from their first frame on.
        (Serving them from the full index, as if the frames before had no boxes, cost bench
        streaming 0.9 cm MPJPE: its descriptors are in the frame of a library window's first
        frame, which a short window does not have.)"""
        lib, p = self.library, self._playing
        t = len(corners)
        if slots is not None and t > lib.window:
            corners, valid = corners[-lib.window:], valid[-lib.window:]
        short = len(corners) < lib.window
        k = lib.served(valid, slots)
        if k is None:
            self.reset()
            return None
        on = self._plays_on(p, k, step)
        lasts = self._plays_on(p, k, step + self.search_every)  # to its next search
        due = not lasts or (p.age + step >= self.search_every
                            and lib.entry_ending(p.last + step, k, p.entry) is not None)
        self._since += step
        if on and not due:
            p.last, p.age = p.last + step, p.age + step
        elif (p is not None and p.k != k and self._plays_on(p, None, step)
              and p.age + step < self.search_every):
            # a box went missing (or came back): the clip plays on until its next search is
            # due, rather than the stream jumping at once (longer, and the clip drifts off the
            # boxes: the search then places the clip for the boxes there are)
            p.last, p.age = p.last + step, p.age + step
        else:
            search = recent_frame(corners, valid) if short else frame
            local = search.corners_to_window(corners, valid)
            found = lib.match(local, valid, n=CANDIDATES, slots=slots,
                              ahead=step + self.search_every)
            self.searches += 1
            if not found:
                self.reset()
                return None
            q, mask, _ = lib.query(local, valid, slots)
            new, cost = self._pick(found, p, k, q, mask, search, step if on else 0)
            cont = lib.entry_ending(p.last + step, k, p.entry) if lasts else None
            if cont is not None and lib.entry_cost(
                    cont, self._facing(p, cont, search, short), q, k, mask) <= (
                    self.keep * cost):
                p.last, p.age = p.last + step, 0  # the playing clip is still as good: play on
            else:
                if p is not None:  # inertialization: the new clip from the old one's motion
                    self._switch(p, new, step, on)
                p = self._playing = new
        out = p.frame.features_to_world(motion_features(*lib.frames(p.last, p.turn, p.shift)))
        out = frame.features_to_window(out + self._offset(self._since, len(out)))
        if short:  # the window's own last frames
            out = out[len(out) - len(corners):]
        elif t > lib.window:  # back to the window's own length
            out = np.concatenate([np.repeat(out[:1], t - lib.window, axis=0), out])
        return out.astype(np.float32)
