"""Offline mode: the live stages' code, in one process, as fast as the CPU allows.

:func:`replay` feeds VideoFrames (from a video file, an image folder, an RGB-D folder or a
recording) through the same workers the live graph runs -- :class:`TrackWorker`,
:class:`BoxWorker` and, when a model exists, :class:`GeneratorWorker` -- losslessly and
without pacing, and yields every ``(stream, message)`` in order, each stamped like the live
graph stamps it. :func:`render_session` turns such a sequence (or a live recording's
records) into the session's outputs: ``boxes.npz``/``boxes.json`` (20 fps), ``skeleton.bvh``
(when there are skeleton frames) and ``preview.mp4`` (the camera frames with masks, tracks
and boxes beside the generated skeleton in 3D, frame-synchronous).
"""

from __future__ import annotations

import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from rt.latency import summarize
from rt.messages import (
    BoxFrame,
    Click,
    DataMessage,
    PartMasks,
    PointTracks,
    SkeletonFrame,
    VideoFrame,
)
from rt.worker import Worker, WorkerContext


@dataclass
class ReplayStats:
    frames: int = 0
    seconds: float = 0.0
    proc_ms: dict[str, list[float]] = field(default_factory=dict)

    def to_json(self) -> dict[str, Any]:
        return {"frames": self.frames, "seconds": round(self.seconds, 3),
                "fps": round(self.frames / self.seconds, 2) if self.seconds > 0 else 0.0,
                "proc_ms": {k: summarize(v) for k, v in self.proc_ms.items()}}


def _run(name: str, worker: Worker, stream: str, msg: DataMessage,
         stats: ReplayStats) -> list[tuple[str, DataMessage]]:
    t0 = time.perf_counter()
    outs = [(s, m.with_stamp(name)) for s, m in worker.process(stream, msg)]
    stats.proc_ms.setdefault(name, []).append((time.perf_counter() - t0) * 1e3)
    return outs


def replay(frames: Iterable[VideoFrame], clicks: list[Click], *,
           camera: dict[str, Any] | None = None, part_names: list[str] | None = None,
           generator: bool = False, model_dir: str | None = None, use_depth: bool = True,
           stats: ReplayStats | None = None) -> Iterator[tuple[str, DataMessage]]:
    """Run the stage chain over ``frames``; yields ``(stream, message)`` in order, the input
    frames included (stream ``video``). ``clicks`` are applied like the live UI's."""
    from rt.stages.box_stage import BoxWorker
    from rt.stages.generator_stage import GeneratorWorker
    from rt.stages.track_stage import TrackWorker

    stats = stats if stats is not None else ReplayStats()
    track = TrackWorker(camera=camera, part_names=part_names or [], use_depth=use_depth)
    box = BoxWorker()
    chain: list[tuple[str, Worker]] = [("track", track), ("box", box)]
    if generator:
        chain.append(("generator", GeneratorWorker(part_names=part_names or [], **(
            {"model_dir": model_dir} if model_dir else {}))))
    inputs = {"track": "video", "box": "boxes_cam", "generator": "boxes"}
    for name, w in chain:
        w.open(WorkerContext(name, dict(w.params), offline=True))
    for c in clicks:
        track.on_control(c)
    t_start = time.perf_counter()

    def downstream(i: int, items: list[tuple[str, DataMessage]]) -> Iterator[tuple[str, Any]]:
        for stream, msg in items:
            yield stream, msg
            for j in range(i + 1, len(chain)):
                name, w = chain[j]
                if inputs[name] == stream:
                    yield from downstream(j, _run(name, w, stream, msg, stats))

    announced = camera is not None
    try:
        for vf in frames:
            vf = vf.with_stamp("capture")
            stats.frames += 1
            yield "video", vf
            yield from downstream(0, _run("track", track, "video", vf, stats))
            if not announced and track.pipe is not None and track.pipe.intrinsics is not None:
                # the camera the pipeline assumed (no calibration): the preview projects the
                # boxes with it (stream "camera", a rt.sources camera map)
                from rt.sources import camera_to_dict

                announced = True
                yield "camera", camera_to_dict(track.pipe.intrinsics, track.pipe.world_from_camera)
        yield from downstream(0, [(s, m.with_stamp("track")) for s, m in track.flush()])
    finally:
        stats.seconds = time.perf_counter() - t_start
        for _, w in chain:
            w.close()


