"""bench.faults on the real demo graph: kill -9 of a stage (the generator: the slowest to
load) and of the supervisor; the verdicts must all hold."""

from __future__ import annotations

import json

from rt.cli import main
from rt.stages.generator_stage import availability


def test_kill_9_of_the_generator_and_of_the_supervisor(tmp_path, capsys) -> None:
    assert availability() is None  # the committed generator is part of the repo
    out = tmp_path / "faults.json"
    rc = main(["bench", "faults", "--stages", "generator", "--settle-s", "0.5",
               "--supervisor-run-s", "2",
               "--out", str(tmp_path / "rec"), "--json", str(out)])
    printed = capsys.readouterr().out
    r = json.loads(out.read_text())
    assert rc == 0, printed
    row = r["part1"]["rows"][0]
    assert row["stage"] == "generator" and row["new_pid"] and row["respawn_ms"] <= 1000
    assert row["output_resumed_ms"] is not None  # a skeleton captured after the kill arrived
    assert r["part1"]["recording"]["readable"] and r["part1"]["recording"]["segments"] == 1
    p2 = r["part2"]
    # capture, track (with the box resampling), generator, publish, record
    assert p2["stages"] >= 5 and p2["orphans"] == [] and p2["lost_ms"] <= 1000
    assert "| generator |" in printed and "NOT" not in printed
