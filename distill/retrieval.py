"""Retrieval baseline for ``dancingbox eval``: copy the nearest training window (motion matching).

No learning: a database of training windows (train split only) with the proxy boxes of every
grouping that has the query's box count, described the way the generator sees boxes - as a
*set* (slots carry no meaning) in the window frame of :func:`models.motion_repr.box_anchor_xz`.
A query is answered in two passes:

1. coarse: a permutation-invariant descriptor per sampled frame (the boxes' mean centre, the
   second moment of all their corners about it, and their centre heights sorted) against every
   database entry, over ``yaws`` rotated copies of the database (heading comes from the boxes);
2. fine: for the ``top`` nearest entries, per-box descriptors (centre track and corner second
   moments) matched to the query's boxes by the optimal assignment (all permutations, K <= 6;
   greedy beyond), and the cheapest entry wins.

The winner's joint positions are rotated by its yaw and placed at the query's anchor. The
retrieval gets no more than the generator: no slot order, no grouping name, no text.

Shapes: positions (T, 22, 3) metres; corners (T, K, 8, 3); valid (T, K).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from distill.proxy_boxes import BY_COUNT, fit_boxes
from models.geometry import axis_angle_to_matrix
from models.motion_library import assignment_cost, box_samples
from models.motion_repr import box_anchor_xz

__all__ = ["Match", "RetrievalBaseline", "assignment_cost", "box_descriptors", "set_descriptor"]
_TRIU = np.triu_indices(3)


def _moments(corners: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Box centres (..., K, 3) and corner second moments about them (..., K, 6) of corners
    (..., K, 8, 3) (:func:`models.motion_library.box_samples`)."""
    s = box_samples(corners)
    return s[..., :3], s[..., 3:]


def set_descriptor(corners: np.ndarray, frames: np.ndarray, w_moment: float = 4.0
                   ) -> np.ndarray:
    """Permutation-invariant descriptor (..., F * (9 + K)) of windows of boxes (all valid),
    window frame. corners (..., T, K, 8, 3)."""
    sel = corners[..., frames, :, :, :]  # (..., F, K, 8, 3)
    c, _ = _moments(sel)  # (..., F, K, 3)
    mean = c.mean(axis=-2)  # (..., F, 3)
    allc = sel.reshape(*sel.shape[:-3], -1, 3) - mean[..., None, :]  # (..., F, 8K, 3)
    spread = np.einsum("...ci,...cj->...ij", allc, allc)[..., _TRIU[0], _TRIU[1]]
    spread = spread / allc.shape[-2]  # (..., F, 6)
    heights = np.sort(c[..., 1], axis=-1)  # (..., F, K)
    out = np.concatenate([mean, w_moment * spread, heights], axis=-1)
    return out.reshape(*out.shape[:-2], -1)


def box_descriptors(corners: np.ndarray, frames: np.ndarray, w_moment: float = 4.0
                    ) -> np.ndarray:
    """Per-box descriptors (..., K, F * 9): centre track and corner second moments.
    corners (..., T, K, 8, 3)."""
    c, m = _moments(corners[..., frames, :, :, :])  # (..., F, K, 3), (..., F, K, 6)
    d = np.swapaxes(np.concatenate([c, w_moment * m], axis=-1), -2, -3)  # (..., K, F, 9)
    return d.reshape(*d.shape[:-2], -1)


@dataclass(frozen=True)
class Match:
    """A retrieved window: training clip ``clip`` (index into the database's clips) from frame
    ``start``, turned by ``yaw`` (radians about +Y) about its own boxes' anchor ``anchor`` (3,)
    and moved to the query's anchor ``shift`` (3,), world metres."""

    clip: int
    start: int
    yaw: float
    anchor: np.ndarray
    shift: np.ndarray

    def place(self, points: np.ndarray) -> np.ndarray:
        """The entry's world points (..., 3) in the query's frame (float64)."""
        r = axis_angle_to_matrix(np.array([0.0, self.yaw, 0.0]))
        return (np.asarray(points, np.float64) - self.anchor) @ r.T + self.shift


@dataclass
class _Entries:
    coarse: np.ndarray  # (E, F * (9 + K)) float32
    fine: np.ndarray  # (E, K, F * 9) float32
    window: np.ndarray  # (E,) index into the window table
    yaw: np.ndarray  # (E,) radians
    anchor: np.ndarray  # (E, 2) the entry's own box anchor (x, z), world frame


