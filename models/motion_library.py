"""Motion library: the generator's sampler starts from the nearest real motion (numpy, torch-free).

A few-step generator trained on this CPU regresses towards the mean (session 5: 9.5 cm MPJPE
at 6 boxes), while copying the nearest training window by its proxy boxes gets 5.3 cm
(``dancingbox eval``'s ``retrieval`` row). The runtime ("play",
:class:`models.library_player.LibraryPlayer`) plays the library as a motion-matching
database: a window's boxes look up the nearest library window (boxes matched as a set, in any
slot order), its motion is placed on the boxes and played on frame by frame, switches between
clips are inertialized, and guidance pulls the joints onto the boxes. "start" instead noises
the library motion to diffusion step ``library_t`` for one denoiser call
(:func:`models.diffusion.sample_from`). A box count the library has no index for falls back
to the denoiser.

The file (``library.npz`` beside ``generator.onnx``, written by ``python -m
distill.library_build``) holds:

* the motion, in ``library_motion.npz`` beside it (each file stays under 30 MB): local joint
  quaternions (w, x, y, z), joint 0 the pelvis' world rotation (:mod:`models.skeleton`),
  quantised per component (:func:`quantize_quats`: 12 bits; plain int8 doubled the motion's
  jitter, 151 against 78 m/s^3); ``root`` (F, 3) int16 millimetres in the clip's
  own frame (each clip moved so its first root is at x = z = 0, as are its samples and
  entries); ``clip_start`` (C + 1,) int64 frame offsets of the clips;
* per box count K it serves, ``samples_K`` (S, K, 9) float16: every ``every``-th frame of every
  clip, each box's centre (3) and corner second moment (6: xx, xy, xz, yy, yz, zz), clip
  frame;
* ``entries_K`` (E, 5) float64: (last frame, its sample's index, anchor x, anchor z, heading)
  (frame indices are exact in float64):
  library windows of ``window`` frames ending every ``every`` frames, with the window frame
  (:class:`models.motion_repr.WindowFrame`) their boxes give at the window's first frame.

Matching happens in window frames (heading-turned): the query's boxes in its window frame, and
also turned by pi (the facing a heading frame cannot tell, :mod:`models.sides`), against every
entry in its own window frame; descriptors are sampled every ``every`` frames back from the
window's last frame. Shapes: corners (T, K, 8, 3) metres; valid (T, K); features (T, 139).
"""

from __future__ import annotations

import itertools
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.geometry import quat_to_matrix
from models.motion_repr import WindowFrame, motion_to_features, yaw_matrix
from models.skeleton import CANONICAL, NUM_JOINTS, foot_contacts

_TRIU = np.triu_indices(3)
W_MOMENT = 4.0  # weight of the corner second moments against the centres (m^2 vs m)
TOP = 64  # entries the set descriptor keeps for the exact assignment
MIN_SPREAD_M = 0.1  # rms ground-plane spread of box centres a placement may turn on
#: Box counts without an index of their own matched into a bigger one's slots (one left free).
#: Measured (session 8, dancingbox eval, 96 val windows, runtime settings): 5 boxes (head and
#: torso in one, four limbs) in the 6-box index 3.9 cm MPJPE / 99.8 % coverage against the
#: denoiser's 9.5 / 97.8. 3 boxes (body, two arms) in the 4-box index measured 16.5 / 90.7
#: against the denoiser's 9.8 / 95.2 -- a body box is like none of that index's boxes -- so
#: 3 boxes got an index of their own (both 3-box groupings: 4.3 / 99.2).
INJECT = {5: 6}


class LibraryFileError(ValueError):
    """A motion library file is missing arrays or has the wrong shapes."""


MOTION_ARRAYS = ("quat_delta", "quat_lo", "quat_hi", "root", "clip_start")
QUAT_BITS = 12  # per component over its range: the motion's jitter 78.9 against 78.4 in
# float (60 clips; 8 bits: 96.5, 10 bits: 82.0); frame deltas keep the file at ~25 MB


