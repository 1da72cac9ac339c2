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

import dataclasses
import os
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
    #: CPU seconds (all threads) per process of the replay: ``main`` (this one, while it
    #: replayed) and, with two workers, ``chain`` (the capture chain's, start-up included)
    cpu_s: dict[str, float] = field(default_factory=dict)
    workers: int = 1

    def to_json(self) -> dict[str, Any]:
        return {"frames": self.frames, "seconds": round(self.seconds, 3),
                "fps": round(self.frames / self.seconds, 2) if self.seconds > 0 else 0.0,
                "workers": self.workers,
                "cpu_s": {k: round(v, 2) for k, v in self.cpu_s.items()},
                "proc_ms": {k: summarize(v) for k, v in self.proc_ms.items()}}


def _run(name: str, worker: Worker, stream: str, msg: DataMessage,
         stats: ReplayStats) -> list[tuple[str, DataMessage]]:
    t0 = time.perf_counter()
    outs = [(s, m.with_stamp(name)) for s, m in worker.process(stream, msg)]
    stats.proc_ms.setdefault(name, []).append((time.perf_counter() - t0) * 1e3)
    return outs


@dataclass(frozen=True)
class FrameSource:
    """Where :func:`replay`'s frames come from, in a form another process can open: a file,
    image-folder or RGB-D source (``params`` of :func:`source_frames`, ``depth``) or a session
    recording's video frames (``recording``, a folder)."""

    params: dict[str, Any] | None = None
    depth: bool = True
    recording: str | None = None

    def frames(self) -> Iterator[VideoFrame]:
        if self.recording is not None:
            from rt.recording import read_recording

            return (r.message for r in read_recording(self.recording) if r.stream == "video")
        return source_frames(dict(self.params or {}), self.depth)


def replay(frames: Iterable[VideoFrame] | FrameSource | CaptureChain, clicks: list[Click], *,
           camera: dict[str, Any] | None = None, part_names: list[str] | None = None,
           generator: bool = False, model_dir: str | None = None, use_depth: bool = True,
           stats: ReplayStats | None = None,
           workers: int | None = None) -> Iterator[tuple[str, DataMessage]]:
    """Run the stage chain over ``frames``; yields ``(stream, message)`` in order, the input
    frames included (stream ``video``). ``clicks`` are applied like the live UI's.

    ``workers``: 2 runs the capture chain (decoding, the track stage, the 20 fps resampling)
    in a child process (:class:`CaptureChain`) and the generator here, so the two use two
    cores at once (a pipeline: the generator answers frame t while the child tracks frame
    t + 1); 1 runs everything in this process. Both give the same messages in the same order:
    each stage sees exactly the inputs it sees in one process. Default: 2 when ``frames`` is
    a :class:`FrameSource` (the child opens it itself) and this process may use two cores or
    more, else 1. ``frames`` may also be a :class:`CaptureChain` started earlier (its own
    clicks, camera and parts apply), so that its start-up overlaps the caller's."""
    stats = stats if stats is not None else ReplayStats()
    if workers is None:
        workers = 2 if isinstance(frames, CaptureChain) or (
            isinstance(frames, FrameSource) and usable_cores() >= 2) else 1
    if isinstance(frames, CaptureChain) or workers >= 2:
        if not isinstance(frames, FrameSource | CaptureChain):
            raise ValueError("replay(workers=2) needs a FrameSource (the child opens it)")
        chain = frames if isinstance(frames, CaptureChain) else CaptureChain(
            frames, clicks, camera=camera, part_names=part_names, use_depth=use_depth)
        yield from chain.replay(generator=generator, model_dir=model_dir, stats=stats)
        return
    if isinstance(frames, FrameSource):
        frames = frames.frames()
    t_start, c_start = time.perf_counter(), time.process_time()
    gen = _generator(part_names, model_dir) if generator else None
    try:
        for stream, msg in _capture_chain(frames, clicks, camera=camera,
                                          part_names=part_names, use_depth=use_depth,
                                          stats=stats):
            yield stream, msg
            if gen is not None and stream == "boxes":
                yield from _run("generator", gen, stream, msg, stats)
    finally:
        stats.seconds = time.perf_counter() - t_start
        stats.cpu_s["main"] = time.process_time() - c_start
        if gen is not None:
            gen.close()


def usable_cores() -> int:
    """Cores this process may run on (its affinity mask where the OS has one)."""
    try:
        return len(os.sched_getaffinity(0))
    except (AttributeError, OSError):
        return os.cpu_count() or 1


