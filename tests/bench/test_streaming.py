"""The streaming bench's seam measure (the CLI run needs a dataset and a model: see README)."""

from __future__ import annotations

import numpy as np

from bench.streaming import capture_like, seam_jerk


def _smooth(t: int) -> np.ndarray:
    s = np.linspace(0, 1, t)[:, None, None]
    return np.broadcast_to(np.concatenate([s, s**2, 0 * s], -1), (t, 22, 3)).copy()


def test_a_pop_at_a_seam_shows_in_the_seam_figure_only() -> None:
    pos = _smooth(40)
    seam0, within0 = seam_jerk(pos, 8)
    popped = pos.copy()
    popped[16:] += 0.05  # a step between the 2nd and 3rd window (frames 15 | 16)
    seam1, within1 = seam_jerk(popped, 8)
    assert seam1 > seam0 + 100
    assert np.isclose(within1, within0)


def test_no_stencil_fits_inside_short_hops() -> None:
    seam, within = seam_jerk(_smooth(20), 3)
    assert np.isfinite(seam) and np.isnan(within)
    seam, within = seam_jerk(_smooth(20), 4)
    assert np.isfinite(within)


def test_capture_like_boxes_are_noisy_and_lose_parts_for_a_while() -> None:
    """--box-noise moves each box rigidly by the given spread; --dropout hides every box but
    the first for about that share of the frames, in runs of at least 5 frames."""
    boxes = [np.zeros((400, 6, 8, 3), np.float32)]
    noisy, valid = capture_like(boxes, 0.01, 0.3)
    d = noisy[0] - boxes[0]
    assert np.allclose(d, d[:, :, :1])  # every corner of a box moves together
    assert 0.008 < d.std() < 0.012
    v = valid[0]
    assert v[:, 0].all() and all(0.3 <= (~v[:, k]).mean() < 0.45 for k in range(1, 6))
    for k in range(1, 6):  # runs of missing frames are at least 5 long (unless at an end)
        edges = np.flatnonzero(np.diff(np.r_[1, v[:, k].astype(int), 1]))
        runs = edges[1::2] - edges[::2]
        assert runs.min() >= 5
    same, all_valid = capture_like(boxes, 0.0, 0.0)
    assert same[0] is boxes[0] and all_valid[0].all()


def test_root_drift_measures_the_start_and_the_end() -> None:
    from bench.streaming import root_drift

    gt = _smooth(60)
    pos = gt.copy()
    pos[:, :, 0] += np.linspace(0.0, 0.6, 60)[:, None]  # wanders off along x
    start, end = root_drift(pos, gt, span=10)
    assert start < 0.06 and end > 0.5
    assert root_drift(gt, gt, span=10) == (0.0, 0.0)


def test_bench_streaming_end_to_end_on_a_tiny_model(tmp_path) -> None:  # noqa: ANN001
    import json

    import torch

    from distill.dataset import write_info, write_split
    from distill.export import export_model
    from models import geometry as g
    from models.denoiser import BoxDenoiser, DenoiserConfig
    from models.motion_repr import MOTION_DIM, Normalizer
    from rt.cli import main
    from tests.distill.fixtures import canonical_motion

    data = tmp_path / "ds"
    quats, roots, metas = [], [], []
    for s in range(2):
        loc, root = canonical_motion(t=60, seed=s)
        quats.append(g.matrix_to_quat(loc))
        roots.append(root)
        metas.append({"name": f"v{s}", "text": "walk", "source": "fixture", "split": "val"})
    write_info(data, 20.0, {"val": write_split(data, "val", quats, roots, metas)}, {})
    model_dir = tmp_path / "gen"
    model_dir.mkdir()
    torch.manual_seed(0)
    model = BoxDenoiser(DenoiserConfig(d_model=32, n_layers=1, n_heads=2, max_frames=48), 16)
    export_model(model.eval(), model_dir / "generator.onnx")
    Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32)).save(
        model_dir / "normalizer.npz")
    (model_dir / "generator.json").write_text(json.dumps(
        {"streaming": {"sampler": "consistency", "steps": 1, "history": 5, "hop": 1}}))
    out = tmp_path / "s.json"
    assert main(["bench", "streaming", "--data", str(data), "--model", str(model_dir),
                 "--clips", "2", "--frames", "48", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [(r["history"], r["hop"]) for r in rows] == [(5, 1)]  # the runtime's settings
    for key in ("mpjpe_m", "coverage", "seam_jerk", "root_err_start_m", "root_err_end_m",
                "root_drift_m"):
        assert np.isfinite(rows[0][key]), key

