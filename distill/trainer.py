"""The training loop behind ``dancingbox train`` (one stage at a time)."""

from __future__ import annotations

import argparse
import json
import os
import time
from pathlib import Path

import numpy as np
import torch

from distill.export import reads_sides
from distill.train_config import DEFAULTS, fmt_minutes, is_main_process, log
from distill.windows import ClipArrays, WindowSampler, clip_arrays
from models.denoiser import BoxDenoiser, BoxMotionModel, DenoiserConfig
from models.diffusion import ALPHA_BAR, NUM_STEPS
from models.geometry import BOX_CORNER_SIGNS
from models.motion_repr import Normalizer, features_to_positions_torch
from models.skeleton import FOOT_JOINTS


def load_clips(data_dir: str | Path, split: str) -> tuple[list[ClipArrays], list[dict]]:
    """Clips of one split of a built dataset as training arrays, with their metadata."""
    from distill.dataset import load_dataset
    from models.text_encoder import TextEncoder

    ds = load_dataset(data_dir, split)
    texts = sorted({m.get("text", "") for m in ds.clips})
    enc = TextEncoder.load()
    emb = dict(zip(texts, enc.encode(texts), strict=True))
    clips = [clip_arrays(ds.root_translation(i), ds.rotations(i), emb[m.get("text", "")])
             for i, m in enumerate(ds.clips)]
    return clips, list(ds.clips)


def box_synthesizer(box_drop: float):  # noqa: ANN201 - returns the sampler's box_fn
    """Proxy boxes per window with the paper's augmentations (text dropout is the sampler's)."""
    from distill.proxy_boxes import BoxAugment, synthesize_boxes

    aug = BoxAugment(drop_all_prob=box_drop, drop_text_prob=0.0)

    def fn(positions: np.ndarray, rng: np.random.Generator
           ) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        boxes = [synthesize_boxes(p, rng, augment=aug) for p in positions]
        return (np.stack([b.corners for b in boxes]), np.stack([b.valid for b in boxes]),
                np.stack([b.sides for b in boxes]))

    return fn