def _generator(part_names: list[str] | None, model_dir: str | None) -> Worker:
    from rt.stages.generator_stage import GeneratorWorker

    gen = GeneratorWorker(part_names=part_names or [],
                          **({"model_dir": model_dir} if model_dir else {}))
    gen.open(WorkerContext("generator", dict(gen.params), offline=True))
    return gen


def _box_stage() -> Worker:
    from rt.stages.box_stage import BoxWorker

    box = BoxWorker()
    box.open(WorkerContext("box", dict(box.params), offline=True))
    return box


def _capture_chain(frames: Iterable[VideoFrame], clicks: list[Click], *,
                   camera: dict[str, Any] | None, part_names: list[str] | None,
                   use_depth: bool, stats: ReplayStats,
                   box: bool = True) -> Iterator[tuple[str, Any]]:
    """The track stage and (``box``) the box stage over ``frames``: every
    ``(stream, message)`` in order (the generator, when there is one, takes each ``boxes``
    message as it comes). Without ``box`` the camera-rate boxes are not resampled here."""
    from rt.stages.track_stage import TrackWorker

    track = TrackWorker(camera=camera, part_names=part_names or [], use_depth=use_depth)
    track.open(WorkerContext("track", dict(track.params), offline=True))
    boxes = _box_stage() if box else None
    for c in clicks:
        track.on_control(c)

    def boxed(items: list[tuple[str, DataMessage]]) -> Iterator[tuple[str, Any]]:
        for stream, msg in items:
            yield stream, msg
            if boxes is not None and stream == "boxes_cam":
                yield from _run("box", boxes, stream, msg, stats)

    announced = camera is not None
    try:
        for vf in frames:
            vf = vf.with_stamp("capture")
            stats.frames += 1
            yield "video", vf
            yield from boxed(_run("track", track, "video", vf, stats))
            if not announced and track.pipe is not None and track.pipe.intrinsics is not None:
                # the camera the pipeline assumed (no calibration): the preview projects the
                # boxes with it (stream "camera", a rt.sources camera map)
                from rt.sources import camera_to_dict

                announced = True
                yield "camera", camera_to_dict(track.pipe.intrinsics, track.pipe.world_from_camera)
        yield from boxed([(s, m.with_stamp("track")) for s, m in track.flush()])
    finally:
        track.close()
        if boxes is not None:
            boxes.close()


# ------------------------------------------------------------------ two processes

#: Frames the child may run ahead of this process (messages queued between the two; each
#: holds one frame's video, masks, tracks and boxes, about 1.3 MB at 640x480).
PARALLEL_AHEAD = 32
#: Seconds without a message from a child that has died before its end message.
CHILD_POLL_MS = 500


