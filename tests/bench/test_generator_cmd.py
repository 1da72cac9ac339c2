"""`dancingbox bench generator` in the plain install (no torch): the runtime row, as JSON."""

from __future__ import annotations

import numpy as np


def test_bench_generator_without_torch_still_writes_its_json(tmp_path, monkeypatch) -> None:  # noqa: ANN001
    import importlib.util
    import json

    from distill.dataset import write_info, write_split
    from models import geometry as g
    from rt.cli import main
    from tests.distill.fixtures import canonical_motion

    data = tmp_path / "ds"
    loc, root = canonical_motion(t=48, seed=0)
    meta = {"name": "v0", "text": "walk", "source": "fixture", "split": "val"}
    write_info(data, 20.0, {"val": write_split(data, "val", [g.matrix_to_quat(loc)], [root],
                                               [meta])}, {})
    import sys

    monkeypatch.setitem(sys.modules, "torch", None)  # a new `import torch` fails, as without it
    real = importlib.util.find_spec
    monkeypatch.setattr(importlib.util, "find_spec",
                        lambda name, *a: None if name == "torch" else real(name, *a))
    out = tmp_path / "g.json"
    assert main(["bench", "generator", "--data", str(data), "--windows", "1", "--reps", "2",
                 "--window", "24", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [r["model"] for r in rows] == ["runtime"] and rows[0]["median_ms"] > 0
    assert np.isfinite(rows[0]["mpjpe_m"])
