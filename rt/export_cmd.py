"""``dancingbox export bvh|gltf``: any take -> BVH or glTF, with speed control and joint edits.

Examples::

    dancingbox export bvh recordings/take1 --out take1.bvh           # the recorded skeleton
    dancingbox export bvh recordings/take1 --regenerate --out t.bvh  # re-run the generator
    dancingbox export bvh out/boxes.npz --speed 0.5 --out slow.bvh   # boxes -> generator
    dancingbox export bvh take1.bvh --edit "left_elbow@1.5=0,0,-40" --out edited.bvh
    dancingbox export gltf recordings/take1 --out take1.glb         # glTF 2.0 (rt/gltf.py)

The source is a recording folder (its skeleton stream; a take recorded without a generator,
or ``--regenerate``, runs the generator over its 20 fps boxes), a ``boxes.npz`` or a BVH
written by dancingbox. ``--edit`` turns one joint at one moment (see :mod:`rt.motion_edit`,
applied first, at the take's own timing), ``--speed`` then resamples the motion in time. The
live take is written by ``live --bvh`` (the publish stage); :func:`export_take` does this
command's work for other callers (the web page's export).
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path
from typing import Any


def add_arguments(p: argparse.ArgumentParser, fmt: str = "bvh") -> None:
    p.add_argument("source", help="recording folder, boxes .npz or dancingbox .bvh")
    p.add_argument("--out", required=True, help="BVH file to write" if fmt == "bvh" else
                   "glTF file to write: .glb (binary) or .gltf (JSON, embedded buffer)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="playback speed factor: 2 = twice as fast, 0.5 = half (0.1 to 10)")
    p.add_argument("--edit", action="append", default=[], metavar="JOINT@SECONDS=RX,RY,RZ",
                   help="turn JOINT by a rotation vector (degrees, parent axes) at SECONDS, "
                   "blended over --edit-width; repeatable")
    p.add_argument("--edit-width", type=float, default=0.5,
                   help="seconds on each side of an edit over which it fades (default 0.5)")
    p.add_argument("--regenerate", action="store_true",
                   help="run the generator over the take's boxes even if it has a skeleton")
    p.add_argument("--model-dir", default=None,
                   help="generator model folder (default models/weights/generator)")
    p.add_argument("--text", default=None, help="text prompt when generating")
    if fmt == "bvh":
        p.add_argument("--units", choices=("cm", "m"), default="cm",
                       help="BVH length unit (default cm, Maya/MotionBuilder's)")


def run(args: argparse.Namespace) -> int:
    return run_export(args, "bvh")


def export_take(source: str | Path, out: str | Path, fmt: str = "bvh", *, speed: float = 1.0,
                edits: Sequence[str] = (), edit_width_s: float = 0.5, regenerate: bool = False,
                model_dir: str | None = None, text: str | None = None,
                units: str = "cm") -> dict[str, Any]:
    """Export one take (the CLI's work, callable from the web server): returns ``path``,
    ``frames``, ``fps`` and ``how``; raises TakeError / ValueError / OSError naming the
    problem."""
    from models.bvh import write_bvh
    from models.geometry import quat_to_matrix
    from rt.motion_edit import change_speed, edit_joint, parse_edit
    from rt.takes import TakeError, generate_motion, load_take

    if fmt not in ("bvh", "gltf"):
        raise ValueError(f"export format {fmt!r}: expected bvh or gltf")
    parsed = [parse_edit(e, edit_width_s) for e in edits]
    take = load_take(source)
    if take.root is not None and not regenerate:
        root, rot, how = take.root, take.rotations, "its skeleton"
    elif take.corners is not None:
        from rt.stages.generator_stage import availability

        why = availability(model_dir)
        if why:
            raise TakeError(f"{source} has no skeleton and {why}")
        g = generate_motion(take.corners, take.valid, model_dir, text)
        root, rot, how = g.root, g.rotations, f"generated from {len(take.corners)} box frames"
    else:
        raise TakeError(f"{source}: no skeleton frames and no boxes to generate from")
    for e in parsed:
        rot = edit_joint(rot, e, take.fps)
    if speed != 1.0:
        root, rot = change_speed(root, rot, speed)
        how += f", speed x{speed:g}"
    if parsed:
        how += f", {len(parsed)} edit(s)"
    path = Path(out)
    path.parent.mkdir(parents=True, exist_ok=True)
    if fmt == "bvh":
        write_bvh(path, quat_to_matrix(rot), root, take.fps, units=units)
    else:
        from rt.gltf import write_gltf

        write_gltf(path, root, rot, take.fps)
    return {"path": str(path), "frames": len(root), "fps": take.fps, "how": how}


def run_export(args: argparse.Namespace, fmt: str) -> int:
    from rt.takes import TakeError

    try:
        r = export_take(args.source, args.out, fmt, speed=args.speed, edits=args.edit,
                        edit_width_s=args.edit_width, regenerate=args.regenerate,
                        model_dir=args.model_dir, text=args.text,
                        units=getattr(args, "units", "cm"))
    except (TakeError, ValueError, OSError) as e:
        print(f"dancingbox export {fmt}: {e}", file=sys.stderr)
        return 2
    print(f"wrote {r['path']}: {r['frames']} frames at {r['fps']:g} fps "
          f"({r['frames'] / r['fps']:.2f} s), {r['how']}")
    return 0
