"""The incremental capture chain as one object: clicks -> masks -> tracks -> 3D boxes per frame.

Usage::

    pipe = CapturePipeline(PipelineConfig())
    result = pipe.prompt("head:120,80 body:150,200", first_frame)   # CapturedFrame
    for frame in frames:
        result = pipe.process(frame)       # CaptureResult
        result.labels, result.tracks, result.boxes, result.events, result.stage_ms
    tail = pipe.flush()                    # the last `delay` frames' boxes at end of stream

Per frame (:meth:`CapturePipeline.process`): track every point into the frame (LK or ONNX),
segment from the previous labels with the tracks and the parts' projected boxes as hints,
drop tracks that left their part, fit each part's rigid pose (:mod:`capture.fitting`: Kabsch +
surface lock with depth, PnP without), anchor new tracks, resample parts that lost 70 % of
their tracks, push the raw poses through the sliding window (:mod:`capture.window`).
``result.boxes`` is the window's output for frame ``frame_id - delay`` (None until the window
has filled).

Depth: the frame's own depth (RGB-D or synthetic) unless ``use_depth`` is False, else the ONNX
depth model when given, else monocular (ground plane + shape prior, :mod:`capture.lifting`).
Camera: intrinsics from the config, the frame, or a 60 degree horizontal FOV; world_from_camera
from the config (board calibration), the frame, or the level-camera assumption
(:func:`capture.lifting.assumed_world_from_camera`); :attr:`CapturePipeline.assumptions` lists
what was assumed.
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from capture.boxes import BoxConfig, Measurement, PartBox
from capture.fitting import FitConfig, PartFitter
from capture.lifting import ASSUMED_DISTANCE_M, OnnxDepth, assumed_world_from_camera, base_pixel
from capture.prompts import MAX_PARTS, PromptError, Prompts, parse_clicks
from capture.segmentation import make_segmenter
from capture.tracking import LKTracker, OnnxPointTracker, TrackerConfig, Tracks
from capture.types import CameraIntrinsics, CapturedFrame
from capture.window import BoxEstimate, CaptureEvent, SlidingWindow, WindowConfig
from models.geometry import make_transform


@dataclass
class PipelineConfig:
    """What to run. Model paths are optional user-supplied ONNX plug-ins."""

    segmenter_model: str | None = None  # SAM2-style promptable segmenter (else classical)
    tracker_model: str | None = None  # pair point tracker (else pyramidal LK)
    depth_model: str | None = None  # metric depth (used when the frame has no depth)
    use_depth: bool = True  # use the frame's own depth (RGB-D) when it has one
    intrinsics: CameraIntrinsics | None = None  # from calibration; else the frame's; else FOV
    hfov_deg: float = 60.0  # assumed horizontal FOV when nothing else is known
    world_from_camera: np.ndarray | None = None  # (4, 4) from ground calibration
    assumed_distance_m: float = ASSUMED_DISTANCE_M  # no calibration: object base distance
    tracker: TrackerConfig = field(default_factory=TrackerConfig)
    boxes: BoxConfig = field(default_factory=BoxConfig)
    fit: FitConfig | None = None  # per-part fit rules (default: FitConfig with `boxes`)
    window: WindowConfig = field(default_factory=WindowConfig)


@dataclass
class CaptureResult:
    """One processed frame.

    frame_id / capture_ns: the input frame; labels: (H, W) uint8 (0 background, k + 1 part k);
    tracks: points (N, 2) px, part_ids (N,), visible (N,); boxes: the window's output for frame
    ``boxes.frame_id`` (= frame_id - delay) or None; events: warnings/info; stage_ms: wall time
    per stage (``track``, ``segment``, ``lift``, ``boxes``, ``window``, ``total``);
    raw_poses: (K, 4, 4) this frame's unsmoothed world_from_box (NaN where not measured).
    """

    frame_id: int
    capture_ns: int
    labels: np.ndarray
    tracks: Tracks
    boxes: BoxEstimate | None
    events: list[CaptureEvent]
    stage_ms: dict[str, float]
    raw_poses: np.ndarray


class CapturePipeline:
    """Incremental capture (module docstring)."""

    def __init__(self, config: PipelineConfig | None = None) -> None:
        self.cfg = config or PipelineConfig()
        self.segmenter = make_segmenter(self.cfg.segmenter_model)
        self.tracker = (OnnxPointTracker(self.cfg.tracker_model, self.cfg.tracker)
                        if self.cfg.tracker_model else LKTracker(self.cfg.tracker))
        self.depth_model = OnnxDepth(self.cfg.depth_model) if self.cfg.depth_model else None
        self.window = SlidingWindow(self.cfg.window)
        self.names: list[str] = []
        self.intrinsics: CameraIntrinsics | None = None
        self.world_from_camera: np.ndarray | None = None
        self.assumptions: list[str] = []
        self.fitter: PartFitter | None = None  # made once the camera is known (first prompt)
        self._labels: np.ndarray | None = None

    @property
    def parts(self) -> list[PartBox | None]:
        """Each part's box model (None: no box could be made from its clicks)."""
        return [] if self.fitter is None else self.fitter.parts

    # ------------------------------------------------------------------ setup

    def _camera(self, frame: CapturedFrame, prompts: Prompts, labels: np.ndarray) -> None:
        h, w = frame.image.shape[:2]
        if self.intrinsics is None:
            self.intrinsics = self.cfg.intrinsics or frame.intrinsics
            if self.intrinsics is not None:  # calibrated at another resolution: scale it
                from capture.calibration import fit_to_size

                given = self.intrinsics
                self.intrinsics = fit_to_size(given, w, h)
                if given.width and abs(given.width / given.height - w / h) > 0.01 * w / h:
                    self.assumptions.append(
                        f"intrinsics: calibrated at {given.width}x{given.height}, frames are "
                        f"{w}x{h} (another aspect ratio: a crop?); scaled per axis, which is "
                        "only right if the camera squeezed its image -- calibrate at this size")
            if self.intrinsics is None:
                self.intrinsics = CameraIntrinsics.from_fov(w, h, self.cfg.hfov_deg)
                self.assumptions.append(
                    f"intrinsics: {self.cfg.hfov_deg:g} deg horizontal FOV, square pixels, "
                    f"principal point at the centre (f = {self.intrinsics.fx:.1f} px)")
        if self.world_from_camera is None:
            self.world_from_camera = self.cfg.world_from_camera
            if self.world_from_camera is None:
                self.world_from_camera = frame.world_from_camera
            if self.world_from_camera is None:
                clicked = prompts.ground is not None
                base = prompts.ground if clicked else base_pixel(labels)
                base = np.array([w / 2, h - 1.0]) if base is None else base
                self.world_from_camera = assumed_world_from_camera(
                    self.intrinsics, base, self.cfg.assumed_distance_m)
                self.assumptions.append(
                    f"ground: no calibration; a level camera (no pitch or roll) whose ray "
                    f"through pixel ({base[0]:.0f}, {base[1]:.0f}) "
                    f"({'the ground click' if clicked else 'the lowest mask point'}) "
                    f"meets the ground {self.cfg.assumed_distance_m:g} m in front "
                    f"(camera height {self.world_from_camera[1, 3]:.2f} m)")

    def _depth(self, frame: CapturedFrame) -> np.ndarray | None:
        if self.cfg.use_depth and frame.depth is not None:
            return frame.depth
        if self.depth_model is not None:
            return self.depth_model(frame.image)
        return None

    # ------------------------------------------------------------------ prompting

    def prompt(self, clicks: Prompts | str, frame: CapturedFrame) -> CaptureResult:
        """Seed (or re-seed) the clicked parts on ``frame``; unnamed parts carry on.

        clicks: :class:`Prompts` or the ``--clicks`` text. Raises PromptError for bad clicks.
        """
        t0 = time.perf_counter()
        prompts = parse_clicks(clicks) if isinstance(clicks, str) else clicks
        h, w = frame.image.shape[:2]
        prompts.validate(w, h)
        new = [n for n in prompts.names if n not in self.names]
        if len(self.names) + len(new) > MAX_PARTS:
            raise PromptError(f"{len(self.names) + len(new)} parts in all; at most {MAX_PARTS}")
        if self.names:  # re-prompt: carry the other parts into this frame first
            self.tracker.step(frame.image)
        self.names += new
        seeds = {self.names.index(p.name): p.points for p in prompts.parts}
        labels = self.segmenter.prompt(frame.image, seeds, prompts.background)
        self._camera(frame, prompts, labels)
        if self.fitter is None:
            fit = self.cfg.fit or FitConfig(assumed_distance_m=self.cfg.assumed_distance_m,
                                            boxes=self.cfg.boxes)
            self.fitter = PartFitter(fit, self.intrinsics, self.world_from_camera)
        for _ in new:
            self.fitter.add_part()
        depth = self._depth(frame)
        events: list[CaptureEvent] = []
        plane = self.fitter.mid_plane(labels, prompts.ground) if depth is None else None
        self.tracker.sample(frame.image, labels, sorted(seeds))
        for k in sorted(seeds):
            box = self.fitter.start(k, labels, depth, plane)
            if box is None:
                events.append(CaptureEvent(frame.frame_id, "warning", "empty", self.names[k],
                                           f"part {self.names[k]!r}: no usable pixels at the "
                                           "clicks; click inside the part"))
                self.window.set_part(k, self.names[k], -np.full(3, 0.01), np.full(3, 0.01))
                continue
            self.window.set_part(k, self.names[k], box.lo, box.hi)
            self.fitter.anchor(k, self.tracker, depth)
        if depth is None:  # monocular: the puppet model's starting boxes
            for k in self.fitter.settle(labels, self.tracker, frame.image):
                self.window.set_part(k, self.names[k], self.parts[k].lo, self.parts[k].hi)
        self._labels = labels
        ms = [Measurement(p.world_from_part, 1.0) if p is not None and k in seeds else None
              for k, p in enumerate(self.parts)]
        return self._emit(frame, labels, ms, events, {"total": (time.perf_counter() - t0) * 1e3})

    # ------------------------------------------------------------------ per frame

    def process(self, frame: CapturedFrame) -> CaptureResult:
        """Run the chain on the next frame (module docstring)."""
        if not self.names:
            raise RuntimeError("CapturePipeline.process() before prompt(): click the parts first")
        ms: dict[str, float] = {}
        t = time.perf_counter()
        t_start = t

        def lap(name: str) -> None:
            nonlocal t
            now = time.perf_counter()
            ms[name] = ms.get(name, 0.0) + (now - t) * 1e3
            t = now

        img = frame.image
        self.tracker.step(img)
        hints = {k: self.tracker.points[self.tracker.part == k] for k in range(len(self.names))}
        lap("track")
        fitter = self.fitter
        labels = self.segmenter.update(img, hints, fitter.outlines())
        lap("segment")
        self.tracker.drop_outside(labels)
        lap("track")
        depth = self._depth(frame)
        lap("lift")
        events: list[CaptureEvent] = []
        meas = fitter.measure_all(self.tracker, labels, depth, img)
        for k in np.flatnonzero(fitter.rebased):  # monocular: a box re-made from its structure
            self.window.set_part(int(k), self.names[k], fitter.parts[k].lo, fitter.parts[k].hi)
        lap("boxes")
        for k, box in enumerate(fitter.parts):
            if box is None or meas[k] is None:
                continue
            if depth is not None and fitter.shows_more(k, labels) and fitter.refit(
                    k, labels, depth, keep_extent=False):
                # it was partly hidden when its box was made: a fresh box from this view
                self.window.set_part(k, self.names[k], box.lo, box.hi)
                meas[k] = Measurement(box.world_from_part, meas[k].quality)
                fitter.anchor(k, self.tracker, depth)
                continue
            fitter.anchor(k, self.tracker, depth, only_missing=True)
        lost_tracks = self.tracker.parts_to_resample()
        todo = self._to_resample(meas, depth is not None)
        # one relocation a frame (each costs 2-7 ms), the lost parts in turn
        lost = [k for k in todo if meas[k] is None and fitter.parts[k] is not None]
        turn = lost[fitter.frame_no % len(lost)] if lost and depth is not None else None
        for k in todo:
            if fitter.parts[k] is None:
                continue
            if not (labels == k + 1).any():
                self.tracker.remove_parts([k])
                self.tracker.initial[k] = 0
                continue
            # lost, and neither its tracks nor the surface lock found it: with depth, the lock
            # from where its surface is now (FitConfig.relocate_share); else (70 % of its
            # tracks lost) a fresh box, but only from a good view (a box made from a sliver
            # has a wrong orientation)
            if meas[k] is None:
                share = fitter.relocate(k, labels, depth) if k == turn else None
                if share is not None:  # its surface placed it: measured this frame
                    meas[k] = Measurement(fitter.parts[k].world_from_part,
                                          min(share, fitter.cfg.low_quality))
                elif not (k in lost_tracks and fitter.well_visible(k, labels)
                          and fitter.refit(k, labels, depth, keep_extent=True)):
                    continue
            n = self.tracker.sample(img, labels, [k])[k]
            fitter.anchor(k, self.tracker, depth)
            if n:
                events.append(CaptureEvent(frame.frame_id, "info", "resampled", self.names[k],
                                           f"part {self.names[k]!r}: 70 % of its tracks were "
                                           f"lost; resampled {n} in its mask"))
        self._labels = labels
        lap("lift")
        result = self._emit(frame, labels, meas, events, ms)
        lap("window")
        ms["total"] = (time.perf_counter() - t_start) * 1e3
        result.stage_ms = ms
        return result

    def _to_resample(self, meas: list[Measurement | None], depth: bool) -> list[int]:
        """Parts whose tracks start over this frame: those that lost 70 % of them, and, with
        depth, a lost part (not measured) left with fewer anchored tracks than Kabsch needs --
        tracks are anchored only while their part is measured, so such a part had no way back
        while most of its tracks lived on (the demo's arms and legs: 4-7 of their 8 tracks
        alive, 0-1 anchored, lost for seconds while in full view)."""
        out = self.tracker.parts_to_resample()
        if not depth:
            return out
        tr = self.tracker
        anchored = np.bincount(tr.part[np.isfinite(tr.anchor[:, 0])],
                               minlength=len(self.parts))
        need = self.fitter.cfg.boxes.min_points_3d
        out += [k for k, box in enumerate(self.parts) if box is not None and meas[k] is None
                and anchored[k] < need and k not in out]
        return sorted(out)

    def _emit(self, frame: CapturedFrame, labels: np.ndarray, meas: list[Measurement | None],
              events: list[CaptureEvent], ms: dict[str, float]) -> CaptureResult:
        out, ev = self.window.push(frame.frame_id, frame.capture_ns, meas)
        for k, p in enumerate(self.parts):  # the box fits use the window's refined extent
            if p is not None:
                p.lo, p.hi = self.window.extent(k)
        raw = np.full((len(self.names), 4, 4), np.nan)
        for k, m in enumerate(meas):
            if m is not None and m.pose is not None and self.parts[k] is not None:
                p = self.parts[k]
                raw[k] = m.pose @ make_transform(np.eye(3), (p.lo + p.hi) / 2)
        return CaptureResult(frame.frame_id, frame.capture_ns, labels, self.tracker.snapshot(),
                             out[-1] if out else None, events + ev, ms, raw)

    def flush(self) -> list[BoxEstimate]:
        """Boxes of the frames still held by the window (end of stream)."""
        out, _ = self.window.flush()
        return out
