"""Track stage: ``video`` -> segmentation + point tracking + per-part boxes (camera rate).

Runs :class:`capture.pipeline.CapturePipeline` on the newest frame (stale frames are dropped
by the input, newest wins) and publishes ``tracks`` (PointTracks), ``masks`` (PartMasks,
when ``masks`` is true) and ``boxes_cam`` (BoxFrame at the camera rate). The pipeline's
sliding window emits the boxes of frame ``t - delay`` when frame ``t`` arrives; that
BoxFrame carries frame ``t - delay``'s id, capture time and stamps, so the window's delay is
part of this stage's latency.

Clicks (:class:`rt.messages.Click`, part = the UI's part index, or ground) are grouped by
``frame_id`` and applied to that frame when it is still in the ring of recent frames
(``ring`` frames; a click on an older frame is applied to the current one and counted as
``stale_clicks``); clicks for a frame not seen yet wait for it. ``Reset`` starts a fresh
pipeline. Negative clicks are counted (``negative_clicks``) and ignored: the classical
segmenter takes positive seeds only. Bad clicks (outside the frame, only a ground click, more
than 8 parts in all) are refused with a log line naming the problem and counted
(``bad_clicks``); tracking of the parts already clicked goes on.

Boxes: a part whose box has a non-finite corner or confidence (NaN/inf from a failed fit) is
sent as missing (``valid`` False, finite corners), counted in ``nonfinite_boxes`` and logged
(the first few times, then every 100th), so NaN never reaches the box stage or the page. A
part that is occluded or leaves the frame is missing the same way (``capture.window``) and
comes back when it is seen again.

Crash recovery: the snapshot holds, per part, up to 3 tracked points near the middle of the
part (from the last frame) and the camera the pipeline settled on; a restarted stage prompts
its first frame with them, so tracking resumes without new clicks.

Params: ``camera`` (:mod:`rt.sources` camera map, e.g. the synthetic scene's), ``part_names``
(names of the UI's part indices, for messages), ``segmenter_model`` / ``tracker_model`` /
``depth_model`` (optional ONNX files), ``use_depth`` (true), ``window_delay`` (frames),
``masks`` (true), ``ring`` (30 frames), ``max_side`` (:data:`MAX_SIDE`: live, larger frames
are tracked downscaled; clicks, tracks, masks and the snapshot stay in the camera's pixels).
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Iterable
from typing import Any, ClassVar

import numpy as np

from rt.messages import (
    GROUND_PART,
    BoxFrame,
    Click,
    ControlMessage,
    DataMessage,
    Reset,
    VideoFrame,
)
from rt.stages.convert import (
    estimate_to_boxes,
    labels_to_message,
    message_to_frame,
    nonfinite_parts,
    tracks_to_message,
)
from rt.worker import Emit, Input, Worker, WorkerContext

SNAPSHOT_POINTS = 3
#: Live, a camera frame whose long side is above this many pixels is tracked downscaled to it
#: (param ``max_side``; 0: native size). The capture chain's work grows with the pixels: a
#: 1280x720 frame costs the track stage about three 640x480 frames' time, more than the
#: 20 fps budget, so at that size every frame would wait for the one before it. Offline
#: replay always tracks the native frames.
MAX_SIDE = 640
LOG_FIRST = 5  # repeated problems (non-finite boxes): log the first few, then every 100th


class TrackWorker(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"video": Input("latest")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ("boxes_cam", "tracks", "masks")

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        self.names = [str(n) for n in params.get("part_names", [])]
        self.ring: OrderedDict[int, tuple[tuple, Any]] = OrderedDict()
        self.ring_size = max(int(params.get("ring", 30)), 1)
        self.pending: list[Click] = []
        self.restored: dict[str, Any] | None = None
        self.camera = params.get("camera")
        self.pipe = None
        self.part_ids: list[int] = []  # pipeline index -> UI part index
        self.last_frame_id = -1
        self.scale = 1.0  # tracked pixels per camera pixel (live frames above max_side)
        self.native_size: tuple[int, int] | None = None  # the camera's (width, height)
        self.steps: dict[str, list[float]] = {}  # pipeline step -> wall ms per frame
        self.stats = {"unprompted": 0, "stale_clicks": 0, "negative_clicks": 0,
                      "bad_clicks": 0, "warnings": 0, "prompts": 0, "nonfinite_boxes": 0}

    # ------------------------------------------------------------------ lifecycle

    def open(self, ctx: WorkerContext) -> None:
        super().open(ctx)
        self._new_pipeline()

    def _new_pipeline(self) -> None:
        from capture.pipeline import CapturePipeline, PipelineConfig
        from capture.window import WindowConfig
        from rt.sources import camera_from_dict

        intr, wfc = camera_from_dict(self.camera)
        window = WindowConfig()
        if self.params.get("window_delay") is not None:
            window.delay = int(self.params["window_delay"])
        cfg = PipelineConfig(segmenter_model=self.params.get("segmenter_model") or None,
                             tracker_model=self.params.get("tracker_model") or None,
                             depth_model=self.params.get("depth_model") or None,
                             use_depth=bool(self.params.get("use_depth", True)),
                             intrinsics=intr, world_from_camera=wfc, window=window)
        self.pipe = CapturePipeline(cfg)
        self.part_ids = []

    def name_of(self, part: int) -> str:
        return self.names[part] if 0 <= part < len(self.names) else f"part{part}"

    # ------------------------------------------------------------------ control

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        if isinstance(msg, Click):
            if not msg.positive:
                self.stats["negative_clicks"] += 1
            else:
                self.pending.append(msg)
        elif isinstance(msg, Reset):
            self.pending.clear()
            self.restored = None
            self._new_pipeline()
        return ()

    def restore(self, state: dict[str, Any]) -> None:
        if isinstance(state.get("parts"), dict) and state["parts"]:
            self.restored = state
            if state.get("camera"):
                self.camera = state["camera"]
                self._new_pipeline()

    def _prompts(self, clicks: list[tuple[int, float, float]]):  # noqa: ANN202
        from capture.prompts import PartPrompt, Prompts

        by_part: dict[int, list[tuple[float, float]]] = {}
        ground = None
        for part, x, y in clicks:
            if part == GROUND_PART:
                ground = np.array([x, y])
            else:
                by_part.setdefault(part, []).append((x, y))
        parts = tuple(PartPrompt(self.name_of(p), np.array(pts, float))
                      for p, pts in sorted(by_part.items()))
        return Prompts(parts, ground), sorted(by_part)

    def _prompt(self, clicks: list[tuple[int, float, float]], frame) -> Any:  # noqa: ANN001
        from capture.prompts import PromptError

        if self.scale != 1.0:  # the UI's clicks are camera pixels
            clicks = [(p, x * self.scale, y * self.scale) for p, x, y in clicks]
        prompts, parts = self._prompts(clicks)
        try:
            if not prompts.parts:
                raise PromptError("only a ground click: click at least one part too (the "
                                  "ground click is used with the parts' clicks)")
            res = self.pipe.prompt(prompts, frame)
        except PromptError as e:
            self.stats["bad_clicks"] += 1
            self.log(f"clicks on frame {frame.frame_id} refused: {e}")
            return None
        self.stats["prompts"] += 1
        for p in parts:
            if p not in self.part_ids:
                self.part_ids.append(p)
        return res

    # ------------------------------------------------------------------ frames

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if not isinstance(msg, VideoFrame):
            return ()
        frame = self._remember(msg)
        outs: list[Emit] = []
        done_here = False
        if self.restored is not None:
            state, self.restored = self.restored, None
            clicks = [(int(state["part_ids"].get(n, i)), float(x), float(y))
                      for i, (n, pts) in enumerate(state["parts"].items()) for x, y in pts]
            for i, n in enumerate(state["parts"]):
                pid = int(state["part_ids"].get(n, i))
                if pid >= len(self.names):
                    self.names += [f"part{j}" for j in range(len(self.names), pid + 1)]
                self.names[pid] = n
            res = self._prompt(clicks, frame)
            if res is not None:
                done_here = True
                outs += self._emit(res)
        for fid in sorted({c.frame_id for c in self.pending}):
            if fid > msg.frame_id:
                continue  # a frame not seen yet
            group = [c for c in self.pending if c.frame_id == fid]
            self.pending = [c for c in self.pending if c.frame_id != fid]
            target = self.ring.get(fid, (None, None))[1]
            if target is None:
                self.stats["stale_clicks"] += len(group)
                target = frame
            res = self._prompt([(c.part, c.x, c.y) for c in group], target)
            if res is not None and target is frame:
                done_here = True
                outs += self._emit(res)
        if not self.pipe.names:
            self.stats["unprompted"] += 1
            return outs
        if not done_here:
            res = self.pipe.process(frame)
            for step, ms in res.stage_ms.items():
                self.steps.setdefault(step, []).append(ms)
            outs += self._emit(res)
        return outs

    def _remember(self, msg: VideoFrame):  # noqa: ANN202 - a CapturedFrame
        """msg as a CapturedFrame, kept in the ring of recent frames (for clicks)."""
        from rt.sources import camera_from_dict

        intr, wfc = camera_from_dict(self.camera)
        self.native_size = (msg.width, msg.height)
        self.scale = self._scale_for(msg.width, msg.height)
        if self.scale != 1.0:
            frame = _downscaled(msg, intr, wfc, self.scale)
        else:
            frame = message_to_frame(msg, intr, wfc)
        self.ring[msg.frame_id] = (msg.stamps, frame)
        while len(self.ring) > self.ring_size:
            self.ring.popitem(last=False)
        self.last_frame_id = msg.frame_id
        return frame

    def _scale_for(self, width: int, height: int) -> float:
        """Tracked pixels per camera pixel for a frame of this size (1 offline, or when
        ``max_side`` is 0 or not exceeded)."""
        limit = int(self.params.get("max_side", MAX_SIDE) or 0)
        if self.ctx is None or self.ctx.offline or limit <= 0 or max(width, height) <= limit:
            return 1.0
        from rt.sources import camera_from_dict

        intr = camera_from_dict(self.camera)[0]
        if intr is not None and not (intr.width and intr.height):
            return 1.0  # intrinsics of no stated size cannot be scaled with the image
        return limit / max(width, height)

    def take_steps(self) -> dict[str, list[float]]:
        """The pipeline's per-step wall times (``CaptureResult.stage_ms``: track, segment,
        lift, boxes, window, total) of the frames processed since the last call."""
        steps, self.steps = self.steps, {}
        return steps

    def _emit(self, res) -> list[Emit]:  # noqa: ANN001 - CaptureResult
        ids = np.array(self.part_ids + list(range(len(self.part_ids), 8)))[:8]
        stamps = self.ring.get(res.frame_id, ((), None))[0]
        tracks = res.tracks
        part_ids = ids[np.clip(tracks.part_ids, 0, 7)] if len(tracks.part_ids) else tracks.part_ids
        points = tracks.points if self.scale == 1.0 else tracks.points / self.scale
        out: list[Emit] = [("tracks", tracks_to_message(
            type(tracks)(points, part_ids, tracks.visible, tracks.ids),
            res.frame_id, res.capture_ns, stamps))]
        if self.params.get("masks", True):
            lut = np.zeros(256, np.uint8)
            lut[1:9] = ids + 1
            labels = res.labels
            if self.scale != 1.0 and self.native_size is not None:  # the camera's pixels
                import cv2

                labels = cv2.resize(labels, self.native_size, interpolation=cv2.INTER_NEAREST)
            out.append(("masks", labels_to_message(labels, res.frame_id, res.capture_ns,
                                                   stamps, lut=lut)))
        if res.boxes is not None:
            out.append(("boxes_cam", self._boxes(res.boxes, ids)))
        for ev in res.events:
            if ev.level == "warning":
                self.stats["warnings"] += 1
                if self.stats["warnings"] <= 20:
                    self.log(f"frame {ev.frame_id}: {ev.message}")
        return out

    def _say_nonfinite(self, est) -> None:  # noqa: ANN001 - a BoxEstimate
        """Count and log the parts of ``est`` whose box is not finite (NaN/inf from a failed
        fit); :func:`estimate_to_boxes` sends them as missing."""
        with np.errstate(over="ignore", invalid="ignore"):
            bad = nonfinite_parts(np.asarray(est.corners, np.float32),
                                  np.asarray(est.confidence, np.float32))
        for k in np.flatnonzero(bad):
            self.stats["nonfinite_boxes"] += 1
            n = self.stats["nonfinite_boxes"]
            if n <= LOG_FIRST or n % 100 == 0:
                name = est.names[k] if k < len(est.names) else f"part{k}"
                self.log(f"frame {est.frame_id}: part {name!r} has a non-finite box (NaN or "
                         f"inf corners/confidence): sent as missing (#{n})")

    def _boxes(self, est, ids: np.ndarray) -> BoxFrame:  # noqa: ANN001 - a BoxEstimate
        self._say_nonfinite(est)
        st = self.ring.get(est.frame_id, ((), None))[0]
        return estimate_to_boxes(est, st, ids[: len(est.valid)])

    def flush(self) -> Iterable[Emit]:
        if self.pipe is None or not self.pipe.names:
            return ()
        ids = np.array(self.part_ids + list(range(len(self.part_ids), 8)))[:8]
        return [("boxes_cam", self._boxes(est, ids)) for est in self.pipe.flush()]

    # ------------------------------------------------------------------ recovery

    def snapshot(self) -> dict[str, Any] | None:
        if self.pipe is None or not self.pipe.names:
            return None
        from rt.sources import camera_to_dict

        tr = self.pipe.tracker.snapshot()
        parts: dict[str, list[list[float]]] = {}
        part_ids: dict[str, int] = {}
        for k, name in enumerate(self.pipe.names):
            sel = (tr.part_ids == k) & tr.visible
            pts = np.asarray(tr.points[sel], float) / self.scale  # camera pixels
            if len(pts) == 0:
                continue
            med = np.median(pts, axis=0)
            near = pts[np.argsort(np.linalg.norm(pts - med, axis=1))[:SNAPSHOT_POINTS]]
            parts[name] = near.round(2).tolist()
            part_ids[name] = self.part_ids[k] if k < len(self.part_ids) else k
        if not parts:
            return None
        state: dict[str, Any] = {"frame_id": self.last_frame_id, "parts": parts,
                                 "part_ids": part_ids}
        if self.pipe.intrinsics is not None:
            intr = self.pipe.intrinsics
            if self.scale != 1.0 and self.native_size is not None:  # the camera's own size
                from capture.calibration import fit_to_size

                intr = fit_to_size(intr, *self.native_size)
            state["camera"] = camera_to_dict(intr, self.pipe.world_from_camera)
        return state

    def counters(self) -> dict[str, int]:
        return dict(self.stats)


def _downscaled(msg: VideoFrame, intrinsics, world_from_camera,  # noqa: ANN001, ANN202
                scale: float):
    """``msg`` as a CapturedFrame resized by ``scale`` (< 1): the image by area averaging,
    depth by the nearest sample (no mixing of near and far), intrinsics scaled with the
    image. The depth is picked in the message's millimetres and only then turned into metres,
    so the conversion runs on the tracked pixels alone (a quarter of a 1280x720 frame's at
    640 px: the same values as converting first)."""
    import dataclasses

    import cv2

    from capture.calibration import fit_to_size
    from rt.stages.convert import depth_mm_to_m

    size = (max(1, round(msg.width * scale)), max(1, round(msg.height * scale)))
    frame = message_to_frame(dataclasses.replace(msg, depth=None), intrinsics,
                             world_from_camera)
    depth = None if msg.depth is None else depth_mm_to_m(
        cv2.resize(msg.depth, size, interpolation=cv2.INTER_NEAREST))
    intr = None if intrinsics is None else fit_to_size(intrinsics, *size)
    return dataclasses.replace(frame, image=cv2.resize(frame.image, size,
                                                       interpolation=cv2.INTER_AREA),
                               depth=depth, intrinsics=intr)


class TrackBoxWorker(TrackWorker):
    """The track stage with the box stage's resampling in the same process (kind
    ``track_boxes``, the standard live graph's): besides ``boxes_cam`` it publishes ``boxes``
    on the generator's fixed grid (:class:`rt.stages.box_stage.BoxResampling`, params ``fps``
    20, ``max_gap_s``, ``lead_ms`` as the box stage's), one process and one hop fewer on the
    way to the skeleton.

    Live (not offline), with ``skip`` true (default) and a causal window (``window_delay`` 0),
    a camera frame that would put no new instant on that grid (:meth:`rt.resample.Resampler.
    due`) is not processed: it goes into the ring of recent frames (clicks on it still apply)
    and is counted in ``skipped``. At 30 fps in and 20 fps out that is one frame in three
    whose segmentation, tracking and fitting nobody would see, so the CPU time goes to the
    stages after this one instead (the rest of the time, newest-wins drops do the same when
    the stage falls behind, but only after a frame has waited for it). A frame with clicks
    waiting for it, the first frame after a restart, and every frame before the parts are
    clicked are always processed."""

    OUTPUTS: ClassVar[tuple[str, ...]] = ("boxes_cam", "tracks", "masks", "boxes")

    def __init__(self, **params: Any) -> None:
        super().__init__(**params)
        from rt.stages.box_stage import BoxResampling

        self.boxes = BoxResampling(params, self.log)
        self.stats["skipped"] = 0

    def _skips(self, msg: VideoFrame) -> bool:
        if (self.ctx is None or self.ctx.offline or not self.params.get("skip", True)
                or int(self.params.get("window_delay") or 0) > 0):
            return False
        if self.pipe is None or not self.pipe.names or self.restored is not None:
            return False
        if any(c.frame_id <= msg.frame_id for c in self.pending):
            return False
        return not self.boxes.resampler.due(msg.capture_ns)

    def process(self, stream: str, msg: DataMessage) -> Iterable[Emit]:
        if isinstance(msg, VideoFrame) and self._skips(msg):
            self._remember(msg)
            self.stats["skipped"] += 1
            return ()
        return self._resampled(super().process(stream, msg))

    def _resampled(self, outs: Iterable[Emit]) -> list[Emit]:
        """outs with the 20 fps ``boxes`` of each ``boxes_cam`` frame, in the order they go
        out: the generator's ``boxes`` first, then ``boxes_cam``, then ``tracks`` and
        ``masks``, whose encoding (the masks' zlib, about 1 ms a frame at 640x480, when a
        recorder or the web preview subscribes) then happens after the boxes have left
        rather than on their way to the skeleton."""
        boxes: list[Emit] = []
        cam: list[Emit] = []
        rest: list[Emit] = []
        for stream, m in outs:
            if stream == "boxes_cam" and isinstance(m, BoxFrame):
                cam.append((stream, m))
                boxes += [("boxes", b) for b in self.boxes.push(m)]
            else:
                rest.append((stream, m))
        return boxes + cam + rest

    def flush(self) -> Iterable[Emit]:
        return self._resampled(super().flush())

    def on_control(self, msg: ControlMessage) -> Iterable[Emit]:
        if isinstance(msg, Reset):
            self.boxes.reset()
        return super().on_control(msg)

    def counters(self) -> dict[str, int]:
        return {**super().counters(), **self.boxes.counters()}
