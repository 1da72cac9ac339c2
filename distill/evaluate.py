"""``dancingbox eval``: generator quality on the val split with synthesised proxy boxes.

For every val clip, windows of ``--window`` frames (the first windows of each clip, up to
``--windows-per-clip``) get boxes from fixed groupings at 1, 2, 4 and 6 boxes
(``whole``, ``upper_lower``, ``banana``, ``puppet``; no augmentation). The generator samples each
window from noise (no history) with its clip's text, with and without box-joint guidance; a
baseline with no generative prior places the rest pose at the boxes' centroid. Figures per row
(:mod:`models.metrics`): box coverage, centre-to-nearest-joint distance, MPJPE against the source
motion, foot skating (and the ground truth's), jitter (and the ground truth's).

By default (no ``--steps`` / ``--sampler``) the generator is evaluated exactly as the live runtime
runs it: the sampler, steps and guidance of its ``generator.json`` (``streaming`` block), rows
named ``generator``. With ``--steps``/``--sampler`` the rows are named ``teacher`` and come with
and without guidance. Two reference rows per box count: ``baseline`` (no generative prior: the
rest pose at the boxes' centroid) and ``retrieval`` (:mod:`distill.retrieval`: the nearest
training window by proxy-box features, boxes matched as a set, placed at the boxes).

Every method sees each window in the frame of :func:`models.motion_repr.box_anchor_xz` (the
runtime's), and its output is placed back in the ground truth's frame. Mirrored copies of val
clips are skipped (they are near-duplicates of their originals). ``--holdout SOURCE`` evaluates
on every clip of one source instead (train and val splits) and keeps that source out of the
retrieval database: use it with a model trained with ``dancingbox train --exclude-source
SOURCE`` to measure generalisation to motion unlike the training set.

Backends: ``--model DIR`` with ``teacher.pt`` (torch) or ``generator.onnx`` (onnxruntime).
``--steps`` sets the sampler steps (DDIM for the teacher; 1000 visits every step).
"""

from __future__ import annotations

import argparse
import json
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.diffusion import sample_consistency, sample_ddim, sample_from
from models.guidance import GuidanceConfig, guide_motion
from models.inference import slot_sides, takes_sides
from models.metrics import motion_metrics
from models.motion_library import MotionLibrary
from models.motion_repr import (
    MOTION_DIM,
    Normalizer,
    WindowFrame,
    features_to_motion,
    motion_to_features,
    yaw_matrix,
)
from models.skeleton import CANONICAL, REST_PELVIS_HEIGHT

BOX_SETS = {1: "whole", 2: "upper_lower", 3: "body_arms", 4: "banana", 5: "core_limbs",
            6: "puppet", 7: "split_arms7", 8: "split_arms8"}
KEYS = ("coverage", "center_dist_m", "mpjpe_m", "foot_skate", "foot_skate_gt", "jitter",
        "jitter_gt")

