"""torch vs ONNX agreement, the streaming sampler's contract, and bad model files."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from distill.export import example_inputs, export_model
from models import geometry as g
from models.denoiser import BoxMotionModel, DenoiserConfig
from models.inference import ModelFileError, OnnxDenoiser, StreamingConfig, StreamingGenerator
from models.motion_repr import CONTACT, MOTION_DIM, Normalizer

SMALL = DenoiserConfig(d_model=64, n_layers=2, n_heads=4, max_frames=48)


@pytest.fixture(scope="module")
def small_onnx(tmp_path_factory: pytest.TempPathFactory) -> tuple[BoxMotionModel, Path]:
    torch.manual_seed(0)
    model = BoxMotionModel(SMALL, d_box=32).eval()
    with torch.no_grad():  # make the zero-initialised branch and temporal convs matter
        for p in model.control.parameters():
            p.normal_(0, 0.05)
        for name, p in model.prior.named_parameters():
            if ".temporal.conv." in name:
                p.normal_(0, 0.05)
    path = tmp_path_factory.mktemp("onnx") / "generator.onnx"
    export_model(model, path)
    return model, path


@pytest.mark.parametrize(("b", "t", "k"), [(1, 12, 8), (2, 30, 3), (1, 5, 1)])
def test_onnx_matches_torch(small_onnx: tuple[BoxMotionModel, Path], b: int, t: int,
                            k: int) -> None:
    model, path = small_onnx
    den = OnnxDenoiser(path)
    ins = list(example_inputs(b, t, k))
    ins[7][..., -1] = False  # a padded box slot
    ins[5][0] = 0.0  # text dropped for the first item
    with torch.no_grad():
        ref = model(*ins).numpy()
    out = den(*[x.numpy() for x in ins])
    assert out.shape == (b, t, MOTION_DIM)
    assert np.abs(out - ref).max() < 1e-4


def _normalizer() -> Normalizer:
    return Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))


def _box_frame(i: int, k: int = 3) -> tuple[np.ndarray, np.ndarray]:
    centers = np.array([[0.0, 0.25, 0.0], [0.0, 0.12, 0.0], [0.05, 0.05, 0.0]])[:k]
    centers = centers + np.array([0.01 * i, 0.0, 0.0])
    corners = np.stack([g.box_to_corners(c, np.eye(3), np.full(3, 0.03)) for c in centers])
    return corners.astype(np.float32), np.ones(k, bool)


def test_streaming_publishes_hop_frames_and_never_changes_them(
        small_onnx: tuple[BoxMotionModel, Path]) -> None:
    _, path = small_onnx
    cfg = StreamingConfig(history=8, hop=2, steps=2, guidance=True)
    gen = StreamingGenerator(OnnxDenoiser(path), _normalizer(), cfg)
    published = []
    for i in range(14):
        corners, valid = _box_frame(i, k=3 if i < 7 else 2)  # part count changes mid-stream
        if i in (9, 10):
            valid[:] = False  # full occlusion
        out = gen.push(i, 1000 + i, corners, valid)
        assert len(out) == (2 if i % 2 == 1 else 0)
        for s in out:
            assert s.positions.shape == (22, 3) and s.rotations.shape == (22, 4)
            assert np.all(np.isfinite(s.positions))
            assert np.allclose(np.linalg.norm(s.rotations, axis=1), 1.0, atol=1e-4)
            published.append(s)
        # history kept inside the generator equals what was published
        hist = list(gen.published)
        for h, s in zip(hist[::-1], published[::-1], strict=False):
            assert np.allclose(h[0:3], s.root, atol=1e-5)
    assert [s.frame_id for s in published] == list(range(14))
    assert gen.scale is not None and gen.scale > 1.0  # puppet boxes scaled up to human size


def test_streaming_backlog_is_one_window_and_continues_the_timeline(
        small_onnx: tuple[BoxMotionModel, Path]) -> None:
    _, path = small_onnx
    cfg = StreamingConfig(history=8, hop=1, steps=2, max_catchup=4)
    gen = StreamingGenerator(OnnxDenoiser(path), _normalizer(), cfg)
    assert len(gen.push(0, 0, *_box_frame(0))) == 1
    for i in range(1, 4):  # a backlog of 3: queued
        assert gen.push(i, i, *_box_frame(i), generate=False) == []
    out = gen.flush()
    assert [s.frame_id for s in out] == [1, 2, 3] and gen.flush() == []
    early = []
    for i in range(4, 9):  # more than max_catchup queued: published without waiting for flush
        early += gen.push(i, i, *_box_frame(i), generate=False)
    assert [s.frame_id for s in early] == [4, 5, 6, 7]
    assert [s.frame_id for s in gen.flush()] == [8]
    assert len(gen.published) == 8  # history is capped, every published frame went in


def test_streaming_rejects_bad_box_shapes(small_onnx: tuple[BoxMotionModel, Path]) -> None:
    gen = StreamingGenerator(OnnxDenoiser(small_onnx[1]), _normalizer())
    with pytest.raises(ValueError, match="corners"):
        gen.push(0, 0, np.zeros((9, 8, 3)), np.ones(9, bool))
    with pytest.raises(ValueError, match="valid"):
        gen.push(0, 0, np.zeros((2, 8, 3)), np.ones(3, bool))


def test_bad_model_files(tmp_path: Path, small_onnx: tuple[BoxMotionModel, Path]) -> None:
    with pytest.raises(ModelFileError, match="does not exist"):
        OnnxDenoiser(tmp_path / "missing.onnx")
    junk = tmp_path / "junk.onnx"
    junk.write_bytes(b"not an onnx file")
    with pytest.raises(ModelFileError, match="cannot be loaded"):
        OnnxDenoiser(junk)
    # a valid ONNX graph with the wrong inputs
    import onnx
    from onnx import TensorProto, helper

    x = helper.make_tensor_value_info("x", TensorProto.FLOAT, [1, 3])
    y = helper.make_tensor_value_info("x0", TensorProto.FLOAT, [1, 3])
    graph = helper.make_graph([helper.make_node("Identity", ["x"], ["x0"])], "g", [x], [y])
    wrong = tmp_path / "wrong.onnx"
    onnx.save(helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)]), wrong)
    with pytest.raises(ModelFileError, match="inputs"):
        OnnxDenoiser(wrong)


def test_causal_smoothing_keeps_constant_velocity_and_damps_a_spike(
        small_onnx: tuple[BoxMotionModel, Path]) -> None:
    _, path = small_onnx
    gen = StreamingGenerator(OnnxDenoiser(path), _normalizer(), StreamingConfig(smooth=0.7))
    line = np.linspace(0, 1, MOTION_DIM, dtype=np.float32)
    gen.published.extend([line * 0, line * 1])
    on_line = gen._smooth((line * 2)[None])
    assert np.allclose(on_line, line * 2, atol=1e-6)  # no lag on constant velocity
    spike = gen._smooth((line * 2 + 1.0)[None])
    assert np.allclose(spike[0, :135], (line * 2 + 0.3)[:135], atol=1e-5)  # 30 % of the jump
    assert np.allclose(spike[0, 135:], (line * 2 + 1.0)[135:])  # contacts as generated
    off = StreamingGenerator(OnnxDenoiser(path), _normalizer(), StreamingConfig())
    assert off.cfg.smooth == 0.0


def test_guidance_pull_eases_in_and_lets_go_without_a_kink() -> None:
    """guide_smooth: a pull that jumps from 0 to 1 (a box appears) rises monotonically to it
    with no overshoot and a third difference far below the jump's; with guide_smooth 0 the
    pull passes as it is. Contacts are never pulled."""
    def den(x_t, *_):  # noqa: ANN001, ANN002, ANN202
        return np.zeros_like(x_t)

    step = np.ones((40, MOTION_DIM), np.float32)
    gen = StreamingGenerator(den, _normalizer(), StreamingConfig(guide_smooth=0.5))
    first = gen._correction(np.zeros((1, MOTION_DIM), np.float32))
    eased = np.concatenate([first, gen._correction(step)])[:, 0]  # (41,)
    assert np.all(np.diff(eased) >= 0) and eased.max() <= 1.0 + 1e-9
    assert eased[1] < 0.3 and eased[-1] > 0.99
    assert np.abs(np.diff(eased, 3)).max() < 0.3  # the unfiltered jump's is 1
    assert not gen._correction(step)[:, CONTACT].any()
    raw = StreamingGenerator(den, _normalizer(), StreamingConfig())
    assert np.allclose(raw._correction(step)[:, :CONTACT.start], 1.0)


def test_context_windows_without_history() -> None:
    seen: list[tuple[int, float]] = []

    def den(x_t, t, history, hist_mask, text, keep, corners, valid):  # noqa: ANN001, ANN202
        seen.append((x_t.shape[1], float(hist_mask.sum())))
        return np.zeros_like(x_t)

    gen = StreamingGenerator(den, _normalizer(), StreamingConfig(
        history=0, context=5, steps=1, sampler="consistency", guidance=False))
    outs = []
    for i in range(9):
        c, v = _box_frame(i)
        outs += gen.push(i, i, c, v)
    assert [o.frame_id for o in outs] == list(range(9))  # one frame published per frame
    assert [n for n, _ in seen] == [1, 2, 3, 4, 5, 6, 6, 6, 6]  # up to context + 1 frames
    assert all(h == 0.0 for _, h in seen)  # nothing is given as history


def _turned(corners: np.ndarray, yaw: float) -> np.ndarray:
    return (corners.astype(np.float64) @ g.axis_angle_to_matrix(np.array([0.0, yaw, 0.0])).T
            ).astype(np.float32)


@pytest.mark.parametrize("heading", [False, True])
def test_heading_models_turn_with_the_boxes(heading: bool) -> None:
    """A model in the heading-turned window frame sees the same input when the whole scene
    turns about +Y, so its output turns with the boxes: root and pelvis both."""

    def den(x_t, t, history, hist_mask, text, keep, corners, valid):  # noqa: ANN001, ANN202
        out = np.zeros_like(x_t)  # root at the boxes' centroid, pelvis along the window x
        w = valid[..., None, None].astype(np.float32)
        out[..., 0:3] = (corners * w).sum((2, 3)) / np.maximum(8 * w.sum((2, 3)), 1)
        out[..., 3:9] = [1.0, 0.0, 0.0, 0.0, 1.0, 0.0]
        return out

    def run(yaw: float) -> list:
        gen = StreamingGenerator(den, _normalizer(), StreamingConfig(
            history=0, context=4, steps=1, sampler="consistency", guidance=False),
            heading=heading)
        outs = []
        for i in range(6):
            c, v = _box_frame(i)
            c = c * np.array([4.0, 1.0, 1.0], np.float32)  # a clear long axis along x
            outs += gen.push(i, i, _turned(c, yaw), v)
        return outs

    yaw = 0.5
    a, b = run(0.0), run(yaw)
    r = g.axis_angle_to_matrix(np.array([0.0, yaw, 0.0]))
    for oa, ob in zip(a, b, strict=True):
        assert np.allclose(ob.root, r @ oa.root, atol=1e-4)  # the anchor turns either way
        turned = np.allclose(ob.positions, oa.positions @ r.T, atol=1e-4)
        assert turned == heading  # the pose turns only when the frame has a heading
