"""``dancingbox data build``: mocap clips -> the cached 20 fps canonical dataset.

Example (the project's real build)::

    dancingbox data build --source ../shared/data/mocap --out data_cache/mocap20 \\
        --json data_cache/build.json

Reads BVH (any hierarchy) and DeepMimic JSON from a folder of clips or of ``.tar.xz``
archives (streamed, never unpacked), with or without ``MANIFEST.csv``; retargets every clip to
the canonical skeleton (:mod:`distill.retarget`), resamples to 20 fps, faces +Z, grounds, and
writes the dataset described in :mod:`distill.dataset`. Prints a table of clips / frames /
hours per source and split with the retargeting error per source, and the build time.
"""

from __future__ import annotations

import argparse
import json
import os
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--source", required=True, type=Path,
                        help="folder of clips and/or .tar.xz archives (or one archive), with or "
                             "without a MANIFEST.csv")
    parser.add_argument("--out", required=True, type=Path,
                        help="output folder for the dataset (created; files are overwritten)")
    parser.add_argument("--json", type=Path, default=None, metavar="OUT",
                        help="also write the summary (hours per source and split, "
                             "retarget_err_cm per source, build_s) to this JSON file")
    parser.add_argument("--mirror", action="store_true",
                        help="add the left/right mirror image of every clip (doubles the data)")
    parser.add_argument("--workers", type=int, default=min(2, os.cpu_count() or 1),
                        help="processes that parse clips in parallel (default: %(default)s)")
    parser.add_argument("--manifest", type=Path, default=None,
                        help="manifest CSV (default: SOURCE/MANIFEST.csv when it exists)")
    parser.add_argument("--joint-map", type=Path, action="append", default=[],
                        help="extra joint map JSON for another rig (see distill.joint_maps); "
                             "tried before the built-in maps; repeatable")
    parser.add_argument("--val-percent", type=float, default=10.0,
                        help="without a manifest: percent of clips (by path hash) put in val "
                             "(default: %(default)s)")
    parser.add_argument("--fps", type=float, default=20.0,
                        help="output frame rate (default: %(default)s, what the generator uses)")
    parser.add_argument("--no-progress", action="store_true", help="no progress bar")


def run(args: argparse.Namespace) -> int:
    from distill.build import build_dataset, format_table
    from distill.joint_maps import JOINT_MAPS, RetargetError, load_joint_map
    from distill.readers import ReadError

    if args.workers < 1:
        print("data build: --workers must be >= 1", file=sys.stderr)
        return 2
    try:
        maps = {}
        for p in args.joint_map:
            m = load_joint_map(p)
            maps[m.name] = m
        for name, m in JOINT_MAPS.items():  # user maps first, and they win on a name clash
            maps.setdefault(name, m)
        summary = build_dataset(args.source, args.out, manifest=args.manifest,
                                add_mirror=args.mirror, workers=args.workers, fps=args.fps,
                                maps=maps, val_percent=args.val_percent,
                                progress=not args.no_progress,
                                log=lambda s: print(s, file=sys.stderr))
    except (ReadError, RetargetError, OSError, ValueError) as e:
        print(f"data build: {e}", file=sys.stderr)
        return 1
    print(format_table(summary))
    for src, e in summary["retarget_err_cm"].items():
        worst = sorted(e["per_joint_mean"].items(), key=lambda kv: -kv[1])[:3]
        print(f"retarget {src}: mean {e['mean']:.2f} cm, max {e['max']:.2f} cm "
              f"({e['correction']} correction, swing fix {e['swing_fix_deg_mean']:.2f} deg); "
              f"worst joints " + ", ".join(f"{k} {v:.1f}" for k, v in worst))
    if summary["errors"]:
        print(f"{len(summary['errors'])} clips skipped (reasons above)")
    print(f"build time {summary['build_s']:.1f} s -> {args.out}")
    if args.json:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(summary, indent=1))
    total = sum(r["clips"] for rows in summary["table"].values() for r in rows.values())
    return 0 if total else 1
