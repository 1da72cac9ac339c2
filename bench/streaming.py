"""``dancingbox bench streaming``: the streaming sampler's seams, latency and quality per setting.

Val clips are streamed box frame by box frame (puppet grouping, 6 boxes, human scale) through
:class:`models.inference.StreamingGenerator` on onnxruntime, for each ``--hops`` x
``--histories`` setting, in one run. Per setting:

* **latency** from a box frame's arrival to the publication of its skeleton frame, on a 20 fps
  arrival timeline: the measured compute time of the push that publishes it, plus the wait for
  the rest of its hop (a frame that opens a hop of 4 waits for 3 more frames, 150 ms);
* **seams**: mean joint jerk (m/s^3) over 4-frame stencils that span a window seam (frames
  published by different windows) against stencils inside one window's new frames (exist from
  hop 4), and against the inside of whole 40-frame windows sampled in one go (no streaming);
* **quality**: coverage and MPJPE of the streamed motion against the source clip;
* **root drift**: the streamed root's ground-plane distance from the source root, averaged over
  the first and the last second of each clip (``root_err_start_m``, ``root_err_end_m``) and their
  difference (``root_drift_m``, > 0 when the root wanders off over the clip).

Without ``--hops`` / ``--histories`` the model folder's runtime settings are measured (what the
live runtime runs); mirrored copies of val clips are skipped.

Shapes: clip positions (T, 22, 3) metres; boxes (T, K, 8, 3). Writes JSON rows and a PNG.
"""

from __future__ import annotations

import argparse
import dataclasses
import itertools
import json
import time
from pathlib import Path

import numpy as np

FPS = 20.0


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default="data_cache/mocap20m", help="dataset with a val split")
    p.add_argument("--model", default="models/weights/generator",
                   help="generator folder (generator.onnx, generator.json, normalizer.npz)")
    p.add_argument("--clips", type=int, default=6, help="val clips to stream")
    p.add_argument("--frames", type=int, default=160, help="frames streamed per clip (8 s)")
    p.add_argument("--hops", type=int, nargs="+", default=None,
                   help="hop sizes (new frames per window) to measure (default: the runtime's)")
    p.add_argument("--histories", type=int, nargs="+", default=None,
                   help="history lengths (published frames of context) to measure (default: "
                        "the runtime's)")
    p.add_argument("--steps", type=int, default=None,
                   help="sampler steps (default: the model folder's streaming setting)")
    p.add_argument("--no-guidance", action="store_true", help="turn box-joint guidance off")
    p.add_argument("--contexts", type=int, nargs="+", default=None,
                   help="with history 0: past box frames per window to measure (default: the "
                        "runtime's)")
    p.add_argument("--smooth", type=float, nargs="+", default=None,
                   help="causal smoothing weights to measure (default: the runtime's)")
    p.add_argument("--guide-smooth", type=float, nargs="+", default=None,
                   help="low-pass weights on guidance's pull to measure (StreamingConfig."
                   "guide_smooth; default: the runtime's)")
    p.add_argument("--box-noise", type=float, default=0.0, metavar="CM",
                   help="add capture-like noise to the proxy boxes: each box moved by this "
                   "many cm (standard deviation per axis) afresh every frame")
    p.add_argument("--dropout", type=float, default=0.0, metavar="SHARE",
                   help="capture-like losses: each box but the first missing this share of "
                   "the frames, in runs of 5-30 frames (a part the tracker lost for a while)")
    p.add_argument("--library", nargs="+", choices=["off", "play", "start"], default=None,
                   help="motion library modes to measure (models.motion_library; default: "
                        "the runtime's)")
    p.add_argument("--library-t", type=int, nargs="+", default=None, metavar="STEP",
                   help="with --library start: the steps to measure (default: the runtime's)")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime CPU threads")
    p.add_argument("--no-sides", action="store_true",
                   help="do not name the puppet's left and right boxes (the runtime knows them "
                        "from part names such as arm_l)")
    p.add_argument("--native-heading", action="store_true",
                   help="keep each take's own heading (default: each clip turned by its own "
                        "fixed random yaw)")
    p.add_argument("--json", default=None, help="write the rows here (and a PNG beside it)")