class RetrievalBaseline:
    """Nearest training window by proxy-box features. ``positions``: training clips' world
    joint positions, each (T_c, 22, 3); windows of ``window`` frames every ``stride`` frames."""

    def __init__(self, positions: list[np.ndarray], window: int = 40, stride: int = 20,
                 yaws: int = 12, sample_every: int = 5, top: int = 64) -> None:
        self.window, self.yaws, self.top = window, yaws, top
        self.frames = np.arange(0, window, sample_every)
        self.clips = [np.asarray(p, np.float32) for p in positions if len(p) >= window]
        if not self.clips:
            raise ValueError(f"retrieval: no training clip is {window} frames long")
        self.starts = [(ci, s) for ci, p in enumerate(self.clips)
                       for s in range(0, len(p) - window + 1, stride)]
        self._by_clip: list[list[int]] = [[] for _ in self.clips]
        for wi, (ci, _) in enumerate(self.starts):
            self._by_clip[ci].append(wi)
        self._db: dict[int, _Entries] = {}

    def _build(self, k: int) -> _Entries:
        """Database entries of every grouping with ``k`` boxes, at every yaw."""
        if k not in BY_COUNT:
            raise ValueError(f"retrieval: no grouping has {k} boxes")
        coarse, fine, win, yaw, anchor = [], [], [], [], []
        rots = [axis_angle_to_matrix(np.array([0.0, a, 0.0])) for a in
                np.arange(self.yaws) * 2 * np.pi / self.yaws]
        for name in BY_COUNT[k]:
            for ci, clip in enumerate(self.clips):
                if not self._by_clip[ci]:
                    continue
                boxes = fit_boxes(clip, name).astype(np.float32)  # (T_c, K, 8, 3)
                wins = np.asarray(self._by_clip[ci])
                starts = np.array([self.starts[w][1] for w in wins])
                cw = boxes[starts[:, None] + np.arange(self.window)]  # (W, T, K, 8, 3)
                centres = cw[:, 0].mean(axis=2)  # (W, K, 3) first frame, all boxes valid
                a = centres[..., [0, 2]].mean(axis=1)  # (W, 2): box_anchor_xz per window
                cw = cw - np.stack([a[:, 0], np.zeros(len(a)), a[:, 1]], axis=1)[
                    :, None, None, None].astype(np.float32)
                for yi, r in enumerate(rots):
                    cr = cw @ r.T.astype(np.float32)
                    coarse.append(set_descriptor(cr, self.frames))
                    fine.append(box_descriptors(cr, self.frames))
                    win.append(wins)
                    yaw.append(np.full(len(wins), yi * 2 * np.pi / self.yaws))
                    anchor.append(a)
        return _Entries(np.concatenate(coarse).astype(np.float32),
                        np.concatenate(fine).astype(np.float32), np.concatenate(win),
                        np.concatenate(yaw), np.concatenate(anchor))

    def match(self, corners: np.ndarray, valid: np.ndarray) -> Match:
        """The nearest database window of one query window. corners (T, K, 8, 3), valid
        (T, K) (a box invalid in any frame is left out of the match)."""
        t = corners.shape[0]
        if t != self.window:
            raise ValueError(f"retrieval: window of {t} frames, database has {self.window}")
        keep = valid.all(axis=0)
        c = np.asarray(corners, np.float64)[:, keep]
        k = c.shape[1]
        if k == 0:
            raise ValueError("retrieval: no box is valid throughout the window")
        if k not in self._db:
            self._db[k] = self._build(k)
        db = self._db[k]
        a = box_anchor_xz(c, np.ones(c.shape[:2], bool))
        shift = np.array([a[0], 0.0, a[1]])
        c = c - shift
        q = set_descriptor(c, self.frames).astype(np.float32)
        d = ((db.coarse - q) ** 2).sum(axis=1)
        cand = np.argpartition(d, min(self.top, len(d) - 1))[: self.top]
        qf = box_descriptors(c, self.frames)  # (K, F*9)
        cost = ((qf[None, :, None] - db.fine[cand][:, None]) ** 2).sum(-1)  # (n, K, K)
        best = cand[int(np.argmin(assignment_cost(cost)))]
        ci, s = self.starts[int(db.window[best])]
        ea = db.anchor[best]
        return Match(ci, s, float(db.yaw[best]), np.array([ea[0], 0.0, ea[1]]), shift)

    def query(self, corners: np.ndarray, valid: np.ndarray) -> np.ndarray:
        """Retrieved motion for one window. corners (T, K, 8, 3), valid (T, K) -> positions
        (T, 22, 3) in the query's frame."""
        m = self.match(corners, valid)
        pos = self.clips[m.clip][m.start:m.start + self.window]  # (T, 22, 3) world
        return m.place(pos)
