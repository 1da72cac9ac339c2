"""``dancingbox bench demo-motion``: how smooth the demo's skeleton is, live and replayed.

Runs ``dancingbox demo`` (the README's main job, synthetic humanoid6 scene, ``--seconds``),
reads the ``skeleton.bvh`` it wrote and reports its mean joint jerk (m/s^3, third difference
of the 22 joints' positions at the file's frame rate; :func:`models.metrics.jitter`). Then it
replays the demo's own ``boxes.npz`` through the generator offline (``dancingbox export bvh
boxes.npz``: the same box stream and generator, no live timing, no dropped or late frames) and
reports that BVH's jerk too, so a gap between the two rows is the live path's share (frames
the generator skipped or caught up on under load) and the replay row the generator's own.

``--bvh FILE...`` only measures given BVH files (e.g. one written by ``live --bvh``). The
issue's goal for the demo's BVH: mean joint jerk <= 150 m/s^3 at 20 fps (mocap: 71 on the
val windows of ``dancingbox eval``).

    dancingbox bench demo-motion --seconds 15 --json demo_motion.json
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import time
from pathlib import Path


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=15.0, help="length of the demo run")
    p.add_argument("--out", default=None,
                   help="folder for the demo's outputs (default: a temporary folder)")
    p.add_argument("--bvh", nargs="+", default=None, metavar="FILE",
                   help="only measure these BVH files (no demo run)")
    p.add_argument("--json", default=None, help="write the figures here")


def bvh_jerk(path: str | Path) -> dict[str, float]:
    """Mean joint jerk (m/s^3), frames and frame rate of a BVH file (its joints' world
    positions by the project's FK, at the file's own frame time; a file in centimetres, as
    dancingbox writes by default, is read as such: its bones are 100 times the canonical)."""
    from models.bvh import read_bvh
    from models.metrics import jitter
    from models.skeleton import CANONICAL

    m = read_bvh(path)
    ratio = m.skeleton.bone_lengths().sum() / CANONICAL.bone_lengths().sum()
    pos = m.positions() * (0.01 if ratio > 10 else 1.0)
    return {"jerk_m_s3": jitter(pos, m.fps), "frames": m.num_frames, "fps": m.fps}


def _run(cmd: list[str]) -> None:
    print("$ " + " ".join(cmd), flush=True)
    done = subprocess.run(cmd, capture_output=True, text=True)
    tail = (done.stdout + done.stderr).strip().splitlines()[-6:]
    print("\n".join("  " + t for t in tail), flush=True)
    if done.returncode:
        raise SystemExit(f"bench demo-motion: {cmd[1]} failed with exit code "
                         f"{done.returncode}")


def run(args: argparse.Namespace) -> int:
    rows: list[dict] = []
    if args.bvh:
        for f in args.bvh:
            rows.append({"source": str(f), **bvh_jerk(f)})
    else:
        out = Path(args.out or tempfile.mkdtemp(prefix="dancingbox-demo-motion-"))
        out.mkdir(parents=True, exist_ok=True)
        exe = [sys.executable, "-m", "rt.cli"]
        t0 = time.time()
        _run([*exe, "demo", "--out", str(out), "--seconds", str(args.seconds),
              "--discard-recording"])
        load = os.getloadavg()[0]
        rows.append({"source": "demo (live)", "path": str(out / "skeleton.bvh"),
                     **bvh_jerk(out / "skeleton.bvh"), "load": load})
        replay = out / "replay.bvh"
        _run([*exe, "export", "bvh", str(out / "boxes.npz"), "--out", str(replay)])
        rows.append({"source": "demo boxes replayed", "path": str(replay),
                     **bvh_jerk(replay), "load": os.getloadavg()[0]})
        print(f"bench demo-motion: {time.time() - t0:.0f} s, load {load:.2f} at the demo's end")
    for r in rows:
        print(f"{r['source']:>24}: mean joint jerk {r['jerk_m_s3']:7.1f} m/s^3 over "
              f"{r['frames']} frames at {r['fps']:.0f} fps (goal <= 150)")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
        print(f"wrote {args.json}")
    return 0


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.demo_motion", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
