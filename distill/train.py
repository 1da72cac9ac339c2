"""``dancingbox train``: train the box-conditioned diffusion teacher on a CPU (or GPUs).

Two stages, as in the paper: ``prior`` trains :class:`~models.denoiser.MotionPrior` on all
training motion (text-conditioned with text dropout, with random history prefixes); ``control``
freezes the prior and trains the box encoder and the ControlNet branch on proxy boxes with the
paper's augmentations. Each stage stops after ``--minutes`` (a time budget, so a stage fits a
session) or ``--steps``, checkpoints every ``--ckpt-minutes`` and resumes from its checkpoint.
Under ``torchrun`` the same command trains data-parallel (DDP, one process per GPU).

Loss (x0 prediction, MDM): MSE on standardised features + ``w_pos`` x FK joint-position MSE
+ ``w_vel`` x joint-velocity MSE + ``w_foot`` x squared foot velocity where the ground truth
says the foot is planted; all masked to real (unpadded) frames. Each window's loss is weighted
by ``clip(SNR_t, 1, snr_gamma)`` (min-SNR weighting with a floor): an x0 loss is tiny at low
noise whatever the network does, so unweighted training never learns to remove the last bit of
noise, and that residual noise is what a sampler's final steps leave in the output.

``--init DIR`` warm-starts from an earlier run's weights (``prior.pt`` / ``teacher.pt``) with a
fresh optimiser and schedule; layers the earlier model lacked keep their (zero) initialisation.
"""

from __future__ import annotations

import argparse
import json
from pathlib import Path

from distill.train_config import DEFAULTS, fmt_minutes, is_main_process, log

__all__ = ["DEFAULTS", "add_arguments", "fmt_minutes", "is_main_process", "log", "run"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True,
                   help="dataset folder written by `dancingbox data build`")
    p.add_argument("--out", default="runs/teacher", help="folder for checkpoints and weights")
    p.add_argument("--stage", choices=["direct", "prior", "control", "both"], default="direct",
                   help="direct: the end-to-end box-conditioned denoiser (default); prior, "
                        "control, both: the sessions 1-2 ControlNet design (control needs a "
                        "trained prior in --out)")
    p.add_argument("--exclude-source", action="append", default=[], metavar="SOURCE",
                   help="leave this manifest source out of training (repeatable), to measure "
                        "generalisation on it with `dancingbox eval --source`")
    p.add_argument("--cross", action="store_true",
                   help="direct: frame tokens also cross-attend to each box token (else the "
                        "pooled box code only)")
    p.add_argument("--no-heading", action="store_true",
                   help="direct: keep the window frame unturned (sessions 1-3); default turns "
                        "each window to its boxes' heading (models.motion_repr.box_heading)")
    p.add_argument("--sides", action="store_true",
                   help="direct: the box tokens also read each box's side (left/right part, as "
                        "part names give it; models.sides), a ninth model input")
    p.add_argument("--box-corner", type=int, default=DEFAULTS["box_corner"],
                   help="direct: box encoder corner-MLP width")
    p.add_argument("--box-width", type=int, default=DEFAULTS["box_width"],
                   help="direct: box encoder per-box width")
    p.add_argument("--fixed-window", action="store_true",
                   help="always train on --window frames (direct: default alternates 16/40)")
    p.add_argument("--minutes", type=float, default=90.0, help="time budget per stage")
    p.add_argument("--steps", type=int, default=0, help="stop after this many steps (0: no cap)")
    p.add_argument("--batch", type=int, default=DEFAULTS["batch"], help="windows per step")
    p.add_argument("--window", type=int, default=DEFAULTS["window"], help="frames per window")
    p.add_argument("--lr", type=float, default=DEFAULTS["lr"], help="peak learning rate")
    p.add_argument("--d-model", type=int, default=256, help="transformer width")
    p.add_argument("--layers", type=int, default=4, help="transformer blocks (prior and branch)")
    p.add_argument("--temporal-kernel", type=int, default=5,
                   help="frames of the depthwise temporal conv in each block (odd; 0: none)")
    p.add_argument("--init", default=None,
                   help="warm-start from the weights in this run folder (prior.pt/teacher.pt)")
    p.add_argument("--seed", type=int, default=0, help="seed for data sampling and init")
    p.add_argument("--threads", type=int, default=0, help="torch CPU threads (0: all cores)")
    p.add_argument("--ckpt-minutes", type=float, default=DEFAULTS["ckpt_minutes"],
                   help="minutes between checkpoints")
    p.add_argument("--no-resume", action="store_true", help="ignore an existing checkpoint")
    p.add_argument("--json", default=None, help="write the final training figures here")


def run(args: argparse.Namespace) -> int:
    from distill.trainer import Trainer

    stages = ["prior", "control"] if args.stage == "both" else [args.stage]
    results = {}
    for stage in stages:
        trainer = Trainer(args, stage)
        results[stage] = trainer.train()
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=2))
    return 0
