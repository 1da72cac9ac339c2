"""``dancingbox bench offline``: a 10 s clip end to end (capture -> boxes -> motion -> BVH) as
fast as the CPU allows, against the paper's offline pipeline.

The clip is the built-in synthetic puppet scene rendered to a video file first (rendering is
not timed), or your own ``--video`` with ``--clicks``. The timed part is exactly
``dancingbox process CLIP`` (:mod:`rt.process`): decoding, segmentation + point tracking +
sliding-window boxes (monocular: a video file has no depth), 20 fps resampling, the
streaming generator and the BVH (``--preview`` adds the preview video). On two cores or more
the capture chain and the generator run side by side in two processes (``--workers 1``: one
process; the outputs are the same); the JSON gives each process's CPU seconds. Reported: wall time,
its ratio to the clip's duration (below 1: faster than real time) and, beside it, the paper's
figure: 160 s for a clip on an NVIDIA RTX 4090 (SAM2 + pi3 + CoTracker3 + a 1000-step
diffusion model), a different method on a desktop GPU, whereas this runs on whatever this
machine is (the JSON records its CPU, cores and load).

    dancingbox bench offline [--seconds 10] [--json bench-offline.json]
    dancingbox bench offline --video clip.mp4 --clicks "head:320,120 body:330,260"
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

#: The paper's offline processing time for one clip, and where it was measured.
PAPER_WALL_S = 160.0
PAPER_CLIP_S = 10.0
PAPER_HARDWARE = "NVIDIA RTX 4090 (desktop GPU); SAM2 + pi3 + CoTracker3 + MDM/ControlNet"


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=10.0,
                   help="length of the rendered synthetic clip (default 10 s, the paper's)")
    p.add_argument("--fps", type=float, default=30.0, help="frame rate of the rendered clip")
    p.add_argument("--width", type=int, default=640, help="rendered clip width")
    p.add_argument("--height", type=int, default=480, help="rendered clip height")
    p.add_argument("--preset", default="humanoid6",
                   help="synthetic puppet preset (humanoid6, upper4, box1)")
    p.add_argument("--occluder", action="store_true", help="a hand sweeps over the puppet")
    p.add_argument("--video", default=None,
                   help="time this video file instead of the synthetic clip (needs --clicks)")
    p.add_argument("--clicks", default=None, help="part clicks on frame 0 of --video")
    p.add_argument("--out", default="bench-offline",
                   help="folder for the clip and the outputs (default ./bench-offline)")
    p.add_argument("--preview", action="store_true", help="also write preview.mp4 (timed)")
    p.add_argument("--provider", choices=("auto", "cpu", "cuda"), default="auto",
                   help="onnxruntime execution provider for the generator")
    p.add_argument("--model-dir", default=None,
                   help="generator model folder (default models/weights/generator)")
    p.add_argument("--workers", type=int, choices=(1, 2), default=None,
                   help="dancingbox process --workers: 2 = capture chain and generator on two "
                   "cores (default on a 2-core machine), 1 = one process")
    p.add_argument("--json", metavar="OUT", default="bench-offline.json",
                   help="write the figures here (default bench-offline.json)")


def render_clip(path: Path, *, seconds: float, fps: float, width: int, height: int,
                preset: str, occluder: bool) -> tuple[str, float]:
    """Render the synthetic scene to an mp4; returns (clicks text for frame 0, render s)."""
    import cv2

    from rt.demo import scripted_clicks
    from rt.sources import synthetic_scene

    scene = synthetic_scene({"preset": preset, "width": width, "height": height, "fps": fps,
                             "occluder": occluder})
    t0 = time.perf_counter()
    path.parent.mkdir(parents=True, exist_ok=True)
    writer = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), fps, (width, height))
    if not writer.isOpened():
        raise OSError(f"cannot write {path} (OpenCV's mp4v encoder)")
    try:
        for i in range(round(seconds * fps)):
            writer.write(scene.render_grab(i).image)
    finally:
        writer.release()
    return scripted_clicks(scene), time.perf_counter() - t0


def clip_seconds(path: Path) -> tuple[int, float]:
    """(frames, seconds) of a video file from its header."""
    import cv2

    cap = cv2.VideoCapture(str(path))
    try:
        n, fps = int(cap.get(cv2.CAP_PROP_FRAME_COUNT)), float(cap.get(cv2.CAP_PROP_FPS) or 30)
    finally:
        cap.release()
    return n, n / fps if fps > 0 else 0.0


def run(args: argparse.Namespace) -> int:
    from bench.monitor import machine
    from models.inference import PROVIDER_ENV, session_providers
    from rt import process

    out = Path(args.out)
    try:
        providers = session_providers(args.provider)
    except ValueError as e:
        print(f"dancingbox bench offline: {e}", file=sys.stderr)
        return 2
    render_s = None
    if args.video:
        clip, clicks = Path(args.video), args.clicks
        if not clip.is_file() or not clicks:
            print("dancingbox bench offline: --video needs an existing file and --clicks",
                  file=sys.stderr)
            return 2
    else:
        clip = out / "clip.mp4"
        print(f"rendering a {args.seconds:g} s synthetic clip ({args.preset}, {args.width}x"
              f"{args.height} at {args.fps:g} fps) to {clip} (not timed) ...", file=sys.stderr)
        clicks, render_s = render_clip(clip, seconds=args.seconds, fps=args.fps,
                                       width=args.width, height=args.height,
                                       preset=args.preset, occluder=args.occluder)
    frames, seconds = clip_seconds(clip)
    os.environ[PROVIDER_ENV] = args.provider  # read by the generator's onnxruntime session
    figures = out / "process.json"
    parser = argparse.ArgumentParser()
    process.add_arguments(parser)  # every flag of `process` at its default, then ours
    ns = parser.parse_args([str(clip)])
    vars(ns).update(clicks=clicks, out=str(out / "outputs"), json=str(figures), rgbd=False,
                    no_depth=True, no_preview=not args.preview, model_dir=args.model_dir,
                    workers=args.workers)
    t0 = time.perf_counter()
    code = process.run(ns)
    wall = time.perf_counter() - t0
    if code != 0:
        return code
    proc = json.loads(figures.read_text())
    result = offline_report(clip, frames, seconds, wall, proc, args.provider, providers)
    result.update(render_s=None if render_s is None else round(render_s, 2), machine=machine())
    print(f"offline: {frames} frames ({seconds:.1f} s of video) end to end in {wall:.1f} s "
          f"= {result['ratio_to_realtime']:.2f} x real time ({result['fps']:.1f} fps); "
          f"paper: {PAPER_WALL_S:g} s for a {PAPER_CLIP_S:g} s clip on an RTX 4090 "
          f"= {result['paper']['ratio_to_realtime']:.0f} x real time")
    print(f"generator: {result['generator']}; onnxruntime provider {args.provider} -> "
          f"{providers[0]}; {result['workers']} process(es), CPU s "
          + ", ".join(f"{k} {v:.1f}" for k, v in (result["cpu_s"] or {}).items()))
    if args.json:
        Path(args.json).parent.mkdir(parents=True, exist_ok=True)
        Path(args.json).write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    return 0


def offline_report(clip: Path, frames: int, seconds: float, wall: float, proc: dict[str, Any],
                   provider: str, providers: list[str]) -> dict[str, Any]:
    """The JSON document from the timed run and ``dancingbox process``'s figures."""
    return {
        "benchmark": "offline", "clip": str(clip), "frames": frames,
        "clip_s": round(seconds, 3), "wall_s": round(wall, 2),
        "ratio_to_realtime": round(wall / seconds, 3) if seconds else None,
        "fps": round(frames / wall, 2) if wall > 0 else 0.0,
        "paper": {"wall_s": PAPER_WALL_S, "clip_s": PAPER_CLIP_S, "hardware": PAPER_HARDWARE,
                  "ratio_to_realtime": PAPER_WALL_S / PAPER_CLIP_S},
        "speedup_vs_paper": round(PAPER_WALL_S / PAPER_CLIP_S * seconds / wall, 2)
        if wall > 0 else None,
        "provider": provider, "onnxruntime_providers": providers,
        "generator": proc.get("generator"), "stages_process_ms": proc.get("proc_ms", {}),
        # processes the replay ran in, and the CPU seconds of each (main; chain: the capture
        # chain's child with two workers): the chain's is the floor of the wall time
        "workers": proc.get("workers"), "cpu_s": proc.get("cpu_s", {}),
        "outputs": proc.get("outputs", {}),
    }