def fit_normalizer(clips: list[ClipArrays], window: int, rng: np.random.Generator,
                   windows: int = 4096, box_fn=None,  # noqa: ANN001
                   heading: bool = False) -> Normalizer:
    """Feature statistics of training *windows* (yawed, anchored as the model sees them), not
    of whole clips: root x/z must be scaled by their spread inside a window."""
    from models.motion_repr import MOTION_DIM

    ident = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    sampler = WindowSampler(clips, ident, window, box_fn=box_fn, heading=heading)
    feats = [sampler.batch(rng, 256)["x0"].reshape(-1, MOTION_DIM)
             for _ in range(max(1, windows // 256))]
    return Normalizer.fit(np.concatenate(feats))



def load_weights(path: str | Path, device: str | torch.device = "cpu"):  # noqa: ANN201
    """``torch.load`` that runs no code from the file (``weights_only=True``): tensors, plain
    containers and numbers only. NumPy scalars (older checkpoints kept some in their history)
    are allowed as the plain data they are."""
    scalar = np._core.multiarray.scalar
    dtypes = [type(np.dtype(t)) for t in (np.float32, np.float64, np.int64)]
    with torch.serialization.safe_globals([scalar, np.dtype, *dtypes]):
        return torch.load(path, map_location=device, weights_only=True)


def plain(value):  # noqa: ANN001, ANN201 - JSON-like data
    """``value`` with NumPy scalars turned into Python numbers (checkpoints stay plain data)."""
    if isinstance(value, dict):
        return {k: plain(v) for k, v in value.items()}
    if isinstance(value, list | tuple):
        return [plain(v) for v in value]
    return value.item() if isinstance(value, np.generic) else value

def coverage_hinge(p_pred: torch.Tensor, p_gt: torch.Tensor, corners: torch.Tensor,
                   valid: torch.Tensor) -> torch.Tensor:
    """Per frame, the mean over valid boxes of ``relu(d_pred - d_gt)^2``, where d is the
    distance from the box to its nearest joint (0 when a joint is inside). Augmented boxes
    (scaled, jolted) need not contain the ground truth: the hinge only asks the prediction to
    cover each box as well as the ground truth does.

    p_pred, p_gt (B, T, J, 3); corners (B, T, K, 8, 3) in
    :data:`models.geometry.BOX_CORNER_SIGNS` order; valid (B, T, K) -> (B, T)."""
    signs = torch.tensor(BOX_CORNER_SIGNS, dtype=corners.dtype, device=corners.device)  # (8, 3)
    centre = corners.mean(dim=3)  # (B, T, K, 3)
    # corners = c + sum_i s_i h_i a_i, so sum_corners s_i corner / 8 = h_i a_i
    u = torch.einsum("ci,btkcd->btkid", signs, corners) / 8.0  # (B, T, K, 3 axes, 3)
    half = u.norm(dim=-1).clamp(min=1e-4)  # (B, T, K, 3)
    axes = u / half[..., None]

    def gap(p: torch.Tensor) -> torch.Tensor:  # (B, T, J, 3) -> (B, T, K) nearest distance
        rel = p[:, :, None] - centre[:, :, :, None]  # (B, T, K, J, 3)
        local = torch.einsum("btkjd,btkid->btkji", rel, axes)
        out = torch.relu(local.abs() - half[:, :, :, None])
        return out.norm(dim=-1).amin(dim=-1)

    with torch.no_grad():
        d_gt = gap(p_gt)
    h = torch.relu(gap(p_pred) - d_gt) ** 2 * valid
    return h.sum(-1) / valid.sum(-1).clamp(min=1)


#: Seconds between two steps beyond which the process is taken to have been paused.
PAUSE_S = 60.0


class Trainer:
    def __init__(self, args: argparse.Namespace, stage: str) -> None:
        self.args = args
        self.stage = stage
        self.out = Path(args.out)
        self.out.mkdir(parents=True, exist_ok=True)
        if args.threads:
            torch.set_num_threads(args.threads)
        self.ddp = int(os.environ.get("WORLD_SIZE", "1")) > 1
        if self.ddp:
            torch.distributed.init_process_group("nccl" if torch.cuda.is_available() else "gloo")
        rank = int(os.environ.get("RANK", "0"))
        local = int(os.environ.get("LOCAL_RANK", "0"))
        self.device = torch.device(f"cuda:{local}" if torch.cuda.is_available() else "cpu")
        torch.manual_seed(args.seed)
        self.rng = np.random.default_rng(args.seed + 1000 * rank)

        t0 = time.time()
        clips, metas = load_clips(args.data, "train")
        exclude = set(getattr(args, "exclude_source", None) or [])
        if exclude:  # hold whole sources out, to measure generalisation on them
            clips = [c for c, m in zip(clips, metas, strict=True)
                     if m.get("source") not in exclude]
            log(f"[{stage}] without sources {sorted(exclude)}: {len(clips)} train clips")
        box_fn = (box_synthesizer(DEFAULTS["box_drop"]) if stage in ("control", "direct")
                  else None)
        heading = stage == "direct" and not getattr(args, "no_heading", False)
        norm_path = self.out / "normalizer.npz"
        if norm_path.exists():
            self.norm = Normalizer.load(norm_path)
        else:
            self.norm = fit_normalizer(clips, args.window, np.random.default_rng(args.seed),
                                       box_fn=box_fn if stage == "direct" else None,
                                       heading=heading)
            if is_main_process():
                self.norm.save(norm_path)
        self.train_sampler = WindowSampler(clips, self.norm, args.window,
                                           text_drop=DEFAULTS["text_drop"], box_fn=box_fn,
                                           heading=heading)
        val_clips, _ = load_clips(args.data, "val")
        val_sampler = WindowSampler(val_clips, self.norm, args.window, text_drop=0.0,
                                    box_fn=box_fn, heading=heading)
        self.val_batch = val_sampler.batch(np.random.default_rng(12345), 128)
        log(f"[{stage}] {len(clips)} train / {len(val_clips)} val clips loaded in "
            f"{time.time() - t0:.1f} s")

        cfg = DenoiserConfig(d_model=args.d_model, n_layers=args.layers,
                             temporal_kernel=args.temporal_kernel)
        init = getattr(args, "init", None)
        if stage == "direct":
            self.model = BoxDenoiser(cfg, d_box=args.d_model, smooth=DEFAULTS["smooth"],
                                     cross=getattr(args, "cross", False),
                                     box_corner=getattr(args, "box_corner", 64),
                                     box_width=getattr(args, "box_width", 128),
                                     frame="heading" if heading else "anchor",
                                     sides=getattr(args, "sides", False)).to(self.device)
            if init:
                self._warm_start(self.model, Path(init), "teacher")
            if is_main_process():  # the config first, so a running run's checkpoint loads
                (self.out / "teacher.json").write_text(json.dumps(self.model.config_dict()))
        else:
            self.model = BoxMotionModel(cfg, d_box=args.d_model).to(self.device)
        if stage == "prior" and init:
            self._warm_start(self.model.prior, Path(init), "prior")
        if stage == "control":
            prior = load_weights(self.out / "prior.pt", self.device)
            self.model.prior.load_state_dict(prior)
            self.model.reset_control_from_prior()
            if init and (Path(init) / "teacher.pt").exists():
                self._warm_start(self.model, Path(init), "teacher", skip_prefix="prior.")
            self.model.to(self.device)
            self.model.prior.requires_grad_(False)
            params = list(self.model.box_encoder.parameters()) + list(
                self.model.control.parameters())
        elif stage == "direct":
            params = list(self.model.parameters())
        else:
            params = list(self.model.prior.parameters())
        self.params = params
        # the direct stage keeps an exponential moving average of its weights: the saved and
        # validated model (see DEFAULTS["ema_decay"])
        self.ema = None
        if stage == "direct":
            import copy

            self.ema = copy.deepcopy(self.model).eval().requires_grad_(False)
        self.opt = torch.optim.AdamW(params, lr=args.lr, weight_decay=DEFAULTS["weight_decay"])
        self.step = 0
        self.elapsed = 0.0
        self._step_s = 1.0  # running mean of a step's seconds (what a pause is counted as)
        self.history: list[dict] = []
        self.ckpt_path = self.out / f"ckpt_{stage}.pt"
        if self.ckpt_path.exists() and not args.no_resume:
            self._load_checkpoint()
        self.net = self.model
        if self.ddp:
            self.net = torch.nn.parallel.DistributedDataParallel(
                self.model, device_ids=[local] if self.device.type == "cuda" else None,
                find_unused_parameters=True)
        self.alpha_bar = torch.tensor(ALPHA_BAR, dtype=torch.float32, device=self.device)
        self.mean = torch.tensor(self.norm.mean, device=self.device)
        self.std = torch.tensor(self.norm.std, device=self.device)

    # ------------------------------------------------------------------ checkpoints
    def _warm_start(self, module: torch.nn.Module, init: Path, kind: str,
                    skip_prefix: str | None = None) -> None:
        """Load an earlier run's weights into ``module`` where names and shapes match."""
        src = init / f"{kind}.pt"
        if kind == "prior" and not src.exists() and (init / "teacher.pt").exists():
            src = init / "teacher.pt"  # a committed teacher holds the prior as prior.*
            state = {k[len("prior."):]: v for k, v in load_weights(src, self.device).items()
                     if k.startswith("prior.")}
        elif src.exists():
            state = load_weights(src, self.device)
        else:
            raise FileNotFoundError(f"--init {init}: no {kind}.pt (or teacher.pt) there")
        own = module.state_dict()
        keep = {k: v for k, v in state.items() if k in own and own[k].shape == v.shape
                and not (skip_prefix and k.startswith(skip_prefix))}
        module.load_state_dict(keep, strict=False)
        fresh = [k for k in own if k not in keep and not (skip_prefix and k.startswith(
            skip_prefix))]
        log(f"[{self.stage}] warm start from {src}: {len(keep)} tensors loaded, "
            f"{len(fresh)} new ({', '.join(sorted({k.split('.')[-2] for k in fresh})) or '-'})")

    def _load_checkpoint(self) -> None:
        ck = load_weights(self.ckpt_path, self.device)
        self.model.load_state_dict(ck["model"])
        if self.ema is not None:  # checkpoints before the average start it from the weights
            self.ema.load_state_dict(ck.get("ema", ck["model"]))
        self.opt.load_state_dict(ck["opt"])
        self.step, self.elapsed, self.history = ck["step"], ck["elapsed"], ck["history"]
        self.rng.bit_generator.state = ck["rng"]
        torch.set_rng_state(ck["torch_rng"])
        log(f"[{self.stage}] resumed at step {self.step} ({fmt_minutes(self.elapsed)} trained)")

    def _save_checkpoint(self) -> None:
        if not is_main_process():
            return
        tmp = self.ckpt_path.with_suffix(".tmp")
        extra = {"ema": self.ema.state_dict()} if self.ema is not None else {}
        torch.save({"model": self.model.state_dict(), "opt": self.opt.state_dict(), **extra,
                    "step": self.step, "elapsed": self.elapsed,
                    "history": plain(self.history),
                    "rng": self.rng.bit_generator.state, "torch_rng": torch.get_rng_state()},
                   tmp)
        os.replace(tmp, self.ckpt_path)  # atomic: a crash never leaves a half checkpoint

    # ------------------------------------------------------------------ loss
    def _tensors(self, batch: dict[str, np.ndarray]) -> dict[str, torch.Tensor]:
        return {k: torch.from_numpy(np.ascontiguousarray(v)).to(self.device)
                for k, v in batch.items()}

    def _noised(self, x0: torch.Tensor, t: torch.Tensor | None, noise_seed: int | None,
                grid_prob: float, first_prob: float = 0.0,
                ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Steps t (B,) (given, or uniform with ``grid_prob`` of them on the few-step grid
        999/749/499/249 and a further ``first_prob`` at 999), x_t (B, T, D) and alpha_bar_t
        (B, 1, 1); a fixed ``noise_seed`` makes validation repeatable."""
        bsz = x0.shape[0]
        gen = None
        if noise_seed is not None:
            gen = torch.Generator(device=self.device).manual_seed(noise_seed)
        if t is None:
            t = torch.randint(0, NUM_STEPS, (bsz,), device=self.device, generator=gen)
            if grid_prob > 0:
                grid = torch.tensor([999, 749, 499, 249], device=self.device)[
                    torch.randint(0, 4, (bsz,), device=self.device, generator=gen)]
                pick = torch.rand(bsz, device=self.device, generator=gen) < grid_prob
                t = torch.where(pick, grid, t)
            if first_prob > 0:
                first = torch.rand(bsz, device=self.device, generator=gen) < first_prob
                t = torch.where(first, torch.full_like(t, NUM_STEPS - 1), t)
        noise = torch.randn(x0.shape, device=self.device, generator=gen)
        ab = self.alpha_bar[t][:, None, None]
        return t, ab.sqrt() * x0 + (1 - ab).sqrt() * noise, ab

    def loss(self, b: dict[str, torch.Tensor], t: torch.Tensor | None = None,
             noise_seed: int | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        if self.stage == "direct":
            return self.direct_loss(b, t, noise_seed)
        x0 = b["x0"]
        t, x_t, ab = self._noised(x0, t, noise_seed, grid_prob=0.0)
        kw = {}
        if self.stage == "control":
            kw = {"corners": b["corners"], "valid": b["valid"]}
        pred = self.net(x_t, t, b["history"], b["hist_mask"], b["text"], b["text_keep"], **kw)
        m = b["frame_mask"]  # (B, T)
        snr = ab[:, 0, 0] / (1 - ab[:, 0, 0])
        w = snr.clamp(1.0, DEFAULTS["snr_gamma"])[:, None]  # (B, 1) per-window weight
        feat_err = ((pred - x0) ** 2).mean(-1)  # (B, T)
        mse = (feat_err * m).sum() / m.sum()
        p_pred = features_to_positions_torch(pred * self.std + self.mean)  # (B, T, 22, 3)
        p_gt = b["positions"]
        pos_err = ((p_pred - p_gt) ** 2).sum(-1).mean(-1)  # (B, T)
        mv = m[:, 1:] * m[:, :-1]
        v_pred, v_gt = p_pred[:, 1:] - p_pred[:, :-1], p_gt[:, 1:] - p_gt[:, :-1]
        vel_err = ((v_pred - v_gt) ** 2).sum(-1).mean(-1)  # (B, T-1)
        contact = (x0[:, 1:, 135:139] * self.std[135:139] + self.mean[135:139]) > 0.5
        foot_err = ((v_pred[:, :, list(FOOT_JOINTS)] ** 2).sum(-1) * contact).sum(-1)
        per_frame = feat_err + DEFAULTS["w_pos"] * pos_err  # (B, T)
        per_step = DEFAULTS["w_vel"] * vel_err + DEFAULTS["w_foot"] * foot_err  # (B, T-1)
        total = (per_frame * m * w).sum() / m.sum() + (per_step * mv * w).sum() / mv.sum()
        mpjpe = (((p_pred - p_gt) ** 2).sum(-1).sqrt().mean(-1) * m).sum() / m.sum()
        return total, {"loss": total.item(), "mse": mse.item(), "mpjpe_m": mpjpe.item()}

    def direct_loss(self, b: dict[str, torch.Tensor], t: torch.Tensor | None = None,
                    noise_seed: int | None = None) -> tuple[torch.Tensor, dict[str, float]]:
        """End-to-end loss of :class:`BoxDenoiser`: standardised-feature MSE + FK joint
        positions, velocity, acceleration, planted-foot speed and a box-coverage hinge (all
        masked to real frames; no per-step weighting: x0 is predicted directly)."""
        x0 = b["x0"]
        t, x_t, _ = self._noised(x0, t, noise_seed, grid_prob=DEFAULTS["grid_prob"],
                                 first_prob=DEFAULTS["first_prob"])
        side = (b["sides"],) if reads_sides(self.model) else ()
        pred = self.net(x_t, t, b["history"], b["hist_mask"], b["text"], b["text_keep"],
                        b["corners"], b["valid"], *side)
        m = b["frame_mask"]  # (B, T)
        msum = m.sum()
        feat_err = ((pred - x0) ** 2).mean(-1)  # (B, T)
        p_pred = features_to_positions_torch(pred * self.std + self.mean)  # (B, T, 22, 3)
        p_gt = b["positions"]
        fps = 20.0
        pos_err = ((p_pred - p_gt) ** 2).sum(-1).mean(-1)  # (B, T)
        v_pred = (p_pred[:, 1:] - p_pred[:, :-1]) * fps  # (B, T-1, 22, 3) m/s
        v_gt = (p_gt[:, 1:] - p_gt[:, :-1]) * fps
        mv = m[:, 1:] * m[:, :-1]
        vel_err = ((v_pred - v_gt) ** 2).sum(-1).mean(-1)  # (B, T-1)
        a_pred, a_gt = (v_pred[:, 1:] - v_pred[:, :-1]) * fps, (v_gt[:, 1:] - v_gt[:, :-1]) * fps
        ma = mv[:, 1:] * mv[:, :-1]
        acc_err = ((a_pred - a_gt) ** 2).sum(-1).mean(-1)  # (B, T-2)
        contact = (x0[:, 1:, 135:139] * self.std[135:139] + self.mean[135:139]) > 0.5
        foot_err = ((v_pred[:, :, list(FOOT_JOINTS)] ** 2).sum(-1) * contact).mean(-1)
        cov = coverage_hinge(p_pred, p_gt, b["corners"], b["valid"])  # (B, T)
        d = DEFAULTS
        total = (((feat_err + d["d_w_pos"] * pos_err + d["d_w_cov"] * cov) * m).sum() / msum
                 + ((d["d_w_vel"] * vel_err + d["d_w_foot"] * foot_err) * mv).sum()
                 / mv.sum().clamp(min=1.0)
                 + (d["d_w_acc"] * acc_err * ma).sum() / ma.sum().clamp(min=1.0))
        mpjpe = (((p_pred - p_gt) ** 2).sum(-1).sqrt().mean(-1) * m).sum() / msum
        mse = (feat_err * m).sum() / msum
        return total, {"loss": total.item(), "mse": mse.item(), "mpjpe_m": mpjpe.item()}

    @torch.no_grad()
    def validate(self) -> dict[str, float]:
        """Validation figures of the saved model (the weight average when there is one)."""
        self.model.eval()
        net = self.net
        if self.ema is not None:
            self.net = self.ema
        b = self._tensors(self.val_batch)
        out: dict[str, float] = {}
        for tv in ((999, 499, 100) if self.stage == "direct" else (100, 500, 900)):
            t = torch.full((b["x0"].shape[0],), tv, device=self.device, dtype=torch.long)
            _, stats = self.loss(b, t, noise_seed=tv)
            out[f"val_mse_t{tv}"] = stats["mse"]
            out[f"val_mpjpe_m_t{tv}"] = stats["mpjpe_m"]
        self.net = net
        self.model.train()
        return out

    # ------------------------------------------------------------------ loop
    def train(self) -> dict:
        args = self.args
        budget = args.minutes * 60
        last_ckpt = time.time()
        tick = time.time()
        log(f"[{self.stage}] training: {sum(p.numel() for p in self.params) / 1e6:.2f} M "
            f"trainable parameters, budget {args.minutes:.0f} min")
        self.model.train()
        ema = None
        warmup = DEFAULTS["warmup"] if not args.steps else min(DEFAULTS["warmup"],
                                                               max(1, args.steps // 10))
        while True:
            # the budget counts time spent training: a gap longer than PAUSE_S between two steps
            # (the process was stopped, e.g. `kill -STOP` while something else is timed)
            # counts as one ordinary step, not as training time
            now = time.time()
            gap = now - tick
            tick = now
            self.elapsed += gap if gap < PAUSE_S else self._step_s
            if self.elapsed >= budget or (args.steps and self.step >= args.steps):
                break
            frac = min(self.elapsed / budget, 1.0)
            if args.steps:
                frac = max(frac, self.step / args.steps)
            lr = args.lr * min(1.0, (self.step + 1) / warmup) * (0.1 + 0.9 * 0.5 * (
                1 + np.cos(np.pi * frac)))  # warm-up, then cosine over the budget
            for g in self.opt.param_groups:
                g["lr"] = lr
            window = None
            if self.stage == "direct" and not args.fixed_window:
                lengths = DEFAULTS["windows"]
                window = lengths[self.step % len(lengths)]
            batch = self._tensors(self.train_sampler.batch(self.rng, args.batch, window))
            loss, stats = self.loss(batch)
            self.opt.zero_grad(set_to_none=True)
            loss.backward()
            torch.nn.utils.clip_grad_norm_(self.params, 1.0)
            self.opt.step()
            if self.ema is not None:
                with torch.no_grad():
                    d = min(DEFAULTS["ema_decay"], (1 + self.step) / (10 + self.step))
                    for pe, pm in zip(self.ema.parameters(), self.model.parameters(),
                                      strict=True):
                        pe.lerp_(pm, 1.0 - d)
            self.step += 1
            took = time.time() - now
            if took < PAUSE_S:  # a step the process was stopped in says nothing of a step
                self._step_s = 0.9 * self._step_s + 0.1 * took
            ema = stats if ema is None else {k: 0.98 * ema[k] + 0.02 * v for k, v in stats.items()}
            if self.step % 50 == 0:
                log(f"[{self.stage}] step {self.step} {fmt_minutes(self.elapsed)}/"
                    f"{args.minutes:.0f} min lr {lr:.1e} loss {ema['loss']:.4f} "
                    f"mse {ema['mse']:.4f} mpjpe {ema['mpjpe_m'] * 100:.1f} cm")
            if self.step % DEFAULTS["val_every"] == 0:
                v = self.validate()
                self.history.append({"step": self.step, "minutes": self.elapsed / 60, **v})
                log(f"[{self.stage}] val " + " ".join(f"{k} {x:.4f}" for k, x in v.items()))
            if time.time() - last_ckpt > args.ckpt_minutes * 60:
                self._save_checkpoint()
                last_ckpt = time.time()
        v = self.validate()
        self.history.append({"step": self.step, "minutes": self.elapsed / 60, **v})
        self._save_checkpoint()
        if is_main_process():
            if self.stage == "prior":
                torch.save(self.model.prior.state_dict(), self.out / "prior.pt")
            elif self.stage == "direct":  # the weight average is the trained model
                torch.save(self.ema.state_dict(), self.out / "teacher.pt")
                meta = {**self.model.config_dict(), "trained": {
                    "steps": self.step, "minutes": self.elapsed / 60,
                    "exclude_source": sorted(getattr(self.args, "exclude_source", None) or [])}}
                (self.out / "teacher.json").write_text(json.dumps(meta))
            else:
                torch.save(self.model.state_dict(), self.out / "teacher.pt")
                (self.out / "teacher.json").write_text(json.dumps(self.model.config_dict()))
        log(f"[{self.stage}] done: {self.step} steps in {fmt_minutes(self.elapsed)}; "
            + " ".join(f"{k} {x:.4f}" for k, x in v.items()))
        return {"steps": self.step, "minutes": self.elapsed / 60, "final": v,
                "params_m": sum(p.numel() for p in self.params) / 1e6}
