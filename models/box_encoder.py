"""Permutation-invariant box motion encoder (the paper's box encoder), in torch.

Per frame: a shared MLP embeds each corner's 3D coordinates; mean + max pooling over the 8
corners makes a box code invariant to corner order; self-attention across the frame's boxes
(no positional encoding, a padding mask for absent boxes) lets boxes see each other; mean + max
pooling over the valid boxes makes the frame code invariant to box order. A frame with no valid
box gets a learned "no boxes" code, so dropping every box (classifier-free guidance, full
occlusion) is well defined.

With ``sides``, each box token also gets a learned embedding of the side its part is on
(:mod:`models.sides`: +1 left, -1 right, 0 unknown), added after the box projection; it starts
at zero, so a model warm-started from one without sides begins with its behaviour. The side is
a label carried by the box, so the encoder stays permutation invariant.

Input corners are metres in the window frame (:mod:`models.motion_repr`), shape
(B, T, K, 8, 3) with K <= 8 box slots; valid (B, T, K) bool; sides (B, K) float in {-1, 0, 1}
(one label per slot for the whole window).
"""

from __future__ import annotations

import torch
from torch import nn

from models.layers import Block


class BoxEncoder(nn.Module):
    def __init__(self, d_out: int, d_corner: int = 64, d_box: int = 128, n_heads: int = 4,
                 n_layers: int = 1, sides: bool = False) -> None:
        super().__init__()
        self.corner_mlp = nn.Sequential(
            nn.Linear(3, d_corner), nn.GELU(), nn.Linear(d_corner, d_corner), nn.GELU()
        )
        self.box_proj = nn.Linear(2 * d_corner, d_box)
        self.box_attn = nn.ModuleList(Block(d_box, n_heads) for _ in range(n_layers))
        self.out = nn.Sequential(nn.Linear(2 * d_box, d_out), nn.GELU(), nn.Linear(d_out, d_out))
        self.empty = nn.Parameter(torch.zeros(d_out))
        self.side_emb: nn.Embedding | None = None
        if sides:  # right, unknown, left -> rows 0, 1, 2; zero at the start
            self.side_emb = nn.Embedding(3, d_box)
            nn.init.zeros_(self.side_emb.weight)

    def box_tokens(self, corners: torch.Tensor, valid: torch.Tensor,
                   sides: torch.Tensor | None = None,
                   ) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        """Per-box tokens after the attention across a frame's boxes.
        corners (B, T, K, 8, 3), valid (B, T, K), sides (B, K) or None -> h (B*T, K, d_box),
        v (B*T, K), any_valid (B*T,)."""
        b, t, k = corners.shape[:3]
        h = self.corner_mlp(corners)  # (B, T, K, 8, dc)
        h = torch.cat([h.mean(dim=3), h.amax(dim=3)], dim=-1)  # (B, T, K, 2dc)
        h = self.box_proj(h)  # (B, T, K, db)
        if self.side_emb is not None and sides is not None:
            idx = (sides.round().clamp(-1, 1) + 1).long()  # (B, K) in {0, 1, 2}
            h = h + self.side_emb(idx)[:, None]  # (B, 1, K, db): the same for every frame
        h = h.reshape(b * t, k, -1)  # (B*T, K, db)
        v = valid.reshape(b * t, k)
        any_valid = v.any(dim=1)  # (B*T,)
        # rows with no valid box attend to all slots (no NaN); their code is replaced below
        attend = v | ~any_valid[:, None]
        for blk in self.box_attn:
            h = blk(h, attend)
        return h, v, any_valid

    def forward(self, corners: torch.Tensor, valid: torch.Tensor,
                sides: torch.Tensor | None = None) -> torch.Tensor:
        """corners (B, T, K, 8, 3), valid (B, T, K) bool, sides (B, K) or None -> frame codes
        (B, T, d_out)."""
        b, t = corners.shape[:2]
        h, v, any_valid = self.box_tokens(corners, valid, sides)
        w = v.to(h.dtype)[..., None]  # (B*T, K, 1)
        mean = (h * w).sum(1) / w.sum(1).clamp(min=1.0)
        mx = h.masked_fill(~v[..., None], -1e4).amax(dim=1)
        code = self.out(torch.cat([mean, mx], dim=-1))  # (B*T, d_out)
        code = torch.where(any_valid[:, None], code, self.empty.expand_as(code))
        return code.reshape(b, t, -1)
