"""Offline mode: the live stages' code, in one process, as fast as the CPU allows.

:func:`replay` feeds VideoFrames (from a video file, an image folder, an RGB-D folder or a
recording) through the same workers the live graph runs -- :class:`TrackWorker`,
:class:`BoxWorker` and, when a model exists, :class:`GeneratorWorker` -- losslessly and
without pacing, and yields every ``(stream, message)`` in order, each stamped like the live
graph stamps it. :func:`render_session` turns such a sequence (or a live recording's
records) into the session's outputs: ``boxes.npz``/``boxes.json`` (20 fps), ``skeleton.bvh``
(when there are skeleton frames) and ``preview.mp4`` (frames with masks, tracks and boxes).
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
        chain.append(("generator", GeneratorWorker(**({"model_dir": model_dir}
                                                      if model_dir else {}))))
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

    try:
        for vf in frames:
            vf = vf.with_stamp("capture")
            stats.frames += 1
            yield "video", vf
            yield from downstream(0, _run("track", track, "video", vf, stats))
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


def render_session(events: Iterable[tuple[str, Any]], out_dir: str | Path, *,
                   camera: dict[str, Any] | None, names: list[str], fps: float = 30.0,
                   preview: bool = True, box_fps: float = 20.0) -> dict[str, Any]:
    """Write boxes, BVH and preview from a ``(stream, message)`` sequence; returns what was
    written (paths) and counts. Frames wait (a few, bounded) for their boxes to arrive."""
    from rt.outputs import PreviewWriter, write_boxes, write_skeleton_bvh
    from rt.sources import camera_from_dict

    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    writer = PreviewWriter(out / "preview.mp4", fps, camera_from_dict(camera), names) \
        if preview else None
    pending: dict[int, dict[str, Any]] = {}
    boxes: list[BoxFrame] = []
    skeleton: list[SkeletonFrame] = []
    cam_boxes = 0

    def write_upto(fid: int | None) -> None:
        for k in sorted(pending):
            if fid is not None and k > fid:
                break
            p = pending.pop(k)
            if writer is not None and "image" in p:
                writer.add(p["image"], p.get("masks"), p.get("tracks"), p.get("boxes"),
                           f"frame {k}")

    for stream, msg in events:
        if stream == "video" and isinstance(msg, VideoFrame):
            pending.setdefault(msg.frame_id, {})["image"] = msg.pixels
            if len(pending) > 120:  # boxes never came for these: draw them without
                write_upto(min(pending) + 60)
        elif stream == "masks" and isinstance(msg, PartMasks) and msg.frame_id in pending:
            pending[msg.frame_id]["masks"] = msg
        elif stream == "tracks" and isinstance(msg, PointTracks) and msg.frame_id in pending:
            pending[msg.frame_id]["tracks"] = msg
        elif stream == "boxes_cam" and isinstance(msg, BoxFrame):
            cam_boxes += 1
            if msg.frame_id in pending:
                pending[msg.frame_id]["boxes"] = msg
            write_upto(msg.frame_id)
        elif stream == "boxes" and isinstance(msg, BoxFrame):
            boxes.append(msg)
        elif stream == "skeleton" and isinstance(msg, SkeletonFrame):
            skeleton.append(msg)
    write_upto(None)
    result: dict[str, Any] = {"box_frames": len(boxes), "camera_rate_box_frames": cam_boxes,
                              "skeleton_frames": len(skeleton)}
    if writer is not None:
        writer.close()
        result["preview"] = str(writer.path) if writer.frames else None
        result["preview_frames"] = writer.frames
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