# (x_t, t, history, hist_mask, text, text_keep, corners, valid) -> x0, all numpy
Denoiser = Callable[..., np.ndarray]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default="data_cache/mocap20m",
                   help="dataset folder from `dancingbox data build` (its val split is used; "
                        "its train split feeds the retrieval baseline)")
    p.add_argument("--model", default=None,
                   help="folder with teacher.pt (torch) or generator.onnx (onnxruntime); "
                        "default: the committed generator")
    p.add_argument("--backend", choices=["auto", "torch", "onnx"], default="auto",
                   help="which file of --model to run")
    p.add_argument("--steps", type=int, default=None,
                   help="sampler steps per window (default: the runtime's, from generator.json)")
    p.add_argument("--sampler", choices=["ddim", "consistency"], default=None,
                   help="sampling loop (default: the runtime's; consistency for students)")
    p.add_argument("--holdout", default=None, metavar="SOURCE",
                   help="evaluate on every clip of this manifest source (for a model trained "
                        "with --exclude-source SOURCE); retrieval's database leaves it out")
    p.add_argument("--no-retrieval", action="store_true",
                   help="skip the retrieval baseline (it indexes the train split first)")
    p.add_argument("--boxes", type=int, nargs="+", default=[1, 2, 4, 6],
                   choices=sorted(BOX_SETS), help="box counts to evaluate")
    p.add_argument("--window", type=int, default=40, help="frames per window (20 fps)")
    p.add_argument("--windows-per-clip", type=int, default=1, help="windows taken per val clip")
    p.add_argument("--max-windows", type=int, default=96, help="cap on windows in total")
    p.add_argument("--native-heading", action="store_true",
                   help="keep each take's own heading (default: every window turned by its "
                        "own fixed random yaw, as puppets face anywhere)")
    p.add_argument("--no-sides", action="store_true",
                   help="do not tell the generator which boxes are left and right parts (the "
                        "runtime knows them from part names such as arm_l)")
    p.add_argument("--foot-lock", action="store_true",
                   help="with --steps/--sampler: pass the generated windows through the "
                        "runtime's foot lock (models.footlock); runtime mode follows the "
                        "model's generator.json")
    p.add_argument("--library", choices=["off", "play", "start"], default=None,
                   help="motion library (models.motion_library; the library.npz beside the "
                        "model): play its nearest window, start the denoiser from it, or off "
                        "(default: the runtime's; off with --steps/--sampler)")
    p.add_argument("--library-t", type=int, default=None, metavar="STEP",
                   help="with --library start: the step the library window is noised to "
                        "(default: the runtime's library_t)")
    p.add_argument("--seed", type=int, default=0, help="sampling seed")
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--render", default=None, metavar="PREFIX",
                   help="also write side-by-side images PREFIX_<clip>.png for a few clips")


@dataclass
class EvalWindows:
    """Val windows: gt features (N, T, 139) in each window's frame, gt positions (N, T, 22, 3),
    text embeddings (N, 384), names."""

    features: np.ndarray
    positions: np.ndarray
    text: np.ndarray
    names: list[str]