def seam_jerk(positions: np.ndarray, hop: int, fps: float = FPS) -> tuple[float, float]:
    """Mean jerk over stencils spanning a seam and over stencils inside one hop.

    positions (T, 22, 3) as published, frame 0 opening the first hop. A stencil covers frames
    i..i+3; it spans a seam when a hop boundary lies between two of its frames.
    Returns (seam, within); within is NaN when hop < 4 (no stencil fits inside one hop)."""
    jerk = np.linalg.norm(np.diff(positions, n=3, axis=0) * fps**3, axis=-1).mean(-1)  # (T-3,)
    i = np.arange(len(jerk))
    group = np.arange(len(positions)) // hop
    inside = group[i] == group[i + 3]
    seam = float(jerk[~inside].mean()) if (~inside).any() else float("nan")
    within = float(jerk[inside].mean()) if inside.any() else float("nan")
    return seam, within


def load_clips(data: str | Path, n: int, frames: int,
               native_heading: bool = False) -> list[np.ndarray]:
    """Positions (frames, 22, 3) of ``n`` evenly spaced non-mirrored val clips at least
    ``frames`` long, each shifted so its first root is above the origin and, unless
    ``native_heading``, turned by its own fixed yaw (:func:`distill.evaluate.eval_yaws`:
    puppets face anywhere, every mocap take starts facing the same way)."""
    from distill.dataset import load_dataset
    from distill.evaluate import eval_yaws, turn_take
    from models.skeleton import CANONICAL

    ds = load_dataset(data, "val")
    cand = [i for i in range(len(ds.clips)) if not ds.clips[i].get("mirrored")
            and ds.index[i][1] >= frames]
    if len(cand) > n:  # evenly spaced: the val split is sorted by motion type
        cand = [cand[j] for j in np.linspace(0, len(cand) - 1, n).round().astype(int)]
    out = []
    for i, yaw in zip(cand, eval_yaws(len(cand)), strict=True):
        root = ds.root_translation(i)
        r = root[:frames] - np.array([root[0, 0], 0.0, root[0, 2]])
        q = ds.rotations(i)[:frames]
        if not native_heading:
            r, q = turn_take(r, q, yaw)
        out.append(CANONICAL.fk(q, r)[0])
    if not out:
        raise ValueError(f"{data}: no val clip has {frames} frames")
    return out


def stream_clip(gen, corners: np.ndarray, valid: np.ndarray  # noqa: ANN001 - a StreamingGenerator
                ) -> tuple[np.ndarray, list[float]]:
    """Push every box frame; returns published positions (T, 22, 3) and per-frame latency ms."""
    gen.reset()
    gen.scale = 1.0  # boxes are at human scale already
    positions, latency = [], []
    for f in range(len(corners)):
        t0 = time.perf_counter()
        outs = gen.push(f, f, corners[f], valid[f])
        compute = (time.perf_counter() - t0) * 1000
        for j, o in enumerate(outs):
            positions.append(o.positions)
            latency.append(compute + (len(outs) - 1 - j) * 1000 / FPS)
    return np.stack(positions), latency


def root_drift(pos: np.ndarray, gt: np.ndarray, span: int = int(FPS)) -> tuple[float, float]:
    """Ground-plane root error (m) averaged over the first and the last ``span`` frames.
    pos, gt (T, 22, 3); joint 0 is the root."""
    err = np.linalg.norm(pos[:, 0, [0, 2]] - gt[: len(pos), 0, [0, 2]], axis=-1)  # (T,)
    return float(err[:span].mean()), float(err[-span:].mean())


def whole_window_jerk(gen, boxes: list[np.ndarray], window: int = 40) -> float:  # noqa: ANN001
    """Jerk inside ``window``-frame windows sampled in one go by the same model, sampler, steps
    and guidance setting (no streaming, no history): the reference for seams."""
    from distill.evaluate import generate
    from models.metrics import jitter

    cw = np.stack([c[s:s + window] for c in boxes
                   for s in range(0, len(c) - window + 1, window)])  # (N, window, K, 8, 3)
    vw = np.ones(cw.shape[:3], bool)
    text = np.zeros((len(cw), 384), np.float32)
    pos = generate(gen.den, gen.norm, cw, vw, text, gen.cfg.steps, gen.cfg.sampler,
                   gen.cfg.guidance, np.random.default_rng(0), gen.heading,
                   sides=None if gen.sides is None else gen.sides[: cw.shape[2]],
                   library=gen.library, library_mode=gen.cfg.library,
                   library_t=gen.cfg.library_t)
    return float(np.mean([jitter(p) for p in pos]))