def source_frames(params: dict[str, Any], depth: bool = True) -> Iterator[VideoFrame]:
    """Every frame of a file/folder source, in order, as VideoFrames (no pacing, no drops).

    ``capture_ns`` follows the file's own timeline, frame / fps from the first frame's decode
    time (OpenCV's per-frame positions lag by a frame), not the decode time: offline runs
    faster than real time, and the 20 fps resampling must see the file's clock.
    """
    import dataclasses

    from rt.sources import build_source
    from rt.stages.convert import frame_to_message

    source = build_source(params, realtime=False)
    t0 = None
    for frame in source.frames():
        t0 = frame.capture_ns if t0 is None else t0
        fps = float(getattr(source, "fps", None) or 30.0)
        stamp = t0 + round(frame.frame_id * 1e9 / fps)
        yield frame_to_message(dataclasses.replace(frame, capture_ns=stamp), depth)


# ------------------------------------------------------------------ outputs


#: Video frames held back at most while their boxes / skeleton have not arrived.
MAX_PENDING = 120
#: A frame the tracker skipped shows the last tracked frame's result when it is at most this
#: many frames older (captioned so), else none.
HOLD_OVERLAY_FRAMES = 3
#: A preview frame shows the skeleton frame depicting the nearest instant within this.
SYNC_TOLERANCE_NS = 60_000_000


def _status(k: int, t_s: float, skel: SkeletonFrame | None, rate: float | None,
            live: bool, held_ms: float | None = None) -> str:
    """The preview's status line: frame, time, the skeleton's latency and rate (or that the
    skeleton shown is held: the generator dropped this instant)."""
    bits = [f"frame {k}", f"t {t_s:6.2f} s"]
    if skel is None:
        bits.append("skeleton: none yet")
    elif held_ms is not None:
        bits.append(f"skeleton held from {held_ms:.0f} ms earlier (the generator dropped "
                    "this instant)")
    else:
        if live and skel.stamps:
            bits.append(f"glass-to-skeleton {(skel.stamps[-1][1] - skel.capture_ns) / 1e6:.0f} ms")
        elif not live:
            bits.append("offline replay")
        if rate is not None:
            bits.append(f"skeleton {rate:.1f} fps")
    return "  |  ".join(bits)


