"""The default segmenter: colour models + optical-flow propagation + seeded watershed.

Per frame, on a downscaled copy (long side ``work_side`` px):

1. the previous labels are warped into this frame by dense DIS optical flow (backward flow, so
   every pixel of this frame looks up where it came from), then a 3x3 majority vote removes
   single-pixel label noise; then each part's own motion checks them (``part_motion``): an
   affine map fitted by RANSAC to the flow inside the part's warped interior moves its
   previous mask, and a pixel the flow gave to a part whose motion does not bring it there
   bled over from a neighbour (a dense flow smooths across the border of two parts): it goes
   to the one part whose motion does bring it there, else to the refinement below;
2. each part's colour model (a smoothed 3D Lab histogram, seeded at the clicks) and a background
   model give a per-pixel likelihood ratio; a colour far rarer in the part's *prompt-time*
   model than the colours it was clicked on (``rare_frac``) is not the part, whatever its
   adapted model has learnt (a hand holding a plush, of a close colour, would otherwise be
   learnt into it pixel by pixel);
3. markers: the eroded warped mask of each part where its colour agrees, plus the tracked points
   ("hints"); background wherever the pixel is far from every warped part or its colour is much
   likelier background (a hand passing in front is cut out rather than absorbed);
4. where the pipeline passes each part's projected 3D box (its last pose), pixels inside it
   whose colour clearly says "this part" are part markers too: a region an occluder cut off
   is taken back once uncovered;
5. seeded watershed resolves the band in between; a pixel the flow gave to one part that the
   watershed gave to another goes back to the flow's part unless its colour is clearly likelier
   for the new one (same-coloured parts: their border is the flow's); the result is upsampled
   (centre-aligned nearest: OpenCV's INTER_NEAREST is off by half a pixel, and resizing every
   frame would walk every border that way);
6. a part that nearly vanished while a neighbour swelled past its prompt-time area was
   swallowed by it (a limb swinging faster than the flow follows): it takes back the
   neighbour's pixels where its *shadow* -- its last well-visible mask, carried on by the flow
   -- lies; a part shrunk below ``lost_area`` of its prompt-time area (hidden behind another
   part, or out of view) re-seeds from blobs of its colour near where its box last projected,
   where the colour is clearly likelier for it than for the part the flow gave them to
   (``reseed``: parts of one colour never pass that test).

Colour models adapt slowly (background fast, parts slow) so that lighting drift and a new
occluder's colour are learnt. A part whose mask vanished is looked for again around where it
was last seen, by colour, and anywhere near the object by the ORB features of its first-frame
region (:mod:`capture.segmentation.recovery`), without a new click. Prompting seeds a part's
colour model from a disk around its clicks against the frame border, takes the connected region
that model and a Lab flood-fill agree on, finds where the object ends by watershed from the
clicks, and (``geodesic_split``, off by default) splits same-coloured parts by geodesic
distance to their clicks inside it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import cv2
import numpy as np

from capture.segmentation.recovery import PartRecovery

_BG = 255  # watershed marker of the background
_NBINS = 8 * 16 * 16  # L: 8 bins over [0, 256); a, b: 16 bins over [64, 192) (clipped)


@dataclass
class AppearanceConfig:
    """Defaults, with the reason for each value."""

    work_side: int = 240  # px, long side of the working crop: ~2 ms watershed at 240x180
    seed_radius: float = 0.025  # of the long side: colour sample disk around a click
    flood_tol: int = 10  # Lab units, fixed range: a uniform region around the click
    max_fill_frac: float = 0.3  # a prompt region larger than this share of the image leaked
    band_px: int = 3  # work px a mask may grow or shrink per frame (motion left after flow)
    fg_ratio: float = 0.5  # colour likelihood ratio to keep a warped pixel as a sure part marker
    grow_post: float = 0.7  # colour posterior (vs other parts and background) for a pixel next
    # to a part to join it outright
    rival_frac: float = 0.5  # a part's pixel must be at least this x as likely as the best part
    outline_margin: float = 0.12  # of the projected box's diagonal: how far a mask may extend
    # past its box (box error and a frame of motion)
    join_ratio: float = 0.6  # a pixel new to every part needs at least this ratio to join one
    bg_ratio: float = 0.12  # below this (colour says background) a pixel becomes background
    bg_rate: float = 0.1  # background model update rate per frame (new occluders, lighting)
    fg_rate: float = 0.02  # part model update rate per frame (slow: must not learn an occluder)
    fg_anchor: float = 0.5  # share of each update that is the prompt-time model (no drift onto
    # look-alike background a leak brought in)
    reacquire_px: int = 10  # work px around a vanished part's last region to look for it
    seed_core_px: int = 0  # work px: a same-coloured part's prompt region eroded by this is a
    # sure marker (0: off; on the teddy it kept every part tracked, on the synthetic 6-part
    # scene it doubled the box rotation error, 2.8 -> 6.9 deg) ...
    seed_core_reach: int = 6  # ... within this many seed radii of its clicks
    seed_disks: bool = False  # click markers are disks (seed_radius) within the part's region
    neg_weight: float = 0.3  # share of the background model kept on the negative clicks' colours
    min_support: float = 1e-4  # colour density below which a part has never seen that colour
    # (a novel colour -- a hand entering -- is background, not "as likely part as background")
    roi_margin: float = 0.3  # of the masks' box size: room for one frame of motion and growth
    roi_min_px: int = 24  # px, the margin's floor (small or thin objects)
    prompt_grow: float = 0.15  # of the image's long side around the clicks on a prompt
    majority: bool = True  # 3x3 majority vote on the flow-warped labels
    keep_flow_parts: bool = True  # between parts, the flow's label stands without evidence
    evidence: float = 2.0  # ... evidence: a colour this many times likelier for the new part
    search_every: int = 3  # a vanished part is looked for by its features every this many
    # frames (one ORB search costs about as much as the rest of the frame)
    lost_area: float = 0.3  # of its prompt-time area: a part this small may have been swallowed
    swell_area: float = 1.3  # ... by a neighbour grown past this x its prompt-time area
    rebalance_min: float = 0.3  # of its shadow: what it must get back to be re-attached
    shadow_area: float = 0.6  # of its prompt-time area: a part this visible refreshes its shadow
    part_motion: bool = True  # flow-warped labels checked against each part's affine motion
    motion_samples: int = 100  # interior pixels per part for that fit
    motion_px: float = 1.0  # work px: RANSAC threshold of the fit
    rare_mass: float = 0.95  # a part's prompt-time colours that make up this share of its
    # clicked sample, the rarest of them ...
    rare_frac: float = 0.5  # ... times this: a colour rarer is not the part's (a hand's skin
    # beside a plush's fur: 20-100x rarer in the fur's model than the fur's own colours); 0: off
    reseed: bool = True  # a part shrunk below lost_area re-seeds from blobs of its colour
    reseed_min: float = 0.08  # of its prompt-time area: the smallest blob that re-seeds it
    geodesic_split: bool = False  # prompt: where same-coloured parts' regions overlap, split
    # them by geodesic distance to their clicks (else by the watershed's image gradients). Off
    # by default: on the synthetic 6-part eval it cost mask IoU (0.787 -> 0.776) and box
    # rotation (3.1 -> 6.3 deg); on the teddy it splits the legs better at the prompt


def _colour_index(small_bgr: np.ndarray) -> np.ndarray:
    """(h, w, 3) uint8 BGR -> (h, w) int32 bin of the 8x16x16 Lab histogram."""
    lab = cv2.cvtColor(small_bgr, cv2.COLOR_BGR2Lab)
    lq = lab[..., 0] >> 5
    aq = np.clip((lab[..., 1].astype(np.int16) - 64) >> 3, 0, 15)
    bq = np.clip((lab[..., 2].astype(np.int16) - 64) >> 3, 0, 15)
    return (lq.astype(np.int32) << 8) | (aq.astype(np.int32) << 4) | bq.astype(np.int32)


def _histogram(idx: np.ndarray, mask: np.ndarray) -> np.ndarray:
    """Smoothed, normalised colour density over the pixels of mask. -> (_NBINS,) float32."""
    h = np.bincount(idx[mask], minlength=_NBINS).astype(np.float32).reshape(8, 16, 16)
    for ax in range(3):  # [1, 2, 1] / 4 along each axis: neighbouring colours are likely too
        p = np.pad(h, [(1, 1) if a == ax else (0, 0) for a in range(3)], mode="edge")
        sl = [slice(None)] * 3
        lo, mid, hi = list(sl), list(sl), list(sl)
        lo[ax], mid[ax], hi[ax] = slice(0, -2), slice(1, -1), slice(2, None)
        h = 0.25 * p[tuple(lo)] + 0.5 * p[tuple(mid)] + 0.25 * p[tuple(hi)]
    h = h.ravel() + 1e-3 * max(float(h.sum()), 1.0) / _NBINS  # floor: unseen colours not impossible
    return (h / h.sum()).astype(np.float32)


def geodesic_labels(seed: np.ndarray, mask: np.ndarray, max_iter: int = 1000) -> np.ndarray:
    """Grow the labels of seed (h, w) uint8 (0 = none) inside mask (h, w) bool, one pixel per
    step (3x3), until every pixel of mask connected to a seed has the label of the nearest
    seed (ties: the larger label). -> (h, w) uint8."""
    lab = seed.copy()
    lab[~mask] = 0
    free = mask & (lab == 0)
    k3 = np.ones((3, 3), np.uint8)
    for _ in range(max_iter):
        if not free.any():
            break
        grow = cv2.dilate(lab, k3)
        take = free & (grow > 0)
        if not take.any():
            break
        lab[take] = grow[take]
        free &= ~take
    return lab


def _majority(lab: np.ndarray) -> np.ndarray:
    """3x3 median of the labels of lab (h, w) uint8: removes single-pixel label noise of a
    nearest-neighbour warp, which would otherwise pile up frame after frame. (Between two
    labels the median is the majority; at a junction of three it is one of them.)"""
    return cv2.medianBlur(lab, 3)


class AppearanceSegmenter:
    """Classical real-time segmenter (module docstring); :class:`capture.segmentation.Segmenter`.

    Works on a region of interest: the previous masks' bounding box grown by ``roi_margin``
    (or the clicks' box on a prompt), downscaled so its long side is at most ``work_side`` --
    small objects keep their full resolution, large ones cost no more than ``work_side``.
    """

    def __init__(self, config: AppearanceConfig | None = None) -> None:
        self.cfg = config or AppearanceConfig()
        self.fg: dict[int, np.ndarray] = {}  # part -> colour density (_NBINS,)
        self.fg0: dict[int, np.ndarray] = {}  # part -> its colour density at the prompt
        self.bg: np.ndarray | None = None
        self.neg: np.ndarray | None = None  # colour density at the negative (bg) clicks
        self.labels: np.ndarray | None = None  # (H, W) uint8, full resolution
        self.gray: np.ndarray | None = None  # (H, W) uint8 previous frame
        self.last_region: dict[int, np.ndarray] = {}  # part -> last non-empty (H, W) bool mask
        self.recovery = PartRecovery()  # first-frame features of each part (recovery.py)
        self.area0: dict[int, int] = {}  # part -> mask pixels at its prompt (full resolution)
        # part -> (its last well-visible mask at work resolution, that crop's roi, scale),
        # moved on by the flow every frame (where a part another one swallowed should be)
        self.shadow: dict[int, tuple[np.ndarray, tuple[int, int, int, int], float]] = {}
        self._lab_small = np.zeros((1, 1), np.uint8)  # the last frame's work labels
        self._frame = 0  # frames since construction (spreads the feature searches)
        self._maps: tuple[np.ndarray, np.ndarray] | None = None  # this frame's flow lookup
        self.dis = cv2.DISOpticalFlow_create(cv2.DISOPTICAL_FLOW_PRESET_ULTRAFAST)
        self._k3 = np.ones((3, 3), np.uint8)
        self.rare: dict[int, np.ndarray] = {}  # part -> (_NBINS,) bool: colours it is not

    # ------------------------------------------------------------------ helpers

    def _roi(self, shape: tuple[int, int], boxes: list[tuple[float, float, float, float]]
             ) -> tuple[int, int, int, int]:
        """(x0, y0, x1, y1) around boxes (x0, y0, x1, y1), grown by the margin, clipped."""
        h, w = shape
        if not boxes:
            return 0, 0, w, h
        x0 = min(b[0] for b in boxes)
        y0 = min(b[1] for b in boxes)
        x1 = max(b[2] for b in boxes)
        y1 = max(b[3] for b in boxes)
        m = max(self.cfg.roi_min_px, self.cfg.roi_margin * max(x1 - x0, y1 - y0))
        return (int(max(0, x0 - m)), int(max(0, y0 - m)), int(min(w, x1 + m + 1)),
                int(min(h, y1 + m + 1)))

    def _crop(self, img: np.ndarray, roi: tuple[int, int, int, int], s: float,
              nearest: bool = False) -> np.ndarray:
        x0, y0, x1, y1 = roi
        c = img[y0:y1, x0:x1]
        if s >= 1:
            return np.ascontiguousarray(c)
        size = (max(8, round((x1 - x0) * s)), max(8, round((y1 - y0) * s)))
        # labels: centre-aligned nearest (OpenCV's INTER_NEAREST is biased by half a pixel, and
        # a crop/resize round trip every frame would walk every border that way)
        return cv2.resize(c, size, interpolation=cv2.INTER_NEAREST_EXACT if nearest
                          else cv2.INTER_AREA)

    def _prepare(self, image: np.ndarray, roi: tuple[int, int, int, int]
                 ) -> tuple[float, np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Downscaled crop of ``roi`` and what both passes need from it: scale s, the BGR crop,
        its colour-bin index, its grey image and the previous labels warped into it."""
        s = self._scale(roi)
        small = self._crop(image, roi, s)
        gray = cv2.cvtColor(small, cv2.COLOR_BGR2GRAY)
        return s, small, _colour_index(small), gray, self._warp(gray, roi, s)

    def _scale(self, roi: tuple[int, int, int, int]) -> float:
        return min(1.0, self.cfg.work_side / max(roi[2] - roi[0], roi[3] - roi[1]))

    def _warp(self, gray_small: np.ndarray, roi: tuple[int, int, int, int], s: float
              ) -> np.ndarray:
        """Previous labels moved into this frame (crop) by backward DIS flow. -> (h, w) uint8."""
        if self.labels is None or self.gray is None:
            return np.zeros(gray_small.shape, np.uint8)
        prev = self._crop(self.gray, roi, s)
        lab = self._crop(self.labels, roi, s, nearest=True)
        if prev.shape != gray_small.shape:
            return lab
        # backward flow: cur(x) ~ prev(x + flow(x))
        flow = self.dis.calc(np.ascontiguousarray(gray_small), np.ascontiguousarray(prev), None)
        h, w = gray_small.shape
        gx, gy = np.meshgrid(np.arange(w, dtype=np.float32), np.arange(h, dtype=np.float32))
        self._maps = (gx + flow[..., 0], gy + flow[..., 1])
        out = cv2.remap(lab, *self._maps, cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT,
                        borderValue=0)
        out = _majority(out) if self.cfg.majority else out
        return self._part_motion(out, lab) if self.cfg.part_motion else out

    def _part_motion(self, out: np.ndarray, prev_lab: np.ndarray) -> np.ndarray:
        """Check the flow-warped labels out (h, w) against each part's own motion: an affine
        map fitted (RANSAC) to the flow inside the part's warped interior moves its previous
        mask prev_lab == k + 1 into this frame. A pixel the flow gave to part k that k's
        motion does not bring there bled over from a neighbour (a dense flow smooths across
        borders between parts): it goes to the one part whose motion does bring it there, or,
        when none or several do, is left to the refinement (label 0). Pixels the flow gives
        to no part stay so (an occluder's flow wins). -> (h, w) uint8."""
        assert self._maps is not None
        mx, my = self._maps
        counts = np.bincount(out.ravel(), minlength=256)
        ids = [int(v) for v in np.flatnonzero(counts[1:] >= 12) + 1]
        if not ids:
            return out
        h, w = out.shape
        preds, fitted = [], []
        for v in ids:
            mv = (out == v).astype(np.uint8)
            bx, by, bw, bh = cv2.boundingRect(mv)  # the part's box (and a pixel around it,
            # so the erosion sees its border): erode and sample in it
            bx, by = max(bx - 1, 0), max(by - 1, 0)
            inner = cv2.erode(mv[by:by + bh + 2, bx:bx + bw + 2], self._k3)
            ys, xs = np.nonzero(inner[::2, ::2])  # every other row and column is enough
            if len(xs) < 6:
                continue
            step = max(1, len(xs) // self.cfg.motion_samples)  # evenly over the part
            ys, xs = by + 2 * ys[::step], bx + 2 * xs[::step]
            src = np.stack([xs, ys], 1).astype(np.float32)
            dst = np.stack([mx[ys, xs], my[ys, xs]], 1)
            a, inl = cv2.estimateAffine2D(src, dst, method=cv2.RANSAC,
                                          ransacReprojThreshold=self.cfg.motion_px,
                                          maxIters=50, refineIters=0)
            if a is None or inl is None or inl.mean() < 0.5:
                continue
            m = cv2.warpAffine((prev_lab == v).astype(np.uint8), a, (w, h),
                               flags=cv2.INTER_NEAREST | cv2.WARP_INVERSE_MAP)
            preds.append(cv2.dilate(m, self._k3))  # a pixel of fit error at the border
            fitted.append(v)
        if not preds:
            return out
        stack = np.stack(preds)  # (P, h, w) 0/1: part fitted[p]'s motion brings it here
        row = np.full(256, -1, np.intp)
        row[fitted] = np.arange(len(fitted))
        r = row[out]  # the flow's part's row (-1: no part, or no fit)
        ys, xs = np.nonzero(r >= 0)
        bled = stack[r[ys, xs], ys, xs] == 0  # the flow says v, v's motion does not
        ys, xs = ys[bled], xs[bled]
        if not len(ys):
            return out
        res = out.copy()
        col = stack[:, ys, xs]  # (P, n)
        one = col.sum(axis=0) == 1  # exactly one (other) part's motion brings it here
        res[ys, xs] = np.where(one, np.asarray(fitted, np.uint8)[np.argmax(col, axis=0)], 0)
        return res

    def _finish(self, image: np.ndarray, small: np.ndarray, markers: np.ndarray,
                idx: np.ndarray, roi: tuple[int, int, int, int], learn_fg: float,
                best: np.ndarray | None = None,
                split: Callable[[np.ndarray], np.ndarray] | None = None) -> np.ndarray:
        cv2.watershed(cv2.medianBlur(small, 5), markers)  # blur: texture is not a part boundary
        lab = markers.copy()
        lab[(lab == _BG) | (lab < 0)] = 0
        lab = lab.astype(np.uint8)
        edge = markers < 0  # watershed ridges: give them the neighbouring part label
        if edge.any():
            lab[edge] = cv2.dilate(lab, self._k3)[edge]
        if split is not None:
            lab = split(lab)
        self._lab_small = lab
        self._learn(idx, lab, learn_fg, best)
        h, w = image.shape[:2]
        x0, y0, x1, y1 = roi
        full = np.zeros((h, w), np.uint8)
        full[y0:y1, x0:x1] = cv2.resize(lab, (x1 - x0, y1 - y0),
                                        interpolation=cv2.INTER_NEAREST_EXACT)
        self.labels = full
        self.gray = cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
        for k in self.fg:
            m = full == k + 1
            if m.any():
                self.last_region[k] = m
        return full

    def _learn(self, idx: np.ndarray, lab: np.ndarray, rate: float,
               best: np.ndarray | None) -> None:
        """Adapt the colour models. The background learns only pixels well away from the parts
        that no part model claims: a part region cut off for a moment (an occluder passing)
        must not become background colour, or it could never be regrown."""
        union = cv2.dilate((lab > 0).astype(np.uint8), self._k3,
                           iterations=2 + 2 * self.cfg.band_px) > 0
        learn = ~union if best is None else ~union & (best < 0.5)
        if learn.sum() < 50:
            learn = ~union
        bg = _histogram(idx, learn)
        r = self.cfg.bg_rate
        self.bg = bg if self.bg is None else (1 - r) * self.bg + r * bg
        if self.neg is not None:  # colours the user said are not the object stay background
            self.bg = (1 - self.cfg.neg_weight) * self.bg + self.cfg.neg_weight * self.neg
        if rate <= 0:
            return
        for k in self.fg:
            core = cv2.erode((lab == k + 1).astype(np.uint8), self._k3) > 0
            if core.sum() > 20:
                a = self.cfg.fg_anchor  # part of the model stays the clicked colours
                self.fg[k] = (1 - rate) * self.fg[k] + rate * (
                    a * self.fg0[k] + (1 - a) * _histogram(idx, core))

    def _label_boxes(self, labels: np.ndarray | None) -> list[tuple[float, float, float, float]]:
        if labels is None or not labels.any():
            return []
        x, y, w, h = cv2.boundingRect((labels > 0).astype(np.uint8))
        return [(x, y, x + w - 1, y + h - 1)]

    # ------------------------------------------------------------------ prompting

    def _seed_region(self, small: np.ndarray, idx: np.ndarray, pts: np.ndarray,
                     border_hist: np.ndarray, image_px: float | None = None
                     ) -> tuple[np.ndarray, np.ndarray]:
        """Region around clicks pts (M, 2) work px -> ((h, w) bool region, colour density)."""
        h, w = idx.shape
        r = max(2, round(self.cfg.seed_radius * max(h, w)))
        disk = np.zeros((h, w), np.uint8)
        for x, y in pts:
            cv2.circle(disk, (round(x), round(y)), r, 1, -1)
        fg = _histogram(idx, disk > 0)
        pk = fg[idx]
        by_colour = (pk / (pk + border_hist[idx] + 1e-12) > 0.5) & (pk > self.cfg.min_support)
        lab = cv2.GaussianBlur(cv2.cvtColor(small, cv2.COLOR_BGR2Lab), (3, 3), 0)
        flood = np.zeros((h + 2, w + 2), np.uint8)
        tol = (self.cfg.flood_tol,) * 3
        for x, y in pts:
            seed = (int(np.clip(round(x), 0, w - 1)), int(np.clip(round(y), 0, h - 1)))
            cv2.floodFill(lab, flood, seed, 0, tol, tol,
                          4 | cv2.FLOODFILL_MASK_ONLY | cv2.FLOODFILL_FIXED_RANGE | (1 << 8))
        cand = (by_colour | (flood[1:-1, 1:-1] > 0) | (disk > 0)).astype(np.uint8)
        cand = cv2.morphologyEx(cand, cv2.MORPH_OPEN, self._k3)
        cand |= disk
        _, comp = cv2.connectedComponents(cand, connectivity=4)
        ids = {int(comp[int(np.clip(round(y), 0, h - 1)), int(np.clip(round(x), 0, w - 1))])
               for x, y in pts}
        region = np.isin(comp, [i for i in ids if i > 0])
        # image_px: the whole image's area in work px (the crop may be a small part of it)
        limit = self.cfg.max_fill_frac * (image_px or region.size)
        if region.sum() > limit:  # leaked into a same-coloured background
            region = (flood[1:-1, 1:-1] > 0) | (disk > 0)
            if region.sum() > limit:
                region = disk > 0
        return region, fg

    def prompt(self, image: np.ndarray, seeds: dict[int, np.ndarray],
               background: np.ndarray | None = None) -> np.ndarray:
        h_full, w_full = image.shape[:2]
        boxes = self._label_boxes(self.labels)
        for pts in list(seeds.values()) + ([] if background is None else [background]):
            p = np.asarray(pts, np.float64).reshape(-1, 2)
            grow = self.cfg.prompt_grow * max(h_full, w_full)
            boxes.append((p[:, 0].min() - grow, p[:, 1].min() - grow,
                          p[:, 0].max() + grow, p[:, 1].max() + grow))
        roi = self._roi((h_full, w_full), boxes)
        s, small, idx, gray, warped = self._prepare(image, roi)
        image_px = h_full * w_full * s * s
        h, w = idx.shape
        b = max(2, round(0.05 * max(h, w)))
        border = np.ones((h, w), bool)
        border[b:-b, b:-b] = False
        border_hist = _histogram(idx, border)
        markers = np.zeros((h, w), np.int32)
        union = np.zeros((h, w), bool)
        for k in list(self.fg):  # parts kept as they are: their eroded propagated masks
            if k in seeds:
                continue
            m = warped == k + 1
            union |= m
            markers[cv2.erode(m.astype(np.uint8), self._k3) > 0] = k + 1
        clicks = {k: (np.asarray(p, np.float64).reshape(-1, 2) - roi[:2]) * s
                  for k, p in seeds.items()}
        r_seed = max(2, round(self.cfg.seed_radius * max(h, w)))
        neg = np.zeros((h, w), np.uint8)  # disks around the negative clicks
        neg_pts = np.zeros((0, 2))
        neg_region, neg_hist = np.zeros((h, w), bool), None
        if background is not None and len(background):
            neg_pts = (np.asarray(background, np.float64).reshape(-1, 2) - roi[:2]) * s
            for x, y in neg_pts:
                cv2.circle(neg, (round(x), round(y)), r_seed, 1, -1)
            neg_region, neg_hist = self._seed_region(small, idx, neg_pts, border_hist, image_px)
            self.neg = neg_hist
        seeded = {k: self._seed_region(small, idx, p, border_hist, image_px)
                  for k, p in clicks.items()}
        regions = {}
        gy, gx = np.mgrid[0:h, 0:w]

        def overlap(a: np.ndarray, b: np.ndarray) -> float:  # Bhattacharyya coefficient
            return float(np.sum(np.sqrt(a * b)))

        shared: set[int] = set()  # parts whose colour another part shares
        for k, p in clicks.items():
            region, fg = seeded[k]
            region &= neg == 0
            # same-coloured parts (a teddy's head and arms: colour overlap > 0.3) share one
            # colour region: each keeps the part of it nearer its own clicks than the others';
            # a negative click of another colour removes its whole region, of the same colour
            # only its share by distance
            near = [clicks[j] for j in clicks if j != k and overlap(fg, seeded[j][1]) > 0.3]
            if neg_hist is not None:
                if overlap(fg, neg_hist) > 0.3:
                    near.append(neg_pts)
                else:
                    region &= ~neg_region
            if near:
                shared.add(k)
                q = np.concatenate(near)
                d_own = np.min(np.hypot(gx[..., None] - p[:, 0], gy[..., None] - p[:, 1]), -1)
                d_oth = np.min(np.hypot(gx[..., None] - q[:, 0], gy[..., None] - q[:, 1]), -1)
                reach = 1.5 * float(np.min(np.hypot(p[:, None, 0] - q[None, :, 0],
                                                    p[:, None, 1] - q[None, :, 1])))
                region &= (d_own <= d_oth * 1.5) & (d_own <= max(reach, 3 * r_seed))
            self.fg[k] = self.fg0[k] = fg
            union |= region
            regions[k] = region
        markers[(cv2.dilate(union.astype(np.uint8), self._k3, iterations=2) == 0) | (neg > 0)] = _BG
        for k, p in clicks.items():  # clicks win over everything else: a disk in its region
            disk = np.zeros((h, w), np.uint8)
            for x, y in p:
                cv2.circle(disk, (round(x), round(y)), r_seed, 1, -1)
            core = (disk > 0) & regions[k]
            for x, y in p:
                cv2.circle(markers, (round(x), round(y)), 2, k + 1, -1)
            if self.cfg.seed_disks:
                markers[core] = k + 1
            if self.cfg.seed_core_px > 0 and k in shared:
                # parts of one colour (a plush): the interior of each one's share of the
                # colour region is that part for sure, the watershed only places the borders
                # (from dots alone, the flood between same-coloured parts goes anywhere)
                inner = cv2.erode(regions[k].astype(np.uint8), self._k3,
                                  iterations=self.cfg.seed_core_px) > 0
                for j, other in regions.items():  # only where no other part's region reaches
                    if j != k:
                        inner &= ~other
                near = np.zeros((h, w), np.uint8)  # and near the clicks (a region can leak)
                for x, y in p:
                    cv2.circle(near, (round(x), round(y)), self.cfg.seed_core_reach * r_seed, 1, -1)
                markers[inner & (near > 0) & (markers == 0)] = k + 1
        self.bg = None  # re-learnt from this frame's background

        def split(lab: np.ndarray) -> np.ndarray:
            """Where several same-coloured parts' regions overlap, the image has no border
            between them (a teddy's legs): those pixels go to the part whose clicks (or whose
            unambiguous pixels) are nearest inside the object (geodesic), not to wherever the
            watershed's gradients happened to split them."""
            ids = np.array(sorted(clicks), np.int64)
            obj = np.isin(lab, ids + 1)
            if not obj.any() or len(ids) < 2:
                return lab
            shared = (np.stack([regions[k] for k in ids]).sum(axis=0) >= 2) & obj
            if not shared.any():
                return lab
            seed = np.where(obj & ~shared, lab, 0).astype(np.uint8)
            for k, p in clicks.items():
                for x, y in p:
                    cv2.circle(seed, (round(x), round(y)), r_seed, k + 1, -1)
            seed[~obj] = 0
            grown = geodesic_labels(seed, obj)
            out = lab.copy()
            out[shared] = grown[shared]
            return out

        labels = self._finish(image, small, markers, idx, roi, learn_fg=0.0,
                              split=split if self.cfg.geodesic_split else None)
        self.recovery.remember(self.gray, labels, sorted(seeds))
        areas = np.bincount(labels.ravel(), minlength=max(self.fg) + 2)
        for k in seeds:
            self.area0[k] = int(areas[k + 1])
            if self.cfg.rare_frac > 0:
                # what "a colour this part shows" means: the density of the rarest of the
                # colours that make up rare_mass of its clicked sample
                d = np.sort(self.fg0[k])[::-1]
                at = int(np.searchsorted(np.cumsum(d), self.cfg.rare_mass))
                self.rare[k] = self.fg0[k] < self.cfg.rare_frac * float(d[min(at, len(d) - 1)])
            self.shadow[k] = (self._lab_small == k + 1, roi, s)
        return labels

    # ------------------------------------------------------------------ tracking frames

    def update(self, image: np.ndarray, hints: dict[int, np.ndarray],
               outlines: dict[int, np.ndarray] | None = None) -> np.ndarray:
        if not self.fg or self.bg is None:
            raise RuntimeError("segmenter.update() before prompt(): click the parts first")
        c = self.cfg
        boxes = self._label_boxes(self.labels)
        counts = np.bincount(self.labels.ravel(), minlength=max(self.fg) + 2)
        vanished = [k for k in self.fg if counts[k + 1] == 0]
        for k in vanished:  # vanished parts: look around where they were last seen
            if k in self.last_region:
                boxes += self._label_boxes(self.last_region[k])
        found: dict[int, np.ndarray] = {}
        self._frame += 1
        vanished_search = [k for k in vanished
                           if (self._frame + k) % max(1, c.search_every) == 0]
        if vanished_search and self.recovery.templates:
            # ... and anywhere near the object by the features of their first-frame regions
            found = self.recovery.search(cv2.cvtColor(image, cv2.COLOR_BGR2GRAY),
                                         vanished_search, self._roi(image.shape[:2], boxes))
            for m in found.values():
                boxes += self._label_boxes(m)
        roi = self._roi(image.shape[:2], boxes)
        self._maps = None
        s, small, idx, gray, warped = self._prepare(image, roi)
        h, w = idx.shape
        shadows = self._move_shadows(roi, s, (h, w))
        markers = np.zeros((h, w), np.int32)
        union = warped > 0
        parts = sorted(self.fg)
        # (K, h, w) colour densities
        like = np.stack([self.fg[k][idx] for k in parts])
        p_bg = self.bg[idx]
        ratio = like / (like + p_bg + 1e-12)  # each part against the background
        post = like / (like.sum(axis=0) + p_bg + 1e-12)  # each part against everything
        ratio[like < c.min_support] = 0.0  # colours no part has shown are not part colours
        for i, k in enumerate(parts):
            # ... nor colours far rarer in its prompt-time model than the colours it was
            # clicked on, whatever its adapted model learnt (a hand holding a plush, of a
            # close colour, would be learnt into it pixel by pixel): ``rare_frac``
            if k in self.rare:
                ratio[i][self.rare[k][idx]] = 0.0
        best = ratio.max(axis=0)
        limit: dict[int, np.ndarray] = {}  # part -> (h, w) bool: where its box allows it
        plausible = post >= c.rival_frac * post.max(axis=0)  # (K, h, w): no other part is much
        # likelier (parts of one colour, e.g. a teddy's head and arms, stay plausible for all)
        for i, k in enumerate(parts):
            m = (warped == k + 1).astype(np.uint8)
            core = (cv2.erode(m, self._k3) > 0) & (ratio[i] > c.fg_ratio) & plausible[i]
            if core.any():  # grow into the band where the colour clearly says "this part"
                near = cv2.dilate(core.astype(np.uint8), self._k3, iterations=c.band_px) > 0
                core |= near & (post[i] > c.grow_post) & ((warped == 0) | (warped == k + 1))
            if outlines is not None and k in outlines:
                poly = np.zeros((h, w), np.uint8)
                cv2.fillConvexPoly(poly, np.round((outlines[k] - roi[:2]) * s).astype(np.int32), 1)
                # the part cannot be far outside where its 3D box projects: a hard limit on
                # leaks into look-alike background (a navy shirt into dark trousers)
                x0, y0, bw, bh = cv2.boundingRect(poly)
                grow = int(round(c.outline_margin * np.hypot(bw, bh))) + 2
                allowed = cv2.dilate(poly, cv2.getStructuringElement(
                    cv2.MORPH_ELLIPSE, (2 * grow + 1, 2 * grow + 1))) > 0
                core &= allowed
                limit[k] = allowed
                if core.any():
                    # where the box projects and the colour says "this part": regions uncovered
                    # again after an occluder cut them off from the rest of the part
                    core |= ((poly > 0) & (post[i] > c.grow_post) & (ratio[i] > c.fg_ratio)
                             & ((warped == 0) | (warped == k + 1)))
            small_now = (m.sum() < c.lost_area * self.area0.get(k, 0) * s * s)
            if small_now and c.reseed:
                core |= self._reseed(i, parts, warped, ratio, post, plausible, limit.get(k),
                                     self.area0.get(k, 0) * s * s)
            if not core.any() and k in self.last_region:  # vanished: look where it was
                last = self._crop(self.last_region[k].astype(np.uint8), roi, s, nearest=True)
                near = cv2.dilate(last, self._k3, iterations=c.reacquire_px) > 0
                core = near & ~union & (ratio[i] > c.fg_ratio) & plausible[i]
                if core.sum() < 0.2 * max(int(last.sum()), 1):
                    core[:] = False
                union |= core
            if not core.any() and k in found:  # found again by its features: its first-frame
                # region moved there, where no other part is and the colour agrees
                fm = self._crop(found[k].astype(np.uint8), roi, s, nearest=True)
                core = ((cv2.erode(fm, self._k3, iterations=c.band_px) > 0) & ~union
                        & (ratio[i] > c.fg_ratio))
                union |= core
            markers[core] = k + 1
            pts = np.asarray(hints.get(k, np.zeros((0, 2))), np.float64).reshape(-1, 2)
            if len(pts):  # tracks not on an occluder nor inside another part's propagated mask
                pts = (pts - roi[:2]) * s
                xi = np.rint(pts[:, 0]).astype(int)
                yi = np.rint(pts[:, 1]).astype(int)
                inside = (xi >= 0) & (xi < w) & (yi >= 0) & (yi < h)
                xi, yi = xi[inside], yi[inside]
                ok = ((ratio[i][yi, xi] > c.bg_ratio) & plausible[i][yi, xi]
                      & np.isin(warped[yi, xi], (0, k + 1)))
                markers[yi[ok], xi[ok]] = k + 1
        far = cv2.dilate(union.astype(np.uint8), self._k3, iterations=c.band_px) == 0
        # a pixel the flow does not bring from a part joins one only if its colour says so
        new_bg = ~union & (best < c.join_ratio)
        outside = np.zeros((h, w), bool)
        if limit and len(limit) == len(parts):  # every part has a box: nothing beyond them all
            outside = ~np.logical_or.reduce(list(limit.values()))
        markers[(far | (best < c.bg_ratio) | new_bg | outside) & (markers == 0)] = _BG
        def rebalance(lab: np.ndarray) -> np.ndarray:
            if c.keep_flow_parts:
                # a part takes a pixel the flow gives to another part only on evidence: its
                # colour clearly likelier there than the other's (same-coloured parts never)
                moved = (warped > 0) & (lab > 0) & (lab != warped)
                if moved.any():
                    ys, xs = np.nonzero(moved)
                    row = np.zeros(256, np.intp)  # label -> row of post
                    row[np.array(parts) + 1] = np.arange(len(parts))
                    p_new = post[row[lab[ys, xs]], ys, xs]
                    p_old = post[row[warped[ys, xs]], ys, xs]
                    back = ~((p_new > c.grow_post) & (p_new > c.evidence * p_old))
                    lab = lab.copy()
                    lab[ys[back], xs[back]] = warped[ys[back], xs[back]]
            return self._rebalance(lab, shadows, s, ratio, parts)

        labels = self._finish(image, small, markers, idx, roi, learn_fg=c.fg_rate, best=best,
                              split=rebalance)
        self._keep_shadows(self._lab_small, roi, s, shadows)
        return labels

    def _reseed(self, i: int, parts: list[int], warped: np.ndarray, ratio: np.ndarray,
                post: np.ndarray, plausible: np.ndarray, allowed: np.ndarray | None,
                area0: float) -> np.ndarray:
        """Markers for part ``parts[i]``, shrunk below ``lost_area`` of its prompt-time area
        (occluded by another part, or out of view): blobs whose colour clearly says "this
        part" -- against the background and against whichever part the flow gave them to
        (``evidence``) -- near where its box last projected (``allowed``, else anywhere in
        the crop), at least ``reseed_min`` of its prompt-time area. A part uncovered again
        (a leg from behind the other) comes back without waiting for its shadow; parts of one
        colour never pass the evidence test. -> (h, w) bool."""
        c = self.cfg
        p_own = post[i]
        cand = (ratio[i] > c.fg_ratio) & (p_own > c.grow_post) & plausible[i]
        if allowed is not None:
            cand &= allowed
        ys, xs = np.nonzero(cand & (warped > 0) & (warped != parts[i] + 1))
        if len(ys):  # pixels the flow gave another part: only on evidence against it
            row = np.zeros(256, np.intp)
            row[np.array(parts) + 1] = np.arange(len(parts))
            p_oth = post[row[warped[ys, xs]], ys, xs]
            weak = ~(p_own[ys, xs] > c.evidence * p_oth)
            cand[ys[weak], xs[weak]] = False
        if not cand.any():
            return cand
        cand = cv2.morphologyEx(cand.astype(np.uint8), cv2.MORPH_OPEN, self._k3)
        n, comp, stats, _ = cv2.connectedComponentsWithStats(cand, connectivity=4)
        big = np.flatnonzero(stats[:, cv2.CC_STAT_AREA] >= max(4.0, c.reseed_min * area0))
        big = big[big > 0]
        return np.isin(comp, big) if len(big) else np.zeros(cand.shape, bool)

    # ------------------------------------------------------------------ swallowed parts

    def _move_shadows(self, roi: tuple[int, int, int, int], s: float, shape: tuple[int, int]
                      ) -> dict[int, np.ndarray]:
        """Each part's shadow (its last well-visible mask, kept at the work resolution of the
        frame it was made in) moved into this frame's crop, then along the flow.
        -> part -> (h, w) bool."""
        out = {}
        h, w = shape
        for k, (m, roi0, s0) in self.shadow.items():
            # old crop px -> image px -> this crop px: a scale and a shift
            a = s / s0
            t = np.float32([[a, 0, s * (roi0[0] - roi[0])], [0, a, s * (roi0[1] - roi[1])]])
            sm = cv2.warpAffine(m.astype(np.uint8), t, (w, h), flags=cv2.INTER_NEAREST)
            if self._maps is not None:
                sm = cv2.remap(sm, *self._maps, cv2.INTER_NEAREST,
                               borderMode=cv2.BORDER_CONSTANT, borderValue=0)
            out[k] = sm > 0
        return out

    def _rebalance(self, lab: np.ndarray, shadows: dict[int, np.ndarray], s: float,
                   ratio: np.ndarray, parts: list[int]) -> np.ndarray:
        """A part that (nearly) vanished while a neighbour swelled was swallowed by it (parts
        of one colour, a limb swinging faster than the flow follows): it takes back the
        pixels of its shadow that the swollen neighbour holds, and unclaimed pixels of its
        shadow whose colour says "this part". lab: (h, w) uint8 work labels."""
        c = self.cfg
        areas = np.bincount(lab.ravel(), minlength=max(parts) + 2) / (s * s)
        lost = [k for k in parts if k in shadows
                and areas[k + 1] < c.lost_area * max(self.area0.get(k, 0), 1)]
        if not lost:
            return lab
        swollen = [j for j in parts
                   if areas[j + 1] > c.swell_area * max(self.area0.get(j, 0), 1)]
        out = lab.copy()
        for k in lost:
            g = shadows[k]
            take = g & np.isin(lab, [j + 1 for j in swollen if j != k])
            take |= g & (lab == 0) & (ratio[parts.index(k)] > c.fg_ratio)
            if take.sum() >= c.rebalance_min * max(int(g.sum()), 1):
                out[take] = k + 1
        return out

    def _keep_shadows(self, lab: np.ndarray, roi: tuple[int, int, int, int], s: float,
                      shadows: dict[int, np.ndarray]) -> None:
        """A part showing at least ``shadow_area`` of its prompt-time area refreshes its shadow
        (lab: this frame's (h, w) work labels); the others keep the moved one."""
        areas = np.bincount(lab.ravel(), minlength=max(self.fg) + 2) / (s * s)
        for k in self.fg:
            if areas[k + 1] >= self.cfg.shadow_area * max(self.area0.get(k, 0), 1):
                self.shadow[k] = (lab == k + 1, roi, s)
            elif k in shadows:
                self.shadow[k] = (shadows[k], roi, s)
