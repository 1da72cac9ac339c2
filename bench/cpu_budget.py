"""``dancingbox bench cpu``: can this machine carry the live graph? CPU time per second of video.

The live graph's stages are processes sharing the machine's cores, so their latency depends on
whether the CPU time they need per second fits in those cores at all: when it does not, every
stage waits for a core and latency grows however the stages are arranged. This measures, in
one process and one stage after the other, the CPU time (``time.process_time``: all threads,
unaffected by other processes' load, unlike wall time) of each piece of work on the way to the
skeleton, on the built-in synthetic scene (RGB-D unless ``--mono``):

* ``render``: the synthetic source drawing one camera frame (a webcam costs far less);
* ``track``: :class:`capture.pipeline.CapturePipeline` on one frame -- every frame, and the
  frames the live track stage processes (:func:`rt.resample.live_frames`: two in three at
  30 fps in, 20 fps out), whose frame-to-frame motion is larger;
* ``resample``: the 20 fps box resampling per processed frame;
* ``generator``: one streaming window of the shipped generator (``--model-dir``) per 20 fps
  box frame, on the ground-truth boxes (onnxruntime, one thread as the stage runs it), once
  its windows have the live length (its box context filled: 2 s for the shipped model).

and prints median / p95 ms per call with the cores each needs at the live rates (render at the
camera rate, track at the rate it runs, generator at 20 fps), and their sum against the
machine's cores. JSON with ``--json``.

Example::

    dancingbox bench cpu --frames 90 --json cpu.json
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

BOX_FPS = 20.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=90, help="camera frames timed (30 fps)")
    p.add_argument("--mono", action="store_true", help="no depth: the monocular pipeline")
    p.add_argument("--model-dir", default=None,
                   help="generator folder (default models/weights/generator)")
    p.add_argument("--cv-threads", type=int, default=1,
                   help="OpenCV threads (default 1, as the live stages run; the machine's "
                   "core count shows what a per-process pool costs)")
    p.add_argument("--json", metavar="OUT", default=None, help="write the figures as JSON")


def _cpu_ms(fn: Callable[[], Any]) -> tuple[Any, float]:
    c0 = time.process_time()
    out = fn()
    return out, (time.process_time() - c0) * 1e3


def _row(samples: list[float], per_s: float) -> dict[str, float]:
    v = np.asarray(samples, float)
    med = float(np.median(v)) if len(v) else float("nan")
    return {"median_ms": round(med, 2),
            "p95_ms": round(float(np.percentile(v, 95)), 2) if len(v) else float("nan"),
            "calls_per_s": per_s, "cores": round(float(np.mean(v)) * per_s / 1e3, 3)
            if len(v) else float("nan"), "n": int(len(v))}


def measure(frames: int, depth: bool = True, model_dir: str | None = None,
            cv_threads: int = 1) -> dict[str, Any]:
    """The figures (module docstring) as a dict; generator rows are absent (with the reason
    under ``generator_unavailable``) when no generator model can be loaded."""
    import cv2

    from capture.eval import _clicks
    from capture.pipeline import CapturePipeline, PipelineConfig
    from rt.resample import Resampler, live_frames
    from rt.sources import synthetic_scene
    from rt.stages.convert import estimate_to_boxes

    cv2.setNumThreads(cv_threads)  # 1: as every stage runs (rt.procs)
    scene = synthetic_scene({"source": "synthetic"})
    fps = float(scene.fps)
    renders, grabbed = [], []
    for i in range(frames + 1):
        f, ms = _cpu_ms(lambda i=i: scene.render(i, capture_ns=round(i * 1e9 / fps)))
        renders.append(ms)
        grabbed.append(f)
    out: dict[str, Any] = {"frames": frames, "camera_fps": fps, "depth": depth,
                           "cv_threads": cv_threads, "cores_available": os.cpu_count()}
    out["render"] = _row(renders[1:], fps)
    keep = live_frames([f.capture_ns for f in grabbed])
    rows: dict[str, list[float]] = {}
    for name, pick in (("track_every_frame", [True] * len(grabbed)), ("track_live", keep)):
        pipe = CapturePipeline(PipelineConfig(use_depth=depth))
        pipe.prompt(_clicks(grabbed[0].gt.labels, scene.part_names), grabbed[0])
        resampler = Resampler(BOX_FPS, lead_s=0.025)
        ms_track, ms_resample = [], []
        for f, take in zip(grabbed[1:], pick[1:], strict=True):
            if not take:
                continue
            res, ms = _cpu_ms(lambda f=f, p=pipe: p.process(f))
            ms_track.append(ms)
            if res.boxes is not None:
                b = estimate_to_boxes(res.boxes)
                _, ms = _cpu_ms(lambda b=b, r=resampler: r.push(b))
                ms_resample.append(ms)
        rows[name] = ms_track
        if name == "track_live":
            rows["resample"] = ms_resample
    out["track_every_frame"] = _row(rows["track_every_frame"], fps)
    live_rate = fps * sum(keep[1:]) / max(len(keep) - 1, 1)
    out["track_live"] = _row(rows["track_live"], round(live_rate, 2))
    out["resample"] = _row(rows["resample"], round(live_rate, 2))
    gen = _generator_ms(scene, fps, model_dir, round(frames * BOX_FPS / fps))
    if isinstance(gen, str):
        out["generator_unavailable"] = gen
    else:
        out["generator"] = _row(gen, BOX_FPS)
    live = ["render", "track_live", "resample"] + (["generator"] if "generator" in out else [])
    out["cores_needed_live"] = round(sum(out[k]["cores"] for k in live), 3)
    every = ["render", "track_every_frame", "resample"] + live[3:]
    out["cores_needed_every_frame"] = round(sum(out[k]["cores"] for k in every), 3)
    return out


#: Fewest steady-state generator windows timed, whatever ``--frames`` is.
MIN_WINDOWS = 20


def _generator_ms(scene, fps: float, model_dir: str | None,  # noqa: ANN001 - SyntheticScene
                  windows: int) -> list[float] | str:
    """CPU ms per streaming window on the scene's true boxes at 20 fps (``windows`` of them,
    at least :data:`MIN_WINDOWS`), or why not. Only windows of the live length are timed:
    the generator's first windows, while its ``context`` / ``history`` of box frames fills
    (39 frames, 2 s, for the shipped model), are shorter and cost about half as much (6 ms
    against 14 ms a window measured), so a median over them understated the live cost. The
    boxes come from the scene's poses (no rendering needed for the frames beyond the
    rendered ones)."""
    from models.geometry import box_to_corners
    from rt.stages.generator_stage import availability, default_model_dir

    why = availability(model_dir)
    if why is not None:
        return why
    from models.inference import StreamingGenerator

    gen = StreamingGenerator.load(model_dir or default_model_dir(), threads=1)
    warm = max(gen.cfg.history, gen.cfg.context) + 2  # windows before one is full length
    times = []
    for j in range(warm + max(windows, MIN_WINDOWS)):
        pose = scene.part_poses(round(j * fps / BOX_FPS))
        corners = box_to_corners(pose[:, :3, 3], pose[:, :3, :3],
                                 scene.half_extents).astype(np.float32)
        outs, ms = _cpu_ms(lambda j=j, c=corners: gen.push(
            j, round(j * 1e9 / BOX_FPS), c, np.ones(len(c), bool)))
        if outs and j >= warm:
            times.append(ms)
    return times


def run(args: argparse.Namespace) -> int:
    if args.frames < 10:
        print("bench cpu: --frames must be at least 10", file=sys.stderr)
        return 2
    r = measure(args.frames, depth=not args.mono, model_dir=args.model_dir,
                cv_threads=args.cv_threads)
    names = [k for k in ("render", "track_every_frame", "track_live", "resample", "generator")
             if k in r]
    print(f"CPU time per call (process_time), synthetic scene {'RGB-D' if r['depth'] else 'mono'}"
          f", {r['frames']} frames, {r['cv_threads']} OpenCV thread(s):")
    for k in names:
        x = r[k]
        print(f"  {k:18s} median {x['median_ms']:6.1f} ms  p95 {x['p95_ms']:6.1f} ms  x "
              f"{x['calls_per_s']:5.1f}/s = {x['cores']:.2f} cores")
    if "generator_unavailable" in r:
        print(f"  generator: not timed ({r['generator_unavailable']})")
    print(f"cores needed live (track at {r['track_live']['calls_per_s']:.1f} fps): "
          f"{r['cores_needed_live']:.2f} of {r['cores_available']}; tracking every frame: "
          f"{r['cores_needed_every_frame']:.2f}")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(r, f, indent=1)
        print(f"wrote {args.json}")
    return 0
