"""Transformer building blocks shared by the box encoder and the denoiser (torch).

Hand-written (nanoGPT style) rather than ``nn.TransformerEncoderLayer`` so that the same code
exports to ONNX without fast-path kernels and reads in one sitting.
"""

from __future__ import annotations

import math

import torch
from torch import nn


class SelfAttention(nn.Module):
    def __init__(self, d: int, n_heads: int) -> None:
        super().__init__()
        assert d % n_heads == 0, "d must divide into heads"
        self.n_heads = n_heads
        self.qkv = nn.Linear(d, 3 * d)
        self.proj = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        """x (B, N, d); key_mask (B, N) bool, True = attend -> (B, N, d)."""
        b, n, d = x.shape
        q, k, v = self.qkv(x).split(d, dim=-1)
        # (B, N, d) -> (B, heads, N, d/heads)
        q, k, v = (y.reshape(b, n, self.n_heads, d // self.n_heads).transpose(1, 2)
                   for y in (q, k, v))
        att = (q @ k.transpose(-1, -2)) / math.sqrt(d // self.n_heads)  # (B, h, N, N)
        if key_mask is not None:
            att = att.masked_fill(~key_mask[:, None, None, :], -1e4)
        y = att.softmax(dim=-1) @ v  # (B, h, N, d/h)
        return self.proj(y.transpose(1, 2).reshape(b, n, d))


class BoxCrossAttention(nn.Module):
    """Each frame token attends to its own frame's box tokens (a set: no positions), plus one
    learned "no box" key so a frame without boxes is well defined. Pre-norm, residual.

    x (B, T, d) frame tokens; boxes (B, T, K, d) box tokens; valid (B, T, K) bool -> (B, T, d).
    """

    def __init__(self, d: int, n_heads: int) -> None:
        super().__init__()
        assert d % n_heads == 0, "d must divide into heads"
        self.n_heads = n_heads
        self.ln_q = nn.LayerNorm(d)
        self.ln_kv = nn.LayerNorm(d)
        self.q = nn.Linear(d, d)
        self.kv = nn.Linear(d, 2 * d)
        self.null = nn.Parameter(torch.zeros(1, 1, 1, d))
        self.proj = nn.Linear(d, d)

    def forward(self, x: torch.Tensor, boxes: torch.Tensor, valid: torch.Tensor) -> torch.Tensor:
        b, t, d = x.shape
        k_n = boxes.shape[2]
        h, dh = self.n_heads, d // self.n_heads
        kv_in = torch.cat([self.null.expand(b, t, 1, d), boxes], dim=2)  # (B, T, 1 + K, d)
        mask = torch.cat([torch.ones_like(valid[..., :1]), valid], dim=2)  # (B, T, 1 + K)
        q = self.q(self.ln_q(x)).reshape(b, t, h, 1, dh)  # (B, T, h, 1, dh)
        k, v = self.kv(self.ln_kv(kv_in)).split(d, dim=-1)
        # (B, T, 1 + K, d) -> (B, T, h, 1 + K, dh)
        k, v = (y.reshape(b, t, k_n + 1, h, dh).transpose(2, 3) for y in (k, v))
        att = (q @ k.transpose(-1, -2)) / math.sqrt(dh)  # (B, T, h, 1, 1 + K)
        att = att.masked_fill(~mask[:, :, None, None, :], -1e4)
        y = (att.softmax(dim=-1) @ v).reshape(b, t, d)  # (B, T, h, 1, dh) -> (B, T, d)
        return x + self.proj(y)


class TemporalMix(nn.Module):
    """Depthwise convolution over frames, zero-initialised (so adding it to a trained network
    changes nothing until it learns). A local smoothing filter is one layer of this, which a
    transformer otherwise has to assemble from attention over many training steps.

    x (B, P + T, d): the first ``prefix`` tokens (conditioning) are passed through untouched.
    """

    def __init__(self, d: int, kernel: int, prefix: int = 1) -> None:
        super().__init__()
        assert kernel % 2 == 1, "kernel must be odd (centred, same length)"
        self.prefix = prefix
        self.ln = nn.LayerNorm(d)
        self.conv = nn.Conv1d(d, d, kernel, padding=kernel // 2, groups=d)
        nn.init.zeros_(self.conv.weight)
        nn.init.zeros_(self.conv.bias)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        head, frames = x[:, : self.prefix], x[:, self.prefix :]
        # (B, T, d) -> (B, d, T) for Conv1d, and back
        mixed = self.conv(self.ln(frames).transpose(1, 2)).transpose(1, 2)
        return torch.cat([head, frames + mixed], dim=1)


class Block(nn.Module):
    """Pre-norm transformer block: x + attn(ln(x)), then x + mlp(ln(x)); with
    ``temporal_kernel`` > 0 a :class:`TemporalMix` over frames runs first (sequences over
    frames only: the box encoder's sequences are sets of boxes and must not get one)."""

    def __init__(self, d: int, n_heads: int, ff_mult: int = 2, dropout: float = 0.0,
                 temporal_kernel: int = 0) -> None:
        super().__init__()
        self.temporal = TemporalMix(d, temporal_kernel) if temporal_kernel else None
        self.ln1 = nn.LayerNorm(d)
        self.attn = SelfAttention(d, n_heads)
        self.ln2 = nn.LayerNorm(d)
        self.mlp = nn.Sequential(nn.Linear(d, ff_mult * d), nn.GELU(), nn.Linear(ff_mult * d, d))
        self.drop = nn.Dropout(dropout)

    def forward(self, x: torch.Tensor, key_mask: torch.Tensor | None = None) -> torch.Tensor:
        if self.temporal is not None:
            x = self.temporal(x)
        x = x + self.drop(self.attn(self.ln1(x), key_mask))
        return x + self.drop(self.mlp(self.ln2(x)))


def timestep_embedding(t: torch.Tensor, dim: int, max_period: float = 10000.0) -> torch.Tensor:
    """Sinusoidal embedding of diffusion steps. t (B,) float or int -> (B, dim)."""
    half = dim // 2
    freqs = torch.exp(-math.log(max_period) * torch.arange(half, dtype=torch.float32,
                                                           device=t.device) / half)
    args = t.float()[:, None] * freqs[None]
    return torch.cat([torch.cos(args), torch.sin(args)], dim=-1)


def sinusoidal_positions(n: int, dim: int) -> torch.Tensor:
    """(n, dim) fixed positional encoding over frames."""
    return timestep_embedding(torch.arange(n), dim)
