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
its box was made, and for a lost part seen well again. With depth, a lost part whose tracks
cannot find it (fewer anchored than Kabsch needs: tracks are anchored only while their part is
measured) is found again by :meth:`PartFitter.relocate`: the surface lock started where its
mask's surface is now, kept when the box fits that surface and its projection explains the
mask.

Monocular, a part whose outline is mostly its own (``outline_min_own`` of it not along another
part or the image border) starts from the box that best explains its mask's outline
(:func:`capture.silhouette.outline_box_hypotheses`: orientation and extents, at the depth where
the mask's centroid ray meets the object's mid-plane, upright prior) and is then held on its
outline each frame by the silhouette lock (:func:`capture.silhouette.refine_silhouette`,
started from the PnP pose; no lock while an unlabelled occluder cuts the mask). Other parts
(a puppet's touching parts hide each other's edges) start from the mask's 2D footprint on the
mid-plane, and PnP alone moves them. Optionally (``redetect_every``) the outline search runs
again now and then and replaces a box it explains clearly better.

Monocular, touching parts are a *puppet* (``articulate``): at the prompt they form a tree from
the part touching most others (:meth:`PartFitter.settle`); that root starts upright, turned to
the heading that its own outline and its limbs' outlines and the face shading of it and its
limbs fit best (:func:`capture.upright.upright_outline_box`; the shading needs the frame's
image), every other part turned like its parent, a limb (an elongated box) then swung without
twist to its mask's direction, each with the centre and extents that fit its outline in that
orientation (:func:`capture.upright.box_fit_at`). Per frame a *standing* part (the root, and a
child that is not a limb: a head) is steered part of the way to its own upright box every
``root_steer_every`` frames (the tracks give the turn from frame to frame, the outline and
shading hold the heading), and held near its prompt height above the ground
(:meth:`PartFitter._hold_height`: its depth along the viewing ray is what PnP gets wrong); a limb
turns with its parent, swung to its mask's direction (neither its outline nor its few tracks
show its turn about its own long axis), and is held near where its parent's frame held it
(:meth:`PartFitter._hold_joints`); their tracks are re-anchored on the moved boxes. A
standing part whose last heading search agreed with its tracked pose (``confirm_deg``) is not
low-confidence until its next search. The puppet model's methods are in
:class:`capture.puppet_model.PuppetModel`.

