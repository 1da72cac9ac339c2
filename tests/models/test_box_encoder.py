"""Box encoder invariances and the ControlNet branch's zero start."""

from __future__ import annotations

import numpy as np
import torch

from models.box_encoder import BoxEncoder
from models.denoiser import BoxMotionModel, DenoiserConfig

torch.manual_seed(0)


def _boxes(b: int = 2, t: int = 3, k: int = 5) -> tuple[torch.Tensor, torch.Tensor]:
    corners = torch.randn(b, t, k, 8, 3)
    valid = torch.ones(b, t, k, dtype=torch.bool)
    valid[0, :, 3:] = False
    return corners, valid


def test_corner_order_invariance() -> None:
    enc = BoxEncoder(32).eval()
    c, v = _boxes()
    perm = torch.randperm(8)
    assert torch.allclose(enc(c, v), enc(c[:, :, :, perm], v), atol=1e-5)


def test_box_order_invariance() -> None:
    enc = BoxEncoder(32).eval()
    c, v = _boxes()
    perm = torch.tensor([4, 2, 0, 3, 1])
    assert torch.allclose(enc(c, v), enc(c[:, :, perm], v[:, :, perm]), atol=1e-5)


def test_padding_invariance() -> None:
    enc = BoxEncoder(32).eval()
    c, v = _boxes()
    c2 = c.clone()
    c2[~v] = 1e3 * torch.randn_like(c2[~v])  # garbage in padded slots changes nothing
    assert torch.allclose(enc(c, v), enc(c2, v), atol=1e-5)
    # and fewer slots with the same valid boxes give the same code
    assert torch.allclose(enc(c, v)[0], enc(c[:, :, :3], v[:, :, :3])[0], atol=1e-5)


def test_frame_without_boxes_gets_the_empty_code() -> None:
    enc = BoxEncoder(32).eval()
    with torch.no_grad():
        enc.empty.copy_(torch.arange(32.0))
    c, v = _boxes()
    v[1, 2] = False
    out = enc(c, v)
    assert torch.isfinite(out).all()
    assert torch.equal(out[1, 2], enc.empty)
    # the box contents matter where boxes are valid
    assert not torch.allclose(out[1, 1], enc(c + 0.5, v)[1, 1])


def test_control_branch_starts_at_zero() -> None:
    model = BoxMotionModel(DenoiserConfig(d_model=64, n_layers=2, max_frames=16), d_box=32)
    model.eval()
    b, t = 2, 10
    x = torch.randn(b, t, 139)
    step = torch.tensor([10, 900])
    hist = torch.zeros(b, t, 139)
    mask = torch.zeros(b, t)
    text = torch.randn(b, 384)
    keep = torch.ones(b)
    c, v = _boxes(b, t, 4)
    with torch.no_grad():
        a = model(x, step, hist, mask, text, keep)
        with_boxes = model(x, step, hist, mask, text, keep, c, v)
    assert a.shape == (b, t, 139)
    assert torch.allclose(a, with_boxes)  # zero projections: boxes change nothing yet
    assert np.isfinite(a.numpy()).all()

