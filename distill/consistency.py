"""``dancingbox distill``: consistency distillation of the teacher into a few-step student.

Latent-consistency distillation (Luo et al. 2023; MotionLCM, Dai et al. 2024) adapted to this
x0-predicting motion model. The student has the teacher's architecture and starts from its
weights; an EMA copy is the target. Per step:

1. a training window (boxes, history, text as in ``dancingbox train``'s control stage);
2. a point ``t_n`` on a skip-``k`` grid of the 1000-step schedule and ``t_{n+k}``; noise the clean
   window to ``x_{t_{n+k}}``;
3. one DDIM step of the frozen teacher, with classifier-free guidance over boxes and text at
   scale ``w`` (baked into the student), from ``t_{n+k}`` to ``t_n``;
4. loss ``|| f_student(x_{t_{n+k}}, t_{n+k}) - f_ema(x_hat_{t_n}, t_n) ||^2`` where
   ``f(x, t) = c_skip(t) x + c_out(t) x0_pred(x, t)`` satisfies ``f(x, 0) = x`` (LCM's boundary
   parametrisation, timestep scaling 10, sigma_data 0.5), plus a small FK position term against
   the clean window so the student stays anchored to real motion.

The student samples with :func:`models.diffusion.sample_consistency` in 1-20 steps; its
exported graph predicts ``f`` directly (c_skip / c_out folded in), so the runtime treats it as
an x0 predictor. Checkpoints every few minutes; resumes; stops on a time budget.
"""

from __future__ import annotations

import argparse
import copy
import json
import time
from pathlib import Path

import numpy as np

from distill.train_config import DEFAULTS as TRAIN_DEFAULTS

DEFAULTS = dict(
    windows=TRAIN_DEFAULTS["windows"],
    skip=20,  # DDIM skip: 50 solver points on the 1000-step schedule (LCM uses k = 20)
    guidance_scale=1.0,  # CFG scale baked into the student: 1.5 made sharper but less accurate
    # students (session 2: 22.7 against 12.1 cm MPJPE at w = 1.0), so none by default
    ema=0.95,  # target EMA rate (LCM: 0.95)
    lr=5e-5,  # LCM fine-tunes with a small rate; the student starts from the teacher
    batch=32,  # the teacher needs two passes per item: keeps a CPU step near a second
    w_pos=1.0,  # FK anchor term weight (session 8: at 1.0 the student's 1-step windows are 20 %
    # off the teacher's MPJPE after 30 min; a larger weight pulls it towards the clean window)
    sigma_data=0.5,
    timestep_scaling=10.0,
)


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True, help="dataset folder from `dancingbox data build`")
    p.add_argument("--teacher", default="runs/teacher", help="folder with teacher.pt/.json")
    p.add_argument("--out", default="runs/student", help="folder for checkpoints and weights")
    p.add_argument("--minutes", type=float, default=90.0, help="time budget")
    p.add_argument("--steps", type=int, default=0, help="stop after this many steps (0: none)")
    p.add_argument("--batch", type=int, default=DEFAULTS["batch"], help="windows per step")
    p.add_argument("--window", type=int, default=0,
                   help="frames per window (0: alternate the teacher's training lengths)")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: all cores)")
    p.add_argument("--guidance-scale", type=float, default=DEFAULTS["guidance_scale"],
                   help="classifier-free guidance scale baked into the student")
    p.add_argument("--w-pos", type=float, default=DEFAULTS["w_pos"],
                   help="weight of the FK position term against the clean window (the anchor "
                        "to real motion beside the consistency term)")
    p.add_argument("--seed", type=int, default=0, help="seed")
    p.add_argument("--ckpt-minutes", type=float, default=5.0, help="minutes between checkpoints")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    p.add_argument("--json", default=None, help="write the final figures here")


def boundary(t, sigma: float, scale: float):  # noqa: ANN001, ANN201 - torch tensors
    """LCM's c_skip(t), c_out(t); (B,) -> (B, 1, 1) each. c_skip(0) = 1, c_out(0) = 0."""
    ts = t.float() * scale
    c_skip = sigma**2 / (ts**2 + sigma**2)
    c_out = ts / (ts**2 + sigma**2).sqrt()
    return c_skip[:, None, None], c_out[:, None, None]


