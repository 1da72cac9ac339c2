"""Point tracking inside each part's mask, frame to frame.

Query pixels are good features (Shi-Tomasi) sampled inside each part's mask; they are tracked
frame to frame by pyramidal Lucas-Kanade with a forward-backward check (default) or by a
user-supplied ONNX pair tracker (:class:`OnnxPointTracker`). When 70 % of a part's tracks are
lost (the DancingBox rule), the part is resampled inside its current mask.

Every track carries an ``anchor``: its 3D position in its part's box frame (metres), NaN until
the lifting stage fills it; anchors travel with the tracks through deletion and resampling, so
the box stage can fit a rigid motion from anchors to current observations.

Rigid vote: each frame, the tracks of a part are fitted with one 2D similarity motion (RANSAC);
tracks that do not move with it are dropped from the part (they slid onto a neighbour or the
background), and the fit is kept in ``motions`` (part -> (2, 3) previous-to-current pixels)
for the segmenter.

Arrays: ``points`` (N, 2) float32 pixels (x, y) of the full-resolution image; ``part`` (N,)
int32 part index k (label k + 1 in the label image); ``ids`` (N,) int64 unique per track;
``anchor`` (N, 3) float64 part-frame metres.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from capture.onnx_models import OnnxModel

#: Shi-Tomasi block size (px), and how far past a mask's bounding box the corner search reads:
#: the block's half plus the 3x3 Sobel's reach, so a pixel's score is the whole image's.
CORNER_BLOCK = 5
ROI_PAD = CORNER_BLOCK // 2 + 2


@dataclass
class TrackerConfig:
    """Defaults, with the reason for each value."""

    max_per_part: int = 64  # enough for a robust rigid fit; more costs LK time linearly
    min_per_part: int = 8  # PnP/Kabsch with RANSAC wants well over 4-6 points
    quality: float = 0.001  # low: plush/fabric has weak corners; LK's FB check culls bad ones
    min_distance: float = 3.0  # px; dense enough for parts only ~20 px wide
    win: int = 9  # px LK window: small parts; a larger window straddles part borders and drifts
    levels: int = 3  # pyramid levels: handles ~20 px/frame motion with a 9 px window
    fb_max_px: float = 1.0  # forward-backward error above this marks a track lost
    lost_frac: float = 0.7  # resample a part once this share of its tracks is lost (paper)
    erode_px: int = 3  # sample queries away from mask borders (mixed pixels, occlusion edges)
    rigid_px: float = 2.0  # a track further than this from its part's fitted 2D similarity
    # motion (RANSAC) did not move with the part: dropped from it
    rigid_min: int = 6  # tracks a part needs for the rigid vote (fewer: all kept)
    rigid_keep: float = 0.5  # a fit explaining fewer of the part's tracks is not a rigid motion
    # (a part turning in depth, a fold): no vote that frame


@dataclass
class Tracks:
    """A snapshot of the live tracks. points (N, 2) float32, part_ids (N,) int32, visible (N,)
    bool (False: lost this frame, kept in the snapshot once so consumers see the loss), ids (N,)
    int64."""

    points: np.ndarray
    part_ids: np.ndarray
    visible: np.ndarray
    ids: np.ndarray


def _gray(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


class LKTracker:
    """Pyramidal Lucas-Kanade with forward-backward check; subclasses replace :meth:`_flow`."""

    def __init__(self, config: TrackerConfig | None = None) -> None:
        self.cfg = config or TrackerConfig()
        self.points = np.zeros((0, 2), np.float32)
        self.part = np.zeros(0, np.int32)
        self.ids = np.zeros(0, np.int64)
        self.anchor = np.zeros((0, 3), np.float64)
        self.initial: dict[int, int] = {}  # part -> track count when (re)sampled
        self._next_id = 0
        self._prev: object = None  # whatever _flow needs from the previous frame
        self._lost_points = np.zeros((0, 2), np.float32)
        self._lost_part = np.zeros(0, np.int32)
        self._lost_ids = np.zeros(0, np.int64)
        self.motions: dict[int, np.ndarray] = {}  # part -> (2, 3) last frame's rigid motion

    # ------------------------------------------------------------------ sampling

    def sample(self, image: np.ndarray, labels: np.ndarray, parts: list[int]) -> dict[int, int]:
        """Replace the tracks of ``parts`` by good features inside their masks.

        image: (H, W, 3) BGR or (H, W) gray; labels: (H, W) uint8 (k + 1 = part k). Returns the
        number of queries per part (0 when a mask is empty). Also (re)sets the previous frame.
        """
        gray = _gray(image)
        keep = ~np.isin(self.part, parts)
        self._select(keep)
        counts: dict[int, int] = {}
        kernel = np.ones((2 * self.cfg.erode_px + 1,) * 2, np.uint8)
        for k in parts:
            mask = (labels == k + 1).astype(np.uint8)
            inner = cv2.erode(mask, kernel)
            if cv2.countNonZero(inner) < 16:
                inner = mask
            pts = self._features(gray, inner)
            counts[k] = len(pts)
            self.initial[k] = len(pts)
            n = len(pts)
            self.points = np.concatenate([self.points, pts.astype(np.float32)])
            self.part = np.concatenate([self.part, np.full(n, k, np.int32)])
            self.ids = np.concatenate([self.ids, np.arange(self._next_id, self._next_id + n)])
            self.anchor = np.concatenate([self.anchor, np.full((n, 3), np.nan)])
            self._next_id += n
        self._prev = self._prepare(gray)
        return counts

    def _features(self, gray: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """(M, 2) query pixels inside mask: Shi-Tomasi corners, topped up on a grid."""
        if cv2.countNonZero(mask) == 0:
            return np.zeros((0, 2), np.float32)
        c = self.cfg
        # only the mask's bounding box (plus the corner detector's reach) is searched: the same
        # corners as the whole image gives, at a fraction of the cost for a small part
        x, y, w, h = cv2.boundingRect(mask)
        x0, y0 = max(x - ROI_PAD, 0), max(y - ROI_PAD, 0)
        x1, y1 = min(x + w + ROI_PAD, gray.shape[1]), min(y + h + ROI_PAD, gray.shape[0])
        sub = np.ascontiguousarray(mask[y0:y1, x0:x1])
        corners = cv2.goodFeaturesToTrack(np.ascontiguousarray(gray[y0:y1, x0:x1]),
                                          c.max_per_part, c.quality, c.min_distance, mask=sub,
                                          blockSize=CORNER_BLOCK)
        origin = np.array([x0, y0], np.float32)
        pts = (np.zeros((0, 2), np.float32) if corners is None
               else corners.reshape(-1, 2) + origin)
        if len(pts) < c.min_per_part:  # textureless part: a grid over the mask
            ys, xs = np.nonzero(sub)
            step = max(1, len(xs) // c.min_per_part)
            grid = np.stack([xs[::step] + x0, ys[::step] + y0], 1).astype(np.float32)
            pts = np.concatenate([pts, grid[: c.min_per_part - len(pts)]])
        return pts

    # ------------------------------------------------------------------ tracking

    def _prepare(self, gray: np.ndarray) -> object:
        return gray  # (OpenCV's Python binding does not take prebuilt pyramids)

    def _flow(self, prev: object, cur: object, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Move pts (N, 2) from prev to cur -> (new (N, 2) float32, ok (N,) bool)."""
        c = self.cfg
        crit = (cv2.TERM_CRITERIA_EPS | cv2.TERM_CRITERIA_COUNT, 20, 0.03)
        p0 = pts.reshape(-1, 1, 2)
        p1, st1, _ = cv2.calcOpticalFlowPyrLK(prev, cur, p0, None, winSize=(c.win, c.win),
                                              maxLevel=c.levels, criteria=crit)
        pb, st2, _ = cv2.calcOpticalFlowPyrLK(cur, prev, p1, None, winSize=(c.win, c.win),
                                              maxLevel=c.levels, criteria=crit)
        fb = np.linalg.norm((pb - p0).reshape(-1, 2), axis=1)
        ok = (st1.ravel() == 1) & (st2.ravel() == 1) & (fb < c.fb_max_px)
        return p1.reshape(-1, 2), ok

    def step(self, image: np.ndarray) -> int:
        """Track every live point into ``image``; drops lost tracks. Returns how many were lost."""
        gray = _gray(image)
        cur = self._prepare(gray)
        lost = 0
        if len(self.points) and self._prev is not None:
            new, ok = self._flow(self._prev, cur, self.points)
            h, w = gray.shape[:2]
            ok &= (new[:, 0] >= 0) & (new[:, 0] <= w - 1) & (new[:, 1] >= 0) & (new[:, 1] <= h - 1)
            ok &= self._rigid_vote(self.points, new, ok)
            self.points = new.astype(np.float32)
            lost = int((~ok).sum())
            self._remember_lost(~ok)
            self._select(ok)
        else:
            self._remember_lost(np.zeros(len(self.points), bool))
        self._prev = cur
        return lost

    def _rigid_vote(self, old: np.ndarray, new: np.ndarray, ok: np.ndarray) -> np.ndarray:
        """(N,) bool: tracks that move with their part's fitted similarity (RANSAC); sets
        ``motions``. Parts with too few tracks, or whose fit explains too few, keep all."""
        c = self.cfg
        keep = np.ones(len(old), bool)
        self.motions = {}
        for k in np.unique(self.part):
            sel = np.flatnonzero((self.part == k) & ok)
            if len(sel) < c.rigid_min:
                continue
            a, inl = cv2.estimateAffinePartial2D(old[sel], new[sel], method=cv2.RANSAC,
                                                 ransacReprojThreshold=c.rigid_px)
            if a is None or inl is None:
                continue
            inl = inl.ravel() > 0
            if inl.mean() < c.rigid_keep:
                continue
            self.motions[int(k)] = a
            keep[sel[~inl]] = False
        return keep

    def drop_outside(self, labels: np.ndarray, dilate_px: int = 2) -> int:
        """Drop tracks whose pixel is not on their own part (slid onto an occluder or another
        part). labels: (H, W) uint8. Returns how many were dropped."""
        if not len(self.points):
            return 0
        h, w = labels.shape
        xi = np.clip(np.rint(self.points[:, 0]).astype(int), 0, w - 1)
        yi = np.clip(np.rint(self.points[:, 1]).astype(int), 0, h - 1)
        own = self.part + 1
        ok = labels[yi, xi] == own
        if dilate_px > 0 and not ok.all():  # tolerate a pixel or two of mask-border jitter
            r = dilate_px
            for dy in (-r, 0, r):
                for dx in (-r, 0, r):
                    ok |= labels[np.clip(yi + dy, 0, h - 1), np.clip(xi + dx, 0, w - 1)] == own
        self._remember_lost(~ok, append=True)
        self._select(ok)
        return int((~ok).sum())

    def drop(self, bad: np.ndarray) -> None:
        """Drop the tracks flagged in bad (N,) bool (e.g. outliers of the rigid fit)."""
        self._remember_lost(bad, append=True)
        self._select(~bad)

    def parts_to_resample(self) -> list[int]:
        """Parts that lost at least ``lost_frac`` of the tracks they were (re)sampled with."""
        out = []
        for k, n0 in self.initial.items():
            alive = int((self.part == k).sum())
            if n0 == 0 or alive <= (1.0 - self.cfg.lost_frac) * n0 + 1e-9:
                out.append(k)
        return sorted(out)

    def remove_parts(self, parts: list[int]) -> None:
        self._select(~np.isin(self.part, parts))
        for k in parts:
            self.initial.pop(k, None)

    def snapshot(self) -> Tracks:
        """Live tracks (visible) plus those lost during the last step (not visible)."""
        return Tracks(
            points=np.concatenate([self.points, self._lost_points]),
            part_ids=np.concatenate([self.part, self._lost_part]),
            visible=np.concatenate([np.ones(len(self.points), bool),
                                    np.zeros(len(self._lost_points), bool)]),
            ids=np.concatenate([self.ids, self._lost_ids]),
        )

    # ------------------------------------------------------------------ bookkeeping

    def _select(self, keep: np.ndarray) -> None:
        self.points = self.points[keep]
        self.part = self.part[keep]
        self.ids = self.ids[keep]
        self.anchor = self.anchor[keep]

    def _remember_lost(self, lost: np.ndarray, append: bool = False) -> None:
        pts, part, ids = self.points[lost], self.part[lost], self.ids[lost]
        if append:
            pts = np.concatenate([self._lost_points, pts])
            part = np.concatenate([self._lost_part, part])
            ids = np.concatenate([self._lost_ids, ids])
        self._lost_points, self._lost_part, self._lost_ids = pts, part, ids