def quantize_quats(q: np.ndarray, clip_start: np.ndarray) -> dict[str, np.ndarray]:
    """Quaternions (F, 22, 4) (w, x, y, z) of clips starting at frames ``clip_start`` (C + 1,)
    -> the library's arrays: each component's range ``quat_lo``..``quat_hi`` (22, 4) in
    :data:`QUAT_BITS` bits, stored as frame-to-frame deltas within each clip (``quat_delta``
    (F, 22, 4) int16; a clip's first frame holds its code), w >= 0 first."""
    q = np.where(q[..., :1] < 0, -q, q)  # one sign per rotation: tighter ranges
    lo, hi = q.min(axis=0), q.max(axis=0)
    span = np.maximum(hi - lo, 1e-6)
    code = np.round((q - lo) / span * (2**QUAT_BITS - 1)).astype(np.int16)
    first = np.asarray(clip_start[:-1], np.int64)
    delta = code.copy()
    delta[1:] -= code[:-1]
    delta[first] = code[first]
    return {"quat_delta": delta, "quat_lo": lo.astype(np.float32),
            "quat_hi": (lo + span).astype(np.float32)}


def dequantize_quats(delta: np.ndarray, lo: np.ndarray, hi: np.ndarray,
                     clip_start: np.ndarray) -> np.ndarray:
    """(F, 22, 4) float32 quaternions from :func:`quantize_quats`' arrays."""
    total = np.cumsum(delta, axis=0, dtype=np.int32)  # runs on across clips
    starts = np.asarray(clip_start, np.int64)
    before = np.zeros((len(starts) - 1,) + delta.shape[1:], np.int32)
    before[1:] = total[starts[1:-1] - 1]  # what the clips before each one added
    code = total - np.repeat(before, np.diff(starts), axis=0)
    scale = ((np.asarray(hi, np.float64) - lo) / (2**QUAT_BITS - 1)).astype(np.float32)
    return code.astype(np.float32) * scale + np.asarray(lo, np.float32)


def box_samples(corners: np.ndarray) -> np.ndarray:
    """Per-box centre and corner second moment (..., K, 9) of corners (..., K, 8, 3): both
    independent of the corner order and of each box axis' sign."""
    c = corners.mean(axis=-2)
    d = corners - c[..., None, :]
    m = np.einsum("...ci,...cj->...ij", d, d) / 8.0  # (..., K, 3, 3)
    return np.concatenate([c, m[..., _TRIU[0], _TRIU[1]]], axis=-1)


def turn_samples(s: np.ndarray, shift: np.ndarray, yaw: np.ndarray) -> np.ndarray:
    """Samples (..., K, 9) world -> window frames ``p_window = R_y(-yaw) (p - shift)``:
    shift (..., 3) and yaw (...,) broadcast over K."""
    c, s_, z = np.cos(-yaw), np.sin(-yaw), np.zeros_like(yaw)
    o = np.ones_like(yaw)
    r = np.stack([np.stack([c, z, s_], -1), np.stack([z, o, z], -1),
                  np.stack([-s_, z, c], -1)], -2)  # (..., 3, 3) yaw_matrix(-yaw)
    r = r[..., None, :, :]  # (..., 1, 3, 3) over the boxes
    centre = np.einsum("...ij,...j->...i", r, s[..., :3] - shift[..., None, :])
    m = np.zeros(s.shape[:-1] + (3, 3), s.dtype)
    m[..., _TRIU[0], _TRIU[1]] = s[..., 3:]
    m[..., _TRIU[1], _TRIU[0]] = s[..., 3:]
    m = r @ m @ np.swapaxes(r, -1, -2)
    return np.concatenate([centre, m[..., _TRIU[0], _TRIU[1]]], axis=-1)


