"""``dancingbox demo``: the full live graph on the built-in synthetic scene, scripted.

The synthetic scene knows where its parts are, so the demo clicks each part at the most
interior pixel of its ground-truth mask in frame 0 (the distance transform's maximum), runs
the live graph (capture -> track -> generator -> publish, plus the recorder) for
``--seconds`` (default 15) in real time at 30 fps, prints the latency summary (the
``glass-to-skeleton`` line, or ``glass-to-boxes`` while no generator model exists), then
turns the recording into ``preview.mp4``, ``boxes.npz``/``boxes.json`` and (with a
generator) ``skeleton.bvh`` in ``--out``; the preview shows the camera view beside the
generated skeleton in 3D (``--preview camera|skeleton|both``). The recording itself stays in
``OUT/recordings/demo-<time>`` (replay it with ``dancingbox process``) unless
``--discard-recording``.
"""

from __future__ import annotations

import argparse
import json
import shutil
import sys
import time
from pathlib import Path
from typing import Any

import numpy as np

from rt.graph import add_graph_arguments, graph_config, print_summary, standard_stages


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default=".", help="folder for the preview, boxes, BVH and the "
                   "recording (default: the current folder)")
    p.add_argument("--preset", default="humanoid6",
                   help="puppet preset (humanoid6, upper4, box1)")
    p.add_argument("--occluder", action="store_true", help="a hand sweeps over the puppet")
    p.add_argument("--discard-recording", action="store_true",
                   help="delete the session recording after writing the outputs")
    add_preview_argument(p)
    add_graph_arguments(p)
    p.set_defaults(seconds=15.0)


def add_preview_argument(p: argparse.ArgumentParser) -> None:
    """``--preview camera|skeleton|both`` (``demo`` and ``process``)."""
    from rt.skeleton_view import PREVIEW_MODES

    p.add_argument("--preview", choices=PREVIEW_MODES, default="both",
                   help="what preview.mp4 shows: the camera view (masks, points, projected "
                   "boxes), the generated skeleton in 3D over the ground grid, or both side "
                   "by side (default both)")


def scripted_clicks(scene) -> str:  # noqa: ANN001 - SyntheticScene
    """``--clicks`` text: each part at the most interior pixel of its frame-0 mask."""
    import cv2

    labels = scene.render(0).gt.labels
    words = []
    for k, name in enumerate(scene.part_names):
        mask = (labels == k + 1).astype(np.uint8)
        if not mask.any():
            continue  # hidden in frame 0
        dist = cv2.distanceTransform(mask, cv2.DIST_L2, 5)
        y, x = np.unravel_index(int(np.argmax(dist)), dist.shape)
        words.append(f"{name}:{x},{y}")
    return " ".join(words)


def run(args: argparse.Namespace) -> int:
    from rt.config import ConfigError
    from rt.control import clicks_to_messages
    from rt.live import generator_status, run_graph
    from rt.offline import recording_events, render_session
    from rt.recording import ReadReport
    from rt.sources import camera_to_dict, synthetic_scene
    from rt.transport import TransportError

    out = Path(args.out)
    src: dict[str, Any] = {"source": "synthetic", "preset": args.preset,
                           "occluder": bool(args.occluder)}
    try:
        scene = synthetic_scene(src)
    except (ValueError, KeyError) as e:
        print(f"dancingbox demo: {e}", file=sys.stderr)
        return 2
    clicks = scripted_clicks(scene)
    names = [w.split(":")[0] for w in clicks.split()]
    camera = camera_to_dict(scene.intrinsics, scene.world_from_camera)
    print(f"demo: {args.seconds:g} s of the synthetic '{args.preset}' scene at "
          f"{scene.fps:g} fps, {scene.intrinsics.width}x{scene.intrinsics.height}; "
          f"clicks (from frame 0's ground truth): {clicks}", file=sys.stderr)
    why = generator_status(args.model_dir)
    name = time.strftime("demo-%Y%m%d-%H%M%S")
    root = out / "recordings"
    session = {"source": src, "camera": camera, "part_names": names, "clicks": clicks}
    stages = standard_stages(src, camera=camera, part_names=names, generator=why is None,
                             model_dir=args.model_dir,
                             record={"root": str(root), "name": name, "session": session},
                             depth=not args.no_depth, window_delay=args.window_delay,
                             every_frame=args.track_every_frame,
                             max_side=getattr(args, "track_max_side", None),
                             max_fps=getattr(args, "capture_max_fps", None))
    unavailable = {} if why is None else {"skeleton": why}
    outputs = ["skeleton"] if why is None else ["boxes"]
    from rt.web.launch import WebError, web_from_args

    try:
        web = web_from_args(args, names=names, camera=camera, source="synthetic",
                            record_root=root)
    except WebError as e:
        print(f"dancingbox demo: {e}", file=sys.stderr)
        return 2
    try:
        cfg = graph_config(args, stages)
        report = run_graph(cfg, outputs, unavailable, initial=clicks_to_messages(clicks, 0),
                           quiet=args.quiet, on_start=web.attach if web else None)
    except (ConfigError, TransportError) as e:
        print(f"dancingbox demo: {e}", file=sys.stderr)
        return 2
    finally:
        if web is not None:
            web.stop()
    print_summary(report, outputs, unavailable)
    rec = root / name
    read = ReadReport()
    written = render_session(recording_events(rec, read), out, camera=camera, names=names,
                             fps=scene.fps, preview_mode=args.preview,
                             expect_skeleton=why is None, live=True)
    report["outputs"] = written
    report["recording"] = None if args.discard_recording else str(rec)
    print(f"wrote: preview {written.get('preview')} ({written.get('preview_frames', 0)} "
          f"frames), boxes {written.get('boxes_npz')} ({written['box_frames']} frames at 20 fps)",
          file=sys.stdout)
    if "bvh" in written:
        print(f"wrote: BVH {written['bvh']} ({written['skeleton_frames']} frames)")
    else:
        print(f"BVH: not written ({why or 'the generator published no frames'})")
    if read.torn:
        print(f"recording: stopped at a torn tail: {read.torn}", file=sys.stderr)
    if args.discard_recording:
        shutil.rmtree(rec, ignore_errors=True)
    else:
        print(f"recording: {rec} (replay: dancingbox process {rec})")
    if args.json:
        Path(args.json).write_text(json.dumps(report, indent=1))
    return 0