class OnnxPointTracker(LKTracker):
    """A user-supplied ONNX pair tracker in place of Lucas-Kanade.

    Model contract (names and shapes; N dynamic, H and W fixed by the model or dynamic):

    * input ``image0``: float32 (1, 3, H, W), RGB in [0, 1], the previous frame;
    * input ``image1``: float32 (1, 3, H, W), the current frame;
    * input ``points0``: float32 (1, N, 2), pixels (x, y) in the model's H x W image;
    * output ``points1``: float32 (1, N, 2), the same points in the current frame;
    * output ``visibility``: float32 (1, N), in [0, 1]; a point counts as tracked above 0.5.

    Frames are resized to the model's input size when it is fixed; points are scaled to match.
    """

    INPUTS = {"image0": (1, 3, "H", "W"), "image1": (1, 3, "H", "W"), "points0": (1, "N", 2)}
    OUTPUTS = {"points1": (1, "N", 2), "visibility": (1, "N")}

    def __init__(self, model_path: str, config: TrackerConfig | None = None) -> None:
        super().__init__(config)
        self.model = OnnxModel(model_path, "point tracker", self.INPUTS, self.OUTPUTS)

    def step(self, image: np.ndarray) -> int:
        self._image = image
        lost = super().step(image)
        self._prev_image = image
        return lost

    def sample(self, image: np.ndarray, labels: np.ndarray, parts: list[int]) -> dict[int, int]:
        self._prev_image = image
        return super().sample(image, labels, parts)

    def _flow(self, prev: object, cur: object, pts: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        img0, img1 = self._prev_image, self._image
        t0, sx, sy = self.model.image_tensor(img0, "image0")
        t1, _, _ = self.model.image_tensor(img1, "image1")
        q = (pts * np.array([sx, sy], np.float32))[None].astype(np.float32)
        out = self.model.run({"image0": t0, "image1": t1, "points0": q}, {"N": len(pts)})
        new = out["points1"][0] / np.array([sx, sy], np.float32)
        ok = out["visibility"][0] > 0.5
        return new.astype(np.float32), ok
