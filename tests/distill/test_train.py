"""`dancingbox train`, `distill` and `eval` end to end on a tiny dataset the test writes."""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np
import pytest
import torch

from distill.dataset import write_info, write_split
from models import geometry as g
from models.inference import OnnxDenoiser
from rt.cli import main
from tests.distill.fixtures import canonical_motion


@pytest.fixture(scope="module")
def tiny_dataset(tmp_path_factory: pytest.TempPathFactory) -> Path:
    root_dir = tmp_path_factory.mktemp("ds")
    splits = {}
    for split, seeds in (("train", range(6)), ("val", range(100, 102))):
        quats, roots, metas = [], [], []
        for s in seeds:
            loc, root = canonical_motion(t=48, seed=s)
            quats.append(g.matrix_to_quat(loc))
            roots.append(root)
            metas.append({"name": f"{split}{s}", "text": ["walk", "wave, happy style"][s % 2],
                          "source": "fixture", "split": split})
        splits[split] = write_split(root_dir, split, quats, roots, metas)
    write_info(root_dir, 20.0, splits, {})
    return root_dir


@pytest.fixture(scope="module")
def trained(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("run")
    rc = main(["train", "--data", str(tiny_dataset), "--out", str(out), "--stage", "both",
               "--steps", "3", "--batch", "4", "--window", "24", "--d-model", "64",
               "--layers", "2", "--json", str(out / "t.json")])
    assert rc == 0
    return out


def test_train_writes_weights_and_resumes(trained: Path, tiny_dataset: Path,
                                          capsys: pytest.CaptureFixture[str]) -> None:
    for name in ("prior.pt", "teacher.pt", "teacher.json", "normalizer.npz",
                 "ckpt_prior.pt", "ckpt_control.pt"):
        assert (trained / name).exists(), name
    summary = json.loads((trained / "t.json").read_text())
    assert summary["prior"]["steps"] == 3 and summary["control"]["steps"] == 3
    capsys.readouterr()
    assert main(["train", "--data", str(tiny_dataset), "--out", str(trained), "--stage",
                 "prior", "--steps", "5", "--batch", "4", "--window", "24", "--d-model", "64",
                 "--layers", "2"]) == 0
    assert "resumed at step 3" in capsys.readouterr().out
    ck = torch.load(trained / "ckpt_prior.pt", weights_only=False)
    assert ck["step"] == 5


def _trainer(stage: str, data: Path, out: Path, *flags: str):  # noqa: ANN202 - a Trainer
    """A :class:`distill.trainer.Trainer` of ``stage`` from ``dancingbox train`` flags."""
    import argparse

    from distill.train import add_arguments
    from distill.trainer import Trainer

    p = argparse.ArgumentParser()
    add_arguments(p)
    return Trainer(p.parse_args(["--data", str(data), "--out", str(out), *flags]), stage)


def test_prior_loss_goes_down(tiny_dataset: Path, tmp_path: Path) -> None:
    tr = _trainer("prior", tiny_dataset, tmp_path, "--stage", "prior", "--batch", "8",
                  "--window", "24", "--steps", "40", "--lr", "1e-3", "--d-model", "64",
                  "--layers", "2")
    before = tr.validate()["val_mse_t100"]
    tr.train()
    after = tr.validate()["val_mse_t100"]
    assert after < 0.8 * before, (before, after)


def test_distill_exports_an_onnx_student_that_matches_torch(trained: Path, tiny_dataset: Path,
                                                            tmp_path: Path) -> None:
    out = tmp_path / "student"
    assert main(["distill", "--data", str(tiny_dataset), "--teacher", str(trained), "--out",
                 str(out), "--steps", "2", "--batch", "2", "--window", "24"]) == 0
    meta = json.loads((out / "generator.json").read_text())
    assert meta["streaming"]["sampler"] == "consistency"
    from distill.consistency import boundary
    from distill.export import example_inputs
    from models.denoiser import build_model

    student = build_model(meta).eval()
    student.load_state_dict(torch.load(out / "student.pt"))
    ins = example_inputs(1, 16, 6)
    c = meta["consistency"]
    c_skip, c_out = boundary(ins[1], c["sigma_data"], c["timestep_scaling"])
    with torch.no_grad():
        ref = (c_skip * ins[0] + c_out * student(*ins)).numpy()
    got = OnnxDenoiser(out / "generator.onnx")(*[x.numpy() for x in ins])
    assert np.abs(got - ref).max() < 1e-4
    # the boundary condition of the consistency parametrisation: f(x, 0) = x
    cs, co = boundary(torch.zeros(1, dtype=torch.long), 0.5, 10.0)
    assert float(cs) == 1.0 and float(co) == 0.0


def test_eval_rows(trained: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "rows.json"
    assert main(["eval", "--data", str(tiny_dataset), "--model", str(trained), "--steps", "2",
                 "--window", "24", "--boxes", "1", "6", "--json", str(out),
                 "--render", str(tmp_path / "r")]) == 0
    rows = json.loads(out.read_text())
    keys = {"method", "boxes", "guidance", "coverage", "center_dist_m", "mpjpe_m", "foot_skate",
            "foot_skate_gt", "jitter", "jitter_gt"}
    assert all(keys <= set(r) for r in rows)
    assert {(r["method"], r["boxes"], r["guidance"]) for r in rows} == {
        (m, b, gd) for b in (1, 6) for m, gd in (("baseline", False), ("retrieval", False),
                                                  ("teacher", False), ("teacher", True))}
    # guidance can only bring boxes and joints closer on the same samples
    by = {(r["method"], r["boxes"], r["guidance"]): r for r in rows}
    assert by[("teacher", 6, True)]["coverage"] >= by[("teacher", 6, False)]["coverage"]
    assert list(tmp_path.glob("r_*.png"))


@pytest.fixture(scope="module")
def trained_direct(tiny_dataset: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    out = tmp_path_factory.mktemp("direct")
    rc = main(["train", "--data", str(tiny_dataset), "--out", str(out), "--steps", "3",
               "--batch", "4", "--window", "24", "--d-model", "64", "--layers", "2",
               "--exclude-source", "nothing-by-this-name"])
    assert rc == 0
    return out


def test_direct_is_the_default_stage_and_records_its_training(trained_direct: Path) -> None:
    meta = json.loads((trained_direct / "teacher.json").read_text())
    assert meta["arch"] == "direct"
    assert meta["trained"]["steps"] == 3
    assert meta["trained"]["exclude_source"] == ["nothing-by-this-name"]
    assert meta["frame"] == "heading"  # the default window frame since session 4
    assert (trained_direct / "ckpt_direct.pt").exists()


@pytest.mark.parametrize("heading", [False, True])
def test_sampler_windows_are_in_their_boxes_frame(heading: bool) -> None:
    from distill.trainer import box_synthesizer
    from distill.windows import WindowSampler, clip_arrays
    from models.motion_repr import MOTION_DIM, Normalizer, box_heading, features_to_positions

    clips = []
    for s in range(3):
        loc, root = canonical_motion(t=48, seed=s)
        clips.append(clip_arrays(root, loc, np.zeros(384, np.float32)))
    ident = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    b = WindowSampler(clips, ident, 24, box_fn=box_synthesizer(0.0), heading=heading).batch(
        np.random.default_rng(0), 16)
    heads = [box_heading(c, v) for c, v in zip(b["corners"], b["valid"], strict=True)]
    if heading:
        assert np.allclose(heads, 0.0, atol=1e-4)
    else:  # random yaws: the heading is spread out
        assert np.std(heads) > 0.3
    # features and positions stay the same motion in the same frame
    assert np.allclose(features_to_positions(b["x0"]), b["positions"], atol=1e-3)


def test_direct_loss_goes_down(tiny_dataset: Path, tmp_path: Path) -> None:
    tr = _trainer("direct", tiny_dataset, tmp_path, "--batch", "8", "--window", "24",
                  "--steps", "40", "--lr", "1e-3", "--d-model", "64", "--layers", "2")
    before = tr.validate()["val_mpjpe_m_t999"]
    tr.train()
    after = tr.validate()["val_mpjpe_m_t999"]
    assert after < 0.8 * before, (before, after)


def test_exclude_source_leaves_clips_out(tiny_dataset: Path, tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="no training clips"):
        main(["train", "--data", str(tiny_dataset), "--out", str(tmp_path), "--steps", "1",
              "--batch", "2", "--window", "24", "--d-model", "32", "--layers", "1",
              "--exclude-source", "fixture"])


def test_coverage_hinge() -> None:
    from distill.trainer import coverage_hinge

    corners = torch.from_numpy(g.box_to_corners(np.zeros(3), np.eye(3), np.full(3, 0.1))
                               ).float()[None, None, None]  # (1, 1, 1, 8, 3)
    valid = torch.ones(1, 1, 1, dtype=torch.bool)
    inside = torch.zeros(1, 1, 22, 3)
    outside = inside + torch.tensor([0.5, 0.0, 0.0])
    assert float(coverage_hinge(inside, inside, corners, valid)) == 0.0
    # 0.4 m outside the box while the ground truth is inside: 0.4^2
    assert abs(float(coverage_hinge(outside, inside, corners, valid)) - 0.16) < 1e-5
    # no worse than the ground truth: no penalty
    assert float(coverage_hinge(outside, outside, corners, valid)) == 0.0
    assert float(coverage_hinge(outside, inside, corners, ~valid)) == 0.0


def test_eval_runtime_mode_rows(trained_direct: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    (trained_direct / "generator.json").write_text(json.dumps(
        {"streaming": {"sampler": "consistency", "steps": 2, "guidance": False}}))
    out = tmp_path / "rows.json"
    assert main(["eval", "--data", str(tiny_dataset), "--model", str(trained_direct),
                 "--window", "24", "--boxes", "4", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [(r["method"], r["guidance"]) for r in rows] == [
        ("baseline", False), ("retrieval", False), ("generator", False)]
    gen = rows[-1]
    assert gen["sampler"] == "consistency" and gen["steps"] == 2
    # retrieval copies a real training window: its jitter is mocap-like, finite
    assert np.isfinite(rows[1]["mpjpe_m"]) and rows[1]["coverage"] > 0.3


def test_eval_holdout_source(trained_direct: Path, tiny_dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "rows.json"
    with pytest.raises(ValueError, match="no clip of source"):
        main(["eval", "--data", str(tiny_dataset), "--model", str(trained_direct),
              "--window", "24", "--boxes", "1", "--holdout", "elsewhere"])
    assert main(["eval", "--data", str(tiny_dataset), "--model", str(trained_direct),
                 "--window", "24", "--boxes", "1", "--holdout", "fixture", "--no-retrieval",
                 "--steps", "1", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert {r["method"] for r in rows} == {"baseline", "teacher"}


def test_eval_windows_face_every_way(tiny_dataset: Path) -> None:
    """Eval windows are turned by fixed random yaws (puppets face anywhere): the same motion,
    rigidly turned about +Y; --native-heading keeps the takes' own heading."""
    from distill.evaluate import eval_yaws, load_windows
    from models.motion_repr import yaw_matrix

    native = load_windows(tiny_dataset, 24, 1, 8, native_heading=True)
    turned = load_windows(tiny_dataset, 24, 1, 8)
    again = load_windows(tiny_dataset, 24, 1, 8)
    assert np.array_equal(turned.positions, again.positions)  # the same yaws every run
    yaws = eval_yaws(len(native.names))
    for i, yaw in enumerate(yaws):
        r = yaw_matrix(yaw)
        root0 = native.positions[i, :1, :1] * np.array([0.0, 1.0, 0.0])  # turned about it
        expect = (native.positions[i] - root0) @ r.T + root0
        assert np.allclose(turned.positions[i], expect, atol=1e-4)
    assert not np.allclose(turned.positions, native.positions, atol=1e-2)


def test_grouping_sides() -> None:
    from distill.proxy_boxes import grouping_sides

    assert grouping_sides("puppet").tolist() == [0, 0, 1, -1, 1, -1]
    assert grouping_sides("banana").tolist() == [0, 0, 1, -1]
    assert grouping_sides("whole").tolist() == [0]


def test_sampler_gives_the_sides_a_user_would_name() -> None:
    """Windows carry each slot's side (left/right part) from its grouping, dropped for whole
    windows (``side_drop``) as when parts are not named."""
    from distill.proxy_boxes import BoxAugment, synthesize_boxes
    from distill.windows import WindowSampler, clip_arrays
    from models.motion_repr import MOTION_DIM, Normalizer

    clips = []
    for s in range(3):
        loc, root = canonical_motion(t=48, seed=s)
        clips.append(clip_arrays(root, loc, np.zeros(384, np.float32)))
    aug = BoxAugment(drop_all_prob=0.0, drop_box_prob=0.0)

    def puppet(positions: np.ndarray, rng: np.random.Generator):  # noqa: ANN202
        boxes = [synthesize_boxes(p, rng, grouping="puppet", augment=aug) for p in positions]
        return (np.stack([b.corners for b in boxes]), np.stack([b.valid for b in boxes]),
                np.stack([b.sides for b in boxes]))

    ident = Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32))
    b = WindowSampler(clips, ident, 24, box_fn=puppet, heading=True, side_drop=0.5,
                      side_box_drop=0.0).batch(np.random.default_rng(0), 64)
    named = np.abs(b["sides"]).sum(1)  # 4 named limbs, or none when the window's are dropped
    assert set(named.tolist()) == {0.0, 4.0}
    assert 15 < (named == 0).sum() < 49
    assert (b["sides"].sum(1) == 0).all()  # two left and two right


def test_sided_model_trains_exports_and_evaluates(tiny_dataset: Path, tmp_path: Path) -> None:
    """``--sides``: the model reads left/right labels; its ONNX export takes them as a ninth
    input and eval (torch and runtime ONNX) feeds them."""
    run = tmp_path / "run"
    assert main(["train", "--data", str(tiny_dataset), "--out", str(run), "--steps", "2",
                 "--batch", "4", "--window", "24", "--d-model", "32", "--layers", "1",
                 "--sides"]) == 0
    assert json.loads((run / "teacher.json").read_text())["sides"]
    from distill.export import main as export_main

    gen = tmp_path / "gen"
    assert export_main(["--model", str(run), "--out", str(gen), "--steps", "1"]) == 0
    assert OnnxDenoiser(gen / "generator.onnx").takes_sides
    for model in (run, gen):
        out = tmp_path / f"{model.name}.json"
        assert main(["eval", "--data", str(tiny_dataset), "--model", str(model), "--window",
                     "24", "--boxes", "6", "--no-retrieval", "--steps", "1", "--json",
                     str(out)]) == 0
        rows = json.loads(out.read_text())
        assert np.isfinite(rows[-1]["mpjpe_m"])
    student = tmp_path / "student"  # its consistency student reads them too
    assert main(["distill", "--data", str(tiny_dataset), "--teacher", str(run), "--out",
                 str(student), "--steps", "2", "--batch", "2", "--window", "24"]) == 0
    assert OnnxDenoiser(student / "generator.onnx").takes_sides
    meta = json.loads((student / "generator.json").read_text())
    assert meta["sides"] and meta["frame"] == "heading"
    assert meta["streaming"]["sampler"] == "consistency" and meta["streaming"]["context"] == 39


def test_a_paused_training_keeps_its_budget(tiny_dataset: Path, tmp_path: Path,
                                            monkeypatch: pytest.MonkeyPatch) -> None:
    """A run stopped for ten minutes (``kill -STOP`` while something else is timed) does not
    count the pause against ``--minutes``: it goes on to its step cap."""
    import time as real_time

    import distill.trainer as trainer_mod

    tr = _trainer("direct", tiny_dataset, tmp_path, "--batch", "2", "--window", "16",
                  "--steps", "6", "--minutes", "5", "--d-model", "32", "--layers", "1")
    calls = [0]

    class Clock:  # ten minutes pass between two steps, once
        @staticmethod
        def time() -> float:
            calls[0] += 1
            return real_time.time() + (600.0 if calls[0] > 6 else 0.0)

    monkeypatch.setattr(trainer_mod, "time", Clock)
    out = tr.train()
    assert out["steps"] == 6
    assert out["minutes"] < 1.0


def test_eval_plays_the_motion_library_beside_the_model(trained_direct: Path, tiny_dataset: Path,
                                                        tmp_path: Path) -> None:
    from distill.library_build import main as build

    assert build(["--data", str(tiny_dataset), "--out", str(trained_direct / "library.npz"),
                  "--window", "24"]) == 0
    (trained_direct / "generator.json").write_text(json.dumps(
        {"streaming": {"steps": 1, "guidance": False, "library": "play"}}))
    rows = {}
    for mode in ("play", "start", "off"):
        out = tmp_path / f"{mode}.json"
        assert main(["eval", "--data", str(tiny_dataset), "--model", str(trained_direct),
                     "--window", "24", "--boxes", "6", "--no-retrieval", "--library", mode,
                     "--json", str(out)]) == 0
        rows[mode] = json.loads(out.read_text())[-1]
    assert all(np.isfinite(r["mpjpe_m"]) for r in rows.values())
    # an untrained denoiser from noise is far off; the library's motion is a real walk
    assert rows["play"]["mpjpe_m"] < rows["off"]["mpjpe_m"]
    assert rows["play"]["jitter"] < rows["off"]["jitter"]
