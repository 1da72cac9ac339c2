"""``dancingbox bench cpu``: CPU time per stage on the way to the skeleton, and the sum."""

from __future__ import annotations

import argparse
import json

from bench import cpu_budget


def test_bench_cpu_times_every_stage_and_sums_the_cores(tmp_path) -> None:
    p = argparse.ArgumentParser()
    cpu_budget.add_arguments(p)
    out = tmp_path / "cpu.json"
    assert cpu_budget.run(p.parse_args(["--frames", "12", "--json", str(out)])) == 0
    r = json.loads(out.read_text())
    for k in ("render", "track_every_frame", "track_live", "resample"):
        assert r[k]["n"] > 0 and r[k]["median_ms"] > 0, k
    # the live stage tracks two frames in three at 30 fps in, 20 out
    assert r["track_every_frame"]["n"] == 12 and r["track_live"]["n"] == 8
    assert r["track_live"]["calls_per_s"] == 20.0 and r["render"]["calls_per_s"] == 30.0
    parts = ["render", "track_live", "resample"] + (["generator"] if "generator" in r else [])
    assert abs(r["cores_needed_live"] - sum(r[k]["cores"] for k in parts)) < 0.01
    assert r["cores_needed_every_frame"] > r["cores_needed_live"] - 0.05
    assert "generator" in r or r["generator_unavailable"]
    assert cpu_budget.run(p.parse_args(["--frames", "3"])) == 2