class CaptureChain:
    """The capture chain of :func:`replay` (decoding and the track stage) in a child process,
    started at construction: :meth:`replay` then yields every ``(stream, message)`` in the
    one-process order, with the 20 fps resampling and the generator run here.

    The child (``python -m rt.offline``: it imports only what the chain needs, and exits by
    itself when this process is gone) sends one ZeroMQ message per camera frame over a
    private ipc socket: that frame's ``(stream, message)`` list as a msgpack header and each
    array as a zero-copy part, rebuilt here through the message types' own constructors
    (which validate; no pickle; the masks skip the wire codec's zlib, 1.7 ms a frame for
    both sides: :func:`pack_events`). ZeroMQ's own I/O threads move the bytes, so neither
    side waits for the other's Python thread; the child blocks only when it is
    :data:`PARALLEL_AHEAD` frames ahead. Both keep OpenCV's default thread pool, as the one
    process did: on an idle machine the child's second thread uses what the generator
    leaves of the other core."""

    def __init__(self, source: FrameSource, clicks: list[Click], *,
                 camera: dict[str, Any] | None = None, part_names: list[str] | None = None,
                 use_depth: bool = True) -> None:
        import subprocess
        import sys
        import tempfile

        import msgpack
        import zmq

        from rt.messages import encode_single

        self.t_start = time.perf_counter()
        self.run_dir = tempfile.mkdtemp(prefix="dbx-offline-")  # 0700: only this user
        endpoint = f"ipc://{self.run_dir}/chain.sock"
        self.ctx = zmq.Context(io_threads=1)
        self.pull = self.ctx.socket(zmq.PULL)
        self.pull.linger = 0
        self.pull.rcvhwm = PARALLEL_AHEAD
        self.pull.bind(endpoint)
        env = dict(os.environ)
        env["PYTHONPATH"] = os.pathsep.join(dict.fromkeys(
            p or os.getcwd() for p in sys.path if p == "" or Path(p).is_dir()))
        # its own session, as a live stage (rt.procs): a terminal's Ctrl-C reaches only this
        # process, which then ends the child; and the scheduler's per-session share
        # (autogroup) counts it apart, as it counts the stages of the live graph
        self.child = subprocess.Popen([sys.executable, "-m", "rt.offline"],
                                      stdin=subprocess.PIPE, env=env, start_new_session=True)
        try:
            self.child.stdin.write(msgpack.packb({
                "endpoint": endpoint, "source": dataclasses.asdict(source),
                "clicks": [encode_single(c) for c in clicks], "camera": camera,
                "part_names": list(part_names or []), "use_depth": bool(use_depth),
                "parent_pid": os.getpid()}, use_bin_type=True))
            self.child.stdin.close()
        except BrokenPipeError:
            pass  # it died at once: replay() says so
        self.names = list(part_names or [])
        self.done = False  # the child sent its end message

    def replay(self, *, generator: bool = False, model_dir: str | None = None,
               stats: ReplayStats | None = None) -> Iterator[tuple[str, Any]]:
        """Every ``(stream, message)`` of the chain, the generator's after each ``boxes``
        message (as :func:`replay`); closes the chain at the end."""
        stats = stats if stats is not None else ReplayStats()
        stats.workers = 2
        c_start = time.process_time()
        gen = None
        box = _box_stage()  # here: the child only tracks (the chain's longest step)
        try:
            gen = _generator(self.names, model_dir) if generator else None
            while True:
                if not self.pull.poll(CHILD_POLL_MS):
                    if self.child.poll() is not None:
                        raise RuntimeError(f"the capture chain's process exited (code "
                                           f"{self.child.returncode}) before the end of the "
                                           "frames")
                    continue
                kind, payload = unpack_events(self.pull.recv_multipart(copy=False))
                if kind == "error":
                    raise RuntimeError(f"the capture chain failed:\n{payload}")
                if kind == "end":
                    self.done = True
                    for name, ms in payload["proc_ms"].items():
                        stats.proc_ms.setdefault(name, []).extend(ms)
                    stats.cpu_s["chain"] = float(payload["cpu_s"])
                    break
                for stream, msg in payload:
                    if stream == "video":
                        stats.frames += 1
                    yield stream, msg
                    if stream != "boxes_cam":
                        continue
                    for out, boxes in _run("box", box, stream, msg, stats):
                        yield out, boxes
                        if gen is not None and out == "boxes":
                            yield from _run("generator", gen, out, boxes, stats)
        finally:
            stats.seconds = time.perf_counter() - self.t_start
            stats.cpu_s["main"] = time.process_time() - c_start
            box.close()
            if gen is not None:
                gen.close()
            self.close()

    def close(self) -> None:
        """Stop the child (if it still runs) and remove the socket's folder."""
        import shutil
        import subprocess

        if self.pull.closed:
            return
        self.pull.close(0)
        self.ctx.term()
        if not self.done:  # stopped early (or it failed): nothing it still sends is wanted
            self.child.kill()
        try:
            self.child.wait(2.0)
        except subprocess.TimeoutExpired:
            self.child.kill()
            self.child.wait()
        shutil.rmtree(self.run_dir, ignore_errors=True)


def _chain_child(endpoint: str, source: FrameSource, clicks: list[Click],
                 camera: dict[str, Any] | None, part_names: list[str] | None,
                 use_depth: bool, parent_pid: int | None = None) -> None:
    """The child of :class:`CaptureChain`: the capture chain, one message per frame; it
    exits by itself when the parent is gone."""
    import traceback

    import zmq

    from rt.runner import watch_parent

    watch_parent(parent_pid)
    ctx = zmq.Context(io_threads=1)
    push = ctx.socket(zmq.PUSH)
    # every message must arrive, however long the parent takes to start reading (it loads the
    # generator first: seconds with the motion library's indexes); the child still ends when
    # the parent does (watch_parent), so waiting for ever cannot leave it behind
    push.linger = -1
    push.sndhwm = PARALLEL_AHEAD
    push.connect(endpoint)

    def send(kind: str, payload: Any) -> None:
        push.send_multipart(pack_events(kind, payload), copy=False)

    stats = ReplayStats()
    try:
        batch: list[tuple[str, Any]] = []
        for stream, msg in _capture_chain(_prefetched(source.frames()), clicks, camera=camera,
                                          part_names=part_names, use_depth=use_depth,
                                          stats=stats, box=False):
            if stream == "video" and batch:
                send("events", batch)
                batch = []
            batch.append((stream, msg))
        if batch:
            send("events", batch)
        send("end", {"proc_ms": stats.proc_ms, "cpu_s": time.process_time()})
    except BaseException:  # noqa: BLE001 - reported to the parent, which raises it
        send("error", traceback.format_exc())
    finally:
        push.close()
        ctx.term()


