"""``dancingbox process RECORDING_OR_VIDEO``: the offline mode (as fast as the CPU allows).

Input: a session recording (a folder of ``segment-*.dbrec``), a video file, an image folder,
or an RGB-D folder (``--rgbd``). The frames go through the live stages' own code
(:func:`rt.offline.replay`; on two cores the capture chain runs in a child process beside the
generator, ``--workers``), and ``--out`` receives ``boxes.npz``/``boxes.json``
(20 fps), ``preview.mp4`` and, when a generator model exists, ``skeleton.bvh``.

Clicks: ``--clicks`` (frame 0's pixels), or for a recording the clicks it recorded.
``--json OUT`` writes throughput (fps), per-stage processing ms and the outputs.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="a recording folder, a video file, an image folder, or an "
                   "RGB-D folder (with --rgbd)")
    p.add_argument("--clicks", default=None,
                   help="part clicks on frame 0: 'head:120,80 body:150,200;160,210 "
                   "[ground:x,y]' (required unless the recording holds clicks)")
    p.add_argument("--out", default="out", help="output folder (default ./out)")
    p.add_argument("--json", metavar="OUT", help="write the run's figures as JSON to OUT")
    p.add_argument("--rgbd", action="store_true", help="the input is a dancingbox-rgbd folder")
    p.add_argument("--no-depth", action="store_true", help="ignore depth (monocular)")
    p.add_argument("--no-preview", action="store_true", help="do not write preview.mp4")
    from capture.calibration import add_intrinsics_argument

    add_intrinsics_argument(p)
    from rt.demo import add_preview_argument

    add_preview_argument(p)
    p.add_argument("--model-dir", default=None,
                   help="generator model folder (default models/weights/generator)")
    p.add_argument("--workers", type=int, choices=(1, 2), default=None,
                   help="processes: 2 runs the capture chain and the generator side by side "
                   "on two cores (default when the machine has two), 1 in one process; the "
                   "outputs are the same")


def _recording_input(path: Path) -> tuple[list, dict[str, Any] | None, list[str], float,
                                          dict[str, Any]]:
    """(recorded clicks, camera, part names, fps, session.json)."""
    from rt.messages import Click
    from rt.recording import read_recording, read_session

    session = read_session(path)
    clicks = [r.message for r in read_recording(path)
              if r.stream == "control" and isinstance(r.message, Click)]
    source = session.get("source")
    fps = float(source.get("fps", 30.0)) if isinstance(source, dict) else 30.0
    return clicks, session.get("camera"), list(session.get("part_names", [])), fps, session


def run(args: argparse.Namespace) -> int:
    from capture.prompts import PromptError, parse_clicks
    from rt.control import CommandError, clicks_to_messages
    from rt.offline import (
        CaptureChain,
        FrameSource,
        ReplayStats,
        render_session,
        replay,
        usable_cores,
    )
    from rt.recording import RecordingError, is_recording
    from rt.sources import SourceConfigError, build_source, intrinsics_camera, known_camera
    from rt.stages.generator_stage import availability

    src = Path(args.input)
    if not src.exists():
        print(f"dancingbox process: {src} does not exist", file=sys.stderr)
        return 2
    try:
        names = parse_clicks(args.clicks).names if args.clicks else []
        clicks = clicks_to_messages(args.clicks, 0) if args.clicks else []
        fps = 30.0
        if is_recording(src):
            rec_clicks, camera, rec_names, fps, session = _recording_input(src)
            if not clicks:
                clicks, names = rec_clicks, rec_names
            frames = FrameSource(recording=str(src))
        else:
            params = {"source": "rgbd" if args.rgbd else "file", "path": str(src)}
            camera = known_camera(params)
            frames = FrameSource(params, depth=not args.no_depth)
        camera = intrinsics_camera(args.intrinsics, camera)
        if not clicks:
            raise CommandError("no clicks: give --clicks 'name:x,y ...' (pixels of frame 0)")
        if not is_recording(src):
            build_source(params, realtime=False)  # a file that cannot be decoded fails here
    except (PromptError, CommandError, SourceConfigError, RecordingError) as e:
        print(f"dancingbox process: {e}", file=sys.stderr)
        return 2
    workers = getattr(args, "workers", None) or (2 if usable_cores() >= 2 else 1)
    source: FrameSource | CaptureChain = frames
    if workers == 2:  # the capture chain's process starts now: its start-up overlaps ours
        source = CaptureChain(frames, clicks, camera=camera, part_names=names,
                              use_depth=not args.no_depth)
    try:
        from capture.stability import StabilityReport

        why = availability(args.model_dir)
        stats = ReplayStats()
        stability = StabilityReport(names)  # issue 17: the masks' stability report
        events = replay(source, clicks, camera=camera, part_names=names,
                        generator=why is None, model_dir=args.model_dir,
                        use_depth=not args.no_depth, stats=stats, workers=workers)
        written = render_session(stability.tap(events), args.out, camera=camera, names=names,
                                 fps=fps, preview=not args.no_preview,
                                 preview_mode=args.preview, expect_skeleton=why is None)
    finally:
        if isinstance(source, CaptureChain):
            source.close()
    track_ms = stats.proc_ms.get("track", [])
    report = {**stats.to_json(),
              **stability.to_json(sorted(track_ms)[len(track_ms) // 2] if track_ms else None),
              "outputs": written,
              "generator": "ok" if why is None else f"unavailable: {why}"}
    print(f"processed {stats.frames} frames in {stats.seconds:.1f} s "
          f"({report['fps']:.1f} fps); boxes: {written['box_frames']} frames at 20 fps"
          + (f"; preview {written.get('preview')}" if written.get("preview") else ""))
    print(f"BVH: {written['bvh']}" if "bvh" in written else
          f"BVH: not written ({why or 'the generator published no frames'})")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0
