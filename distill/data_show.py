"""``dancingbox data show``: look at a built clip with its synthesized proxy boxes.

Examples::

    dancingbox data show dataset-1_bow_active_001 --data data_cache/mocap20 --boxes 1 4 6 \\
        --out data_cache/figs/bow
    dancingbox data show --groupings distill/figures/proxy_groupings.png

writes ``PREFIX_strip.png`` (one row per box count, evenly spaced frames) and ``PREFIX.mp4``
(the rows side by side, 20 fps). ``--augment`` shows training-time boxes (scale, jolts,
dropped and occluded boxes) instead of clean ones.
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("clip", nargs="?", default=None,
                        help="clip name (or a unique part of it) or index in the split")
    parser.add_argument("--data", type=Path, default=Path("data_cache/mocap20"),
                        help="dataset folder written by `data build` (default: %(default)s)")
    parser.add_argument("--split", choices=("train", "val"), default=None,
                        help="split to look in (default: train, then val)")
    parser.add_argument("--boxes", nargs="+", default=["1", "4", "6"],
                        help="box counts (1-8) or grouping names, one strip row each "
                             "(default: 1 4 6)")
    parser.add_argument("--out", type=str, default=None, metavar="PREFIX",
                        help="output prefix: PREFIX_strip.png and PREFIX.mp4 "
                             "(default: the clip name in the current folder)")
    parser.add_argument("--columns", type=int, default=6, help="frames per strip row")
    parser.add_argument("--max-seconds", type=float, default=20.0,
                        help="render at most this many seconds of the clip (default: %(default)s)")
    parser.add_argument("--no-video", action="store_true", help="write the PNG strip only")
    parser.add_argument("--augment", action="store_true",
                        help="training-time augmented boxes instead of clean ones")
    parser.add_argument("--seed", type=int, default=0, help="seed for --augment")
    parser.add_argument("--groupings", type=Path, default=None, metavar="PNG",
                        help="instead of a clip: draw every box grouping on the rest pose")


def _grouping(spec: str) -> str:
    from distill.proxy_boxes import BY_COUNT, GROUPINGS

    if spec in GROUPINGS:
        return spec
    if spec.isdigit() and int(spec) in BY_COUNT:
        return BY_COUNT[int(spec)][0]
    raise ValueError(f"--boxes {spec!r}: not a count in {sorted(BY_COUNT)} nor a grouping "
                     f"({', '.join(GROUPINGS)})")


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from distill import render
    from distill.dataset import load_dataset
    from distill.proxy_boxes import GROUPINGS, NO_AUGMENT, BoxAugment, synthesize_boxes
    from models.skeleton import CANONICAL

    _PNG = [cv2.IMWRITE_PNG_COMPRESSION, 9]
    if args.groupings:
        args.groupings.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.groupings), render.render_groupings(GROUPINGS), _PNG)
        print(f"wrote {args.groupings}")
        return 0
    if args.clip is None:
        print("data show: give a CLIP (or --groupings PNG)", file=sys.stderr)
        return 2
    try:
        groupings = [_grouping(s) for s in args.boxes]
        clip = None
        for split in [args.split] if args.split else ["train", "val"]:
            data = load_dataset(args.data, split)
            try:
                clip = data.clip(data.find(args.clip))
                break
            except (KeyError, IndexError) as e:
                err = e
        if clip is None:
            raise KeyError(str(err))
    except (FileNotFoundError, ValueError, KeyError) as e:
        print(f"data show: {e}", file=sys.stderr)
        return 1
    fps = float(clip.meta["fps"])
    n = min(len(clip.root), max(2, int(args.max_seconds * fps)))
    pos, glob = CANONICAL.fk(clip.rotations[:n], clip.root[:n])
    rng = np.random.default_rng(args.seed)
    rows = []
    for g in groupings:
        pb = synthesize_boxes(pos, rng, rotations=glob, grouping=g,
                              augment=BoxAugment() if args.augment else NO_AUGMENT)
        k = len(GROUPINGS[g])
        rows.append((f"{k} box{'es' * (k > 1)} ({g})", pb.corners, pb.valid))
    prefix = args.out or clip.meta["name"]
    Path(prefix).parent.mkdir(parents=True, exist_ok=True)
    title = (f"{clip.meta['name']}  \"{clip.meta['text']}\"  ({clip.meta['source']}, "
             f"{clip.meta['licence']}, {clip.meta['split']})")
    strip = render.render_strip(pos, rows, fps, columns=args.columns, title=title)
    cv2.imwrite(f"{prefix}_strip.png", strip, _PNG)
    print(f"wrote {prefix}_strip.png")
    if not args.no_video:
        frames = render.write_video(f"{prefix}.mp4", pos, rows, fps)
        print(f"wrote {prefix}.mp4 ({frames} frames, {fps:g} fps)")
    return 0
