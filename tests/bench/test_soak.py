"""``dancingbox bench soak``: the analysis (buckets, p95 drift, RSS growth and slope, the
verdicts) on made-up series whose answers are known, the flags, and one short run of the real
live graph (no timing goal is asserted: that is what the command measures)."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from bench import soak
from bench.latency import dropped_frames
from bench.soak import Recorder
from bench.soak_stats import (
    GOAL_DRIFT,
    bucket_edges,
    bucket_stats,
    first_warm_bucket,
    p95_drift,
    rss_growth,
    verdicts,
)


def _parser() -> argparse.ArgumentParser:
    p = argparse.ArgumentParser(prog="dancingbox bench soak")
    soak.add_arguments(p)
    return p


def test_the_cli_runs_this_module() -> None:
    from rt.cli import COMMANDS

    assert any(c.words == ("bench", "soak") and c.module == "bench.soak" for c in COMMANDS)


def test_bucket_edges_and_first_warm_bucket() -> None:
    assert bucket_edges(600, 60) == [60.0 * i for i in range(11)]
    assert bucket_edges(15, 3) == [0, 3, 6, 9, 12, 15]
    assert bucket_edges(100, 60) == [0, 60, 100]  # a 40 s tail (>= half) is a short bucket
    assert bucket_edges(80, 60) == [0, 60]  # a 20 s tail belongs to no bucket
    assert first_warm_bucket(30, 60) == 1  # bucket 0 holds the warm-up
    assert first_warm_bucket(60, 60) == 1 and first_warm_bucket(0, 60) == 0
    assert first_warm_bucket(61, 60) == 2


def test_bucket_stats_on_a_known_series() -> None:
    # 20 fps for 30 s; in bucket i (10 s) the latency cycles through 100 + 10 i + 0..99 ms
    t = np.arange(600) / 20.0
    ms = 100.0 + 10.0 * (t // 10) + np.arange(600) % 100
    inputs = [0, 300, 600, 900]  # 30 input frames a second
    drops = [{"track": 0}, {"track": 40, "generator": 2}, {"track": 50, "generator": 2},
             {"track": 50, "generator": 9}]
    rows = bucket_stats(t, ms, [0, 10, 20, 30], warmup_s=5.0, inputs=inputs, drops=drops)
    assert [r["index"] for r in rows] == [0, 1, 2]
    assert [r["warm"] for r in rows] == [False, True, True]
    assert [r["n"] for r in rows] == [200, 200, 200]
    assert [r["fps"] for r in rows] == [20.0, 20.0, 20.0]
    assert [r["input_fps"] for r in rows] == [30.0, 30.0, 30.0]
    assert [r["drops"] for r in rows] == [42, 10, 7]
    assert rows[0]["drops_by_stage"] == {"track": 40, "generator": 2}
    assert rows[2]["drops_by_stage"] == {"generator": 7}
    for i, r in enumerate(rows):  # 0..99 twice: p50 49.5, p95 94.05, max 99 above the base
        base = 100.0 + 10.0 * i
        assert r["p50"] == pytest.approx(base + 49.5, abs=0.01)
        assert r["p95"] == pytest.approx(base + 94.05, abs=0.01)
        assert r["max"] == base + 99
    empty = bucket_stats(t, ms, [30, 40], 0.0)[0]  # after the last frame: no frames
    assert empty["n"] == 0 and empty["fps"] == 0 and np.isnan(empty["p95"])


def test_p95_drift_flat_rising_and_one_noisy_bucket() -> None:
    flat = p95_drift([150.0] * 9)
    assert flat["simple"] == 0 and flat["robust"] == 0 and flat["k"] == 3
    rising = p95_drift(list(np.linspace(100, 120, 9)))  # a steady +20 % drift
    assert rising["simple"] == pytest.approx(0.20)
    assert rising["robust"] == pytest.approx(117.5 / 102.5 - 1, abs=1e-4)  # sees 6/8 of it
    assert rising["robust"] > GOAL_DRIFT  # still fails the goal
    noisy = p95_drift([100.0] * 8 + [130.0])  # one busy minute at the end
    assert noisy["simple"] == pytest.approx(0.30) and noisy["robust"] == 0
    assert p95_drift([100.0, 90.0, 110.0, 100.0])["k"] == 2  # fewer than 6: half each side
    assert p95_drift([100.0, 125.0])["robust"] == pytest.approx(0.25)
    assert np.isnan(p95_drift([100.0, 100.0, float("nan")])["robust"])  # a stalled bucket
    with pytest.raises(ValueError, match="2 buckets"):
        p95_drift([100.0])


def test_rss_growth_and_slope() -> None:
    t = np.arange(-10.0, 600.1, 5.0)  # every 5 s from 10 s before the first output
    leak = 300.0 + 6.0 * t / 60.0  # 6 MB/min: 57 MB from 30 s to 10 min
    r = rss_growth(list(zip(t, leak, strict=True)), warmup_s=30.0)
    assert r["first_mb"] == 303.0 and r["last_mb"] == 360.0 and r["max_mb"] == 360.0
    assert r["growth_mb"] == 57.0 and r["slope_mb_per_min"] == pytest.approx(6.0)
    assert r["n"] == len(t[t >= 30])
    # a sawtooth (allocate, free) that ends where it started: no growth, max above the last
    saw = 200.0 + 20.0 * ((t // 60) % 2) * (t > 0)
    s = rss_growth(list(zip(t, saw, strict=True)), warmup_s=30.0)
    assert s["growth_mb"] == 0 and s["max_mb"] == 220.0 and abs(s["slope_mb_per_min"]) < 1
    assert rss_growth([(1.0, 100.0), (2.0, 101.0)], warmup_s=30.0) is None
    assert rss_growth([(40.0, 100.0)], warmup_s=30.0)["slope_mb_per_min"] == 0


def test_verdicts_met_and_not_met() -> None:
    good = {"capture": {"growth_mb": 3.0}, "track": {"growth_mb": 12.5}, "gone": None}
    goals, lines = verdicts(p95_drift([100.0, 101.0, 99.0, 104.0, 103.0, 105.0]), good, 0)
    assert goals["p95_drift"]["met"] and goals["rss_growth"]["met"] and goals["restarts"]["met"]
    assert lines[0].startswith("p95 drift ≤ 10 %: met (+4.0 %, median of the last 3")
    assert lines[1] == "RSS growth ≤ 50 MB per process: met (worst: track, +12.5 MB)"
    assert lines[2] == "restarts = 0: met (0)"
    leak = {"capture": {"growth_mb": 3.0}, "generator": {"growth_mb": 57.0}}
    goals, lines = verdicts(p95_drift(list(np.linspace(100, 120, 9))), leak, 1)
    assert not any(g["met"] for g in goals.values())
    assert lines[0].startswith("p95 drift ≤ 10 %: not met (+14.6 %")
    assert lines[1] == "RSS growth ≤ 50 MB per process: not met (worst: generator, +57.0 MB)"
    assert lines[2] == "restarts = 0: not met (1)"
    goals, lines = verdicts(p95_drift([100.0, float("nan")]), {}, 0)
    assert not goals["p95_drift"]["met"] and "no output frames" in lines[0]
    assert "not met (no RSS samples)" in lines[1]
    assert "not measured" in verdicts(None, good, 0)[1][0]


def test_recorder_moves_samples_before_an_edge() -> None:
    class Timeline:
        samples = {"skeleton": [(2.0 + i / 10, 100.0 + i) for i in range(30)], "boxes": []}

    rec = Recorder(Timeline(), origin_s=2.0)  # the first output arrived 2 s after t0
    rec.take(1.0)  # the first second: 10 frames
    assert len(Timeline.samples["skeleton"]) == 20
    t, ms = rec.arrays("skeleton")
    assert t == pytest.approx(np.arange(10) / 10, abs=1e-5) and list(ms) == list(range(100, 110))
    rec.take()
    assert not Timeline.samples["skeleton"] and rec.arrays("skeleton")[0].size == 30
    assert rec.arrays("boxes")[0].size == 0


def test_flags_defaults_help_and_errors(capsys: pytest.CaptureFixture[str],
                                        tmp_path: Path) -> None:
    p = _parser()
    a = p.parse_args([])
    assert (a.minutes, a.warmup_s, a.bucket_s, a.rate_mult) == (10.0, 30.0, 60.0, 1.0)
    assert a.json == "bench-soak.json" and a.seconds is None and a.source == "synthetic"
    assert all(act.help for act in p._actions), "every flag has help"
    assert not any("--overload" in act.option_strings for act in p._actions)
    out = str(tmp_path / "x.json")
    for flags, said in ((["--seconds", "5"], "--minutes"),
                        (["--minutes", "1", "--warmup-s", "30"], "fewer than 2 after"),
                        (["--bucket-s", "0"], "--bucket-s 0"),
                        (["--rate-mult", "2", "--source", "webcam"], "--rate-mult"),
                        (["--warmup-s", "-1"], "--warmup-s")):
        assert soak.run(p.parse_args([*flags, "--json", out])) == 2
        assert said in capsys.readouterr().err
    assert not Path(out).exists()


def test_short_soak_of_the_live_graph(tmp_path: Path) -> None:
    # 6 s in 2 s buckets at twice the scene's rate, small frames (start-up: a few seconds)
    out = tmp_path / "soak.json"
    args = _parser().parse_args(["--minutes", "0.1", "--warmup-s", "2", "--bucket-s", "2",
                                 "--rss-every-s", "1", "--rate-mult", "2", "--width", "320",
                                 "--height", "240", "--quiet", "--json", str(out)])
    assert soak.run(args) == 0
    r = json.loads(out.read_text())
    assert r["benchmark"] == "soak" and r["label"] == "soak x2" and r["rate_mult"] == 2
    assert r["source"]["fps"] == 60.0 and "timeline" not in r
    b = r["buckets"]
    assert [x["index"] for x in b] == [0, 1, 2] and [x["warm"] for x in b] == [False, True, True]
    assert all(x["n"] > 0 and x["input_fps"] > 0 for x in b), b
    assert sum(x["drops"] for x in b) <= dropped_frames(r)  # buckets start at the 1st output
    assert r["p95_drift"]["k"] == 1 and r["p95_drift"]["verdict_uses"] == "robust"
    assert all("load_1min" in x for x in b)
    for name in ("capture", "track", "supervisor"):
        rss = r["rss"][name]
        assert rss["n"] >= 3 and rss["first_mb"] > 10, (name, rss)
        assert rss["max_mb"] >= max(rss["first_mb"], rss["last_mb"])
        assert len(r["rss_series"][name]) >= rss["n"]
    assert r["restarts"] == [] and r["goals"]["restarts"]["met"] and r["failed"] == ""
    assert [line.split(":")[0] for line in r["verdicts"]] == [
        "p95 drift ≤ 10 %", "RSS growth ≤ 50 MB per process", "restarts = 0"]
    img = cv2.imread(r["png"])
    assert img is not None and img.shape[0] == 800 and img.std() > 10  # two panels, drawn


def test_monitor_keeps_an_rss_series() -> None:
    import os
    import subprocess
    import sys
    import time

    from bench.monitor import ProcMonitor, read_rss_mb

    mon = ProcMonitor(lambda: {"me": os.getpid()}, period_s=0.05, rss_every_s=0.1).start()
    time.sleep(0.45)
    mon.stop()
    series = mon.rss["me"]
    assert 3 <= len(series) <= 6  # every 0.1 s (not every 0.05 s tick)
    assert all(b[0] - a[0] > 0.07 for a, b in zip(series, series[1:], strict=False))
    assert all(mb > 10 for _, mb in series)  # this interpreter holds numpy
    off = ProcMonitor(lambda: {"me": os.getpid()}, period_s=0.05).start()
    time.sleep(0.1)
    off.stop()
    assert not off.rss and off.procs["me"].peak_rss_mb > 10  # off by default
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert read_rss_mb(p.pid) is None
