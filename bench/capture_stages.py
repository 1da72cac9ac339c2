"""Per-stage time of the capture chain at 640x480 (median and p95 ms, and frames per second).

Runs :class:`capture.pipeline.CapturePipeline` on the built-in synthetic puppet (frames are
rendered beforehand, so rendering is not timed), RGB-D and monocular, with OpenCV and
onnxruntime limited to ``--threads`` (2: the target laptop's cores)::

    python bench/capture_stages.py [--preset humanoid6] [--frames 150] [--json OUT]
"""

from __future__ import annotations

import argparse
import json
import time

import cv2
import numpy as np


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--preset", default="humanoid6",
                    help="synthetic puppet: box1, upper4, humanoid6")
    ap.add_argument("--frames", type=int, default=150, help="frames timed per mode (30 fps)")
    ap.add_argument("--occluder", action="store_true", help="a hand passes over the parts")
    ap.add_argument("--threads", type=int, default=2, help="OpenCV threads (target: 2 cores)")
    ap.add_argument("--json", metavar="OUT", default=None, help="write the figures as JSON")
    args = ap.parse_args()
    cv2.setNumThreads(args.threads)

    from capture.eval import _clicks
    from capture.pipeline import CapturePipeline, PipelineConfig
    from capture.sources.synthetic import SyntheticScene

    scene = SyntheticScene(args.preset, occluder=args.occluder)
    frames = [scene.render(i) for i in range(args.frames + 1)]
    h, w = frames[0].image.shape[:2]
    out = {}
    for mode in ("rgbd", "mono"):
        pipe = CapturePipeline(PipelineConfig(use_depth=mode == "rgbd"))
        pipe.prompt(_clicks(frames[0].gt.labels, scene.part_names), frames[0])
        stages: dict[str, list[float]] = {}
        t0 = time.perf_counter()
        for f in frames[1:]:
            res = pipe.process(f)
            for k, v in res.stage_ms.items():
                stages.setdefault(k, []).append(v)
        wall = time.perf_counter() - t0
        rows = {k: {"median_ms": float(np.median(v)), "p95_ms": float(np.percentile(v, 95))}
                for k, v in stages.items()}
        out[mode] = {"stages": rows, "fps": args.frames / wall}
        print(f"{mode}: {w}x{h}, {args.preset} ({len(scene.part_names)} parts), "
              f"{args.frames} frames, {args.threads} threads: {args.frames / wall:.1f} fps")
        for k, r in rows.items():
            print(f"  {k:8s} median {r['median_ms']:6.2f} ms   p95 {r['p95_ms']:6.2f} ms")
    if args.json:
        with open(args.json, "w") as f:
            json.dump(out, f, indent=1)
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
