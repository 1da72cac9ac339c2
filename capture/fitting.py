"""Per-part 3D state of the capture chain: each part's box, its per-frame pose fit, and the
rules that keep it honest (missing rather than guessed, a fresh box from a better view).

:class:`PartFitter` holds, per part index k, a :class:`capture.boxes.PartBox` and a little
history (recent mask areas, the area its box was made from, whether last frame's pose was
good). Per frame the pipeline calls :meth:`PartFitter.measure` for each part:

* with depth: robust Kabsch from the part's anchored tracks, then the surface lock
  (:meth:`capture.boxes.PartBox.refine_surface`) started from the tracks' pose and from the
  last pose, keeping the better fit; a pose the visible surface does not fit is rejected;
* without depth (or no fit): PnP from the anchored tracks;
* a part showing less than ``min_visible`` of its usual area, or moving/turning faster than
  ``max_step_m`` / ``max_turn_deg`` in one frame, is not measured (missing, not guessed);
* tracks the fit rejects are dropped (they slid off their physical point).

:meth:`PartFitter.refit` makes a fresh box from this frame turned by the box symmetry closest
to the old pose (orientation carries on): for a part that shows much more of itself than when
its box was made, and for a lost part seen well again.

Monocular, the anchors start on a shape prior (:mod:`capture.lifting`) and are refined: once a
part has turned a few degrees over the last frames, tracks seen throughout are re-triangulated
from their pixels and the part's poses (alternating with PnP: block-coordinate bundle
adjustment). Frames: world metres (+Y up), camera OpenCV; tracks and anchors as in
:mod:`capture.tracking`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from capture.boxes import BoxConfig, Measurement, PartBox, surface_points
from capture.lifting import backproject, base_pixel, ray_ground_depth, sample_depth
from capture.tracking import LKTracker
from capture.types import CameraIntrinsics
from models.geometry import (
    box_symmetries,
    box_to_corners,
    invert_transform,
    make_transform,
    project_points,
    transform_points,
)

_SYMMETRIES = box_symmetries()


@dataclass
class FitConfig:
    """Defaults, with the reason for each value."""

    min_visible: float = 0.25  # mask area below this x the part's recent median: missing
    regrow: float = 2.0  # mask area above this x the area its box was made from: a fresh box
    refit_visible: float = 0.6  # a lost part gets a fresh box once this much of it shows
    max_jump_m: float = 0.15  # a part found again further than this from where it was: wrong
    max_step_m: float = 0.05  # a pose moving its box further in one frame is rejected
    max_turn_deg: float = 25.0  # likewise a pose turning further in one frame
    outline_quality: float = 0.6  # pose quality for its box outline to guide segmentation
    outline_max_area: float = 2.5  # ... and its outline at most this x the part's usual area
    assumed_distance_m: float = 1.0  # monocular: object distance when its ray misses the ground
    retri_frames: int = 8  # monocular: frames of poses and pixels kept to re-triangulate anchors
    retri_min_deg: float = 3.0  # ... once the part turned this much over them (parallax)
    retri_max_px: float = 1.5  # a re-triangulated anchor must reproject this well everywhere
    retri_blend: float = 1.0  # step from the old anchor towards the triangulated one
    boxes: BoxConfig = field(default_factory=BoxConfig)


class PartFitter:
    """Per-part boxes and their per-frame fit (module docstring).

    intr: camera intrinsics; world_from_camera: (4, 4).
    """

    def __init__(self, config: FitConfig, intr: CameraIntrinsics,
                 world_from_camera: np.ndarray) -> None:
        self.cfg = config
        self.intr = intr
        self.world_from_camera = world_from_camera
        self.parts: list[PartBox | None] = []
        self._areas: list[deque] = []  # per part: mask areas (px) of recent measured frames
        self._init_area: list[int] = []  # per part: mask area when its box was made
        self._hist: list[deque] = []  # per part (monocular): (camera_from_part, ids, pixels)
        self.fresh: list[bool] = []  # per part: pose measured in the last frame
        self.confident: list[bool] = []  # ... with quality >= outline_quality

    def add_part(self) -> None:
        self.parts.append(None)
        self._areas.append(deque(maxlen=30))
        self._init_area.append(0)
        self._hist.append(deque(maxlen=self.cfg.retri_frames))
        self.fresh.append(False)
        self.confident.append(False)

    # ------------------------------------------------------------------ making boxes

    def mid_plane(self, labels: np.ndarray, ground_click: np.ndarray | None = None
                  ) -> tuple[np.ndarray, np.ndarray]:
        """Monocular: the object's mid-plane (point (3,), unit normal (3,), world): vertical,
        facing the camera, through the object's ground contact (the ray of its lowest mask
        point, or of the ground click, on the ground; ``assumed_distance_m`` along the ray
        when it misses the ground)."""
        base = base_pixel(labels) if ground_click is None else ground_click
        z = None if base is None else ray_ground_depth(self.intr, self.world_from_camera, base)
        if z is None:
            z = self.cfg.assumed_distance_m
            base = np.array([self.intr.cx, self.intr.cy]) if base is None else base
        point = transform_points(self.world_from_camera,
                                 backproject(self.intr, np.asarray(base)[None], [z]))[0]
        normal = self.world_from_camera[:3, 3] - point
        normal[1] = 0.0  # vertical plane: its normal is horizontal, towards the camera
        if np.linalg.norm(normal) < 1e-6:  # camera right above: face it instead
            normal = self.world_from_camera[:3, 3] - point
        return point, normal / np.linalg.norm(normal)

    def make_box(self, k: int, labels: np.ndarray, depth: np.ndarray | None,
                 plane: tuple[np.ndarray, np.ndarray] | None = None) -> PartBox | None:
        """A box for part k from this frame: PCA of its depth pixels, else (monocular, or too
        few depth pixels) its mask lifted onto the mid-plane."""
        mask = labels == k + 1
        if depth is not None:
            box = PartBox.from_depth(mask, depth, self.intr, self.world_from_camera,
                                     self.cfg.boxes)
            if box is not None:
                return box
        if plane is None:
            plane = self.mid_plane(labels)
        return PartBox.from_mask(mask, plane[0], plane[1], self.intr, self.world_from_camera,
                                 self.cfg.boxes)

    def start(self, k: int, labels: np.ndarray, depth: np.ndarray | None,
              plane: tuple[np.ndarray, np.ndarray] | None) -> PartBox | None:
        """(Re)start part k from a prompt frame; None when no box can be made."""
        box = self.make_box(k, labels, depth, plane)
        self.parts[k] = box
        self._areas[k].clear()
        self._hist[k].clear()
        area = int(np.count_nonzero(labels == k + 1))
        self._areas[k].append(area)
        self._init_area[k] = area
        self.fresh[k] = self.confident[k] = box is not None
        return box

    def anchor(self, k: int, tracker: LKTracker, depth: np.ndarray | None,
               only_missing: bool = False) -> None:
        """Anchor part k's tracks (all, or those without an anchor) at its current pose."""
        sel = tracker.part == k
        if only_missing:
            sel &= np.isnan(tracker.anchor[:, 0])
        if sel.any() and self.parts[k] is not None:
            tracker.anchor[sel] = self.parts[k].anchor(tracker.points[sel], self.intr,
                                                       self.world_from_camera, depth)

    def refit(self, k: int, labels: np.ndarray, depth: np.ndarray | None,
              keep_extent: bool) -> bool:
        """A fresh box for part k from this frame, turned by the box symmetry closest to its
        current pose (so its orientation carries on). keep_extent: keep the old box size (a
        lost part seen again) or take the fresh one (the part now shows much more of itself
        than when its box was made). False when no box can be made or it is not where the part
        can be (further than max_jump_m)."""
        old = self.parts[k]
        plane = None
        if depth is None:  # monocular: the part's mid-plane through where it was
            centre = old.world_from_part @ np.append((old.lo + old.hi) / 2, 1.0)
            normal = self.world_from_camera[:3, 3] - centre[:3]
            plane = (centre[:3], normal / max(np.linalg.norm(normal), 1e-9))
        fresh = self.make_box(k, labels, depth, plane)
        if fresh is None:
            return False
        c_old = old.world_from_part @ np.append((old.lo + old.hi) / 2, 1.0)
        c_new = fresh.world_from_part @ np.append((fresh.lo + fresh.hi) / 2, 1.0)
        if np.linalg.norm(c_new[:3] - c_old[:3]) > self.cfg.max_jump_m:
            return False  # a wrong region: keep looking
        r_old = old.world_from_part[:3, :3]
        r_new = fresh.world_from_part[:3, :3]
        s = max(_SYMMETRIES, key=lambda m: np.trace(r_old.T @ r_new @ m))
        if not keep_extent:  # fresh [lo, hi] in the turned frame: x_old = s^T x_new
            a, b = s.T @ fresh.lo, s.T @ fresh.hi
            old.lo, old.hi = np.minimum(a, b), np.maximum(a, b)
            self._init_area[k] = int(np.count_nonzero(labels == k + 1))
        old.world_from_part = make_transform(r_new @ s, c_new[:3] - r_new @ s @ (
            (old.lo + old.hi) / 2))
        return True

    def shows_more(self, k: int, labels: np.ndarray) -> bool:
        """Part k now shows ``regrow`` x the area its box was made from (it was partly hidden)."""
        return int(np.count_nonzero(labels == k + 1)) > self.cfg.regrow * self._init_area[k]

    def well_visible(self, k: int, labels: np.ndarray) -> bool:
        """Part k shows at least ``refit_visible`` of its usual area."""
        usual = float(np.median(self._areas[k])) if self._areas[k] else 0.0
        return int(np.count_nonzero(labels == k + 1)) >= self.cfg.refit_visible * usual

    # ------------------------------------------------------------------ per frame

    def outlines(self) -> dict[int, np.ndarray]:
        """Part -> (V, 2) convex hull (pixels) of its box projected at its last pose, for the
        parts whose last pose was measured with quality >= outline_quality."""
        out = {}
        cam_from_world = invert_transform(self.world_from_camera)
        for k, box in enumerate(self.parts):
            if box is None or not self.confident[k]:
                continue
            corners = box_to_corners((box.lo + box.hi) / 2, np.eye(3), box.half)
            cam = transform_points(cam_from_world @ box.world_from_part, corners)
            if np.any(cam[:, 2] < 0.05):
                continue
            px = project_points(self.intr.matrix, cam).astype(np.float32)
            hull = cv2.convexHull(px)
            usual = float(np.median(self._areas[k])) if self._areas[k] else 0.0
            if cv2.contourArea(hull) > self.cfg.outline_max_area * max(usual, 1.0):
                continue  # projects far larger than the part ever shows: not a usable prior
            out[k] = hull.reshape(-1, 2)
        return out

    def measure_all(self, tracker: LKTracker, labels: np.ndarray,
                    depth: np.ndarray | None) -> list[Measurement | None]:
        """Measure every part this frame (module docstring) and remember how it went."""
        meas = [None if box is None else self.measure(k, box, tracker, labels, depth)
                for k, box in enumerate(self.parts)]
        self.fresh = [m is not None for m in meas]
        self.confident = [m is not None and m.quality >= self.cfg.outline_quality for m in meas]
        return meas

    def measure(self, k: int, box: PartBox, tracker: LKTracker, labels: np.ndarray,
                depth: np.ndarray | None) -> Measurement | None:
        """Part k's pose this frame, or None (module docstring). Updates box.world_from_part
        and drops the tracks the fit rejects."""
        c = self.cfg.boxes
        area = int(np.count_nonzero(labels == k + 1))
        if self._areas[k] and area < self.cfg.min_visible * float(np.median(self._areas[k])):
            return None  # a sliver of the part cannot fix its 3D pose: missing, not guessed
        idx = np.flatnonzero((tracker.part == k) & np.isfinite(tracker.anchor[:, 0]))
        anchors = tracker.anchor[idx]
        pix = tracker.points[idx].astype(np.float64)
        pose, q = None, 0.0
        bad = np.zeros(len(tracker.points), bool)
        surface = np.zeros((0, 3))
        if depth is not None:
            z = sample_depth(depth, pix)
            ok = np.isfinite(z)
            obs = transform_points(self.world_from_camera, backproject(self.intr, pix[ok], z[ok]))
            pose, q, inl = box.fit_3d(anchors[ok], obs)
            if pose is not None:
                bad[idx[ok][~inl]] = True
            surface = surface_points(labels == k + 1, depth, self.intr, self.world_from_camera,
                                     c.max_surface, c.erode_px)
            a_in = anchors[ok][inl] if pose is not None else np.zeros((0, 3))
            o_in = obs[inl] if pose is not None else np.zeros((0, 3))
            cam = self.world_from_camera[:3, 3]
            # start from the tracks' pose, then from the last pose (a few tracks can be far
            # off); keep the fit whose box the visible surface matches best
            best: tuple[np.ndarray | None, float] = (None, -1.0)
            for start in ([pose] if pose is not None else []) + [box.world_from_part]:
                if best[1] >= c.good_share:
                    break  # the tracks' start already fits: no second try
                refined, share = box.refine_surface(start, surface, a_in, o_in, cam)
                if refined is not None and share > best[1] + 1e-3:
                    best = (refined, share)
            refined, share = best
            if refined is not None and share >= c.min_share:
                q = share if q == 0.0 else min(q, share)
                pose = refined
            elif len(surface) >= 12:
                pose = None  # the box does not fit the surface the camera sees: not this pose
        if pose is None:
            pose, q, inl = box.fit_pnp(anchors, pix, self.intr, self.world_from_camera)
            if pose is not None:
                bad[idx[~inl]] = True
        if pose is None:
            return None
        mid = np.append((box.lo + box.hi) / 2, 1.0)
        step = float(np.linalg.norm((pose @ mid - box.world_from_part @ mid)[:3]))
        turn = np.degrees(np.arccos(np.clip(
            (np.trace(box.world_from_part[:3, :3].T @ pose[:3, :3]) - 1) / 2, -1.0, 1.0)))
        if self.fresh[k] and (step > self.cfg.max_step_m or turn > self.cfg.max_turn_deg):
            return None  # faster than a hand moves a puppet: a wrong fit, not motion
        self._areas[k].append(area)
        tracker.drop(bad)
        box.world_from_part = pose
        if depth is None:
            self._retriangulate(k, tracker, pose)
        faces = box.observe_faces(surface, self.world_from_camera, pose) if len(surface) else None
        return Measurement(pose, q, faces, len(idx))

    def _retriangulate(self, k: int, tracker: LKTracker, pose: np.ndarray) -> None:
        """Monocular structure refinement: the anchors of the shape prior are only a guess;
        once the part has turned enough over the last frames, each track seen throughout is
        triangulated (linear DLT in the part frame, from its pixels and the part's poses) and
        its anchor moves towards that point if it reprojects within retri_max_px in every
        frame. Alternating this with PnP is block-coordinate bundle adjustment."""
        c = self.cfg
        sel = tracker.part == k
        cam_from_part = invert_transform(self.world_from_camera) @ pose
        hist = self._hist[k]
        hist.append((cam_from_part, tracker.ids[sel].copy(), tracker.points[sel].astype(float)))
        if len(hist) < hist.maxlen:
            return
        r0, r1 = hist[0][0][:3, :3], cam_from_part[:3, :3]
        turned = np.degrees(np.arccos(np.clip((np.trace(r0.T @ r1) - 1) / 2, -1.0, 1.0)))
        if turned < c.retri_min_deg:
            return
        common = hist[0][1]
        for _, ids, _ in hist:
            common = np.intersect1d(common, ids)
        if len(common) < 6:
            return
        proj = np.stack([self.intr.matrix @ t[:3] for t, _, _ in hist])  # (F, 3, 4) P = K [R|t]
        def pick(ids: np.ndarray, p: np.ndarray) -> np.ndarray:  # p rows for `common`, in order
            order = np.argsort(ids)
            return p[order[np.searchsorted(ids[order], common)]]

        pix = np.stack([pick(ids, p) for _, ids, p in hist])  # (F, M, 2)
        # DLT rows per frame: u * P[2] - P[0], v * P[2] - P[1]  -> (M, 2F, 4)
        rows = np.concatenate([pix[..., 0:1] * proj[:, None, 2] - proj[:, None, 0],
                               pix[..., 1:2] * proj[:, None, 2] - proj[:, None, 1]], axis=0)
        rows = np.swapaxes(rows, 0, 1)  # (M, 2F, 4)
        _, _, vt = np.linalg.svd(rows)
        xh = vt[:, -1]  # (M, 4) homogeneous part-frame points
        ok = np.abs(xh[:, 3]) > 1e-9
        pts = xh[:, :3] / np.where(ok, xh[:, 3], 1.0)[:, None]
        cam = np.einsum("fij,mj->fmi", np.stack([t[:3] for t, _, _ in hist]),
                        np.concatenate([pts, np.ones((len(pts), 1))], 1))  # (F, M, 3)
        front = np.all(cam[..., 2] > 0.05, axis=0)
        uv = np.einsum("ij,fmj->fmi", self.intr.matrix, cam)
        err = np.linalg.norm(uv[..., :2] / np.maximum(uv[..., 2:], 1e-9) - pix, axis=-1)
        box = self.parts[k]
        slack = 0.5 * box.half + 0.01
        inside = np.all((pts > box.lo - slack) & (pts < box.hi + slack), axis=1)
        good = ok & front & inside & (err.max(axis=0) < c.retri_max_px)
        if not good.any():
            return
        where = np.flatnonzero(np.isin(tracker.ids, common[good]))
        order = np.searchsorted(common[good], tracker.ids[where])
        tracker.anchor[where] += c.retri_blend * (pts[good][order] - tracker.anchor[where])
        hist.clear()