class ConsistencyModel:
    """Wraps a :class:`~models.denoiser.BoxMotionModel` so that it returns f(x, t)."""

    def __init__(self, model, sigma: float, scale: float) -> None:  # noqa: ANN001
        self.model, self.sigma, self.scale = model, sigma, scale

    def __call__(self, x_t, t, *cond):  # noqa: ANN001, ANN002, ANN204
        c_skip, c_out = boundary(t, self.sigma, self.scale)
        return c_skip * x_t + c_out * self.model(x_t, t, *cond)


def run(args: argparse.Namespace) -> int:
    import torch

    from distill.export import load_teacher, reads_sides
    from distill.train_config import log
    from distill.trainer import box_synthesizer, load_clips, load_weights, plain
    from distill.windows import WindowSampler
    from models.diffusion import ALPHA_BAR, NUM_STEPS
    from models.motion_repr import Normalizer, features_to_positions_torch

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    if args.threads:
        torch.set_num_threads(args.threads)
    torch.manual_seed(args.seed)
    rng = np.random.default_rng(args.seed)
    teacher = load_teacher(args.teacher)
    teacher.requires_grad_(False)
    norm = Normalizer.load(Path(args.teacher) / "normalizer.npz")
    clips, metas = load_clips(args.data, "train")
    meta_t = json.loads((Path(args.teacher) / "teacher.json").read_text())
    held = set(meta_t.get("trained", {}).get("exclude_source", []))
    if held:  # what the teacher never saw, the student does not see either
        clips = [c for c, m in zip(clips, metas, strict=True) if m.get("source") not in held]
        log(f"[distill] without sources {sorted(held)} (as the teacher): {len(clips)} clips")
    sampler = WindowSampler(clips, norm, args.window or max(DEFAULTS["windows"]), text_drop=0.1,
                            box_fn=box_synthesizer(0.1),
                            heading=meta_t.get("frame", "anchor") == "heading")
    sided = reads_sides(teacher)
    student = copy.deepcopy(teacher).train()
    student.requires_grad_(True)
    target = copy.deepcopy(teacher).eval()
    opt = torch.optim.AdamW(student.parameters(), lr=DEFAULTS["lr"], weight_decay=0.0)
    step, elapsed, history = 0, 0.0, []
    ckpt = out / "ckpt_student.pt"
    if ckpt.exists() and not args.no_resume:
        ck = load_weights(ckpt)
        student.load_state_dict(ck["student"])
        target.load_state_dict(ck["target"])
        opt.load_state_dict(ck["opt"])
        step, elapsed, history = ck["step"], ck["elapsed"], ck["history"]
        rng.bit_generator.state = ck["rng"]
        log(f"[distill] resumed at step {step}")
    ab = torch.tensor(ALPHA_BAR, dtype=torch.float32)
    mean, std = torch.tensor(norm.mean), torch.tensor(norm.std)
    sig, sc, w = DEFAULTS["sigma_data"], DEFAULTS["timestep_scaling"], args.guidance_scale
    f_student = ConsistencyModel(student, sig, sc)
    f_target = ConsistencyModel(target, sig, sc)
    k = DEFAULTS["skip"]
    start, last_ckpt = time.time() - elapsed, time.time()

    def save() -> None:
        torch.save({"student": student.state_dict(), "target": target.state_dict(),
                    "opt": opt.state_dict(), "step": step, "elapsed": elapsed,
                    "history": plain(history), "rng": rng.bit_generator.state},
                   ckpt.with_suffix(".tmp"))
        ckpt.with_suffix(".tmp").replace(ckpt)

    log(f"[distill] guidance scale {w}, skip {k}, position weight {args.w_pos}, budget "
        f"{args.minutes:.0f} min")
    ema_loss = None
    while True:
        elapsed = time.time() - start
        if elapsed >= args.minutes * 60 or (args.steps and step >= args.steps):
            break
        # the teacher's training lengths, alternated (16: the streaming window, 40: offline)
        window = None if args.window else DEFAULTS["windows"][step % len(DEFAULTS["windows"])]
        b = {kk: torch.from_numpy(np.ascontiguousarray(v))
             for kk, v in sampler.batch(rng, args.batch, window).items()}
        bsz = b["x0"].shape[0]
        n = torch.randint(0, NUM_STEPS // k - 1, (bsz,))
        # solver grid anchored at the sampler's first step: t_{n+k} in 999, 979, ..., 39 and
        # t_n = t_{n+k} - k >= 19 (t = 0 would make the target trivial)
        t_nk = (NUM_STEPS - 1) - n * k
        t_n = t_nk - k
        noise = torch.randn_like(b["x0"])
        a_nk = ab[t_nk][:, None, None]
        x_nk = a_nk.sqrt() * b["x0"] + (1 - a_nk).sqrt() * noise
        cond = (b["history"], b["hist_mask"], b["text"], b["text_keep"])
        # the boxes, and their sides for a teacher that reads them (models.sides)
        box = (b["corners"], b["valid"]) + ((b["sides"],) if sided else ())
        with torch.no_grad():  # teacher DDIM step t_{n+k} -> t_n with CFG
            x0_c = teacher(x_nk, t_nk, *cond, *box)
            if w != 1.0:  # at w = 1 the guided prediction is the conditional one
                x0_u = teacher(x_nk, t_nk, b["history"], b["hist_mask"], b["text"],
                               torch.zeros_like(b["text_keep"]), b["corners"],
                               torch.zeros_like(b["valid"]), *box[2:])
                x0_g = x0_u + w * (x0_c - x0_u)
            else:
                x0_g = x0_c
            eps = (x_nk - a_nk.sqrt() * x0_g) / (1 - a_nk).sqrt()
            a_n = ab[t_n][:, None, None]
            x_n = a_n.sqrt() * x0_g + (1 - a_n).sqrt() * eps
            tgt = f_target(x_n, t_n, *cond, *box)
        pred = f_student(x_nk, t_nk, *cond, *box)
        m = b["frame_mask"]
        cons = (((pred - tgt) ** 2).mean(-1) * m).sum() / m.sum()
        p_pred = features_to_positions_torch(pred * std + mean)
        pos = ((((p_pred - b["positions"]) ** 2).sum(-1).mean(-1)) * m).sum() / m.sum()
        loss = cons + args.w_pos * pos
        opt.zero_grad(set_to_none=True)
        loss.backward()
        torch.nn.utils.clip_grad_norm_(student.parameters(), 1.0)
        opt.step()
        with torch.no_grad():
            for pt, ps in zip(target.parameters(), student.parameters(), strict=True):
                pt.mul_(DEFAULTS["ema"]).add_(ps, alpha=1 - DEFAULTS["ema"])
        step += 1
        ema_loss = loss.item() if ema_loss is None else 0.98 * ema_loss + 0.02 * loss.item()
        if step % 25 == 0:
            log(f"[distill] step {step} {elapsed / 60:.1f}/{args.minutes:.0f} min "
                f"loss {ema_loss:.4f} (consistency {cons.item():.4f}, pos {pos.item():.4f})")
            history.append({"step": step, "minutes": elapsed / 60, "loss": ema_loss})
        if time.time() - last_ckpt > args.ckpt_minutes * 60:
            save()
            last_ckpt = time.time()
    save()
    export_student(target, Path(args.teacher), out, sig, sc, w)
    result = {"steps": step, "minutes": elapsed / 60, "guidance_scale": w,
              "final_loss": ema_loss}
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=2))
    log(f"[distill] done: {step} steps in {elapsed / 60:.1f} min")
    return 0


