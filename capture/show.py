"""``dancingbox capture show VIDEO --clicks ...``: run the capture chain on a video and draw it.

Writes ``PREFIX.mp4`` (every frame: masks, tracks, projected boxes, part names; a missing part's
box dashed grey) and ``PREFIX_strip.png`` (``--strip`` frames side by side). Boxes come out of
the sliding window ``delay`` frames late; each is drawn on its own frame. Without a calibration
the camera intrinsics (``--hfov``, 60 degrees by default) and the ground (a level camera, the
object's lowest point ``--distance`` metres away) are assumptions: they are printed and written
on the strip. ``--json OUT`` writes the masks' stability report (:mod:`capture.stability`: per
part tracked_frac, lost_frames, area_ratio_min/max, leak_frac, max_overlap; ms_per_frame), which
needs no ground truth; it is printed as a table too.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

import numpy as np

from capture.onnx_models import add_plugin_arguments
from capture.prompts import add_clicks_argument


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("video", help="video file to process (anything OpenCV/FFmpeg decodes)")
    add_clicks_argument(parser)
    parser.add_argument("--out", default="out/capture_show", metavar="PREFIX",
                        help="output prefix: writes PREFIX.mp4 and PREFIX_strip.png "
                             "(default out/capture_show)")
    parser.add_argument("--strip", type=int, default=6,
                        help="frames in the PNG strip, evenly spaced (default 6)")
    parser.add_argument("--max-frames", type=int, default=None,
                        help="stop after this many frames (default: the whole video)")
    parser.add_argument("--hfov", type=float, default=60.0,
                        help="assumed horizontal field of view in degrees (default 60)")
    parser.add_argument("--json", metavar="OUT", default=None,
                        help="write the masks' stability report (capture.stability: per part "
                             "tracked_frac, lost_frames, area_ratio_min/max, leak_frac, "
                             "max_overlap; ms_per_frame) to this JSON file")
    parser.add_argument("--distance", type=float, default=1.0,
                        help="assumed distance in metres from the camera to the object's base "
                             "when there is no ground calibration (default 1.0)")
    add_plugin_arguments(parser, depth=True)
    from capture.calibration import add_intrinsics_argument

    add_intrinsics_argument(parser)


def _strip(images: list[np.ndarray], caption: list[str]) -> np.ndarray:
    """Frames side by side with a caption band below. -> (H', W', 3) uint8."""
    import cv2

    row = np.concatenate([np.pad(im, ((0, 0), (0, 4), (0, 0))) for im in images], axis=1)
    band = np.full((16 * len(caption) + 8, row.shape[1], 3), 255, np.uint8)
    for i, line in enumerate(caption):
        cv2.putText(band, line, (6, 16 * i + 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (0, 0, 0), 1,
                    cv2.LINE_AA)
    return np.concatenate([row, band], axis=0)


def run(args: argparse.Namespace) -> int:
    import cv2

    from capture.draw import draw_result
    from capture.onnx_models import ModelError
    from capture.pipeline import CapturePipeline, PipelineConfig
    from capture.prompts import PromptError, parse_clicks
    from capture.sources.base import SourceError
    from capture.sources.video_file import VideoFileSource
    from capture.stability import StabilityReport, format_report
    from capture.types import CameraIntrinsics

    if not Path(args.video).is_file():
        print(f"capture show: video {args.video!r} not found", file=sys.stderr)
        return 2
    from capture.calibration import CalibrationError, read_camera_file

    try:
        intr, wfc = (read_camera_file(args.intrinsics) if args.intrinsics
                     else (None, None))
        prompts = parse_clicks(args.clicks)
        pipe = CapturePipeline(PipelineConfig(
            segmenter_model=args.segmenter, tracker_model=args.tracker,
            depth_model=args.depth_model, hfov_deg=args.hfov,
            assumed_distance_m=args.distance, intrinsics=intr, world_from_camera=wfc))
    except (PromptError, ModelError, CalibrationError) as exc:
        print(f"capture show: {exc}", file=sys.stderr)
        return 2
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    src = VideoFileSource(args.video, hfov_deg=args.hfov)
    held: dict[int, tuple[np.ndarray, object]] = {}  # frame_id -> (image, result) until boxed
    drawn: list[np.ndarray] = []
    writer = None
    stage: dict[str, list[float]] = {}
    report = StabilityReport(prompts.names)
    n = 0

    def draw(boxes) -> None:  # noqa: ANN001 - a BoxEstimate
        nonlocal writer
        image, res = held.pop(boxes.frame_id)
        vis = draw_result(image, res.labels, res.tracks, boxes, pipe.intrinsics,
                          pipe.world_from_camera, pipe.names)
        cv2.putText(vis, f"frame {boxes.frame_id}", (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.45,
                    (255, 255, 255), 1, cv2.LINE_AA)
        if writer is None:
            h, w = vis.shape[:2]
            writer = cv2.VideoWriter(str(out) + ".mp4", cv2.VideoWriter_fourcc(*"mp4v"),
                                     src.fps, (w, h))
        writer.write(vis)
        drawn.append(vis)

    try:
        for frame in src.frames():
            if args.max_frames is not None and n >= args.max_frames:
                break
            if n == 0:
                try:
                    res = pipe.prompt(prompts, frame)
                except PromptError as exc:
                    print(f"capture show: {exc}", file=sys.stderr)
                    return 2
            else:
                res = pipe.process(frame)
                for k, v in res.stage_ms.items():
                    stage.setdefault(k, []).append(v)
            held[frame.frame_id] = (frame.image, res)
            report.add(frame.frame_id, frame.image, res.labels)
            for ev in res.events:
                if ev.level == "warning":
                    print(f"frame {ev.frame_id}: {ev.message}", file=sys.stderr)
            if res.boxes is not None:
                draw(res.boxes)
            n += 1
            if n % 50 == 0:
                print(f"{n} frames", file=sys.stderr, flush=True)
    except SourceError as exc:
        print(f"capture show: {exc}", file=sys.stderr)
        return 2
    for boxes in pipe.flush():
        draw(boxes)
    if writer is not None:
        writer.release()
    if not drawn:
        print("capture show: the video has no frames", file=sys.stderr)
        return 2
    assumptions = list(pipe.assumptions)
    given = CameraIntrinsics.from_fov(drawn[0].shape[1], drawn[0].shape[0], args.hfov)
    if pipe.intrinsics == given and not any(a.startswith("intrinsics") for a in assumptions):
        assumptions.insert(0, f"intrinsics: {args.hfov:g} deg horizontal FOV, principal point "
                              f"at the centre (f = {given.fx:.1f} px)")
    pick = np.linspace(0, len(drawn) - 1, max(1, min(args.strip, len(drawn)))).round()
    caption = [f"{Path(args.video).name}: {len(drawn)} frames, parts {', '.join(pipe.names)}; "
               f"boxes {pipe.cfg.window.delay} frames late"] + [f"assumed {a}" for a in assumptions]
    cv2.imwrite(str(out) + "_strip.png", _strip([drawn[int(i)] for i in pick], caption))
    for a in assumptions:
        print(f"assumed {a}")
    med = {k: float(np.median(v)) for k, v in stage.items()}
    print("per-stage median ms: " + ", ".join(f"{k} {v:.1f}" for k, v in med.items()))
    print(f"wrote {out}.mp4 and {out}_strip.png")
    stability = report.to_json(med.get("total"))
    print(format_report(stability))
    if args.json:
        Path(args.json).write_text(json.dumps(stability, indent=1))
        print(f"wrote {args.json}")
    return 0
