"""Shared transformer layers: the temporal mixing layer's contract."""

from __future__ import annotations

import torch

from models.layers import TemporalMix


def test_temporal_mix_starts_as_identity_and_mixes_only_frames() -> None:
    torch.manual_seed(0)
    mix = TemporalMix(16, 5)
    x = torch.randn(2, 1 + 10, 16)
    assert torch.equal(mix(x), x)  # zero-initialised: adding it to a trained model is a no-op
    with torch.no_grad():
        mix.conv.weight.normal_()
    y = mix(x)
    assert torch.equal(y[:, 0], x[:, 0])  # the conditioning token is never mixed
    x2 = x.clone()
    x2[:, 10] += 1.0  # frame 9 changes -> frames 7..9 change (kernel 5, centred), frame 6 not
    y2 = mix(x2)
    changed = (y2 - y).abs().amax(dim=(0, 2)) > 0
    assert changed[8:].all() and not changed[:8].any()