def export_student(model, teacher_dir: Path, out: Path, sigma: float, scale: float,  # noqa: ANN001
                   w: float) -> None:
    """Save the student (EMA weights) as ``student.pt`` + ``student.json`` and export
    ``generator.onnx`` with the boundary parametrisation folded in."""
    import shutil

    import torch

    from distill.export import export_model, reads_sides

    class Folded(torch.nn.Module):
        def __init__(self) -> None:
            super().__init__()
            self.inner = model
            self.sides = reads_sides(model)  # exported as a ninth input

        def forward(self, x_t, t, *cond):  # noqa: ANN001, ANN002, ANN202
            c_skip, c_out = boundary(t, sigma, scale)
            return c_skip * x_t + c_out * self.inner(x_t, t, *cond)

    torch.save(model.state_dict(), out / "student.pt")
    meta = {**model.config_dict(), "consistency": {"sigma_data": sigma, "timestep_scaling":
                                                   scale, "guidance_scale": w},
            # the runtime settings of distill/export.py's defaults, with the student's sampler
            "streaming": {"sampler": "consistency", "steps": 2, "history": 0, "context": 39,
                          "hop": 1, "smooth": 0.7, "guidance": True, "foot_lock": False}}
    (out / "student.json").write_text(json.dumps(meta, indent=2))
    (out / "generator.json").write_text(json.dumps(meta, indent=2))
    shutil.copy(teacher_dir / "normalizer.npz", out / "normalizer.npz")
    export_model(Folded().eval(), out / "generator.onnx")
