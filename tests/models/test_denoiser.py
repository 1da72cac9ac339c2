"""The end-to-end box denoiser: torch vs ONNX, box-set invariance, the smoothing head, the box
anchor of the window frame, and loading by architecture."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from distill.export import example_inputs, export_model
from models import geometry as g
from models.denoiser import (
    BoxDenoiser,
    BoxMotionModel,
    DenoiserConfig,
    binomial_kernel,
    build_model,
)
from models.inference import OnnxDenoiser
from models.motion_repr import MOTION_DIM, box_anchor_xz

SMALL = DenoiserConfig(d_model=64, n_layers=2, n_heads=4, max_frames=48)


def _model(smooth: int = 5) -> BoxDenoiser:
    torch.manual_seed(0)
    m = BoxDenoiser(SMALL, d_box=32, smooth=smooth).eval()
    with torch.no_grad():  # make the zero-initialised temporal convs matter
        for name, p in m.named_parameters():
            if ".temporal.conv." in name:
                p.normal_(0, 0.05)
    return m


@pytest.fixture(scope="module")
def onnx_path(tmp_path_factory: pytest.TempPathFactory) -> tuple[BoxDenoiser, Path]:
    model = _model()
    path = tmp_path_factory.mktemp("direct") / "generator.onnx"
    export_model(model, path)
    return model, path


@pytest.mark.parametrize(("b", "t", "k"), [(1, 16, 8), (2, 40, 3), (1, 5, 1)])
def test_onnx_matches_torch(onnx_path: tuple[BoxDenoiser, Path], b: int, t: int, k: int) -> None:
    model, path = onnx_path
    ins = list(example_inputs(b, t, k))
    ins[7][..., -1] = False  # a padded slot
    with torch.no_grad():
        ref = model(*ins).numpy()
    out = OnnxDenoiser(path)(*[x.numpy() for x in ins])
    assert out.shape == (b, t, MOTION_DIM)
    assert np.abs(out - ref).max() < 1e-4


def test_box_slots_are_a_set() -> None:
    model = _model()
    ins = list(example_inputs(2, 12, 5))
    perm = torch.tensor([3, 0, 4, 1, 2])
    with torch.no_grad():
        a = model(*ins)
        ins[6], ins[7] = ins[6][:, :, perm], ins[7][:, :, perm]
        b = model(*ins)
    assert torch.allclose(a, b, atol=1e-5)


def test_boxes_change_the_output() -> None:
    model = _model()
    ins = list(example_inputs(1, 12, 4))
    with torch.no_grad():
        a = model(*ins)
        ins[6] = ins[6] + 0.3
        b = model(*ins)
    assert (a - b).abs().max() > 1e-3


def test_binomial_kernel() -> None:
    assert torch.allclose(binomial_kernel(5), torch.tensor([1, 4, 6, 4, 1.0]) / 16)
    assert torch.allclose(binomial_kernel(1), torch.ones(1))


@settings(max_examples=25, deadline=None)
@given(st.integers(3, 30), st.floats(-3, 3), st.floats(-0.5, 0.5))
def test_lowpass_keeps_lines_and_cuts_noise(t: int, c: float, slope: float) -> None:
    model = _model()
    ramp = c + slope * torch.arange(t, dtype=torch.float32)
    x = ramp[None, :, None].repeat(1, 1, MOTION_DIM)
    y = model.lowpass(x)
    inner = slice(2, t - 2)  # a symmetric filter leaves a line unchanged away from the ends
    assert torch.allclose(y[:, inner], x[:, inner], atol=1e-4)
    noise = torch.from_numpy(np.random.default_rng(t).standard_normal((1, t, MOTION_DIM))
                             ).float()
    d3 = lambda z: torch.diff(z, n=3, dim=1).abs().mean()  # noqa: E731
    if t >= 8:
        assert d3(model.lowpass(noise)) < 0.5 * d3(noise)


def test_build_model_by_arch() -> None:
    d = {"denoiser": {"d_model": 32, "n_layers": 1, "n_heads": 2}, "d_box": 16}
    assert isinstance(build_model(d), BoxMotionModel)
    assert isinstance(build_model({**d, "arch": "direct", "smooth": 3}), BoxDenoiser)
    m = build_model({**d, "arch": "direct", "smooth": 3})
    assert m.config_dict()["smooth"] == 3 and m.config_dict()["arch"] == "direct"


def _cube(center: np.ndarray, half: float = 0.1) -> np.ndarray:
    return g.box_to_corners(center, np.eye(3), np.full(3, half))


@settings(max_examples=40, deadline=None)
@given(st.lists(st.tuples(st.floats(-3, 3), st.floats(0, 2), st.floats(-3, 3)), min_size=1,
                max_size=6), st.integers(0, 3), st.floats(-5, 5), st.floats(-5, 5))
def test_box_anchor(centres: list[tuple[float, float, float]], first: int, dx: float,
                    dz: float) -> None:
    c = np.array(centres)
    k, t = len(c), 6
    corners = np.stack([np.stack([_cube(ci) for ci in c])] * t)  # (T, K, 8, 3)
    valid = np.ones((t, k), bool)
    valid[:first] = False  # the anchor is taken at the first frame with a box
    corners[:first] += 100.0  # what invalid frames hold does not matter
    a = box_anchor_xz(corners, valid)
    assert np.allclose(a, c[:, [0, 2]].mean(0), atol=1e-9)
    moved = box_anchor_xz(corners + np.array([dx, 7.0, dz]), valid)  # translation-equivariant
    assert np.allclose(moved, a + [dx, dz], atol=1e-9)
    assert box_anchor_xz(corners, np.zeros_like(valid)) is None


def test_cross_attention_variant_is_a_set_and_exports() -> None:
    torch.manual_seed(1)
    model = BoxDenoiser(SMALL, d_box=32, smooth=3, cross=True).eval()
    ins = list(example_inputs(1, 10, 4))
    perm = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():
        a = model(*ins)
        b = model(*ins[:6], ins[6][:, :, perm], ins[7][:, :, perm])
    assert torch.allclose(a, b, atol=1e-5)
    assert build_model(model.config_dict()).cross


def _sided_model() -> BoxDenoiser:
    torch.manual_seed(2)
    m = BoxDenoiser(SMALL, d_box=32, smooth=3, sides=True).eval()
    with torch.no_grad():  # trained side embeddings are not zero
        m.box_encoder.side_emb.weight.normal_(0, 0.5)
    return m


def test_sides_start_at_zero_and_then_matter() -> None:
    torch.manual_seed(3)
    fresh = BoxDenoiser(SMALL, d_box=32, smooth=3, sides=True).eval()
    ins = list(example_inputs(2, 10, 4, sides=True))
    with torch.no_grad():  # a fresh side embedding changes nothing: warm starts keep behaviour
        assert torch.allclose(fresh(*ins[:8]), fresh(*ins), atol=1e-6)
        model = _sided_model()
        left, right = torch.ones(2, 4), -torch.ones(2, 4)
        assert (model(*ins[:8], left) - model(*ins[:8], right)).abs().max() > 1e-3


def test_sided_model_is_a_set_of_labelled_boxes_and_exports(tmp_path: Path) -> None:
    model = _sided_model()
    ins = list(example_inputs(1, 10, 4, sides=True))
    ins[8] = torch.tensor([[1.0, -1.0, 0.0, 1.0]])
    perm = torch.tensor([2, 0, 3, 1])
    with torch.no_grad():  # permuting boxes with their labels changes nothing
        a = model(*ins)
        b = model(*ins[:6], ins[6][:, :, perm], ins[7][:, :, perm], ins[8][:, perm])
    assert torch.allclose(a, b, atol=1e-5)
    cfg = model.config_dict()
    assert cfg["sides"] and build_model(cfg).sides
    path = tmp_path / "sided.onnx"
    export_model(model, path)
    den = OnnxDenoiser(path)
    assert den.takes_sides
    out = den(*[x.numpy() for x in ins])
    assert np.abs(out - a.numpy()).max() < 1e-4
    # (K,) labels are broadcast over the batch; no labels means every side unknown
    assert np.abs(den(*[x.numpy() for x in ins[:8]], ins[8][0].numpy()) - out).max() < 1e-6
    with torch.no_grad():
        unknown = model(*ins[:8], torch.zeros(1, 4)).numpy()
    assert np.abs(den(*[x.numpy() for x in ins[:8]]) - unknown).max() < 1e-4


def test_models_without_sides_export_eight_inputs(onnx_path: tuple[BoxDenoiser, Path]) -> None:
    assert not OnnxDenoiser(onnx_path[1]).takes_sides
