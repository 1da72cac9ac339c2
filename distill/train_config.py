"""Training defaults and logging helpers shared by ``dancingbox train`` (the torch-free
argument parser in :mod:`distill.train`) and the loop in :mod:`distill.trainer`: both import
from here, so neither imports the other."""

from __future__ import annotations

import os
import time

# ---- defaults, with the reason for each value
DEFAULTS = dict(
    window=40,  # 2 s at 20 fps: the streaming sampler's window (history + new frames)
    batch=64,  # fills 2 CPU cores without making a step slower than ~0.15 s
    lr=2e-4,  # AdamW; MDM uses 1e-4 with batch 64 for far longer schedules
    weight_decay=0.01,
    w_pos=2.0,  # metres^2 are small next to standardised features; these bring them level
    w_vel=2.0,
    w_foot=2.0,
    text_drop=0.25,  # classifier-free guidance over text
    box_drop=0.1,  # classifier-free guidance over boxes (all boxes dropped)
    snr_gamma=5.0,  # min-SNR-5 (Hang et al. 2023) upper clip; the floor of 1 keeps high-noise
    # steps (the few-step student's first step) at full weight
    warmup=500,  # steps of linear warm-up (capped at a tenth of --steps when that is set)
    ckpt_minutes=5.0,  # at most 5 minutes of work lost to an interruption
    val_every=500,  # steps between validation passes
    # -- the end-to-end "direct" model (stage direct, the default since session 3)
    windows=(16, 40),  # frames per batch, alternated: 16 = the streaming window (15 published
    # frames + 1 new), 40 = the offline/eval window; one model serves both lengths
    d_w_pos=10.0,  # FK joint positions (m^2): the figure users see (MPJPE), weighted up so it
    # leads the standardised-feature MSE (~0.1-1) instead of being a rounding error next to it
    d_w_vel=0.5,  # joint velocity error, (m/s)^2
    d_w_acc=0.005,  # joint acceleration error, (m/s^2)^2: smoothness learnt, not only filtered
    d_w_foot=0.5,  # planted-foot speed, (m/s)^2, where the ground truth says a foot is planted
    d_w_cov=10.0,  # box coverage hinge (m^2): the nearest joint may not be further outside a
    # box than the ground truth's nearest joint is
    grid_prob=0.5,  # share of windows noised at the few-step samplers' grid (999, 749, 499,
    # 249): the only steps the runtime ever queries; the rest uniform over 0..999
    smooth=5,  # binomial low-pass taps on the output (sigma 1 frame = 50 ms at 20 fps)
    first_prob=0.35,  # share of windows at t = 999, the step every sampler starts from (and
    # the only one a 1-step sampler takes): from pure noise everything must come from the
    # boxes, which is what session 3's model learnt slowest (val 24 cm there vs 13 at t=499)
    box_corner=32,  # box encoder corner-MLP width; 64 (sessions 1-3) made the encoder half of
    # a CPU step (0.26 of 0.55 s at batch 32 x 40 frames x 6 boxes), 32/96 halves that
    ema_decay=0.999,  # direct stage: weights averaged over ~1000 steps are what is saved and
    # validated; at a few thousand CPU steps at a high learning rate the raw weights swing
    # (session 4: eval MPJPE 19.8 -> 27.5 -> 21.3 cm between checkpoints 450 steps apart)
    box_width=96,  # box encoder per-box width (attention across a frame's boxes)
)


def is_main_process() -> bool:
    return int(os.environ.get("RANK", "0")) == 0


def fmt_minutes(seconds: float) -> str:
    return f"{seconds / 60:.1f} min"


def log(msg: str) -> None:
    if is_main_process():
        print(time.strftime("%H:%M:%S"), msg, flush=True)
