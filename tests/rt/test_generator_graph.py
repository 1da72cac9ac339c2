"""The real generator class (models.inference.StreamingGenerator) in the live graph.

The model is a tiny *random* network exported by the tests themselves (as tests/models does):
it checks the plumbing -- loading, stamps, SkeletonFrame validity, the BVH publisher,
glass-to-skeleton accounting -- not motion quality.
"""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rt.stages.generator_stage import GeneratorWorker, availability
from rt.worker import WorkerContext
from tests.rt.doubles import box_frame

ROOT = Path(__file__).resolve().parents[2]


@pytest.fixture(scope="module")
def model_dir(tmp_path_factory) -> Path:
    torch = pytest.importorskip("torch")
    from distill.export import export_model
    from models.denoiser import BoxMotionModel, DenoiserConfig
    from models.motion_repr import MOTION_DIM, Normalizer

    torch.manual_seed(0)
    d = tmp_path_factory.mktemp("gen")
    model = BoxMotionModel(DenoiserConfig(d_model=32, n_layers=1, n_heads=2, max_frames=48),
                           d_box=16)
    export_model(model, d / "generator.onnx")
    Normalizer(np.zeros(MOTION_DIM, np.float32), np.ones(MOTION_DIM, np.float32)).save(
        d / "normalizer.npz")
    (d / "generator.json").write_text(json.dumps({"streaming": {"history": 8, "steps": 1}}))
    return d


def test_generator_stage_runs_the_streaming_generator(model_dir) -> None:
    assert availability(model_dir) is None
    w = GeneratorWorker(model_dir=str(model_dir))
    w.open(WorkerContext("generator", offline=True))
    out = []
    for i in range(6):
        out += list(w.process("boxes", box_frame(i, x=0.01 * i, k=3).with_stamp("box")))
    assert [m.frame_id for _, m in out] == list(range(6))  # hop 1: one frame per box frame
    s = out[-1][1]
    assert s.stamps == (("box", s.stamps[0][1]),) and s.positions.shape == (22, 3)
    assert np.isfinite(s.positions).all()
    steps = w.take_steps()  # every window's wall and CPU time, for the stage's report
    assert len(steps["window"]) == len(steps["window_cpu"]) == 6
    assert all(x > 0 for x in steps["window"]) and w.take_steps() == {}
    w.close()


def test_live_graph_with_a_generator_reports_glass_to_skeleton_and_writes_bvh(
        model_dir, tmp_path) -> None:
    bvh = tmp_path / "live.bvh"
    r = subprocess.run(
        [sys.executable, "-c", "import sys; from rt.cli import main; sys.exit(main(sys.argv[1:]))",
         "live", "--source", "synthetic", "--seconds", "3", "--quiet", "--clicks",
         "torso:328,200 head:322,153 leg_l:331,234", "--model-dir", str(model_dir),
         "--bvh", str(bvh), "--json", str(tmp_path / "l.json"), "--record", "t1",
         "--record-root", str(tmp_path / "rec"), "--stdin", "--window-delay", "1"],
        input="key mark-1\nbogus\n", cwd=ROOT, capture_output=True, text=True, timeout=90)
    assert r.returncode == 0, r.stderr[-3000:]
    assert "glass-to-skeleton ms: p50" in r.stdout
    rep = json.loads((tmp_path / "l.json").read_text())
    assert rep["glass_to_skeleton_ms"]["n"] >= 2 and "generator" in rep["stages_ms"]
    assert rep["steps_ms"]["generator"]["window"]["n"] >= 2  # generated in tick(): timed too
    from rt.messages import Keyframe
    from rt.recording import read_recording

    recs = list(read_recording(tmp_path / "rec" / "t1"))
    assert any(isinstance(x.message, Keyframe) and x.message.label == "mark-1" for x in recs)
    assert {"video", "boxes", "skeleton", "boxes_cam"} <= {x.stream for x in recs}
    assert "unknown command 'bogus'" in r.stderr  # a bad command is reported, not fatal
    from models.bvh import read_bvh

    motion = read_bvh(bvh)
    assert motion.local_rot.shape[0] >= 2
