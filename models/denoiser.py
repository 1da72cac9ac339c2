"""Box-conditioned motion denoiser: an MDM-style prior plus a ControlNet box branch (torch).

* :class:`MotionPrior` - a transformer over frames that predicts the clean motion x0 from a
  noisy window x_t, the diffusion step, an optional text embedding and an optional *history*
  (already published frames, for streaming: known frames are given with a mask). The step and
  text form one conditioning token prepended to the frame tokens, as in MDM. The network output
  F enters through a skip parametrisation, ``x0 = sqrt(ab_t) x_t + sqrt(1 - ab_t) F`` (the
  v-prediction identity), so low-noise steps are near-identity and need no learning; losses
  stay on x0 as in MDM.
* :class:`ControlBranch` - a trainable copy of the prior's input projection and blocks; box codes
  enter through a zero-initialised projection at the input, and each copied block feeds the
  prior's matching block through a zero-initialised projection (ControlNet). At initialisation
  the branch changes nothing, so training starts from the prior's behaviour.
* :class:`BoxMotionModel` - prior + box encoder + branch (sessions 1-2; kept so the committed
  comparison weights load).
* :class:`BoxDenoiser` - the generator trained since session 3: one transformer conditioned
  *directly* on per-frame box codes (the same permutation-invariant box encoder), trained end to
  end, predicting x0 directly (no skip path, so no residual noise reaches the output) through a
  fixed binomial low-pass over frames (smooth by construction).

Tensors: motion (B, T, D) standardised features (:mod:`models.motion_repr`); t (B,) integer
steps; history (B, T, D) with hist_mask (B, T) in {0, 1}; text (B, text_dim) with
text_keep (B,) in {0, 1}; corners (B, T, K, 8, 3) window-frame metres; valid (B, T, K) bool.
"""

from __future__ import annotations

import copy
import math
from dataclasses import asdict, dataclass

import torch
from torch import nn

from models.box_encoder import BoxEncoder
from models.diffusion import ALPHA_BAR
from models.layers import Block, BoxCrossAttention, sinusoidal_positions, timestep_embedding
from models.motion_repr import MOTION_DIM


@dataclass
class DenoiserConfig:
    motion_dim: int = MOTION_DIM  # root + 22 x 6D + 4 contacts
    d_model: int = 256  # wide enough for 139-D frames; keeps a CPU step ~0.1 s at batch 64
    n_layers: int = 4  # MDM uses 8; 4 halves the CPU cost and fits 90-minute stages
    n_heads: int = 4
    ff_mult: int = 2
    text_dim: int = 384  # all-MiniLM-L6-v2 sentence embeddings
    max_frames: int = 120  # 6 s at 20 fps: longest window the positional table covers
    dropout: float = 0.1
    temporal_kernel: int = 5  # depthwise conv over frames per block (0: none); 5 frames =
    # 0.25 s, enough to learn the smoothing that removes residual noise at low diffusion steps

    @classmethod
    def from_dict(cls, d: dict) -> DenoiserConfig:
        """Config from a saved ``teacher.json``; files written before ``temporal_kernel``
        existed describe models without it."""
        return cls(**{"temporal_kernel": 0, **d})


def add_trunk(module: nn.Module, cfg: DenoiserConfig) -> None:
    """The layers both denoisers share, set on ``module`` under the names their saved weights
    use: in_proj (frame inputs ``[x_t, history * mask, mask]`` -> d), time_mlp, text_proj, the
    positional table ``pos``, the blocks, ln_out and out (d -> motion features)."""
    d = cfg.d_model
    module.in_proj = nn.Linear(2 * cfg.motion_dim + 1, d)
    module.time_mlp = nn.Sequential(nn.Linear(d, d), nn.SiLU(), nn.Linear(d, d))
    module.text_proj = nn.Linear(cfg.text_dim, d)
    module.register_buffer("pos", sinusoidal_positions(cfg.max_frames + 1, d), persistent=False)
    module.blocks = nn.ModuleList(
        Block(d, cfg.n_heads, cfg.ff_mult, cfg.dropout, cfg.temporal_kernel)
        for _ in range(cfg.n_layers)
    )
    module.ln_out = nn.LayerNorm(d)
    module.out = nn.Linear(d, cfg.motion_dim)


