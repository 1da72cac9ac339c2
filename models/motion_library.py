"""Motion library: the generator's sampler starts from the nearest real motion (numpy, torch-free).

A few-step generator trained on this CPU regresses towards the mean (session 5: 9.5 cm MPJPE
at 6 boxes), while copying the nearest training window by its proxy boxes gets 5.3 cm
(``dancingbox eval``'s ``retrieval`` row). The runtime combines them, SDEdit-style: a window's
boxes look up the nearest library window (motion matching over box descriptors, boxes matched
as a set), that motion is noised to diffusion step ``library_t`` and the denoiser, conditioned
on the boxes, takes it from there in one call (:func:`models.diffusion.sample_from`). The
denoiser keeps what fits the boxes and fixes what does not; a box count the library has no
entries for, or a window shorter than the library's, falls back to sampling from noise.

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


@dataclass
class _Index:
    coarse: np.ndarray  # (E, F * (9 + K)) float32
    coarse_sq: np.ndarray  # (E,) squared norms of ``coarse``
    fine: np.ndarray  # (E, K, F * 9) float32
    last: np.ndarray  # (E,) last frame of each entry
    shift: np.ndarray  # (E, 3) window anchor
    yaw: np.ndarray  # (E,) window heading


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
        self._raw = {int(n.split("_")[1]): (arrays[n], arrays[f"entries_{n.split('_')[1]}"])
                     for n in arrays if n.startswith("samples_")}
        self._index: dict[int, _Index] = {}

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
        """Build every box count's index now (1-2 s for the shipped library) rather than on a
        count's first window, where it would stall a live stream."""
        for k in self._raw:
            if k not in self._index:
                self._index[k] = self._build(k)

    def _build(self, k: int) -> _Index:
        """Entries of ``k`` boxes described in their own window frames (built on first use)."""
        samples, entries = self._raw[k]
        last, last_sample = entries[:, 0].astype(np.int64), entries[:, 1].astype(np.int64)
        idx = last_sample[:, None] - (self.offsets // self.every)[None]  # (E, F) samples
        s = samples[idx].astype(np.float32)  # (E, F, K, 9) world
        shift = np.stack([entries[:, 2], np.zeros(len(entries)), entries[:, 3]], 1)
        yaw = entries[:, 4].astype(np.float64)
        s = turn_samples(s, shift[:, None].astype(np.float32),
                         np.repeat(yaw[:, None], s.shape[1], 1).astype(np.float32))
        coarse, fine = describe(s)
        coarse = coarse.astype(np.float32)
        return _Index(coarse, (coarse**2).sum(1), fine.astype(np.float32), last, shift, yaw)

    def match(self, corners: np.ndarray, valid: np.ndarray, n: int = 1
              ) -> list[tuple[int, bool, float]] | None:
        """The ``n`` nearest entries to a window (corners (T, K, 8, 3) in its window frame),
        nearest first: (entry, turned by pi, assignment cost); None when the window is not
        ``window`` frames long or the library has no entries for its number of boxes valid
        throughout."""
        if corners.shape[0] != self.window:
            return None
        keep = np.asarray(valid).all(axis=0)
        k = int(keep.sum())
        if k not in self._raw:
            return None
        if k not in self._index:
            self._index[k] = self._build(k)
        idx = self._index[k]
        c = np.asarray(corners, np.float64)[:, keep][self.window - 1 - self.offsets]
        q = box_samples(c)  # (F, K, 9)
        flip = turn_samples(q, np.zeros(3), np.full(len(q), np.pi))  # the other facing
        found: list[tuple[int, bool, float]] = []
        for turned, qs in ((False, q), (True, flip)):
            qc, qf = describe(qs)
            qc = qc.astype(np.float32)
            d = idx.coarse_sq - 2.0 * (idx.coarse @ qc)  # + |qc|^2, the same for every entry
            cand = np.argpartition(d, min(TOP, len(d) - 1))[:TOP]
            cost = ((qf[None, :, None].astype(np.float32) - idx.fine[cand][:, None]) ** 2
                    ).sum(-1)  # (n, K, K)
            a = assignment_cost(cost)
            found += [(int(cand[i]), turned, float(a[i])) for i in np.argsort(a)[:n]]
        return sorted(found, key=lambda f: f[2])[:n]

    def alignment(self, entry: int, turned: bool, k: int, query: np.ndarray | None = None
                  ) -> tuple[int, np.ndarray, np.ndarray]:
        """(last frame, turn (3, 3), shift (3,)) of entry ``entry`` of the ``k``-box index:
        library point p -> query window frame ``turn @ (p - shift)``. With the ``query``'s
        samples (F, K, 9) (window frame), the placement is refined by the ground-plane rigid
        fit (yaw and x/z shift) of the entry's box centres onto the query's, boxes paired by
        the cheapest assignment: the window frames' anchor and heading come from one frame
        each, the fit uses every sampled frame."""
        idx = self._index[k]
        turn = yaw_matrix(-idx.yaw[entry] + (np.pi if turned else 0.0))
        shift = idx.shift[entry]
        if query is not None:
            f = len(self.offsets)
            ent = idx.fine[entry].reshape(k, f, 9)  # (K, F, 9) entry's own window frame
            if turned:  # the entry as seen from the query's other facing
                ent = ent * np.array([-1.0, 1, -1, 1, -1, 1, 1, -1, 1])  # R_y(pi) on c, m
            qf = describe(query)[1].reshape(k, f, 9)
            cost = ((qf[:, None] - ent[None]) ** 2).sum((-1, -2))  # (K, K)
            perm = min(itertools.permutations(range(k)),
                       key=lambda pr: cost[np.arange(k), list(pr)].sum()) if k <= 6 else \
                np.argmin(cost, axis=1)
            a = ent[list(perm), :, :3].reshape(-1, 3)[:, [0, 2]]  # entry centres (x, z)
            b = qf[:, :, :3].reshape(-1, 3)[:, [0, 2]]  # query centres
            ca, cb = a.mean(0), b.mean(0)
            da, db = a - ca, b - cb
            # yaw_matrix(theta) maps (x, z) to (x cos + z sin, -x sin + z cos); the turn only
            # where the centres spread enough on the ground to define one (one box standing
            # still, or boxes stacked above each other, do not)
            theta = float(np.arctan2((da[:, 1] * db[:, 0] - da[:, 0] * db[:, 1]).sum(),
                                     (da * db).sum())) if min(
                (da**2).sum(1).mean(), (db**2).sum(1).mean()) > MIN_SPREAD_M**2 else 0.0
            r = yaw_matrix(theta)
            t = np.array([cb[0], 0.0, cb[1]]) - r @ np.array([ca[0], 0.0, ca[1]])
            turn = r @ turn
            shift = shift - turn.T @ t
        return int(idx.last[entry]), turn, shift

    def entry_ending(self, last: int, k: int) -> int | None:
        """The entry of the ``k``-box index that ends on library frame ``last``, if any."""
        ends = self._index[k].last
        i = int(np.searchsorted(ends, last))
        return i if i < len(ends) and ends[i] == last else None

    def entry_cost(self, entry: int, turned: bool, query: np.ndarray, k: int) -> float:
        """Assignment cost of one entry against a query's samples (F, K, 9) (window frame;
        turned by pi when ``turned``), as :meth:`match` ranks them."""
        if turned:
            query = turn_samples(query, np.zeros(3), np.full(len(query), np.pi))
        qf = describe(query)[1].astype(np.float32)  # (K, F * 9)
        cost = ((qf[:, None] - self._index[k].fine[entry][None]) ** 2).sum(-1)  # (K, K)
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

    def start(self, corners: np.ndarray, valid: np.ndarray) -> np.ndarray | None:
        """Features (T, 139) of the nearest library window in the query's window frame
        (corners (T, K, 8, 3) in it), or None (see :meth:`match`)."""
        found = self.match(corners, valid)
        if not found:
            return None
        k = int(np.asarray(valid).all(axis=0).sum())
        q = box_samples(np.asarray(corners, np.float64)[:, np.asarray(valid).all(axis=0)][
            self.window - 1 - self.offsets])  # (F, K, 9)
        return motion_features(*self.frames(*self.alignment(found[0][0], found[0][1], k, q)))

def motion_features(root: np.ndarray, rot: np.ndarray) -> np.ndarray:
    """Features (T, 139) of a library motion (contacts from its feet at 20 fps)."""
    pos = CANONICAL.fk(rot, root)[0]
    return motion_to_features(root, rot, foot_contacts(pos, 20.0)).astype(np.float32)


@dataclass
class _Playing:
    last: int  # library frame the current window ends on
    k: int
    turn: np.ndarray  # library -> search window frame: turn @ (p - shift)
    shift: np.ndarray
    frame: WindowFrame  # the window frame of the search
    turned: bool = False  # matched with the query turned by pi
    age: int = 0  # windows since the search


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

    def __init__(self, library: MotionLibrary, search_every: int = 5, keep: float = 1.25,
                 fade: int = 5) -> None:
        self.library, self.search_every, self.keep, self.fade = library, search_every, keep, fade
        self.searches = self.switches = 0
        self._playing: _Playing | None = None
        self._old: _Playing | None = None  # the clip being faded out
        self._fading = 0  # windows of the fade done

    def reset(self) -> None:
        self._playing = self._old = None

    def _plays_on(self, p: _Playing | None, k: int | None = None) -> bool:
        """Whether ``p`` can play one more frame (of its clip; with ``k``, for k boxes)."""
        lib = self.library
        return (p is not None and (k is None or p.k == k) and p.last + 1 < len(lib.root)
                and lib.same_clip(p.last - lib.window + 2, p.last + 1))

    def _features(self, p: _Playing, frame: WindowFrame) -> np.ndarray:
        root, rot = self.library.frames(p.last, p.turn, p.shift)  # the search's window frame
        return frame.features_to_window(p.frame.features_to_world(motion_features(root, rot)))

    def start(self, corners: np.ndarray, valid: np.ndarray, frame: WindowFrame
              ) -> np.ndarray | None:
        """Features (T, 139) in ``frame`` (the window's frame) of the library motion for a
        window of world corners (T, K, 8, 3), valid (T, K); None when the library cannot serve
        it (:meth:`MotionLibrary.match`)."""
        lib, p = self.library, self._playing
        keep_box = np.asarray(valid).all(axis=0)
        k = int(keep_box.sum())
        if len(corners) != lib.window:
            self.reset()
            return None
        on = self._plays_on(p, k)
        if on and p.age + 1 < self.search_every:
            p.last, p.age = p.last + 1, p.age + 1
        elif (p is not None and p.k != k and self._plays_on(p)
              and p.age + 1 < self.search_every):
            # a box went missing (or came back): the clip plays on until its next search is
            # due, rather than the stream jumping at once (longer, and the clip drifts off the
            # boxes: the search then places the clip for the boxes there are)
            p.last, p.age = p.last + 1, p.age + 1
        else:
            local = frame.corners_to_window(corners, valid)
            found = lib.match(local, valid)
            self.searches += 1
            if not found:
                self.reset()
                return None
            entry, turned, cost = found[0]
            q = box_samples(local[:, keep_box][lib.window - 1 - lib.offsets].astype(np.float64))
            cont = lib.entry_ending(p.last + 1, k) if on else None
            if cont is not None and lib.entry_cost(cont, p.turned, q, k) <= self.keep * cost:
                p.last, p.age = p.last + 1, 0  # the playing clip is still as good: play on
            else:
                last, turn, shift = lib.alignment(entry, turned, k, q)
                if on:  # fade from the old clip, playing on, to the new one
                    self._old, self._fading = p, 0
                    self.switches += 1
                p = self._playing = _Playing(last, k, turn, shift, frame, turned)
        out = self._features(p, frame)
        old = self._old
        if old is not None and self._fading < self.fade and self._plays_on(old, k):
            old.last += 1
            self._fading += 1
            w = self._fading / (self.fade + 1)  # weight of the new clip
            out = w * out + (1 - w) * self._features(old, frame)
        else:
            self._old = None
        return out.astype(np.float32)
