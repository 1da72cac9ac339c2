"""``dancingbox bench generator``: generator time per window and quality, per step count.

In one run on this machine: the teacher at 1000 DDIM steps and the student (consistency
sampling) at 1, 2, 4, 8 and 20 steps, each on onnxruntime and on torch. Time per window is one
streaming window (``--window`` frames: history + new frames, 6 boxes, batch 1), median and p95
over ``--reps`` calls; quality (coverage, MPJPE and the rest of ``dancingbox eval``'s figures,
6 boxes with guidance) on ``--windows`` val windows. Prints a table with speed-ups against the
1000-step teacher on the same backend, writes JSON rows (``model``, ``steps``, ``backend``,
``median_ms``, ``p95_ms``, ``coverage``, ``mpjpe_m``, ...) and a plot of quality against time.
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import time
from pathlib import Path

import numpy as np

STUDENT_STEPS = (1, 2, 4, 8, 20)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", default="data_cache/mocap20m",
                   help="dataset with a val split (for the quality figures)")
    p.add_argument("--teacher", default="models/weights/teacher",
                   help="folder with teacher.pt/.json and normalizer.npz")
    p.add_argument("--student", default="models/weights/generator",
                   help="folder with student.pt, generator.onnx and normalizer.npz")
    p.add_argument("--window", type=int, default=40, help="frames per timed window")
    p.add_argument("--reps", type=int, default=20, help="timed calls per student setting")
    p.add_argument("--teacher-reps", type=int, default=3, help="timed 1000-step teacher calls")
    p.add_argument("--windows", type=int, default=16, help="val windows for quality")
    p.add_argument("--teacher-steps", type=int, default=1000, help="teacher sampler steps")
    p.add_argument("--threads", type=int, default=2, help="CPU threads for both backends")
    p.add_argument("--json", default=None, help="write the rows here")
    p.add_argument("--plot", default=None, help="PNG of quality vs time (default beside --json)")


def _timed(fn, reps: int) -> tuple[float, float]:  # noqa: ANN001
    ts = []
    for _ in range(reps):
        t0 = time.perf_counter()
        fn()
        ts.append((time.perf_counter() - t0) * 1000)
    return float(np.median(ts)), float(np.percentile(ts, 95))


def _inputs(window: int, rng: np.random.Generator) -> tuple[np.ndarray, ...]:
    """One streaming window's conditioning (numpy, no torch): history (1, T, 139), hist_mask
    (1, T) (history + 4 new frames), text (1, 384), text_keep (1,), corners (1, T, 6, 8, 3),
    valid (1, T, 6)."""
    from models.motion_repr import MOTION_DIM

    hist = rng.standard_normal((1, window, MOTION_DIM)).astype(np.float32)
    mask = np.zeros((1, window), np.float32)
    mask[0, : window - 4] = 1.0  # streaming: history + 4 new frames
    text = rng.standard_normal((1, 384)).astype(np.float32)
    corners = rng.standard_normal((1, window, 6, 8, 3)).astype(np.float32)
    return (hist, mask, text, np.ones(1, np.float32), corners,
            np.ones((1, window, 6), bool))


def _backend_fns(folder: Path, threads: int, kind: str) -> dict:
    """{'onnxruntime': denoise fn, 'torch': denoise fn} for a teacher or student folder."""
    import torch

    from models.inference import OnnxDenoiser

    torch.set_num_threads(threads)
    fns = {}
    if kind == "teacher":
        import tempfile

        from distill.export import export_model, load_teacher

        model = load_teacher(folder)
        # exported afresh each run (a cache beside teacher.pt would go stale when it changes)
        onnx_path = Path(tempfile.mkdtemp(prefix="dancingbox-teacher-")) / "teacher.onnx"
        export_model(model, onnx_path)
    else:
        from distill.consistency import boundary
        from models.denoiser import build_model

        meta = json.loads((folder / "student.json").read_text())
        inner = build_model(meta).eval()
        inner.load_state_dict(torch.load(folder / "student.pt", map_location="cpu",
                                         weights_only=True))
        c = meta["consistency"]

        def model(x_t, t, *cond):  # noqa: ANN001, ANN002, ANN202
            cs, co = boundary(t, c["sigma_data"], c["timestep_scaling"])
            return cs * x_t + co * inner(x_t, t, *cond)

        onnx_path = folder / "generator.onnx"
    ort = OnnxDenoiser(onnx_path, threads=threads)

    def torch_fn(*a: np.ndarray) -> np.ndarray:
        with torch.no_grad():
            return model(*(torch.from_numpy(np.ascontiguousarray(x)) for x in a)).numpy()

    fns["onnxruntime"] = ort
    fns["torch"] = torch_fn
    return fns


def run(args: argparse.Namespace) -> int:
    from distill.evaluate import load_windows
    from distill.proxy_boxes import fit_boxes
    from models.diffusion import sample_consistency, sample_ddim
    from models.motion_repr import MOTION_DIM, Normalizer

    rng = np.random.default_rng(0)
    win = load_windows(args.data, args.window, 1, args.windows)
    corners = np.stack([fit_boxes(p, "puppet") for p in win.positions])
    valid = np.ones(corners.shape[:3], bool)
    if importlib.util.find_spec("torch") is None:
        return _run_without_torch(args, win, corners, valid, rng)
    settings = [("teacher", Path(args.teacher), "ddim", [args.teacher_steps], args.teacher_reps)]
    if (Path(args.student) / "student.pt").exists():
        settings.append(("student", Path(args.student), "consistency", list(STUDENT_STEPS),
                         args.reps))
    else:
        print(f"no student in {args.student}: timing the teacher only")
    rows = []
    hist, mask, text, keep, c1, v1 = _inputs(args.window, rng)
    for model, folder, sampler, steps_list, reps in settings:
        fns = _backend_fns(folder, args.threads, model)
        norm = Normalizer.load(folder / "normalizer.npz")
        loop = sample_consistency if sampler == "consistency" else sample_ddim
        for steps in steps_list:
            quality = None
            for backend, fn in fns.items():
                def one_window(fn=fn, steps=steps, loop=loop) -> None:  # noqa: ANN001
                    loop(lambda x, t: fn(x, t, hist, mask, text, keep, c1, v1),
                         (1, args.window, MOTION_DIM), steps, rng)

                med, p95 = _timed(one_window, reps)
                if quality is None:  # quality does not depend on the backend (1e-4 agreement)
                    quality = _quality(fn, norm, win, corners, valid, steps, sampler, True,
                                       folder)
                rows.append({"model": model, "steps": steps, "backend": backend,
                             "median_ms": med, "p95_ms": p95, **quality})
                print(f"{model:8s} {steps:5d} steps {backend:12s} median {med:9.2f} ms  "
                      f"p95 {p95:9.2f} ms  coverage {100 * quality['coverage']:5.1f} %  "
                      f"mpjpe {100 * quality['mpjpe_m']:5.1f} cm", flush=True)
    teacher = {r["backend"]: r["median_ms"] for r in rows if r["model"] == "teacher"}
    for r in rows:
        r["speedup_vs_teacher"] = teacher[r["backend"]] / r["median_ms"]
    print("\nspeed-up vs the teacher at "
          f"{args.teacher_steps} steps (same backend, same run):")
    for r in rows:
        print(f"  {r['model']:8s} {r['steps']:5d} steps {r['backend']:12s} "
              f"x{r['speedup_vs_teacher']:8.1f}")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
    plot = args.plot or (str(Path(args.json).with_suffix(".png")) if args.json else None)
    if plot:
        _plot(rows, plot)
        print(f"wrote {plot}")
    return 0


def _quality(fn, norm, win, corners: np.ndarray, valid: np.ndarray, steps: int,  # noqa: ANN001
             sampler: str, guidance: bool, folder: Path) -> dict[str, float]:
    """``dancingbox eval``'s figures (mean over the val windows) of one sampler setting of
    the model in ``folder`` (whose files say its window frame)."""
    from distill.evaluate import generate
    from models.inference import model_heading
    from models.metrics import motion_metrics

    pos = generate(fn, norm, corners, valid, win.text, steps, sampler, guidance,
                   np.random.default_rng(0), model_heading(folder))
    per = [motion_metrics(pos[i], win.positions[i], corners[i], valid[i])
           for i in range(len(pos))]
    return {k: float(np.nanmean([m[k] for m in per])) for k in per[0]}


def _run_without_torch(args: argparse.Namespace, win, corners: np.ndarray,  # noqa: ANN001
                       valid: np.ndarray, rng: np.random.Generator) -> int:
    """The plain install (no torch): the runtime generator (``models/weights/generator``) on
    onnxruntime at its own sampler and steps; no 1000-step teacher row, no torch rows."""
    from distill.evaluate import runtime_settings
    from models.diffusion import sample_consistency, sample_ddim
    from models.inference import WEIGHTS_DIR, OnnxDenoiser
    from models.motion_repr import MOTION_DIM, Normalizer

    folder = WEIGHTS_DIR / "generator"
    print("bench generator: torch is not installed (pip install -e '.[train]' for the teacher "
          "and torch rows): timing the runtime generator on onnxruntime only", flush=True)
    cfg = runtime_settings(folder)
    sampler, steps, guidance = cfg.sampler, cfg.steps, cfg.guidance
    fn = OnnxDenoiser(folder / "generator.onnx", threads=args.threads)
    norm = Normalizer.load(folder / "normalizer.npz")
    hist, mask, text, keep, c1, v1 = _inputs(args.window, rng)
    loop = sample_consistency if sampler == "consistency" else sample_ddim
    med, p95 = _timed(lambda: loop(lambda x, t: fn(x, t, hist, mask, text, keep, c1, v1),
                                   (1, args.window, MOTION_DIM), steps, rng), args.reps)
    quality = _quality(fn, norm, win, corners, valid, steps, sampler, guidance, folder)
    rows = [{"model": "runtime", "steps": steps, "sampler": sampler, "backend": "onnxruntime",
             "median_ms": med, "p95_ms": p95, **quality}]
    print(f"runtime  {steps:5d} steps onnxruntime  median {med:9.2f} ms  p95 {p95:9.2f} ms  "
          f"coverage {100 * quality['coverage']:5.1f} %  mpjpe {100 * quality['mpjpe_m']:5.1f} cm")
    if args.json:
        Path(args.json).write_text(json.dumps(rows, indent=2))
        print(f"wrote {args.json}")
    return 0


def _plot(rows: list[dict], path: str) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(1, 2, figsize=(10, 4))
    for backend, marker in (("onnxruntime", "o"), ("torch", "s")):
        rs = [r for r in rows if r["backend"] == backend]
        for key, a in (("mpjpe_m", ax[0]), ("coverage", ax[1])):
            a.scatter([r["median_ms"] for r in rs], [r[key] for r in rs], marker=marker,
                      label=backend)
            for r in rs:
                a.annotate(f"{r['model'][0]}{r['steps']}", (r["median_ms"], r[key]), fontsize=7)
    for a, lab in ((ax[0], "MPJPE (m)"), (ax[1], "box coverage")):
        a.set_xscale("log")
        a.set_xlabel("median ms per window (log)")
        a.set_ylabel(lab)
        a.legend()
    fig.suptitle("generator: quality vs time (t = teacher, s = student; number = steps)")
    fig.tight_layout()
    fig.savefig(path, dpi=110)