def load_windows(data: str | Path, window: int, per_clip: int, max_windows: int,
                 holdout: str | None = None, native_heading: bool = False) -> EvalWindows:
    """The first ``per_clip`` windows of non-mirrored val clips (or, with ``holdout``, of the
    clips of that source in either split), up to ``max_windows``; when there are more clips
    than that, evenly spaced ones (the val split is sorted by motion type).

    Each window is turned about +Y by its own yaw (:func:`eval_yaws`), because a puppet in
    front of a camera can face anywhere while every take of a mocap set starts facing the same
    way: a model that learnt that habit would otherwise score as if it read heading from the
    boxes (session 4: the ControlNet teacher, 12.3 cm at the takes' own heading, 19.1 cm turned
    by 90 degrees, 22.2 cm by 180). ``native_heading`` keeps the takes' own heading."""
    from distill.dataset import load_dataset
    from models.skeleton import foot_contacts
    from models.text_encoder import TextEncoder

    enc = TextEncoder.load()
    feats, poss, texts, names = [], [], [], []
    items = []
    for split in (("train", "val") if holdout else ("val",)):
        ds = load_dataset(data, split)
        items += [(ds, i, m) for i, m in enumerate(ds.clips) if not m.get("mirrored")
                  and (holdout is None or m.get("source") == holdout)]
    if holdout and not items:
        raise ValueError(f"{data}: no clip of source {holdout!r}")
    items = [it for it in items if len(it[0].index) and it[0].index[it[1]][1] >= window]
    n_clips = max(1, max_windows // max(per_clip, 1))
    if len(items) > n_clips:  # evenly spaced over the clips: every motion type, not the first
        items = [items[i] for i in np.linspace(0, len(items) - 1, n_clips).round().astype(int)]
    yaws = eval_yaws(len(items) * per_clip)
    for ds, i, meta in items:
        root, rot = ds.root_translation(i), ds.rotations(i)
        for w in range(per_clip):
            s = w * window
            if s + window > len(root) or len(feats) >= max_windows:
                break
            r = root[s:s + window].copy()
            shift = np.array([r[0, 0], 0.0, r[0, 2]])
            r -= shift
            q = rot[s:s + window]
            if not native_heading:  # about the window's first root position
                r, q = turn_take(r, q, yaws[len(feats)])
            pos = CANONICAL.fk(q, r)[0]
            feats.append(motion_to_features(r, q, foot_contacts(pos, 20.0)))
            poss.append(pos)
            texts.append(enc.encode([meta.get("text", "")])[0])
            names.append(f"{meta['name']}@{s}")
    if not feats:
        raise ValueError(f"{data}: no {'clip of ' + holdout if holdout else 'val clip'} is "
                         f"{window} frames long")
    return EvalWindows(np.stack(feats), np.stack(poss), np.stack(texts), names)


def eval_yaws(n: int, seed: int = 2026) -> np.ndarray:
    """(n,) yaws (radians) the eval windows (and ``bench streaming``'s clips) are turned by:
    uniform over the circle, the same every run."""
    return np.random.default_rng(seed).uniform(-np.pi, np.pi, n)


def turn_take(root: np.ndarray, local_rot: np.ndarray, yaw: float
              ) -> tuple[np.ndarray, np.ndarray]:
    """A take turned by ``yaw`` about the vertical through the origin: root (T, 3) and local
    rotations (T, 22, 3, 3) (joint 0, the pelvis' world rotation, turns), as new arrays."""
    turn = yaw_matrix(yaw)
    rot = np.array(local_rot, copy=True)
    rot[:, 0] = turn @ rot[:, 0]
    return np.asarray(root) @ turn.T, rot


def torch_denoiser(model_dir: Path) -> Denoiser:
    import torch

    from distill.export import load_teacher, reads_sides

    model = load_teacher(model_dir)

    def run(*arrays: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(*(torch.from_numpy(np.ascontiguousarray(a)) for a in arrays)).numpy()

    run.takes_sides = reads_sides(model)  # type: ignore[attr-defined]
    return run


def onnx_denoiser(path: Path) -> Denoiser:
    from models.inference import OnnxDenoiser

    return OnnxDenoiser(path, threads=2)


def generate(den: Denoiser, norm: Normalizer, corners: np.ndarray, valid: np.ndarray,
             text: np.ndarray, steps: int, sampler: str, guidance: bool,
             rng: np.random.Generator, heading: bool = False,
             foot_lock: bool = False, sides: np.ndarray | None = None,
             library: MotionLibrary | None = None, library_mode: str = "off",
             library_t: int = 250) -> np.ndarray:
    """Sample windows from noise. corners (N, T, K, 8, 3), valid (N, T, K), text (N, 384) ->
    positions (N, T, 22, 3), in the frame of the corners. Each window is sampled in its boxes'
    window frame (:class:`models.motion_repr.WindowFrame`, turned to the boxes' heading for
    ``heading`` models), as the runtime does; with ``sides`` (K,) naming a left or right box,
    heading models sample both facings and keep the one the sides agree with
    (:mod:`models.sides`), as the runtime does with named parts. With a ``library`` and
    ``library_mode`` play or start, a window the library has a match for takes its motion
    (play) or starts from it (start: one denoiser call from it noised to step ``library_t``),
    in the match's facing, as the runtime does (:mod:`models.motion_library`)."""
    from models.sides import has_sides, pick_facing

    n, t = corners.shape[:2]
    frames = [WindowFrame.from_boxes(corners[i], valid[i], heading) for i in range(n)]
    starts = [library.start(wf.corners_to_window(c, v), v) if library is not None
              and library_mode != "off" else None
              for wf, c, v in zip(frames, corners, valid, strict=True)]
    two = heading and has_sides(sides, valid)
    if two:  # both facings in one batch: the frames, then the same frames turned by pi
        frames += [wf.flipped() for wf in frames]
        corners, valid, text = (np.concatenate([a, a]) for a in (corners, valid, text))
    m = len(frames)
    corners_w = corners
    corners = np.stack([wf.corners_to_window(c, v)
                        for wf, c, v in zip(frames, corners, valid, strict=True)])
    hist = np.zeros((m, t, MOTION_DIM), np.float32)
    mask = np.zeros((m, t), np.float32)
    keep = (np.linalg.norm(text, axis=1) > 0).astype(np.float32)
    cfg = GuidanceConfig()
    # a model that reads the sides gets them as a ninth input (the same labels for both facings)
    extra = (slot_sides(sides, m, corners.shape[2]),) if takes_sides(den) else ()

    def denoise(x_t: np.ndarray, tt: np.ndarray) -> np.ndarray:
        return den(x_t, tt, hist, mask, text, keep, corners, valid, *extra)

    every = max(1, steps // 50)  # long samplers are guided at 50 evenly spaced steps
    calls = [0]

    def guide(x0: np.ndarray, _t: int) -> np.ndarray:
        calls[0] += 1
        if calls[0] % every and calls[0] != steps:
            return x0
        feats = norm.denormalize(x0)
        out = np.empty_like(feats)
        for i in range(m):
            root, rot, contact = features_to_motion(feats[i])
            root, rot = guide_motion(root, rot, corners[i], valid[i], cfg)
            out[i] = motion_to_features(root, rot, contact)
        return norm.normalize(out)

    loop = sample_consistency if sampler == "consistency" else sample_ddim
    z = loop(denoise, (m, t, MOTION_DIM), steps, rng, guide if guidance else None)
    lib = [i for i, st in enumerate(starts) if st is not None]
    if lib:  # these windows start from their library match, in its facing: the same window
        # frame for both halves of a two-facing batch, so either pick keeps it
        x = np.zeros((m, t, MOTION_DIM), np.float32)
        for i in lib:
            x[i] = norm.normalize(starts[i])
            if two:
                frames[i + n] = frames[i]
                x[i + n] = x[i]
        corners = np.stack([wf.corners_to_window(c, v) if j % n in lib else corners[j]
                            for j, (wf, c, v) in enumerate(zip(frames, corners_w, valid,
                                                               strict=True))])
        if library_mode == "play":
            zl = guide(x, 0) if guidance else x
        else:
            zl = sample_from(denoise, x, library_t, rng.standard_normal(x.shape).astype(
                np.float32), guide if guidance else None)
        rows = [j for j in range(m) if j % n in lib]
        z[rows] = zl[rows]
    root, rot, planted = features_to_motion(norm.denormalize(z))
    pos = CANONICAL.fk(rot, root)[0]  # (M, T, 22, 3) window frames
    pick = np.arange(n)
    if two:  # per window, the facing whose left side holds the left boxes
        pick += n * np.array([pick_facing(pos[[i, i + n]], corners[[i, i + n]], valid[i], sides)
                              for i in range(n)])
    root, rot, planted, pos = root[pick], rot[pick], planted[pick], pos[pick]
    if foot_lock:  # frame by frame, as the runtime filters its stream
        from models.footlock import FootLock

        rot = np.stack([FootLock().run(r, q, c) for r, q, c in zip(root, rot, planted,
                                                                    strict=True)])
        pos = CANONICAL.fk(rot, root)[0]
    return np.stack([frames[j].points_to_world(p) for j, p in zip(pick, pos, strict=True)])


def baseline(corners: np.ndarray, valid: np.ndarray) -> np.ndarray:
    """No generative prior: the rest pose, its joint centroid on the boxes' centroid per frame.
    corners (N, T, K, 8, 3) -> positions (N, T, 22, 3)."""
    rest = CANONICAL.rest_positions() + np.array([0.0, REST_PELVIS_HEIGHT, 0.0])
    centers = corners.mean(axis=3)  # (N, T, K, 3)
    w = valid[..., None].astype(float)
    c = (centers * w).sum(2) / np.maximum(w.sum(2), 1.0)  # (N, T, 3)
    c[..., 1] = np.where(valid.any(-1), c[..., 1], rest.mean(0)[1])
    return rest[None, None] - rest.mean(0) + c[:, :, None]


def evaluate(den: Denoiser | None, norm: Normalizer | None, win: EvalWindows, boxes: list[int],
             steps: int, sampler: str, seed: int, method: str = "teacher",
             guidance: tuple[bool, ...] = (False, True), retrieval=None,  # noqa: ANN001
             heading: bool = False, foot_lock: bool = False,
             use_sides: bool = True, library: MotionLibrary | None = None,
             library_mode: str = "off", library_t: int = 250) -> tuple[list[dict], dict]:
    """Rows of figures (one per method, box count, guidance) and the generated positions.
    ``retrieval``: a :class:`distill.retrieval.RetrievalBaseline` for the retrieval rows;
    ``heading``: the model works in the heading-turned window frame; ``foot_lock``: the
    generated windows go through :class:`models.footlock.FootLock` (as the runtime's do);
    ``use_sides``: the generator knows which boxes are left and right parts, as the runtime
    does from the part names a user clicks (:func:`grouping_sides`); ``library``,
    ``library_mode``, ``library_t``: windows take or start from their nearest library window
    (:func:`generate`)."""
    from distill.proxy_boxes import fit_boxes, grouping_sides

    rows, generated = [], {}
    for k in boxes:
        corners = np.stack([fit_boxes(p, BOX_SETS[k]) for p in win.positions])  # (N,T,K,8,3)
        valid = np.ones(corners.shape[:3], bool)
        runs: list[tuple[str, bool, np.ndarray, float]] = []
        t0 = time.perf_counter()
        runs.append(("baseline", False, baseline(corners, valid), time.perf_counter() - t0))
        if retrieval is not None:
            t0 = time.perf_counter()
            pos = np.stack([retrieval.query(c, v) for c, v in zip(corners, valid, strict=True)])
            runs.append(("retrieval", False, pos, time.perf_counter() - t0))
        if den is not None and norm is not None:
            for g in guidance:
                t0 = time.perf_counter()
                pos = generate(den, norm, corners, valid, win.text, steps, sampler, g,
                               np.random.default_rng(seed), heading, foot_lock,
                               grouping_sides(BOX_SETS[k]) if use_sides else None,
                               library, library_mode, library_t)
                runs.append((method, g, pos, time.perf_counter() - t0))
        for name, g, pos, secs in runs:
            per = [motion_metrics(pos[i], win.positions[i], corners[i], valid[i])
                   for i in range(len(pos))]
            row = {"method": name, "boxes": k, "guidance": g,
                   "sampler": sampler if name == method else "-",
                   "steps": steps if name == method else 0,
                   **{key: float(np.nanmean([m[key] for m in per])) for key in KEYS},
                   "ms_per_window": 1000 * secs / len(pos)}
            rows.append(row)
            generated[(name, k, g)] = (pos, corners, valid)
    return rows, generated


def print_table(rows: list[dict]) -> None:
    head = ("method", "boxes", "guid", "sampler", "steps", "cover%", "ctr_cm", "mpjpe_cm", "skate",
            "skate_gt", "jitter", "jit_gt", "ms/win")
    print(" ".join(f"{h:>9}" for h in head))
    for r in rows:
        vals = (r["method"], r["boxes"], "yes" if r["guidance"] else "no",
                r.get("sampler", "-"), r["steps"],
                f"{100 * r['coverage']:.1f}", f"{100 * r['center_dist_m']:.1f}",
                f"{100 * r['mpjpe_m']:.1f}", f"{r['foot_skate']:.3f}",
                f"{r['foot_skate_gt']:.3f}", f"{r['jitter']:.1f}", f"{r['jitter_gt']:.1f}",
                f"{r['ms_per_window']:.0f}")
        print(" ".join(f"{v:>9}" for v in vals))


def resolve_model(model: str | None, backend: str) -> tuple[Denoiser, Normalizer, str, Path]:
    from models.inference import WEIGHTS_DIR

    d = Path(model) if model else WEIGHTS_DIR / "generator"
    use_torch = backend == "torch" or (backend == "auto" and (
        (d / "teacher.pt").exists() or (d / "ckpt_direct.pt").exists()))
    if use_torch:
        return torch_denoiser(d), Normalizer.load(d / "normalizer.npz"), "torch", d
    if not (d / "generator.onnx").exists():
        raise FileNotFoundError(f"{d}: neither teacher.pt nor generator.onnx")
    return onnx_denoiser(d / "generator.onnx"), Normalizer.load(d / "normalizer.npz"), "onnx", d


def runtime_settings(model_dir: Path):  # noqa: ANN201 - models.inference.StreamingConfig
    """The settings the live runtime uses with this model folder (sampler, steps, guidance,
    foot lock, library mode and step): its ``generator.json`` streaming block over
    :class:`models.inference.StreamingConfig`'s defaults (what ``StreamingGenerator.load``
    does)."""
    from models.inference import streaming_config

    return streaming_config(model_dir)


def eval_library(model_dir: Path, data: str | Path, holdout: str | None,
                 library_mode: str) -> MotionLibrary | None:
    """The motion library the generator rows use: none when ``library_mode`` is off; the model
    folder's ``library.npz`` (what the runtime loads); with ``holdout``, one built from the
    train split without that source (:func:`distill.library_build.build_library`)."""
    if library_mode == "off":
        return None
    if holdout:
        from distill.library_build import build_library

        return build_library(data, exclude=[holdout])
    return MotionLibrary.load(Path(model_dir) / "library.npz")


def retrieval_database(data: str | Path, window: int, holdout: str | None):  # noqa: ANN201
    """A :class:`distill.retrieval.RetrievalBaseline` over the train split (less ``holdout``)."""
    from distill.dataset import load_dataset
    from distill.retrieval import RetrievalBaseline

    ds = load_dataset(data, "train")
    pos = [ds.positions(i) for i, m in enumerate(ds.clips) if m.get("source") != holdout]
    return RetrievalBaseline(pos, window=window)


def run(args: argparse.Namespace) -> int:
    t0 = time.time()
    win = load_windows(args.data, args.window, args.windows_per_clip, args.max_windows,
                       args.holdout, args.native_heading)
    den, norm, backend, model_dir = resolve_model(args.model, args.backend)
    runtime = args.steps is None and args.sampler is None
    cfg = runtime_settings(model_dir)
    library_mode, library_t = cfg.library, cfg.library_t
    if runtime:
        sampler, steps, foot_lock = cfg.sampler, cfg.steps, cfg.foot_lock
        method, guidance = "generator", (cfg.guidance,)
    else:
        sampler, steps = args.sampler or "ddim", args.steps or 50
        method, guidance, foot_lock, library_mode = "teacher", (False, True), args.foot_lock, \
            "off"
    library_mode = args.library or library_mode
    library_t = args.library_t if args.library_t is not None else library_t
    library = eval_library(model_dir, args.data, args.holdout, library_mode)
    retr = None if args.no_retrieval else retrieval_database(args.data, args.window,
                                                             args.holdout)
    where = f"clips of {args.holdout}" if args.holdout else "val windows"
    print(f"eval: {len(win.names)} {where} of {args.window} frames, backend {backend}, "
          f"{sampler} {steps} steps{' (the runtime settings)' if runtime else ''}"
          f"{f', motion library {library_mode}' if library else ''}"
          f"{f' at step {library_t}' if library and library_mode == 'start' else ''}")
    from models.inference import model_heading

    rows, generated = evaluate(den, norm, win, args.boxes, steps, sampler, args.seed, method,
                               guidance, retr, model_heading(model_dir), foot_lock,
                               not args.no_sides, library, library_mode, library_t)
    print_table(rows)
    print(f"eval took {time.time() - t0:.0f} s")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    if args.render:
        render(args.render, win, generated, args.boxes, method, guidance[-1])
    return 0


def render(prefix: str, win: EvalWindows, generated: dict, boxes: list[int],
           method: str = "teacher", guided: bool = True, clips: int = 3) -> None:
    """Side-by-side PNGs: per clip, rows of (boxes + generated skeleton) per box count, and the
    ground truth, at 6 evenly spaced frames."""
    import cv2

    from distill.render import draw_panel

    for i in range(min(clips, len(win.names))):
        rows = []
        frames = np.linspace(0, win.positions.shape[1] - 1, 6).round().astype(int)
        for k in boxes:
            pos, corners, valid = generated[(method, k, guided)]
            tag = " + guidance" if guided else ""
            rows.append(np.concatenate([draw_panel(pos[i, f], corners[i, f], valid[i, f],
                                                   label=f"{k} boxes{tag}, f{f}")
                                        for f in frames], axis=1))
        pos, corners, valid = generated[(method, boxes[-1], guided)]
        rows.append(np.concatenate([draw_panel(win.positions[i, f], corners[i, f], valid[i, f],
                                               label=f"ground truth, f{f}") for f in frames],
                                   axis=1))
        name = win.names[i].replace("/", "_").replace("@", "_")
        cv2.imwrite(f"{prefix}_{name}.png", np.concatenate(rows, axis=0))
        print(f"wrote {prefix}_{name}.png")