class MotionPrior(nn.Module):
    def __init__(self, cfg: DenoiserConfig) -> None:
        super().__init__()
        self.cfg = cfg
        add_trunk(self, cfg)
        ab = torch.tensor(ALPHA_BAR, dtype=torch.float32)
        self.register_buffer("skip", ab.sqrt(), persistent=False)  # (1000,)
        self.register_buffer("scale", (1 - ab).sqrt(), persistent=False)

    def embed(self, x_t: torch.Tensor, t: torch.Tensor, history: torch.Tensor,
              hist_mask: torch.Tensor, text: torch.Tensor, text_keep: torch.Tensor,
              in_proj: nn.Linear | None = None) -> torch.Tensor:
        """Token sequence (B, 1 + T, d): conditioning token, then one token per frame."""
        m = hist_mask[..., None]
        frames = (in_proj or self.in_proj)(torch.cat([x_t, history * m, m], dim=-1))
        cond = self.time_mlp(timestep_embedding(t, self.cfg.d_model))
        cond = cond + self.text_proj(text) * text_keep[:, None]
        seq = torch.cat([cond[:, None], frames], dim=1)
        return seq + self.pos[: seq.shape[1]]

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, history: torch.Tensor,
                hist_mask: torch.Tensor, text: torch.Tensor, text_keep: torch.Tensor,
                control: list[torch.Tensor] | None = None) -> torch.Tensor:
        """Predicted clean motion (B, T, D). control: per-block residuals (B, 1 + T, d)."""
        h = self.embed(x_t, t, history, hist_mask, text, text_keep)
        for i, blk in enumerate(self.blocks):
            h = blk(h)
            if control is not None:
                h = h + control[i]
        f = self.out(self.ln_out(h[:, 1:]))
        return self.skip[t][:, None, None] * x_t + self.scale[t][:, None, None] * f


def _zero_linear(d_in: int, d_out: int) -> nn.Linear:
    lin = nn.Linear(d_in, d_out)
    nn.init.zeros_(lin.weight)
    nn.init.zeros_(lin.bias)
    return lin


class ControlBranch(nn.Module):
    """Trainable copy of the prior's layers, fed by box codes through zero projections."""

    def __init__(self, prior: MotionPrior, d_box: int) -> None:
        super().__init__()
        d = prior.cfg.d_model
        self.in_proj = copy.deepcopy(prior.in_proj)
        self.blocks = copy.deepcopy(prior.blocks)
        self.box_in = _zero_linear(d_box, d)
        self.zero_out = nn.ModuleList(_zero_linear(d, d) for _ in prior.blocks)

    def forward(self, prior: MotionPrior, x_t: torch.Tensor, t: torch.Tensor,
                history: torch.Tensor, hist_mask: torch.Tensor, text: torch.Tensor,
                text_keep: torch.Tensor, box_codes: torch.Tensor) -> list[torch.Tensor]:
        """Residuals for each prior block, each (B, 1 + T, d). box_codes (B, T, d_box)."""
        h = prior.embed(x_t, t, history, hist_mask, text, text_keep, in_proj=self.in_proj)
        h = h + nn.functional.pad(self.box_in(box_codes), (0, 0, 1, 0))  # no box on cond token
        out = []
        for blk, zero in zip(self.blocks, self.zero_out, strict=True):
            h = blk(h)
            out.append(zero(h))
        return out


class BoxMotionModel(nn.Module):
    """The generator: prior + box encoder + control branch. ``forward`` predicts x0."""

    def __init__(self, cfg: DenoiserConfig, d_box: int = 256) -> None:
        super().__init__()
        self.cfg = cfg
        self.d_box = d_box
        self.prior = MotionPrior(cfg)
        self.box_encoder = BoxEncoder(d_box)
        self.control = ControlBranch(self.prior, d_box)

    def reset_control_from_prior(self) -> None:
        """Re-copy the prior into the branch (after the prior is trained), zero projections."""
        self.control = ControlBranch(self.prior, self.d_box)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, history: torch.Tensor,
                hist_mask: torch.Tensor, text: torch.Tensor, text_keep: torch.Tensor,
                corners: torch.Tensor | None = None, valid: torch.Tensor | None = None,
                ) -> torch.Tensor:
        """x0 prediction (B, T, D); without corners the prior alone (box-unconditional)."""
        control = None
        if corners is not None and valid is not None:
            codes = self.box_encoder(corners, valid)
            control = self.control(self.prior, x_t, t, history, hist_mask, text, text_keep,
                                   codes)
        return self.prior(x_t, t, history, hist_mask, text, text_keep, control)

    def config_dict(self) -> dict:
        return {"denoiser": asdict(self.cfg), "d_box": self.d_box}


def binomial_kernel(width: int) -> torch.Tensor:
    """(width,) normalised binomial weights, e.g. 5 -> [1, 4, 6, 4, 1] / 16 (a Gaussian with
    sigma = sqrt(width - 1) / 2 frames)."""
    w = torch.tensor([float(math.comb(width - 1, i)) for i in range(width)])
    return w / w.sum()


