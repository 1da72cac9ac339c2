"""Diffusion schedule and samplers for x0-predicting denoisers (numpy; backend-agnostic).

The schedule has ``NUM_STEPS = 1000`` steps with the cosine noise schedule of Nichol & Dhariwal
(as MDM). A sampler calls a ``denoise(x_t, t) -> x0`` function, so the same loop drives the
torch teacher, the onnxruntime student and tests. An optional ``guide(x0, t) -> x0`` hook edits
the predicted clean motion between steps (box-joint spatial guidance).

Shapes: x (B, T, D) float32 standardised motion; t (B,) int64 steps in [0, NUM_STEPS).
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

NUM_STEPS = 1000

Denoise = Callable[[np.ndarray, np.ndarray], np.ndarray]
Guide = Callable[[np.ndarray, int], np.ndarray]


def cosine_alpha_bar(num_steps: int = NUM_STEPS, s: float = 0.008) -> np.ndarray:
    """(num_steps,) cumulative signal level alpha_bar_t, t = 0 (least noise) .. num_steps-1."""
    x = np.linspace(0, num_steps, num_steps + 1, dtype=np.float64)
    f = np.cos(((x / num_steps) + s) / (1 + s) * np.pi / 2) ** 2
    ab = f / f[0]
    betas = np.clip(1 - ab[1:] / ab[:-1], 0, 0.999)
    return np.cumprod(1 - betas)


ALPHA_BAR = cosine_alpha_bar()


def q_sample(x0: np.ndarray, t: np.ndarray, noise: np.ndarray) -> np.ndarray:
    """Forward process: x_t = sqrt(ab_t) x0 + sqrt(1 - ab_t) noise. x0, noise (B, T, D)."""
    ab = ALPHA_BAR[t][:, None, None]
    return (np.sqrt(ab) * x0 + np.sqrt(1 - ab) * noise).astype(np.float32)


def step_schedule(num_sampling_steps: int) -> np.ndarray:
    """Descending steps used by a k-step sampler, e.g. 4 -> [999, 749, 499, 249]."""
    if not 1 <= num_sampling_steps <= NUM_STEPS:
        raise ValueError(f"sampling steps must be in 1..{NUM_STEPS}, got {num_sampling_steps}")
    return (NUM_STEPS - 1 - np.arange(num_sampling_steps) * (NUM_STEPS // num_sampling_steps)
            ).astype(np.int64)


def sample_ddim(denoise: Denoise, shape: tuple[int, ...], steps: int,
                rng: np.random.Generator, guide: Guide | None = None,
                x_init: np.ndarray | None = None) -> np.ndarray:
    """Deterministic DDIM (eta = 0) with ``steps`` denoiser calls. Returns x0 (B, T, D).

    With steps = 1000 this visits every step of the schedule.
    """
    x = rng.standard_normal(shape).astype(np.float32) if x_init is None else x_init
    ts = step_schedule(steps)
    x0 = x
    for i, t in enumerate(ts):
        tt = np.full(shape[0], t, dtype=np.int64)
        x0 = denoise(x, tt)
        if guide is not None:
            x0 = guide(x0, int(t))
        if i + 1 == len(ts):
            break
        ab, ab_next = ALPHA_BAR[t], ALPHA_BAR[ts[i + 1]]
        eps = (x - np.sqrt(ab) * x0) / np.sqrt(1 - ab)
        x = (np.sqrt(ab_next) * x0 + np.sqrt(1 - ab_next) * eps).astype(np.float32)
    return x0.astype(np.float32)


def sample_consistency(denoise: Denoise, shape: tuple[int, ...], steps: int,
                       rng: np.random.Generator, guide: Guide | None = None,
                       noises: np.ndarray | None = None) -> np.ndarray:
    """Multistep consistency sampling: predict x0, re-noise to the next step with fresh noise.

    noises: optional (steps, *shape) - the initial noise, then the noise of each re-noising
    (the streaming sampler passes per-frame noise that stays fixed across windows).
    """
    ts = step_schedule(steps)
    if noises is None:
        noises = rng.standard_normal((steps,) + tuple(shape)).astype(np.float32)
    x = noises[0]
    x0 = x
    for i, t in enumerate(ts):
        x0 = denoise(x, np.full(shape[0], t, dtype=np.int64))
        if guide is not None:
            x0 = guide(x0, int(t))
        if i + 1 < len(ts):
            x = q_sample(x0, np.full(shape[0], ts[i + 1]), noises[i + 1])
    return x0.astype(np.float32)


def sample_from(denoise: Denoise, x_start: np.ndarray, t_start: int, noise: np.ndarray,
                guide: Guide | None = None) -> np.ndarray:
    """One denoiser call from a known motion noised to step ``t_start`` (SDEdit): the
    runtime's start from the nearest library window (:mod:`models.motion_library`).
    x_start, noise (B, T, D) -> x0 (B, T, D)."""
    if not 0 <= t_start < NUM_STEPS:
        raise ValueError(f"start step must be in 0..{NUM_STEPS - 1}, got {t_start}")
    tt = np.full(len(x_start), t_start, dtype=np.int64)
    x0 = denoise(q_sample(x_start, tt, noise), tt)
    if guide is not None:
        x0 = guide(x0, t_start)
    return x0.astype(np.float32)