def describe(samples: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Set and per-box descriptors of window-frame samples (..., F, K, 9) (F offsets back from
    the last frame): set (..., F * (9 + K)) = mean centre, mean moment and sorted centre heights
    per offset (slot order free); per box (..., K, F * 9)."""
    w = np.concatenate([samples[..., :3], W_MOMENT * samples[..., 3:]], axis=-1)
    heights = np.sort(samples[..., 1], axis=-1)  # (..., F, K)
    coarse = np.concatenate([w.mean(axis=-2), heights], axis=-1)
    fine = np.swapaxes(w, -2, -3)  # (..., K, F, 9)
    return (coarse.reshape(*coarse.shape[:-2], -1),
            fine.reshape(*fine.shape[:-2], -1))


_PERMS: dict[int, np.ndarray] = {}


def assignment_cost(cost: np.ndarray) -> np.ndarray:
    """Cheapest one-to-one matching of query boxes to entry boxes. cost (N, K, K) -> (N,):
    exact over all K! permutations for K <= 6 (one gather), greedy (row by row) beyond."""
    n, k, _ = cost.shape
    if k <= 6:
        if k not in _PERMS:
            _PERMS[k] = np.array(list(itertools.permutations(range(k))), np.int64)  # (K!, K)
        perms = _PERMS[k]
        picked = cost[:, np.arange(k)[None, :], perms]  # (N, K!, K)
        return picked.sum(axis=2).min(axis=1)
    total = np.zeros(n)
    taken = np.zeros((n, k), bool)
    for i in range(k):
        c = np.where(taken, np.inf, cost[:, i])
        j = c.argmin(axis=1)
        total += c[np.arange(n), j]
        taken[np.arange(n), j] = True
    return total


_INJECT: dict[tuple[int, int], np.ndarray] = {}


def injections(k: int, b: int) -> np.ndarray:
    """Every one-to-one map of ``b`` query boxes into ``k`` slots (P, b), b <= k."""
    if (k, b) not in _INJECT:
        _INJECT[k, b] = np.array(list(itertools.permutations(range(k), b)), np.int64)
    return _INJECT[k, b]


def masked_costs(fine: np.ndarray, fine_sq: np.ndarray, query: np.ndarray, mask: np.ndarray
                 ) -> np.ndarray:
    """Squared descriptor distances between entry slots and query boxes over the sampled
    frames where the query box was seen. fine (N, K, F * 9) and fine_sq (N, K, F) of the
    entries; query (B, F * 9) and mask (B, F) (1 where seen) of the query's boxes ->
    (N, K, B)."""
    n, k, d = fine.shape
    m = mask.astype(np.float32)
    md = np.repeat(m, d // mask.shape[1], axis=1)  # (B, F * 9)
    qm = (query * md).astype(np.float32)
    out = fine.reshape(n * k, d) @ qm.T  # (N * K, B); 2-D products: BLAS, no batch loop
    out *= -2.0
    out += fine_sq.reshape(n * k, -1) @ m.T
    out += (qm * query).sum(1)[None]
    return out.reshape(n, k, -1)


def best_injection(cost: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Cheapest one-to-one map of B query boxes into K entry slots: cost (N, K, B) ->
    (total (N,), the map (N, B): the slot of each query box)."""
    n, k, b = cost.shape
    inj = injections(k, b)  # (P, B)
    picked = cost[:, inj, np.arange(b)[None, :]].sum(-1)  # (N, P)
    best = picked.argmin(1)
    return picked[np.arange(n), best], inj[best]


@dataclass
class _Index:
    coarse: np.ndarray  # (E, F * (9 + K)) float32
    coarse_sq: np.ndarray  # (E,) squared norms of ``coarse``
    fine: np.ndarray  # (E, K, F * 9) float32
    last: np.ndarray  # (E,) last frame of each entry
    shift: np.ndarray  # (E, 3) window anchor
    yaw: np.ndarray  # (E,) window heading
    fine_sq: np.ndarray  # (E, K, F) squared norm of each box's descriptor per sampled frame
    ahead: np.ndarray  # (E,) frames its clip goes on for after the entry's last frame
    centres: np.ndarray  # (K, E, F * 3) the box centres of ``fine``, slot-major (contiguous)
    centres_sq: np.ndarray  # (K, E, F) their squared norms per sampled frame
    blocks: np.ndarray  # first entry of each grouping's block (entries in frame order in each)


def motion_path(index_path: str | Path) -> Path:
    """``X_motion.npz`` beside the index file ``X.npz``."""
    p = Path(index_path)
    return p.with_name(p.stem + "_motion" + p.suffix)


class MotionLibrary:
    """Library windows of ``window`` frames to start the sampler from (see the module doc)."""

    def __init__(self, arrays: dict[str, np.ndarray], window: int = 40, every: int = 5,
                 path: str = "motion library") -> None:
        self.path, self.window, self.every = path, window, every
        for name in MOTION_ARRAYS:
            if name not in arrays:
                raise LibraryFileError(f"{path}: no {name!r} array (write it with python -m "
                                       f"distill.library_build)")
        self.root = arrays["root"]
        self.clip_start = np.asarray(arrays["clip_start"], np.int64)
        f, j = len(self.root), NUM_JOINTS
        shapes = {n: arrays[n].shape for n in MOTION_ARRAYS}
        if (shapes["quat_delta"] != (f, j, 4) or shapes["root"] != (f, 3)
                or shapes["quat_lo"] != (j, 4) or shapes["quat_hi"] != (j, 4)
                or self.clip_start[-1] != f):
            raise LibraryFileError(
                f"{path}: arrays {shapes} and clip_start ending at {self.clip_start[-1]} "
                f"disagree, expected quat_delta ({f}, {j}, 4), quat_lo/hi ({j}, 4), root "
                f"({f}, 3), clip_start ending at {f}")
        self.quat = dequantize_quats(arrays["quat_delta"], arrays["quat_lo"],
                                     arrays["quat_hi"], self.clip_start)  # (F, 22, 4)
        self.offsets = np.arange(0, window, 2 * every)  # frames back from the last: 0, 10, ..
        # a stream's first windows are shorter than ``window``: they are matched by every
        # sample back from their last frame (0, 5, .., 35), described in the frame the boxes
        # give at that last frame (``recent``: a short window's first frame is not where a
        # library window's is, so the full index's descriptors would be in another frame)
        self.recent_offsets = np.arange(0, window, every)
        self._raw = {int(n.split("_")[1]): (arrays[n], arrays[f"entries_{n.split('_')[1]}"])
                     for n in arrays if n.startswith("samples_")}
        self._index: dict[tuple[int, bool], _Index] = {}

    @staticmethod
    def load(path: str | Path) -> MotionLibrary:
        """From ``library.npz`` (the index) and ``library_motion.npz`` beside it."""
        path = Path(path)
        arrays: dict[str, np.ndarray] = {}
        for f in (path, motion_path(path)):
            if not f.is_file():
                raise LibraryFileError(f"motion library {f} does not exist")
            try:
                with np.load(f, allow_pickle=False) as z:
                    arrays.update({k: z[k] for k in z.files})
            except Exception as e:  # noqa: BLE001 - numpy raises many types for a bad file
                raise LibraryFileError(f"motion library {f} cannot be read: {e}") from None
        meta = arrays.pop("meta", np.array([40, 5]))
        return MotionLibrary(arrays, int(meta[0]), int(meta[1]), str(path))

    @property
    def box_counts(self) -> tuple[int, ...]:
        return tuple(sorted(self._raw))

    def prepare(self) -> None:
        """Build every box count's indexes now (a few seconds for the shipped library) rather
        than on a count's first window, where it would stall a live stream."""
        for k in self._raw:
            for recent in (False, True):
                self._index_of(k, recent)

    def _build(self, k: int, recent: bool = False) -> _Index:
        """Entries of ``k`` boxes described in their own window frames (built on first use);
        ``recent``: sampled every ``every`` frames back from their last frame and described
        in the frame their boxes give there (for windows shorter than ``window``)."""
        samples, entries = self._raw[k]
        last, last_sample = entries[:, 0].astype(np.int64), entries[:, 1].astype(np.int64)
        offsets = self.recent_offsets if recent else self.offsets
        idx = last_sample[:, None] - (offsets // self.every)[None]  # (E, F) samples
        s = samples[idx].astype(np.float32)  # (E, F, K, 9) world
        if recent:
            shift, yaw = samples_frame(samples[last_sample].astype(np.float64))
        else:
            shift = np.stack([entries[:, 2], np.zeros(len(entries)), entries[:, 3]], 1)
            yaw = entries[:, 4].astype(np.float64)
        s = turn_samples(s, shift[:, None].astype(np.float32),
                         np.repeat(yaw[:, None], s.shape[1], 1).astype(np.float32))
        coarse, fine = describe(s)
        # the recent index is searched with a mask only (no set descriptor): none kept
        coarse = np.zeros((len(fine), 0), np.float32) if recent else coarse.astype(np.float32)
        fine = fine.astype(np.float32)
        fine_sq = (fine.reshape(len(fine), k, -1, 9) ** 2).sum(-1)  # (E, K, F)
        ends = self.clip_start[np.searchsorted(self.clip_start, last, side="right")]
        centres = np.ascontiguousarray(
            fine.reshape(len(fine), k, -1, 9)[..., :3].reshape(len(fine), k, -1).swapaxes(0, 1))
        # a new grouping's block starts where the entries' last frames go back
        blocks = np.concatenate([[0], np.flatnonzero(np.diff(last) <= 0) + 1])
        return _Index(coarse, (coarse**2).sum(1), fine, last, shift, yaw, fine_sq,
                      ends - 1 - last, centres,
                      (centres.reshape(k, len(fine), -1, 3) ** 2).sum(-1), blocks)

    def served(self, valid: np.ndarray, slots: int | None = None) -> int | None:
        """The box count of the index that serves a window's valid (T, K): the number of
        boxes valid throughout, or, when ``slots`` (the puppet's box count) is one the library
        serves and one of its boxes was seen at a sampled frame, ``slots`` itself (boxes missing
        at some sampled frames are matched where seen, into that index's slots: :meth:`query`);
        None: not served. A window shorter than ``window`` frames (a stream's first) is served
        by the ``recent`` index (:meth:`query`), and only with ``slots``."""
        v = np.asarray(valid, bool)
        if len(v) < self.window:
            rows = v[[len(v) - 1 - o for o in self.recent_offsets if o < len(v)]]
            return slots if (slots is not None and slots in self._raw
                             and rows[:, :slots].any()) else None
        rows = v[self.window - 1 - self.offsets] if len(v) == self.window else v[:0]
        if slots is not None and slots in self._raw and rows[:, :slots].any():
            return slots
        k = int(v.all(axis=0).sum())
        return k if k in self._raw and len(v) == self.window else None

    def query(self, corners: np.ndarray, valid: np.ndarray, slots: int | None = None
              ) -> tuple[np.ndarray, np.ndarray | None, int] | None:
        """A window's sampled boxes (corners (T, K, 8, 3) in its window frame): (samples
        (F, B, 9), mask (F, B) of the sampled frames each box was seen in or None when every
        box was seen in all, the serving index's box count); None: not served
        (:meth:`served`). With a mask, B <= that count: only boxes seen at least once. A
        window shorter than ``window`` frames (corners in the frame :func:`recent_frame` gives)
        is sampled at ``recent_offsets`` back from its last frame, always with a mask (offsets
        before its first frame unseen)."""
        k = self.served(valid, slots)
        if k is None:
            return None
        v = np.asarray(valid, bool)
        if len(v) < self.window:
            back = np.minimum(self.recent_offsets, len(v) - 1)
            rows = len(v) - 1 - back
            m = v[rows][:, :k] & (self.recent_offsets < len(v))[:, None]  # (F, k)
            seen = m.any(axis=0)
            c = np.asarray(corners, np.float64)
            return box_samples(c[rows][:, :k][:, seen]), m[:, seen], k
        rows = self.window - 1 - self.offsets
        c = np.asarray(corners, np.float64)
        if k == slots:
            m = v[rows][:, :slots]  # (F, slots)
            if m.all():
                return box_samples(c[rows][:, :slots]), None, k
            seen = m.any(axis=0)
            return box_samples(c[rows][:, :slots][:, seen]), m[:, seen], k
        return box_samples(c[rows][:, v.all(axis=0)]), None, k

    def _index_of(self, k: int, recent: bool = False) -> _Index:
        if (k, recent) not in self._index:
            self._index[k, recent] = self._build(k, recent)
        return self._index[k, recent]

    def match(self, corners: np.ndarray, valid: np.ndarray, n: int = 1,
              slots: int | None = None, ahead: int = 0
              ) -> list[tuple[int, bool, float]] | None:
        """The ``n`` nearest entries to a window (corners (T, K, 8, 3) in its window frame),
        nearest first: (entry, turned by pi, assignment cost); None when the window is not
        ``window`` frames long or the library has no entries for it (:meth:`served`). Boxes
        seen throughout: a set descriptor keeps the ``TOP`` nearest, then the exact
        assignment; with boxes missing at times (``slots``), the seen boxes' per-frame
        distances to each entry slot (missing frames left out) rank entries by their lower
        bound (each box to its nearest slot), then the exact one-to-one map. ``ahead``: only
        entries whose clip plays on for at least that many frames (a stream plays on)."""
        qs = self.query(corners, valid, slots)
        if qs is None:
            return None
        q, mask, k = qs
        idx = self._index_of(k, len(corners) < self.window)
        flip = turn_samples(q, np.zeros(3), np.full(len(q), np.pi))  # the other facing
        found: list[tuple[int, bool, float]] = []
        if mask is not None:  # a first bound from the box centres alone, both facings at once
            b = len(mask[0])
            qf2 = np.concatenate([describe(q)[1], describe(flip)[1]]).astype(np.float32)
            qc2 = qf2.reshape(2 * b, -1, 9)[:, :, :3].reshape(2 * b, -1)  # (2B, F * 3)
            m2 = np.concatenate([mask.T, mask.T])  # (2B, F)
            near = None  # (E, 2B) each query box to its nearest slot, centres only
            for j in range(k):
                cj = masked_costs(idx.centres[j][:, None], idx.centres_sq[j][:, None], qc2,
                                  m2)[:, 0]
                near = cj if near is None else np.minimum(near, cj, out=near)
        for turned, qs_ in ((False, q), (True, flip)):
            qc, qf = describe(qs_)
            if mask is None:
                qc = qc.astype(np.float32)
                d = idx.coarse_sq - 2.0 * (idx.coarse @ qc)  # + |qc|^2, the same for all
                d[idx.ahead < ahead] = np.inf
                cand = np.argpartition(d, min(TOP, len(d) - 1))[:TOP]
                cand = cand[np.isfinite(d[cand])]
                cost = ((qf[None, :, None].astype(np.float32) - idx.fine[cand][:, None]) ** 2
                        ).sum(-1)  # (n, K, K)
                a = assignment_cost(cost)
            else:
                # lower bounds (a part of the cost, each box to its nearest slot): the centres'
                # over the index, keep 4 x TOP; the full cost's over those, keep TOP; then the
                # exact one-to-one map
                bound = near[:, b:].sum(axis=1) if turned else near[:, :b].sum(axis=1)
                bound[idx.ahead < ahead] = np.inf
                cand = np.argpartition(bound, min(4 * TOP, len(bound) - 1))[:4 * TOP]
                cand = cand[np.isfinite(bound[cand])]
                cost = masked_costs(idx.fine[cand], idx.fine_sq[cand], qf.astype(np.float32),
                                    mask.T)  # (n, K, B)
                keep = np.argsort(cost.min(axis=1).sum(axis=1))[:TOP]
                cand, cost = cand[keep], cost[keep]
                a = best_injection(cost)[0]
            found += [(int(cand[i]), turned, float(a[i])) for i in np.argsort(a)[:n]]
        return sorted(found, key=lambda f: f[2])[:n] or None

    def alignment(self, entry: int, turned: bool, k: int, query: np.ndarray | None = None,
                  mask: np.ndarray | None = None) -> tuple[int, np.ndarray, np.ndarray]:
        """(last frame, turn (3, 3), shift (3,)) of entry ``entry`` of the ``k``-box index:
        library point p -> query window frame ``turn @ (p - shift)``. With the ``query``'s
        samples (F, K, 9) (window frame), the placement is refined by the ground-plane rigid
        fit (yaw and x/z shift) of the entry's box centres onto the query's, boxes paired by
        the cheapest assignment: the window frames' anchor and heading come from one frame
        each, the fit uses every sampled frame (with ``mask`` (F, B): the query's B boxes
        only where seen, each mapped to its cheapest slot)."""
        f = len(self.offsets) if query is None or mask is None else len(mask)
        idx = self._index_of(k, f != len(self.offsets))  # a mask as long as recent_offsets
        turn = yaw_matrix(-idx.yaw[entry] + (np.pi if turned else 0.0))
        shift = idx.shift[entry]
        if query is not None:
            ent = idx.fine[entry].reshape(k, f, 9)  # (K, F, 9) entry's own window frame
            if turned:  # the entry as seen from the query's other facing
                ent = ent * np.array([-1.0, 1, -1, 1, -1, 1, 1, -1, 1])  # R_y(pi) on c, m
            b_ = len(query[0])
            qf = describe(query)[1].reshape(b_, f, 9)
            if mask is None:
                cost = ((qf[:, None] - ent[None]) ** 2).sum((-1, -2))  # (K, K)
                perm = min(itertools.permutations(range(k)),
                           key=lambda pr: cost[np.arange(k), list(pr)].sum()) if k <= 6 else \
                    np.argmin(cost, axis=1)
                w = np.ones(b_ * f)
            else:
                cost = masked_costs(ent.reshape(1, k, -1).astype(np.float32),
                                    (ent**2).sum(-1)[None].astype(np.float32),
                                    qf.reshape(b_, -1).astype(np.float32), mask.T)
                perm = best_injection(cost)[1][0]
                w = mask.T.reshape(-1).astype(np.float64)  # (B * F) where seen
            a = ent[list(perm), :, :3].reshape(-1, 3)[:, [0, 2]]  # entry centres (x, z)
            b = qf[:, :, :3].reshape(-1, 3)[:, [0, 2]]  # query centres
            ca, cb = (w @ a) / w.sum(), (w @ b) / w.sum()
            da, db = a - ca, b - cb
            # yaw_matrix(theta) maps (x, z) to (x cos + z sin, -x sin + z cos); the turn only
            # where the centres spread enough on the ground to define one (one box standing
            # still, or boxes stacked above each other, do not)
            theta = float(np.arctan2(w @ (da[:, 1] * db[:, 0] - da[:, 0] * db[:, 1]),
                                     w @ (da * db).sum(1))) if min(
                w @ (da**2).sum(1), w @ (db**2).sum(1)) / w.sum() > MIN_SPREAD_M**2 else 0.0
            r = yaw_matrix(theta)
            t = np.array([cb[0], 0.0, cb[1]]) - r @ np.array([ca[0], 0.0, ca[1]])
            turn = r @ turn
            shift = shift - turn.T @ t
        return int(idx.last[entry]), turn, shift

    def entry_yaw(self, entry: int, k: int, recent: bool = False) -> float:
        """The heading (radians) of entry ``entry``'s own window frame in the ``k``-box index
        (the recent index's: at its last frame)."""
        return float(self._index_of(k, recent).yaw[entry])

    def entry_ending(self, last: int, k: int, like: int = 0) -> int | None:
        """The entry of the ``k``-box index that ends on library frame ``last``, if any, among
        the entries of entry ``like``'s grouping (an index may hold several groupings of its
        box count, one block of entries each, in frame order)."""
        idx = self._index_of(k)
        b = int(np.searchsorted(idx.blocks, like, side="right")) - 1
        lo, hi = int(idx.blocks[b]), int(idx.blocks[b + 1]) if b + 1 < len(idx.blocks) else len(
            idx.last)
        i = lo + int(np.searchsorted(idx.last[lo:hi], last))
        return i if i < hi and idx.last[i] == last else None

    def entry_cost(self, entry: int, turned: bool, query: np.ndarray, k: int,
                   mask: np.ndarray | None = None) -> float:
        """Assignment cost of one entry against a query's samples (F, B, 9) (window frame;
        turned by pi when ``turned``; ``mask`` (F, B) as :meth:`query` gives), as
        :meth:`match` ranks them."""
        if turned:
            query = turn_samples(query, np.zeros(3), np.full(len(query), np.pi))
        qf = describe(query)[1].astype(np.float32)  # (B, F * 9)
        if mask is not None:
            idx = self._index_of(k, len(mask) != len(self.offsets))
            return float(best_injection(masked_costs(
                idx.fine[entry][None], idx.fine_sq[entry][None], qf, mask.T))[0][0])
        cost = ((qf[:, None] - self._index_of(k).fine[entry][None]) ** 2).sum(-1)  # (K, K)
        return float(assignment_cost(cost[None])[0])

    def same_clip(self, a: int, b: int) -> bool:
        """Whether library frames ``a`` and ``b`` are of one clip."""
        return bool(np.searchsorted(self.clip_start, a, side="right")
                    == np.searchsorted(self.clip_start, b, side="right"))

    def frames(self, last: int, turn: np.ndarray, shift: np.ndarray) -> tuple[np.ndarray,
                                                                              np.ndarray]:
        """Root (T, 3) and local rotations (T, 22, 3, 3) of the ``window`` library frames
        ending at ``last``, moved by ``turn @ (p - shift)``."""
        sl = slice(last - self.window + 1, last + 1)
        root = self.root[sl].astype(np.float64) / 1000.0
        rot = quat_to_matrix(self.quat[sl].astype(np.float64))  # normalises
        rot[:, 0] = turn @ rot[:, 0]
        return (root - shift) @ turn.T, rot

    def motion(self, entry: int, turned: bool, k: int) -> tuple[np.ndarray, np.ndarray]:
        """Root (T, 3) and local rotations (T, 22, 3, 3) of entry ``entry`` of the ``k``-box
        index, in its window frame (turned by pi when ``turned``)."""
        return self.frames(*self.alignment(entry, turned, k))

    def serving(self, boxes: int) -> int | None:
        """The index a puppet of ``boxes`` boxes is matched in: its own count's, or the one
        :data:`INJECT` names (its boxes matched into that index's slots, the slot left over
        free, as a part that is missing); None: not served."""
        if boxes in self._raw:
            return boxes
        k = INJECT.get(boxes)
        return k if k in self._raw else None

    def start(self, corners: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
        """Features (T, 139) of the nearest library window in the query's window frame
        (corners (T, K, 8, 3) in it), or None (see :meth:`match`). K boxes that no index
        serves are matched into the index :meth:`serving` gives."""
        c, v = np.asarray(corners), np.asarray(valid, bool)
        k = c.shape[1]
        slots = None
        if (s := self.serving(k)) is not None and s != k:
            slots = s  # the boxes in that index's first slots, the others never seen
            c = np.concatenate([c, np.zeros((len(c), s - k, 8, 3), c.dtype)], axis=1)
            v = np.concatenate([v, np.zeros((len(v), s - k), bool)], axis=1)
        found = self.match(c, v, slots=slots)
        if not found:
            return None
        q, mask, k = self.query(c, v, slots)
        return motion_features(*self.frames(*self.alignment(found[0][0], found[0][1], k, q,
                                                            mask)))


def samples_frame(s: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """The window frames (shift (E, 3), yaw (E,)) that one frame's box samples (E, K, 9)
    give, as :meth:`models.motion_repr.WindowFrame.from_boxes` gives them from the corners
    (anchor: the mean x/z of the box centres; heading: the major axis of the x/z scatter of
    every corner, each box's corners about its centre plus its centre about the mean)."""
    c = s[..., [0, 2]]  # (E, K, 2)
    a = c.mean(axis=1)  # (E, 2)
    d = c - a[:, None]
    cxx = (s[..., 3] + d[..., 0] ** 2).mean(1)  # moments: xx, xy, xz, yy, yz, zz
    czz = (s[..., 8] + d[..., 1] ** 2).mean(1)
    cxz = (s[..., 5] + d[..., 0] * d[..., 1]).mean(1)
    yaw = np.where(np.abs(cxx - czz) + np.abs(cxz) < 1e-9, 0.0,
                   -0.5 * np.arctan2(2.0 * cxz, cxx - czz))
    return np.stack([a[:, 0], np.zeros(len(a)), a[:, 1]], 1), yaw


def recent_frame(corners: np.ndarray, valid: np.ndarray) -> WindowFrame:
    """The frame a window shorter than the library's is matched in (the ``recent`` index):
    the one its boxes give at its last frame with a box. corners (T, K, 8, 3) world, valid
    (T, K)."""
    return WindowFrame.from_boxes(np.asarray(corners)[::-1], np.asarray(valid)[::-1], True)


def motion_features(root: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Features (T, 139) of a library motion (contacts from its feet at 20 fps)."""
    pos = CANONICAL.fk(rot, root)[0]
    return motion_to_features(root, rot, foot_contacts(pos, 20.0)).astype(np.float32)
