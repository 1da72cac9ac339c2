"""Render speed of the built-in synthetic puppet scene (one thread).

    python -m bench.synthetic_render [--frames 300] [--width 640 --height 480] [--json OUT]

Prints per preset (with and without the hand occluder) the median and p95 milliseconds per
rendered frame and the median frame rate. OpenCV is limited to one thread.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import cv2
import numpy as np

from capture.sources.synthetic import SyntheticScene


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    p.add_argument("--frames", type=int, default=300, help="frames rendered per configuration")
    p.add_argument("--width", type=int, default=640, help="image width in pixels")
    p.add_argument("--height", type=int, default=480, help="image height in pixels")
    p.add_argument("--json", type=Path, help="write the figures to this JSON file")
    args = p.parse_args(argv)
    cv2.setNumThreads(1)
    rows = []
    for preset in ("humanoid6", "upper4", "box1"):
        for occluder, noise in ((False, 0.0), (True, 2.0)):
            scene = SyntheticScene(preset, width=args.width, height=args.height,
                                   occluder=occluder, noise_std=noise)
            for i in range(5):
                scene.render(i)  # warm-up
            ms = []
            for i in range(args.frames):
                t0 = time.perf_counter()
                scene.render(i)
                ms.append((time.perf_counter() - t0) * 1e3)
            med, p95 = float(np.median(ms)), float(np.percentile(ms, 95))
            rows.append({"preset": preset, "occluder": occluder, "noise_std": noise,
                         "median_ms": med, "p95_ms": p95, "median_fps": 1e3 / med})
            print(f"{preset:10s} occluder={occluder!s:5s} noise={noise:.0f}: "
                  f"median {med:6.2f} ms  p95 {p95:6.2f} ms  ({1e3 / med:6.1f} fps) "
                  f"at {args.width}x{args.height}")
    if args.json:
        args.json.write_text(json.dumps(rows, indent=1))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