Monocular, the anchors start on a shape prior (:mod:`capture.lifting`, the relief guess) and
become the part's *structure* (:mod:`capture.sfm`): each frame's PnP pose and tracks are offered
to the part's keyframes; once per frame, one part with a new keyframe gets a bundle adjustment
over its keyframes, which moves the anchors onto the triangulated points, refines the newest
pose and drops tracks that do not fit. Once the keyframes span ``confident_deg`` of rotation
(and again after each further ``rebox_deg``), the part's box is re-made from its structure (the
box whose faces fit the points, :func:`models.geometry.surface_box`) and the part frame moves
onto it (:attr:`PartFitter.rebased`; the caller resets the part's window). Until then the
part's poses rest on the relief guess: :attr:`PartFitter.low_confidence`, quality capped at
``low_quality``. A part with too few tracks for PnP (or whose PnP fails) but a visible mask
is *followed*: its box keeps its orientation and moves with the mask's centroid at its depth
(low confidence) -- a visible part stays tracked. Frames: world metres (+Y up), camera OpenCV;
tracks and anchors as in :mod:`capture.tracking`.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass, field

import cv2
import numpy as np

from capture.boxes import BoxConfig, Measurement, PartBox, surface_points
from capture.lifting import backproject, base_pixel, pixels_to_rays, ray_ground_depth, sample_depth
from capture.puppet_model import PuppetModel
from capture.sfm import PartStructure, SfmConfig
from capture.silhouette import (
    CoverMap,
    OutlineInitConfig,
    SilhouetteConfig,
    better_outline_box,
    outline_box_hypotheses,
    outline_points,
    refine_silhouette,
    usable_outline,
)
from capture.tracking import LKTracker
from capture.types import CameraIntrinsics
from capture.upright import UprightConfig
from models.geometry import (
    box_symmetries,
    box_to_corners,
    invert_transform,
    make_transform,
    pca_box,
    project_points,
    surface_box,
    transform_points,
)

_SYMMETRIES = box_symmetries()


_COORDS: dict[tuple[int, int], tuple[np.ndarray, np.ndarray]] = {}  # image shape -> x, y


def label_stats(labels: np.ndarray, n_parts: int) -> tuple[np.ndarray, np.ndarray]:
    """Pixel count (K,) and centroid (K, 2) px of every part of a label image (H, W) uint8
    (label k + 1 = part k), in one pass (NaN centroids for empty parts)."""
    if labels.shape not in _COORDS:
        if len(_COORDS) > 4:
            _COORDS.clear()
        ys, xs = np.mgrid[0:labels.shape[0], 0:labels.shape[1]]
        _COORDS[labels.shape] = (xs.ravel().astype(np.float64), ys.ravel().astype(np.float64))
    xs, ys = _COORDS[labels.shape]
    flat = labels.ravel()
    n = np.bincount(flat, minlength=n_parts + 1)[1:n_parts + 1].astype(np.float64)
    cx = np.bincount(flat, weights=xs, minlength=n_parts + 1)[1:n_parts + 1]
    cy = np.bincount(flat, weights=ys, minlength=n_parts + 1)[1:n_parts + 1]
    with np.errstate(invalid="ignore", divide="ignore"):
        return n, np.stack([cx / n, cy / n], axis=1)


@dataclass
class FitConfig:
    """Defaults, with the reason for each value."""

    min_visible: float = 0.25  # mask area below this x the part's recent median: missing
    usual_cap: float = 2.0  # monocular: that median counted at most this x the area its box was
    # made from (a mask that leaked onto a hand for a while, 3-4x its prompt area, made the
    # teddy's arm_r at 0.5-0.8x its prompt area "a sliver": missing 15 frames, frames 125-139)
    regrow: float = 2.0  # mask area above this x the area its box was made from: a fresh box
    refit_visible: float = 0.6  # a lost part gets a fresh box once this much of it shows
    max_jump_m: float = 0.15  # a part found again further than this from where it was: wrong
    jump_grow_m: float = 0.05  # monocular: ... plus this per frame it has been missing (its box
    # stays where it was lost while the toy moves on: a head lost at 3 cm/frame was 0.15-0.2 m
    # from its box 2 frames later and never found again; teddy frames 75-89)
    max_jump_cap_m: float = 0.45  # ... up to this
    # RGB-D: a lost part whose tracks cannot find it (too few anchored) is looked for by the
    # surface lock started at its visible surface, in its last orientation and along the
    # surface's principal axes (matched by length: the part may have turned while lost; the
    # demo's arms and legs were lost for seconds in view), up to max_jump_m + jump_grow_m per
    # missing frame from where it was lost; found when at least this share of its surface
    # points lie on the box
    relocate_share: float = 0.8
    # ... and when its box, projected there, explains the mask: this share of the mask inside
    # it, and this share of it on the object (any part's mask: a hidden share lies behind
    # another part); a box locked in a wrong orientation (an arm's flat face fits turned by
    # 40 deg) sticks out into the background
    relocate_inside: float = 0.6
    relocate_on_object: float = 0.85
    relocate_visible: float = 0.5  # ... its mask at least this x its usual area (smaller: a
    # leak or a sliver of another part's colour while it was hidden; of the locks on masks
    # under half their usual area, 10 of 19 were 15-47 deg off)
    max_step_m: float = 0.05  # a pose moving its box further in one frame is rejected
    max_turn_deg: float = 25.0  # likewise a pose turning further in one frame
    outline_quality: float = 0.6  # pose quality for its box outline to guide segmentation
    outline_max_area: float = 2.5  # ... and its outline at most this x the part's usual area
    assumed_distance_m: float = 1.0  # monocular: object distance when its ray misses the ground
    sfm: SfmConfig = field(default_factory=SfmConfig)  # monocular structure from motion
    # monocular silhouette lock (capture.silhouette) of the parts whose box was fitted to their
    # outline (outline_init); None = off. From the prompt's mid-plane box (up to 48 deg off) it
    # locked a wrong box; from the outline's box it holds it (box1 walk: 27 -> 3.4 deg). The
    # tracks get a tenth of the weight: they slide 1-1.5 px in a second and pulled the head of
    # humanoid6 from 2 to 30 deg at 0.35 (the outline alone holds it at 2-5 deg)
    silhouette: SilhouetteConfig | None = field(
        default_factory=lambda: SilhouetteConfig(track_weight=0.1, iters=6))
    # monocular starting box from the mask's outline (capture.silhouette.outline_box_hypotheses:
    # the box orientation and extents whose projection fits the outline, upright prior); None
    # = the mask's 2D PCA footprint on the mid-plane (PartBox.from_mask)
    outline_init: OutlineInitConfig | None = field(default_factory=OutlineInitConfig)
    # monocular re-detection: every this many frames (one part per frame at most) the outline
    # search runs again on a measured part's mask; a box explaining the outline better than
    # the tracked one by redetect_margin_px (and turned at least outline_init.distinct_deg
    # from it) replaces it (the part frame is re-based, its tracks re-anchored). 0 = off
    redetect_every: int = 0
    # the outline start and lock only for a part whose outline is at least this share its own
    # (not along another part): a puppet's touching parts hide each other's edges, and a box
    # fitted to what is left is wrong (upper4/humanoid6 walk: rotation 29/38 -> 50/37 deg with
    # the lock on every part); such parts keep the mid-plane box and PnP
    outline_min_own: float = 0.9
    # monocular puppet model (settle, _articulate): touching parts form a tree from the part
    # touching most others (the torso); the root starts upright, turned to its outline, the
    # other parts start turned like their parent; an elongated part (a limb: its longest half
    # extent limb_ratio x the others) turns with its parent each frame, swung at its joint to
    # its mask's direction (no twist about its own axis, which neither its outline nor its few
    # tracks show)
    articulate: bool = True
    limb_ratio: float = 1.6  # ... a box this elongated is a limb
    limb_mask_ratio: float = 1.6  # ... and its mask must be this elongated to show its direction
    join_limbs: bool = True  # the root's heading from its limbs' outlines too
    # a child part that is not a limb (a head) stands too: it is steered to its own upright
    # heading like the root (upper4 walk/fast/late/slow mono 13.8/15.8/12.1/6.7 -> 10.8/12.9/
    # 7.6/6.5 deg); it starts turned like its parent (started at its own upright box, the
    # cube-like head of upper4 slow took its mirror heading: 6.3 -> 15.0 deg)
    stand_children: bool = True
    root_steer: float = 0.5  # a standing part turns this share towards its upright box
    root_steer_max_deg: float = 30.0  # ... when that is at most this far
    # a standing part whose tracked pose its last heading search (outline and shading: an
    # independent measurement) found within this is not resting on the relief guess alone:
    # not low-confidence until its next search
    confirm_deg: float = 8.0
    # ... each standing part every this many frames, staggered (the i-th on frames i, i +
    # every, ..): its outline and shading search costs ~5-15 ms (a root with 4 limbs). bench/
    # capture_stages.py mono humanoid6 boxes stage p50 / p95 ms, interleaved, load 3: before
    # the shading 13.8-14.6 / 17-19; every 3: 17.4-18.9 / 31-35; every 5: 13.9-14.9 / 27-28
    root_steer_every: int = 5
    # the root's heading: outline and face shading (capture.upright; its shading needs the
    # image: settle / measure_all given one)
    upright: UprightConfig = field(default_factory=UprightConfig)
    contact_min_px: int = 6  # mask pixels of two parts this close (3 px) make them neighbours
    # a standing part (root, head) keeps its prompt height above the ground within
    # height_slack_m: per frame it slides this share of the way along its ray (_hold_height)
    hold_height: float = 0.5
    height_slack_m: float = 0.03
    height_max_m: float = 0.3  # ... by at most this (further: not this part's height error)
    # a child (limb) stays within joint_slack_m of where its parent's frame held its centre at
    # the prompt, sliding this share along its ray per frame (_hold_joints); a swinging leg's
    # centre moves ~2 cm, a waving arm's ~6 cm
    hold_joint: float = 0.5
    joint_slack_m: float = 0.04
    redetect_margin_px: float = 0.3
    redetect_size: float = 1.6  # ... and with each sorted half extent within this factor
    retri_frames: int = 8  # monocular: frames of poses and pixels kept to re-triangulate anchors
    retri_min_deg: float = 3.0  # ... once the part turned this much over them (parallax)
    retri_max_px: float = 1.5  # a re-triangulated anchor must reproject this well everywhere
    retri_blend: float = 1.0  # step from the old anchor towards the triangulated one
    use_sfm: bool = False  # monocular: bundle-adjust the anchors over the keyframes (else the
    # per-track re-triangulation above). Off: on
    # the synthetic eval the tracks slide 1-1.5 px within a second, and the adjusted
    # structure (3-4 mm off on a 3 cm part) made poses worse than the silhouette lock alone
    # (box1 walk from the true box: 11-17 deg against 4-10 deg)
    lock_fit_px: float = 1.5  # a lock whose outline is further off than this is a guess
    lock_min_area: float = 0.85  # no lock while the mask shows less than this x its usual area
    rebox_min_points: int = 10  # structure points (seen in >= 2 keyframes) to re-make a box
    rebox_deg: float = 15.0  # re-make it again once the keyframes span this much more rotation
    sfm_until_boxed: bool = False  # adjust only until the box is made from the structure
    lock_after_box: bool = False  # silhouette lock only once the box rests on the structure
    adjacency_slack_m: float = 0.03  # mono: parts further apart than touching + this: re-depth
    anchor_min_points: int = 12  # ... towards the nearest part tracked by at least this many
    rebox_margin_px: float = 4.0  # tracks keep off the mask border: the box reaches this further
    low_quality: float = 0.3  # quality cap of a pose resting on the relief guess or the mask
    follow_min_px: int = 30  # mask pixels needed to follow a part without PnP
    boxes: BoxConfig = field(default_factory=BoxConfig)


class PartFitter(PuppetModel):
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
        self.structure: list[PartStructure] = []  # per part (monocular): keyframes, BA
        self._boxed_span: list[float] = []  # per part: keyframe span when its box was re-made
        self._pending: dict[int, int] = {}  # part -> frame of its newest unadjusted keyframe
        self.frame_no = 0
        self._mask_offset: dict[int, np.ndarray] = {}  # part -> box centre px - mask centroid
        self._lock_ok: dict[int, bool] = {}  # part -> its last silhouette lock fitted
        self._stats: tuple[np.ndarray, np.ndarray] | None = None  # this frame's label_stats
        self._detected: list[int] = []  # per part: frame of its last outline search
        self._outlined: list[bool] = []  # per part: its box was fitted to its outline
        self._from_outline = False  # the last make_box fitted the outline
        self.redetected: list[bool] = []  # per part: box replaced by re-detection this frame
        self.fresh: list[bool] = []  # per part: pose measured in the last frame
        self.confident: list[bool] = []  # ... with quality >= outline_quality
        self.low_confidence: list[bool] = []  # ... resting on the relief guess or the mask only
        self.rebased: list[bool] = []  # part frame moved onto a box re-made this frame
        self.parent: list[int] = []  # per part (monocular puppet): its parent part, -1 a root
        self._rel: dict[int, np.ndarray] = {}  # part -> (3, 3) its rotation in its parent's
        self._height: dict[int, float] = {}  # standing part -> its box centre's height (world Y)
        self._agreed: dict[int, int] = {}  # standing part -> frame its heading search agreed
        self._joint: dict[int, np.ndarray] = {}  # child -> (3,) its box centre, parent frame
        self._seen: dict[int, int] = {}  # part -> frame_no of its last measurement

    def add_part(self) -> None:
        self.parts.append(None)
        self._areas.append(deque(maxlen=30))
        self._init_area.append(0)
        self._hist.append(deque(maxlen=self.cfg.retri_frames))
        self.structure.append(PartStructure(self.cfg.sfm))
        self._boxed_span.append(0.0)
        self.fresh.append(False)
        self.confident.append(False)
        self.low_confidence.append(False)
        self.rebased.append(False)
        self._detected.append(self.frame_no)
        self._outlined.append(False)
        self.redetected.append(False)
        self.parent.append(-1)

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
        self._from_outline = False
        if depth is not None:
            box = PartBox.from_depth(mask, depth, self.intr, self.world_from_camera,
                                     self.cfg.boxes)
            if box is not None:
                return box
        if plane is None:
            plane = self.mid_plane(labels)
        if self.cfg.outline_init is not None:
            box = self._box_from_outline(mask, labels, plane)
            if box is not None:
                self._from_outline = True
                return box
        return PartBox.from_mask(mask, plane[0], plane[1], self.intr, self.world_from_camera,
                                 self.cfg.boxes)

    def _own_share(self, mask: np.ndarray, labels: np.ndarray) -> float:
        """Share of the part's outline that is its own edge (not along another part or the
        image border: :func:`capture.silhouette.usable_outline`)."""
        lock = self.cfg.silhouette or SilhouetteConfig()
        _, own = usable_outline(mask, (labels > 0) & ~mask, 4 * lock.outline_points,
                                lock.contact_px)
        return float(own.mean()) if len(own) else 0.0

    def _box_from_outline(self, mask: np.ndarray, labels: np.ndarray,
                          plane: tuple[np.ndarray, np.ndarray]) -> PartBox | None:
        """Monocular: the box whose projection best fits the mask's outline
        (:func:`capture.silhouette.outline_box_hypotheses`), its centre at the depth where the
        mask centroid's ray meets the mid-plane; None when the outline is too short or the ray
        misses the plane."""
        n, centroid = label_stats(mask.astype(np.uint8), 1)
        if (n[0] < self.cfg.follow_min_px
                or self._own_share(mask, labels) < self.cfg.outline_min_own):
            return None
        ray = self.world_from_camera[:3, :3] @ pixels_to_rays(self.intr, centroid[0])[0]
        origin = self.world_from_camera[:3, 3]
        denom = float(ray @ plane[1])
        if abs(denom) < 1e-6:
            return None
        z = float((plane[0] - origin) @ plane[1]) / denom  # rays have camera z = 1: s = depth
        if z <= 0.05:
            return None
        cam_from_world = invert_transform(self.world_from_camera)
        hyps = outline_box_hypotheses(self.intr.matrix, mask, z,
                                      cam_from_world[:3, :3] @ np.array([0.0, 1.0, 0.0]),
                                      self.cfg.outline_init, (labels > 0) & ~mask,
                                      self.cfg.silhouette)
        if not hyps:
            return None
        cam_from_part, half, _, flat = hyps[0]
        if flat:
            return None  # the outline shows two of its axes only: it cannot tell the third
        return PartBox(self.world_from_camera @ cam_from_part, -half, half, self.cfg.boxes)

    def start(self, k: int, labels: np.ndarray, depth: np.ndarray | None,
              plane: tuple[np.ndarray, np.ndarray] | None) -> PartBox | None:
        """(Re)start part k from a prompt frame; None when no box can be made."""
        box = self.make_box(k, labels, depth, plane)
        self.parts[k] = box
        self._outlined[k] = self._from_outline
        self._areas[k].clear()
        self._hist[k].clear()
        self.structure[k].reset()
        self._boxed_span[k] = 0.0
        self._pending.pop(k, None)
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
        if not only_missing:  # all tracks anew (prompt, resampling): their views start over
            self.structure[k].reset()
            self._pending.pop(k, None)
        if sel.any() and self.parts[k] is not None:
            tracker.anchor[sel] = self.parts[k].anchor(tracker.points[sel], self.intr,
                                                       self.world_from_camera, depth)
            if depth is None and only_missing:
                self._anchor_on_structure(k, tracker, np.flatnonzero(sel))

    def _anchor_on_structure(self, k: int, tracker: LKTracker, new: np.ndarray) -> None:
        """Monocular: a new track's relief guess from the part's triangulated points rather
        than the box's ellipsoid: its ray at the median camera depth of the 3 triangulated
        tracks nearest in the image (same scale as the structure, no drift to the prior)."""
        solid = self.structure[k].solid
        if not solid or not len(new):
            return
        have = np.flatnonzero((tracker.part == k) & np.isin(tracker.ids, list(solid))
                              & np.isfinite(tracker.anchor[:, 0]))
        if len(have) < 3:
            return
        cam_from_part = invert_transform(self.world_from_camera) @ self.parts[k].world_from_part
        z = transform_points(cam_from_part, tracker.anchor[have])[:, 2]
        d = np.linalg.norm(tracker.points[new, None].astype(np.float64)
                           - tracker.points[None, have], axis=2)  # (N, H) px
        near = np.argsort(d, axis=1)[:, :3]
        depth = np.median(z[near], axis=1)
        cam = pixels_to_rays(self.intr, tracker.points[new]) * depth[:, None]
        tracker.anchor[new] = transform_points(invert_transform(cam_from_part), cam)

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
        outlined = self._from_outline
        c_old = old.world_from_part @ np.append((old.lo + old.hi) / 2, 1.0)
        c_new = fresh.world_from_part @ np.append((fresh.lo + fresh.hi) / 2, 1.0)
        # monocular, it may have moved on while it was missing
        jump = self.cfg.max_jump_m if depth is not None else self._max_jump(k)
        if np.linalg.norm(c_new[:3] - c_old[:3]) > jump:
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
        self.structure[k].reset()  # its keyframes' poses were in the old part frame
        self._pending.pop(k, None)
        self._outlined[k] = outlined
        return True

    def missing_frames(self, k: int) -> int:
        """Frames (processed) since part k was last measured, this one not counted."""
        return max(self.frame_no - self._seen.get(k, self.frame_no) - 1, 0)

    def _max_jump(self, k: int) -> float:
        """How far from its box part k may be found again: ``max_jump_m``, plus ``jump_grow_m``
        per frame it has been missing, up to ``max_jump_cap_m``."""
        gap = self.missing_frames(k)
        jump = self.cfg.max_jump_m
        return min(jump + self.cfg.jump_grow_m * gap, max(self.cfg.max_jump_cap_m, jump))

    def relocate(self, k: int, labels: np.ndarray, depth: np.ndarray) -> float | None:
        """RGB-D: find lost part k again from this frame's surface (FitConfig.relocate_share):
        its box, in its last orientation and along the principal axes of its mask's surface
        points (its longest axis on their longest, ...), moved so that it stands
        behind the centroid of its mask's surface points (by a half and a whole of its extent
        along the ray), is locked onto them; the lock whose
        box explains the view best is kept (``relocate_*``). Sets its pose and returns the
        share of surface points on the box, or None (not found: too little of it shows, no lock
        that explains the view, or further than it can have gone)."""
        box = self.parts[k]
        c = self.cfg.boxes
        mask = labels == k + 1
        usual = float(np.median(self._areas[k])) if self._areas[k] else 0.0
        if np.count_nonzero(mask) < self.cfg.relocate_visible * usual:
            return None
        surface = surface_points(mask, depth, self.intr, self.world_from_camera,
                                 c.max_surface, c.erode_px)
        if len(surface) < 12:
            return None
        cam = self.world_from_camera[:3, 3]
        centroid = surface.mean(axis=0)
        ray = centroid - cam
        ray /= max(float(np.linalg.norm(ray)), 1e-9)
        r_old = box.world_from_part[:3, :3]
        mid, half = (box.lo + box.hi) / 2, (box.hi - box.lo) / 2
        # the surface's principal axes, matched to the box's by length (then by the last
        # orientation): the box's longest along the surface's longest, ...
        _, r_new, h_new = pca_box(surface)
        h_new, h_old = np.maximum(h_new, 1e-3), np.maximum(half, 1e-3)
        starts = [r_old, r_new @ min(_SYMMETRIES, key=lambda m: (
            float(np.abs(np.log(h_old / np.abs(m.T @ h_new))).sum()),
            -float(np.trace(r_old.T @ r_new @ m))))]
        old_c = box.world_from_part @ np.append(mid, 1.0)
        none = np.zeros((0, 3))
        best: tuple[float, np.ndarray | None, float] = (-1.0, None, 0.0)
        for r, behind in [(r, f * float(np.abs(r.T @ ray) @ half)) for r in starts
                          for f in (0.5, 1.0)]:  # centre behind the seen faces: how far
            # depends on how the box faces the camera (its support along the ray: face-on)
            pose, share = box.refine_surface(make_transform(r, centroid + behind * ray - r @ mid),
                                             surface, none, none, cam)
            if pose is None or share < self.cfg.relocate_share:
                continue
            if np.linalg.norm((pose @ np.append(mid, 1.0) - old_c)[:3]) > self._max_jump(k):
                continue
            inside, on_object = self._explains(k, pose, labels)
            if inside < self.cfg.relocate_inside or on_object < self.cfg.relocate_on_object:
                continue
            if share * on_object > best[0]:
                best = (share * on_object, pose, share)
        if best[1] is None:
            return None
        box.world_from_part = best[1]
        self.structure[k].reset()
        self._pending.pop(k, None)
        self._seen[k] = self.frame_no
        return best[2]

    def _explains(self, k: int, pose: np.ndarray, labels: np.ndarray) -> tuple[float, float]:
        """Part k's box at pose (world_from_part) projected into labels (H, W): (share of its
        mask inside the projection, share of the projection on the object (labels > 0))."""
        box = self.parts[k]
        corners = box_to_corners((box.lo + box.hi) / 2, np.eye(3), box.half)
        cam = transform_points(invert_transform(self.world_from_camera) @ pose, corners)
        if np.any(cam[:, 2] < 0.05):
            return 0.0, 0.0
        hull = cv2.convexHull(project_points(self.intr.matrix, cam).astype(np.float32))
        x, y, w, h = cv2.boundingRect(hull)
        x0, y0 = max(x, 0), max(y, 0)
        x1, y1 = min(x + w, labels.shape[1]), min(y + h, labels.shape[0])
        if x1 <= x0 or y1 <= y0:
            return 0.0, 0.0
        poly = np.zeros((y1 - y0, x1 - x0), np.uint8)
        cv2.fillConvexPoly(poly, np.round(hull.reshape(-1, 2) - (x0, y0)).astype(np.int32), 1)
        sub = labels[y0:y1, x0:x1]
        n_poly = max(int(np.count_nonzero(poly)), 1)
        own = int(self._stats[0][k]) if self._stats is not None else int(
            np.count_nonzero(labels == k + 1))
        inside = np.count_nonzero((sub == k + 1) & (poly > 0)) / max(own, 1)
        return float(inside), float(np.count_nonzero((sub > 0) & (poly > 0)) / n_poly)

    def shows_more(self, k: int, labels: np.ndarray) -> bool:
        """Part k now shows ``regrow`` x the area its box was made from (it was partly hidden)."""
        return int(np.count_nonzero(labels == k + 1)) > self.cfg.regrow * self._init_area[k]

    def _usual_area(self, k: int, mono: bool) -> float:
        """Part k's usual mask area (px): the median of its recent measured areas; monocular,
        at most ``usual_cap`` x the area its box was made from (0 before any)."""
        usual = float(np.median(self._areas[k])) if self._areas[k] else 0.0
        if mono and self._init_area[k] > 0:
            usual = min(usual, self.cfg.usual_cap * self._init_area[k])
        return usual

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

    def measure_all(self, tracker: LKTracker, labels: np.ndarray, depth: np.ndarray | None,
                    image: np.ndarray | None = None) -> list[Measurement | None]:
        """Measure every part this frame (module docstring) and remember how it went.
        image: this frame (H, W, 3) uint8, for the monocular puppet root's face shading."""
        self.frame_no += 1
        self._stats = label_stats(labels, len(self.parts))
        self.rebased = [False] * len(self.parts)
        self.low_confidence = [False] * len(self.parts)
        meas = [None if box is None else self.measure(k, box, tracker, labels, depth)
                for k, box in enumerate(self.parts)]
        if depth is None:
            for k, box in enumerate(self.parts):
                if box is not None and meas[k] is None:
                    meas[k] = self._follow(k, box, tracker, labels)
            if self.cfg.sfm_until_boxed:  # boxed parts keep their structure: no more views
                for k in [k for k in self._pending if self._boxed_span[k] > 0]:
                    del self._pending[k]
            if self.cfg.articulate:
                if self.cfg.root_steer > 0:
                    self._steer_root(tracker, labels, meas, image)
                self._articulate(tracker, labels, meas)
                if self.cfg.hold_height > 0:
                    self._hold_height(tracker, meas)
                if self.cfg.hold_joint > 0:
                    self._hold_joints(tracker, meas)
            self._keep_together(meas)
            self.redetected = [False] * len(self.parts)
            if self.cfg.redetect_every and self.cfg.outline_init is not None:
                self._redetect(tracker, labels, meas)
            if self._pending and self.cfg.use_sfm:  # one adjustment per frame: the oldest
                k = min(self._pending, key=self._pending.__getitem__)
                del self._pending[k]
                if meas[k] is not None:
                    meas[k] = self._adjust(k, tracker, meas[k])
            for k, m in enumerate(meas):
                if m is None or self.parts[k] is None:
                    continue
                if m.n_points:
                    self._remember_offset(k, labels)
                locked = (self.cfg.silhouette is None or not self._outlined[k]
                          or self._lock_ok.get(k, False))
                agreed = (self.frame_no - self._agreed.get(k, -10**9)
                          < max(self.cfg.root_steer_every, 1))
                if (not (self.structure[k].confident or self._boxed_span[k] > 0 or agreed)
                        or m.n_points == 0 or not locked):
                    self.low_confidence[k] = True
                    m.quality = min(m.quality, self.cfg.low_quality)
        for k, m in enumerate(meas):
            if m is not None:
                self._seen[k] = self.frame_no
        # a followed part's pose is stale: its next PnP pose is not gated against it
        self.fresh = [m is not None and m.n_points > 0 for m in meas]
        self.confident = [m is not None and m.quality >= self.cfg.outline_quality for m in meas]
        self._stats = None  # this frame's only
        return meas

    def measure(self, k: int, box: PartBox, tracker: LKTracker, labels: np.ndarray,
                depth: np.ndarray | None) -> Measurement | None:
        """Part k's pose this frame, or None (module docstring). Updates box.world_from_part
        and drops the tracks the fit rejects."""
        c = self.cfg.boxes
        area = (int(self._stats[0][k]) if self._stats is not None and k < len(self._stats[0])
                else int(np.count_nonzero(labels == k + 1)))
        if self._areas[k] and area < self.cfg.min_visible * self._usual_area(k, depth is None):
            return None  # a sliver of the part cannot fix its 3D pose: missing, not guessed
        idx = np.flatnonzero((tracker.part == k) & np.isfinite(tracker.anchor[:, 0]))
        anchors = tracker.anchor[idx]
        pix = tracker.points[idx].astype(np.float64)
        pose, q = None, 0.0
        faces_mono = None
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
        if depth is None and self.cfg.silhouette is not None and self._outlined[k] and (
                not self.cfg.lock_after_box or self._boxed_span[k] > 0):
            locked = self._lock(k, box, labels, pose, anchors[~bad[idx]], pix[~bad[idx]])
            self._lock_ok[k] = False
            if locked is not None:
                pose, faces_mono, fit_px = locked
                self._lock_ok[k] = fit_px <= self.cfg.lock_fit_px
                q = max(q, 0.5 if self._lock_ok[k] else 0.2)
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
            self._observe(k, tracker, pose)
            if not self.cfg.use_sfm or (self.cfg.sfm_until_boxed and self._boxed_span[k] > 0):
                self._retriangulate(k, tracker, pose)
        faces = box.observe_faces(surface, self.world_from_camera, pose) if len(surface) else None
        if faces_mono is not None:  # the window keeps the median of these extents
            faces = faces_mono
        return Measurement(pose, q, faces, len(idx))

    def _lock(self, k: int, box: PartBox, labels: np.ndarray, pose: np.ndarray | None,
              anchors: np.ndarray, pixels: np.ndarray
              ) -> tuple[np.ndarray, np.ndarray, float] | None:
        """Monocular silhouette lock of part k (:mod:`capture.silhouette`) from the PnP pose
        (or the last pose): (world_from_part, observed faces (6,) of the refined extent,
        median outline distance px) or None when the outline is too short."""
        c = self.cfg.silhouette
        mask = labels == k + 1
        usual = float(np.median(self._areas[k])) if self._areas[k] else 0.0
        if np.count_nonzero(mask) < self.cfg.lock_min_area * usual:
            return None  # something unlabelled (a hand) cuts its outline: no lock this frame
        if c.own_edges:
            outline, own = usable_outline(mask, (labels > 0) & ~mask, c.outline_points,
                                          c.contact_px)
            if own.mean() < self.cfg.outline_min_own:
                return None  # too little of its outline is its own: no lock this frame
            outline = outline[own]
        else:
            outline = outline_points(mask, c.outline_points)
        if len(outline) < c.min_outline:
            return None
        cam_from_world = invert_transform(self.world_from_camera)
        start = cam_from_world @ (pose if pose is not None else box.world_from_part)
        cover = CoverMap(labels > 0, mask) if c.cover_weight > 0 else None
        cam, lo, hi, fit_px = refine_silhouette(self.intr.matrix, start, box.lo, box.hi,
                                                outline, anchors, pixels, c,
                                                extent=c.learn_extent, cover=cover)
        if c.learn_extent:  # an axis the view looks along can grow unseen: keep proportions
            mid, half = (lo + hi) / 2, (hi - lo) / 2
            middle = float(np.sort(half)[1])
            half = np.clip(half, c.min_aspect * middle, c.max_aspect * middle)
            lo, hi = mid - half, mid + half
        faces = np.stack([lo, hi], axis=1).ravel() if c.learn_extent else None  # (-x, +x, ..)
        return self.world_from_camera @ cam, faces, fit_px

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

    # ------------------------------------------------------------------ monocular structure

    def _observe(self, k: int, tracker: LKTracker, pose: np.ndarray) -> None:
        """Offer part k's pose (world_from_part) and tracks to its structure (module
        docstring); a new keyframe queues an adjustment."""
        sel = (tracker.part == k) & np.isfinite(tracker.anchor[:, 0])
        s = self.structure[k]
        s.remember_priors(tracker.ids[sel], tracker.anchor[sel])
        cam_from_part = invert_transform(self.world_from_camera) @ pose
        if s.observe(self.frame_no, cam_from_part, tracker.ids[sel],
                     tracker.points[sel].astype(np.float64)):
            self._pending.setdefault(k, self.frame_no)

    def _adjust(self, k: int, tracker: LKTracker, meas: Measurement) -> Measurement:
        """Bundle-adjust part k's keyframes; move its anchors onto the structure, drop tracks
        that do not fit it, take the refined pose when the newest keyframe is this frame, and
        re-make its box from the structure when the views have spread enough."""
        s = self.structure[k]
        sel = np.flatnonzero((tracker.part == k) & np.isfinite(tracker.anchor[:, 0]))
        out = s.adjust(self.intr.matrix, tracker.ids[sel], tracker.anchor[sel])
        if out is None:
            return meas
        anchors, outlier, newest = out
        tracker.anchor[sel] = anchors
        box = self.parts[k]
        if s.keyframes[-1].frame == self.frame_no:
            box.world_from_part = self.world_from_camera @ newest
            meas = Measurement(box.world_from_part, meas.quality, meas.faces, meas.n_points)
        counts = np.zeros(len(sel), int)
        for kf in s.keyframes:
            counts += np.isin(tracker.ids[sel], kf.ids)
        solid = (counts >= 2) & ~outlier
        span = s.span_deg()
        if (span >= self.cfg.sfm.confident_deg and solid.sum() >= self.cfg.rebox_min_points
                and (self._boxed_span[k] == 0.0
                     or span >= self._boxed_span[k] + self.cfg.rebox_deg)):
            if self._rebox(k, tracker, anchors[solid], newest):
                self._boxed_span[k] = span
                meas = Measurement(box.world_from_part, meas.quality, meas.faces, meas.n_points)
        bad = np.zeros(len(tracker.points), bool)
        bad[sel[outlier]] = True
        if bad.any() and (~bad[sel]).sum() >= self.cfg.boxes.min_points_pnp:
            tracker.drop(bad)
        return meas

    def _rebox(self, k: int, tracker: LKTracker, points: np.ndarray,
               camera_from_part: np.ndarray) -> bool:
        """Re-make part k's box from its structure points (P, 3) part frame: the box whose
        faces fit them (:func:`models.geometry.surface_box`), reaching ``rebox_margin_px``
        past the points (tracks keep off the mask border) and completed behind the visible
        surface by the thickness prior; the part frame moves onto the new box (anchors,
        keyframes and pose re-expressed). False when the points span no usable box."""
        box = self.parts[k]
        center, axes, half = surface_box(points)
        depth_m = float(np.median(transform_points(camera_from_part, points)[:, 2]))
        margin = self.cfg.rebox_margin_px * depth_m / self.intr.fx
        half = half + margin
        if half[1] < 0.004:
            return False  # a line of points: no box
        cam = transform_points(invert_transform(camera_from_part), np.zeros((1, 3)))[0]
        fresh = PartBox._completed(center, axes, half, cam, self.cfg.boxes)
        part_from_new = fresh.world_from_part  # the new box frame in the old part frame
        new_from_part = invert_transform(part_from_new)
        box.world_from_part = box.world_from_part @ part_from_new
        box.lo, box.hi = fresh.lo, fresh.hi
        sel = tracker.part == k
        tracker.anchor[sel] = transform_points(new_from_part, tracker.anchor[sel])
        self.structure[k].transform(new_from_part)
        self.rebased[k] = True
        return True

    def _redetect(self, tracker: LKTracker, labels: np.ndarray,
                  meas: list[Measurement | None]) -> None:
        """Monocular re-detection (``redetect_every``): the measured part searched longest ago
        gets a fresh outline search at its current depth; a clearly better box replaces its
        box (orientation, extent, position), its tracks are re-anchored on it and its part
        frame re-based (:attr:`rebased`; the caller resets its window)."""
        due = [k for k, m in enumerate(meas) if m is not None and self.parts[k] is not None
               and self.frame_no - self._detected[k] >= self.cfg.redetect_every]
        if not due:
            return
        k = min(due, key=self._detected.__getitem__)
        self._detected[k] = self.frame_no
        box = self.parts[k]
        c = self.cfg.outline_init
        mask = labels == k + 1
        cam_from_world = invert_transform(self.world_from_camera)
        cam_from_part = cam_from_world @ box.world_from_part
        up = cam_from_world[:3, :3] @ np.array([0.0, 1.0, 0.0])
        got = better_outline_box(self.intr.matrix, mask, cam_from_part, box.lo, box.hi, up, c,
                                 self.cfg.redetect_margin_px, (labels > 0) & ~mask,
                                 self.cfg.silhouette)
        if got is None:
            return
        pose, half = got
        r_old = cam_from_part[:3, :3]
        ratio = np.sort(half) / np.maximum(np.sort(box.half), 1e-4)
        if np.any(ratio > self.cfg.redetect_size) or np.any(ratio < 1 / self.cfg.redetect_size):
            return  # not the same box (an axis along the view, or a partial mask)
        # the new box turned by the symmetry closest to the old frame (orientation carries on)
        s = max(_SYMMETRIES, key=lambda m: np.trace(r_old.T @ pose[:3, :3] @ m))
        half_s = np.abs(s.T @ half)
        box.world_from_part = self.world_from_camera @ make_transform(pose[:3, :3] @ s,
                                                                      pose[:3, 3])
        box.lo, box.hi = -half_s, half_s
        self.anchor(k, tracker, None)
        self.structure[k].reset()
        self._pending.pop(k, None)
        self._hist[k].clear()
        self.rebased[k] = self.redetected[k] = self._outlined[k] = True
        m = meas[k]
        meas[k] = Measurement(box.world_from_part, min(m.quality, self.cfg.low_quality), None,
                              m.n_points)

    def _keep_together(self, meas: list[Measurement | None]) -> None:
        """Monocular adjacency: a puppet's parts touch. Depth along its viewing ray is what a
        part's pose from few tracks gets wrong; a measured part whose box centre is further
        from every well-tracked part (>= anchor_min_points tracks) than the two could be
        when touching (sum of their largest half extents + adjacency_slack_m) slides along
        its ray to the point nearest the closest such part (its image stays where it is).
        Such a pose counts as low-confidence (no tracks: ``n_points`` 0)."""
        centres = {}
        for k, (m, box) in enumerate(zip(meas, self.parts, strict=True)):
            if m is not None and box is not None:
                centres[k] = (m.pose @ np.append((box.lo + box.hi) / 2, 1.0))[:3]
        refs = [k for k in centres if meas[k].n_points >= self.cfg.anchor_min_points]
        cam = self.world_from_camera[:3, 3]
        for k, c in centres.items():
            if k in refs or not refs:
                continue
            reach = {j: float(self.parts[k].half.max() + self.parts[j].half.max())
                     + self.cfg.adjacency_slack_m for j in refs}
            gaps = {j: float(np.linalg.norm(c - centres[j])) for j in refs}
            if any(gaps[j] <= reach[j] for j in refs):
                continue
            j = min(gaps, key=gaps.__getitem__)
            ray = (c - cam) / np.linalg.norm(c - cam)
            s_near = float((centres[j] - cam) @ ray)  # the ray's point nearest part j
            if s_near <= 0.05:
                continue
            pose = meas[k].pose.copy()
            pose[:3, 3] += cam + s_near * ray - c
            self.parts[k].world_from_part = pose
            meas[k] = Measurement(pose, min(meas[k].quality, self.cfg.low_quality),
                                  meas[k].faces, 0)

    def _remember_offset(self, k: int, labels: np.ndarray) -> None:
        """Remember where part k's box centre projects relative to its mask centroid."""
        n, centroids = self._stats if self._stats is not None else label_stats(
            labels, len(self.parts))
        box = self.parts[k]
        if n[k] == 0 or box is None:
            return
        centroid = centroids[k]
        cam = (invert_transform(self.world_from_camera) @ box.world_from_part
               @ np.append((box.lo + box.hi) / 2, 1.0))[:3]
        if cam[2] > 0.05:
            self._mask_offset[k] = project_points(self.intr.matrix, cam) - centroid

    def _follow(self, k: int, box: PartBox, tracker: LKTracker,
                labels: np.ndarray) -> Measurement | None:
        """Part k without a PnP pose but with a visible mask: keep its orientation and move
        its box centre along the mask centroid's ray at its depth (low confidence); None when
        the mask is too small or jumps further than max_step_m."""
        counts, centroids = self._stats if self._stats is not None else label_stats(
            labels, len(self.parts))
        n = int(counts[k])
        if n < self.cfg.follow_min_px or n < self.cfg.min_visible * self._usual_area(k, True):
            return None
        cam_from_world = invert_transform(self.world_from_camera)
        mid = np.append((box.lo + box.hi) / 2, 1.0)
        cam_mid = (cam_from_world @ box.world_from_part @ mid)[:3]
        if cam_mid[2] <= 0.05:
            return None
        # the box centre's image offset from the mask centroid is kept from its last PnP frame
        centroid = centroids[k]
        offset = self._mask_offset.get(k)
        target = centroid + (offset if offset is not None
                             else project_points(self.intr.matrix, cam_mid) - centroid)
        ray = pixels_to_rays(self.intr, target)[0]
        new_mid = ray * cam_mid[2]
        step = float(np.linalg.norm(new_mid - cam_mid))
        if step > self.cfg.max_step_m:
            return None
        pose = box.world_from_part.copy()
        pose[:3, 3] += self.world_from_camera[:3, :3] @ (new_mid - cam_mid)
        box.world_from_part = pose
        self._areas[k].append(n)
        return Measurement(pose, 0.5 * self.cfg.low_quality, None, 0)
