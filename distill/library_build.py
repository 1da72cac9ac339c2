"""Write the generator's motion library (:mod:`models.motion_library`) from a dataset's train split.

``python -m distill.library_build --data data_cache/mocap20m --out
models/weights/generator/library.npz --exclude-source deepmimic`` keeps the train split's clips
(never val; mirrored copies left out: the file must stay under 30 MB, and the heading frame's
two facings already cover much of what a mirror adds), moves each clip so its first root is at
x = z = 0, fits the proxy boxes of each served grouping (:mod:`distill.proxy_boxes`) and
stores every ``every``-th frame's box samples and the window frame of every library window.

``build_library`` is also what ``dancingbox eval --holdout`` uses to build a library without the
held-out source, and what tests use on tiny fixtures.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from distill.proxy_boxes import GROUPINGS, fit_boxes
from models.geometry import matrix_to_quat
from models.motion_library import (
    MOTION_ARRAYS,
    MotionLibrary,
    box_samples,
    motion_path,
    quantize_quats,
)
from models.motion_repr import WindowFrame
from models.skeleton import CANONICAL

#: The groupings served: ``dancingbox eval``'s 1, 2, 4 and 6 boxes, and both 3-box groupings
#: in one index (matched as a set, a 3-part puppet finds whichever it is: a body and two arms,
#: or an upper body and two legs). ``core_arms_legs`` holds the same set of boxes as
#: ``banana``; 5 boxes are matched into the 6-box index (models.motion_library.INJECT); 7 and
#: 8 fall back to the denoiser. Each grouping costs ~3 MB in the file.
SERVED = ("whole", "upper_lower", "body_arms", "upper_legs", "banana", "puppet")


def build_arrays(clips: Sequence[tuple[np.ndarray, np.ndarray]], window: int = 40,
                 every: int = 5, groupings: Sequence[str] = SERVED) -> dict[str, np.ndarray]:
    """The library's arrays from clips of (root (T, 3) m, local rotations (T, 22, 3, 3)) at
    20 fps; clips shorter than ``window`` frames are left out."""
    quats, roots, samples, entries = [], [], {g: [] for g in groupings}, \
        {g: [] for g in groupings}
    start, n_samp = 0, 0
    starts = [0]
    for root, rot in clips:
        if len(root) < window:
            continue
        root = np.asarray(root, np.float64) - np.array([root[0, 0], 0.0, root[0, 2]])
        if np.abs(root).max() * 1000 > np.iinfo(np.int16).max:
            raise ValueError(f"library: a clip's root goes {np.abs(root).max():.1f} m from its "
                             f"start, more than int16 millimetres hold")
        pos = CANONICAL.fk(rot, root)[0]  # (T, 22, 3)
        quats.append(matrix_to_quat(rot))
        roots.append(np.round(root * 1000).astype(np.int16))
        t = len(root)
        sf = np.arange(0, t, every)  # clip frames sampled
        for g in groupings:
            corners = fit_boxes(pos, g).astype(np.float64)  # (T, K, 8, 3)
            samples[g].append(box_samples(corners[sf]).astype(np.float16))
            for j, e in enumerate(sf):
                if e < window - 1:
                    continue
                first = corners[e - window + 1]
                wf = WindowFrame.from_boxes(first[None], np.ones((1, first.shape[0]), bool),
                                            heading=True)
                entries[g].append((start + e, n_samp + j, wf.shift[0], wf.shift[2], wf.yaw))
        n_samp += len(sf)
        start += t
        starts.append(start)
    if not quats:
        raise ValueError(f"library: no clip is {window} frames long")
    clip_start = np.array(starts, np.int64)
    out = {**quantize_quats(np.concatenate(quats), clip_start), "root": np.concatenate(roots),
           "clip_start": clip_start, "meta": np.array([window, every])}
    for g in groupings:  # groupings of one box count share its index: samples one after
        # the other, each entry's sample index moved on by the samples before its grouping's
        k = len(GROUPINGS[g])
        s_g, e_g = np.concatenate(samples[g]), np.array(entries[g], np.float64)
        if f"samples_{k}" in out:
            e_g[:, 1] += len(out[f"samples_{k}"])
            s_g = np.concatenate([out[f"samples_{k}"], s_g])
            e_g = np.concatenate([out[f"entries_{k}"], e_g])
        out[f"samples_{k}"], out[f"entries_{k}"] = s_g, e_g
    return out


def dataset_clips(data: str | Path, exclude: Sequence[str] = (), mirrored: bool = False
                  ) -> list[tuple[np.ndarray, np.ndarray]]:
    """(root, local rotations) of the train split's clips, less sources in ``exclude`` and
    (unless ``mirrored``) the mirrored copies."""
    from distill.dataset import load_dataset

    ds = load_dataset(data, "train")
    return [(ds.root_translation(i), ds.rotations(i)) for i, m in enumerate(ds.clips)
            if m.get("source") not in exclude and (mirrored or not m.get("mirrored"))]


def build_library(data: str | Path, exclude: Sequence[str] = (), window: int = 40,
                  every: int = 5) -> MotionLibrary:
    """A library in memory (``dancingbox eval --holdout``)."""
    arrays = build_arrays(dataset_clips(data, exclude), window, every)
    arrays.pop("meta")
    return MotionLibrary(arrays, window, every, f"library of {data}")


def write_library(path: str | Path, arrays: dict[str, np.ndarray]) -> None:
    """The index (``path``) and the motion (:func:`models.motion_library.motion_path`) files;
    the clip offsets go in both."""
    motion = {k: arrays[k] for k in MOTION_ARRAYS}
    np.savez_compressed(path, **{k: v for k, v in arrays.items()
                                 if k not in motion or k == "clip_start"})
    np.savez_compressed(motion_path(path), **motion)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m distill.library_build", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True, help="dataset folder (its train split is used)")
    p.add_argument("--out", required=True, help="library file to write (.npz)")
    p.add_argument("--exclude-source", action="append", default=[], metavar="SOURCE",
                   help="leave this manifest source out (as the generator was trained)")
    p.add_argument("--window", type=int, default=40,
                   help="frames per library window: the generator's window")
    p.add_argument("--every", type=int, default=5,
                   help="frames between box samples and between library windows' ends "
                        "(5: 0.25 s; the match is off by at most 2 frames)")
    args = p.parse_args(argv)
    t0 = time.time()
    clips = dataset_clips(args.data, args.exclude_source)
    print(f"library: {len(clips)} clips of {args.data} (train split, no mirrored copies"
          f"{', without ' + ', '.join(args.exclude_source) if args.exclude_source else ''})")
    arrays = build_arrays(clips, args.window, args.every)
    write_library(args.out, arrays)
    n = {k: len(v) for k, v in arrays.items() if k.startswith("entries_")}
    sizes = ", ".join(f"{f} ({Path(f).stat().st_size / 2**20:.1f} MB)"
                      for f in (args.out, motion_path(args.out)))
    print(f"library: {len(arrays['root'])} frames, windows per box count {n}; wrote {sizes} "
          f"in {time.time() - t0:.0f} s")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