def render_session(events: Iterable[tuple[str, Any]], out_dir: str | Path, *,
                   camera: dict[str, Any] | None, names: list[str], fps: float = 30.0,
                   preview: bool = True, box_fps: float = 20.0, preview_mode: str = "both",
                   expect_skeleton: bool = False, live: bool = False) -> dict[str, Any]:
    """Write boxes, BVH and preview from a ``(stream, message)`` sequence; returns what was
    written (paths) and counts.

    The preview (``preview_mode``: camera / skeleton / both, see :class:`PreviewWriter`) is
    frame-synchronous: each camera frame is drawn with its own masks, tracks and camera-rate
    boxes and beside it the skeleton frame (and its 20 fps boxes) depicting the nearest
    instant (within :data:`SYNC_TOLERANCE_NS`). Frames wait (at most :data:`MAX_PENDING`)
    for their boxes and, with ``expect_skeleton``, for a skeleton frame at or after their
    instant. Frames the recording lost (newest-wins video) are held, so the video keeps the
    session's timing; a frame the tracker skipped (newest wins) shows the last tracked
    frame's masks, points and boxes (at most :data:`HOLD_OVERLAY_FRAMES` old, captioned so).
    ``live``: the status line gives each skeleton frame's latency from its
    stamps (glass to the generator's publication); offline it says ``offline replay``."""
    from collections import deque

    from rt.outputs import PreviewWriter, write_boxes, write_skeleton_bvh
    from rt.sources import camera_from_dict

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writer = PreviewWriter(out / "preview.mp4", fps, camera_from_dict(camera), names,
                           mode=preview_mode) if preview else None
    pending: dict[int, dict[str, Any]] = {}
    boxes: list[BoxFrame] = []
    skeleton: list[SkeletonFrame] = []
    recent: deque[tuple[SkeletonFrame, BoxFrame | None]] = deque(maxlen=16)
    boxes_by_ns: dict[int, BoxFrame] = {}
    cam_boxes = 0
    state = {"boxes_upto": -1, "skel_ns": -1, "last_k": None, "t0": None}

    def pair(t_ns: int) -> tuple[SkeletonFrame | None, BoxFrame | None, float | None]:
        best = min(recent, key=lambda sb: abs(sb[0].capture_ns - t_ns), default=None)
        if best is None or abs(best[0].capture_ns - t_ns) > SYNC_TOLERANCE_NS:
            earlier = [sb for sb in recent if sb[0].capture_ns <= t_ns]
            if not earlier:
                return None, None, None
            state["held"] = earlier[-1][0]  # the generator dropped this instant: hold
            return earlier[-1][0], earlier[-1][1], None
        state["held"] = None
        s = best[0]
        window = [x for x, _ in recent if 0 <= s.capture_ns - x.capture_ns <= 1_000_000_000]
        rate = (len(window) - 1) / ((s.capture_ns - window[0].capture_ns) / 1e9) \
            if len(window) > 1 and s.capture_ns > window[0].capture_ns else None
        return s, best[1], rate

    def write(k: int, p: dict[str, Any]) -> None:
        if writer is None or "image" not in p:
            return
        t_ns = p["capture_ns"]
        state["t0"] = t_ns if state["t0"] is None else state["t0"]
        skel, skel_boxes, rate = pair(t_ns)
        held_skel = state.get("held")
        last = state["last_k"]
        repeat = 1 if last is None else min(max(k - last, 1), 10)
        state["last_k"] = k
        tracked = any(key in p for key in ("masks", "tracks", "boxes"))
        caption = f"frame {k}"
        if tracked:
            state["overlay"] = (k, p.get("masks"), p.get("tracks"), p.get("boxes"))
        elif state["boxes_upto"] >= 0:
            held = state.get("overlay")
            if held is not None and k - held[0] <= HOLD_OVERLAY_FRAMES:
                # the tracker skipped this frame (newest wins): its last result, said so
                p = {**p, "masks": held[1], "tracks": held[2], "boxes": held[3]}
                caption = f"frame {k} (tracker skipped it: frame {held[0]}'s result)"
            else:
                caption = f"frame {k} (skipped by the tracker: newest frame wins)"
        writer.add(p["image"], p.get("masks"), p.get("tracks"), p.get("boxes"), caption,
                   skeleton=skel, skeleton_boxes=skel_boxes,
                   status=_status(k, (t_ns - state["t0"]) / 1e9, skel, rate, live,
                                  held_ms=None if held_skel is None else
                                  (t_ns - held_skel.capture_ns) / 1e6),
                   repeat=repeat)

    def write_ready(final: bool = False) -> None:
        for k in sorted(pending):
            p = pending[k]
            ready = final or len(pending) > MAX_PENDING or (
                k <= state["boxes_upto"]
                and (not expect_skeleton or state["skel_ns"] >= p.get("capture_ns", 0)))
            if not ready:
                break
            write(k, pending.pop(k))

    for stream, msg in events:
        if stream == "camera" and writer is not None and (writer.camera is None
                                                          or writer.camera[0] is None):
            writer.camera = camera_from_dict(msg)  # the pipeline's assumed camera (replay)
        elif stream == "video" and isinstance(msg, VideoFrame):
            pending.setdefault(msg.frame_id, {}).update(image=msg.pixels,
                                                        capture_ns=msg.capture_ns)
            if len(pending) > MAX_PENDING:  # boxes never came for these: draw them without
                write_ready()
        elif stream == "masks" and isinstance(msg, PartMasks) and msg.frame_id in pending:
            pending[msg.frame_id]["masks"] = msg
        elif stream == "tracks" and isinstance(msg, PointTracks) and msg.frame_id in pending:
            pending[msg.frame_id]["tracks"] = msg
        elif stream == "boxes_cam" and isinstance(msg, BoxFrame):
            cam_boxes += 1
            if msg.frame_id in pending:
                pending[msg.frame_id]["boxes"] = msg
            state["boxes_upto"] = max(state["boxes_upto"], msg.frame_id)
            write_ready()
        elif stream == "boxes" and isinstance(msg, BoxFrame):
            boxes.append(msg)
            boxes_by_ns[msg.capture_ns] = msg
            while len(boxes_by_ns) > 64:
                boxes_by_ns.pop(next(iter(boxes_by_ns)))
        elif stream == "skeleton" and isinstance(msg, SkeletonFrame):
            skeleton.append(msg)
            recent.append((msg, boxes_by_ns.get(msg.capture_ns)))
            state["skel_ns"] = max(state["skel_ns"], msg.capture_ns)
            write_ready()
    write_ready(final=True)
    result: dict[str, Any] = {"box_frames": len(boxes), "camera_rate_box_frames": cam_boxes,
                              "skeleton_frames": len(skeleton)}
    if writer is not None:
        writer.close()
        result["preview"] = str(writer.path) if writer.frames else None
        result["preview_frames"] = writer.frames
        result["preview_mode"] = preview_mode
    if boxes:
        npz, js = write_boxes(out, boxes, box_fps, names)
        result["boxes_npz"], result["boxes_json"] = str(npz), str(js)
    if skeleton:
        result["bvh"] = str(write_skeleton_bvh(out / "skeleton.bvh", skeleton, box_fps))
    return result


def recording_events(path: str | Path, report=None) -> Iterator[tuple[str, Any]]:  # noqa: ANN001
    """A recording's records as ``(stream, message)``."""
    from rt.recording import read_recording

    for rec in read_recording(path, report):
        yield rec.stream, rec.message