class BoxDenoiser(nn.Module):
    """End-to-end box-conditioned denoiser. ``forward`` predicts x0 (B, T, D).

    Per frame token: ``in_proj([x_t, history * mask, mask]) + box_proj(box_code)``, where the
    box code is the box encoder's pooled (set) code of that frame; with ``cross`` each block is
    also followed by a cross-attention from every frame token to its own frame's box tokens
    (:class:`models.layers.BoxCrossAttention`), so boxes are read one by one, not only pooled; one
    conditioning token (diffusion step + text) is prepended, as in MDM. Blocks are the prior's
    (attention over frames + a depthwise temporal convolution). The output head predicts x0
    directly and passes it through a fixed binomial low-pass over frames (``smooth`` taps,
    replicate padding), so frame-to-frame noise cannot reach the motion whatever the weights.
    ``box_corner`` / ``box_width`` size the box encoder (its corner MLP and per-box width: the
    encoder runs on every corner of every box of every frame, so it costs more than the
    trunk); ``frame`` is the window frame of :mod:`models.motion_repr` it was trained in;
    ``sides``: the box tokens also read which boxes are left and right parts (a ninth input,
    (B, K) in {-1, 0, 1}, :mod:`models.sides`), so the model need not guess the facing.
    """

    arch = "direct"

    def __init__(self, cfg: DenoiserConfig, d_box: int = 256, smooth: int = 5,
                 cross: bool = False, box_corner: int = 64, box_width: int = 128,
                 frame: str = "anchor", sides: bool = False) -> None:
        super().__init__()
        self.cfg = cfg
        self.sides = sides
        self.d_box = d_box
        self.smooth = smooth
        self.cross = cross
        self.box_corner, self.box_width = box_corner, box_width
        if frame not in ("anchor", "heading"):
            raise ValueError(f"BoxDenoiser: frame must be 'anchor' or 'heading', not {frame!r}")
        self.frame = frame  # the window frame it was trained in (models.motion_repr)
        d = cfg.d_model
        self.box_encoder = BoxEncoder(d_box, d_corner=box_corner, d_box=box_width, sides=sides)
        if cross:  # per-box tokens that every block's frame tokens query
            self.box_tok = nn.Linear(self.box_encoder.box_proj.out_features, d)
            self.box_xattn = nn.ModuleList(BoxCrossAttention(d, cfg.n_heads)
                                           for _ in range(cfg.n_layers))
        self.box_proj = nn.Linear(d_box, d)
        add_trunk(self, cfg)
        k = binomial_kernel(max(smooth, 1))
        self.register_buffer("kernel", k.repeat(cfg.motion_dim, 1, 1), persistent=False)

    def lowpass(self, x: torch.Tensor) -> torch.Tensor:
        """Binomial smoothing over frames. x (B, T, D) -> (B, T, D)."""
        if self.smooth <= 1:
            return x
        pad = self.smooth // 2
        xt = nn.functional.pad(x.transpose(1, 2), (pad, pad), mode="replicate")  # (B, D, T+2p)
        return nn.functional.conv1d(xt, self.kernel, groups=x.shape[-1]).transpose(1, 2)

    def forward(self, x_t: torch.Tensor, t: torch.Tensor, history: torch.Tensor,
                hist_mask: torch.Tensor, text: torch.Tensor, text_keep: torch.Tensor,
                corners: torch.Tensor, valid: torch.Tensor,
                sides: torch.Tensor | None = None) -> torch.Tensor:
        m = hist_mask[..., None]  # (B, T, 1)
        bsz, t_len = x_t.shape[:2]
        frames = self.in_proj(torch.cat([x_t, history * m, m], dim=-1))  # (B, T, d)
        frames = frames + self.box_proj(self.box_encoder(corners, valid, sides))
        cond = self.time_mlp(timestep_embedding(t, self.cfg.d_model))
        cond = cond + self.text_proj(text) * text_keep[:, None]
        h = torch.cat([cond[:, None], frames], dim=1)  # (B, 1 + T, d)
        h = h + self.pos[: h.shape[1]]
        if self.cross:
            tok, _, _ = self.box_encoder.box_tokens(corners, valid, sides)  # (B*T, K, db)
            tok = self.box_tok(tok).reshape(bsz, t_len, tok.shape[1], -1)  # (B, T, K, d)
        for i, blk in enumerate(self.blocks):
            h = blk(h)
            if self.cross:
                h = torch.cat([h[:, :1], self.box_xattn[i](h[:, 1:], tok, valid)], dim=1)
        return self.lowpass(self.out(self.ln_out(h[:, 1:])))

    def config_dict(self) -> dict:
        return {"arch": self.arch, "denoiser": asdict(self.cfg), "d_box": self.d_box,
                "smooth": self.smooth, "cross": self.cross, "box_corner": self.box_corner,
                "box_width": self.box_width, "frame": self.frame, "sides": self.sides}


def build_model(meta: dict) -> nn.Module:
    """The model a saved ``teacher.json`` describes (``arch`` absent: the ControlNet model)."""
    cfg = DenoiserConfig.from_dict(meta["denoiser"])
    if meta.get("arch", "controlnet") == "direct":
        return BoxDenoiser(cfg, meta["d_box"], meta.get("smooth", 5), meta.get("cross", False),
                           meta.get("box_corner", 64), meta.get("box_width", 128),
                           meta.get("frame", "anchor"), meta.get("sides", False))
    return BoxMotionModel(cfg, meta["d_box"])