def capture_like(boxes: list[np.ndarray], noise_m: float, dropout: float, seed: int = 0
                 ) -> tuple[list[np.ndarray], list[np.ndarray]]:
    """Proxy boxes (T, K, 8, 3) per clip as a tracker gives them: each box shifted by
    Gaussian noise of ``noise_m`` per axis every frame, and every box but the first missing
    ``dropout`` of the frames in runs of 5-30 frames -> (boxes, valid (T, K))."""
    rng = np.random.default_rng(seed)
    out_b, out_v = [], []
    for b in boxes:
        t, k = b.shape[:2]
        nb = b + rng.normal(0.0, noise_m, (t, k, 1, 3)).astype(b.dtype) if noise_m else b
        v = np.ones((t, k), bool)
        for j in range(1, k):
            while dropout > 0 and (~v[:, j]).mean() < dropout:
                n = int(rng.integers(5, 31))
                s0 = int(rng.integers(0, max(t - n, 1)))
                v[s0:s0 + n, j] = False
        out_b.append(nb)
        out_v.append(v)
    return out_b, out_v


def run(args: argparse.Namespace) -> int:
    from distill.proxy_boxes import fit_boxes, grouping_sides
    from models.guidance import coverage
    from models.inference import StreamingGenerator
    from models.metrics import jitter, mpjpe

    clips = load_clips(args.data, args.clips, args.frames, args.native_heading)
    truth = [fit_boxes(p, "puppet") for p in clips]  # coverage is against these
    boxes, valid = capture_like(truth, args.box_noise / 100.0, args.dropout)
    from models.motion_library import MotionLibrary

    base = StreamingGenerator.load(args.model, threads=args.threads)
    library_ts = args.library_t if args.library_t is not None else [base.cfg.library_t]
    library_modes = args.library or [base.cfg.library]
    library = base.library
    if library is None and any(m != "off" for m in library_modes):
        library = MotionLibrary.load(Path(args.model) / "library.npz")
    steps = args.steps or base.cfg.steps
    histories = args.histories or [base.cfg.history]
    hops = args.hops or [base.cfg.hop]
    smooths = args.smooth if args.smooth is not None else [base.cfg.smooth]
    guide_smooths = (args.guide_smooth if args.guide_smooth is not None
                     else [base.cfg.guide_smooth])
    contexts = args.contexts if args.contexts is not None else [base.cfg.context]
    rows = []
    print(f"{len(clips)} val clips x {args.frames} frames, {base.cfg.sampler} {steps} steps, "
          f"guidance {'off' if args.no_guidance else 'on'}")
    refs: dict[tuple[str, int], float] = {}
    for history, hop, smooth, guide_smooth, context, library_mode, library_t in (
            itertools.product(histories, hops, smooths, guide_smooths, contexts,
                              library_modes, library_ts)):
        if history and context:
            continue  # context is for history 0 (history is a prefix of the window)
        if library_mode != "start" and library_t != library_ts[0]:
            continue  # the step only matters when starting from the library
        if True:
            cfg = {"history": history, "hop": hop, "steps": steps,
                   "guidance": not args.no_guidance, "smooth": smooth,
                   "guide_smooth": guide_smooth, "context": context,
                   "library": library_mode, "library_t": library_t}
            gen = StreamingGenerator(base.den, base.norm, dataclasses.replace(base.cfg, **cfg),
                                     heading=base.heading, library=library)
            if not args.no_sides:  # the puppet's arms and legs named left and right
                gen.set_sides(grouping_sides("puppet"))
            key = (library_mode, library_t)
            if key not in refs:
                refs[key] = whole_window_jerk(gen, boxes)
            ref = refs[key]
            lat, seams, withins, cov, err, jit, jit_gt = [], [], [], [], [], [], []
            r_start, r_end = [], []
            for p_gt, c, v, c_gt in zip(clips, boxes, valid, truth, strict=True):
                pos, ms = stream_clip(gen, c, v)
                lat += ms
                s, w = seam_jerk(pos, hop)
                seams.append(s)
                withins.append(w)
                cov.append(coverage(pos, c_gt[: len(pos)], np.ones(c_gt.shape[:2], bool)[
                    : len(pos)]))
                err.append(mpjpe(pos, p_gt[: len(pos)]))
                jit.append(jitter(pos))
                jit_gt.append(jitter(p_gt))
                a, b = root_drift(pos, p_gt)
                r_start.append(a)
                r_end.append(b)
            row = {**cfg, "latency_ms": {"p50": float(np.percentile(lat, 50)),
                                         "p95": float(np.percentile(lat, 95)),
                                         "p99": float(np.percentile(lat, 99)),
                                         "max": float(np.max(lat)), "n": len(lat)},
                   "seam_jerk": float(np.mean(seams)),
                   "within_jerk": float(np.nanmean(withins)) if hop >= 4 else None,
                   "whole_window_jerk": ref, "jitter": float(np.mean(jit)),
                   "jitter_gt": float(np.mean(jit_gt)), "coverage": float(np.mean(cov)),
                   "mpjpe_m": float(np.mean(err)),
                   "root_err_start_m": float(np.mean(r_start)),
                   "root_err_end_m": float(np.mean(r_end)),
                   "root_drift_m": float(np.mean(r_end) - np.mean(r_start))}
            rows.append(row)
            w = row["within_jerk"]
            lib = library_mode + (f" {library_t}" if library_mode == "start" else "")
            print(f"history {history:3d} context {context:2d} hop {hop:2d} smooth {smooth:.2f} "
                  f"guide-smooth {guide_smooth:.2f} "
                  f"library {lib}: "
                  "latency p50 "
                  f"{row['latency_ms']['p50']:6.1f}"
                  f" p95 {row['latency_ms']['p95']:6.1f} ms | jerk seam {row['seam_jerk']:7.0f}"
                  f" within {'   n/a' if w is None else f'{w:6.0f}'} whole-window {ref:6.0f}"
                  f" gt {row['jitter_gt']:4.0f} | coverage {100 * row['coverage']:5.1f} % "
                  f"mpjpe {100 * row['mpjpe_m']:5.1f} cm | root err first/last s "
                  f"{100 * row['root_err_start_m']:.1f}/{100 * row['root_err_end_m']:.1f} cm",
                  flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
        try:
            _plot(rows, str(Path(args.json).with_suffix(".png")))
            print(f"wrote {args.json} and its PNG")
        except ImportError:
            print(f"wrote {args.json}; no PNG: matplotlib is not installed "
                  "(pip install matplotlib, or the train extra)")
    return 0


def _plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    labels = [f"h{r['history']} hop {r['hop']}\nsmooth {r['smooth']:g} pull "
              f"{r.get('guide_smooth', 0):g}\n{r.get('library', 'off')}" for r in rows]
    x = np.arange(len(rows))
    fig, ax = plt.subplots(1, 2, figsize=(11, 4))
    ax[0].bar(x - 0.2, [r["latency_ms"]["p50"] for r in rows], 0.4, label="p50")
    ax[0].bar(x + 0.2, [r["latency_ms"]["p95"] for r in rows], 0.4, label="p95")
    ax[0].set_ylabel("box frame arrival -> skeleton published (ms)")
    ax[1].bar(x - 0.2, [r["seam_jerk"] for r in rows], 0.4, label="across seams")
    ax[1].bar(x + 0.2, [r["within_jerk"] or np.nan for r in rows], 0.4, label="inside a hop")
    ax[1].axhline(rows[0]["whole_window_jerk"], color="k", ls="--",
                  label="inside whole windows (no streaming)")
    ax[1].axhline(rows[0]["jitter_gt"], color="g", ls=":", label="ground truth")
    ax[1].set_ylabel("mean joint jerk (m/s^3)")
    for a in ax:
        a.set_xticks(x, labels, fontsize=7)
        a.legend(fontsize=7)
    fig.suptitle("streaming sampler: latency and seam smoothness per history / hop")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