def _prefetched(items: Iterator[Any], ahead: int = 4) -> Iterator[Any]:
    """``items`` read by a thread of their own, up to ``ahead`` ahead: decoding (OpenCV
    releases the GIL while it decodes) overlaps the capture chain's work on earlier frames.
    The items and their order are unchanged; an exception is raised here, in order."""
    import queue
    import threading

    q: queue.Queue = queue.Queue(maxsize=ahead)
    end = object()
    stop = threading.Event()

    def read() -> None:
        try:
            for item in items:
                while not stop.is_set():
                    try:
                        q.put((item, None), timeout=0.1)
                        break
                    except queue.Full:
                        continue
                if stop.is_set():
                    return
            q.put((end, None))
        except BaseException as e:  # noqa: BLE001 - handed to the reading side
            q.put((end, e))

    thread = threading.Thread(target=read, name="decode", daemon=True)
    thread.start()
    try:
        while True:
            item, error = q.get()
            if item is end:
                if error is not None:
                    raise error
                return
            yield item
    finally:
        stop.set()


def _chain_main() -> int:
    """``python -m rt.offline``: the child of :class:`CaptureChain` (its arguments come as
    msgpack on stdin from the parent)."""
    import sys

    import msgpack

    from rt.messages import decode_single

    a = msgpack.unpackb(sys.stdin.buffer.read(), raw=False)
    _chain_child(a["endpoint"], FrameSource(**a["source"]),
                 [decode_single(c) for c in a["clicks"]], a["camera"], a["part_names"],
                 a["use_depth"], a["parent_pid"])
    return 0


def pack_events(kind: str, payload: Any) -> list[Any]:
    """One message of the chain's link: ``kind`` ``events`` with a list of
    ``(stream, message)`` (a DataMessage, or a plain map for ``camera``), or ``end`` /
    ``error`` with a plain payload. Part 0 is msgpack: each message as its type's tag and
    fields, every array field as (dtype, shape, part index); the arrays follow as zero-copy
    parts. :func:`unpack_events` rebuilds the messages through their constructors."""
    import msgpack
    import numpy as np

    if kind != "events":
        return [msgpack.packb([kind, payload], use_bin_type=True)]
    parts: list[Any] = []
    items = []
    for stream, msg in payload:
        if not isinstance(msg, DataMessage):
            items.append([stream, None, msg])
            continue
        fields: dict[str, Any] = {}
        for f in dataclasses.fields(msg):
            v = getattr(msg, f.name)
            if isinstance(v, np.ndarray):
                a = np.ascontiguousarray(v)
                fields[f.name] = {"dtype": a.dtype.str, "shape": list(a.shape),
                                  "part": len(parts) + 1}
                parts.append(a.data)
            else:
                fields[f.name] = v
        items.append([stream, type(msg).TAG, fields])
    return [msgpack.packb([kind, items], use_bin_type=True), *parts]


def unpack_events(frames: list[Any]) -> tuple[str, Any]:
    """``(kind, payload)`` of a :func:`pack_events` message (zmq frames or buffers)."""
    import msgpack
    import numpy as np

    from rt.messages import MESSAGE_TYPES

    bufs = [getattr(f, "buffer", f) for f in frames]
    kind, items = msgpack.unpackb(bufs[0], raw=False)
    if kind != "events":
        return kind, items
    out = []
    for stream, tag, fields in items:
        if tag is None:
            out.append((stream, fields))
            continue
        for name, v in fields.items():
            if isinstance(v, dict) and set(v) == {"dtype", "shape", "part"}:
                fields[name] = np.frombuffer(bufs[v["part"]], np.dtype(v["dtype"])).reshape(
                    v["shape"])
        fields["stamps"] = tuple(tuple(st) for st in fields.get("stamps", ()))
        out.append((stream, MESSAGE_TYPES[tag](**fields)))
    return kind, out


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


if __name__ == "__main__":  # run the module's own (imported) copy: one set of classes
    from rt.offline import _chain_main as main

    raise SystemExit(main())
