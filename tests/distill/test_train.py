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


def test_prior_loss_goes_down(tiny_dataset: Path, tmp_path: Path) -> None:
    import argparse

    from distill.train import add_arguments
    from distill.trainer import Trainer

    p = argparse.ArgumentParser()
    add_arguments(p)
    args = p.parse_args(["--data", str(tiny_dataset), "--out", str(tmp_path), "--stage", "prior",
                         "--batch", "8", "--window", "24", "--steps", "40", "--lr", "1e-3",
                         "--d-model", "64", "--layers", "2"])
    tr = Trainer(args, "prior")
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
    from models.denoiser import BoxMotionModel, DenoiserConfig

    student = BoxMotionModel(DenoiserConfig.from_dict(meta["denoiser"]), meta["d_box"]).eval()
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
        (m, b, gd) for b in (1, 6) for m, gd in (("baseline", False), ("teacher", False),
                                                  ("teacher", True))}
    # guidance can only bring boxes and joints closer on the same samples
    by = {(r["method"], r["boxes"], r["guidance"]): r for r in rows}
    assert by[("teacher", 6, True)]["coverage"] >= by[("teacher", 6, False)]["coverage"]
    assert list(tmp_path.glob("r_*.png"))
