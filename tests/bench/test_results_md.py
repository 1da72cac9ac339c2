"""The RESULTS.md writer and the comparison figure, from small made-up benchmark documents
(the benchmarks themselves are exercised by the other tests here)."""

from __future__ import annotations

from pathlib import Path

import cv2

from bench.make_results import latency_compare
from bench.results_md import write_results


def _latency(label: str, p95: float, png: Path, n: int = 40) -> dict:
    summary = {"p50": p95 * 0.8, "p95": p95, "p99": p95 * 1.1, "max": p95 * 1.2, "n": n}
    return {"label": label, "headline": "skeleton", "glass_to_skeleton_ms": summary,
            "source": {"source": "synthetic", "width": 640, "height": 480, "fps": 30.0},
            "fps": {"input": 30.0, "source": 30.0, "skeleton": 20.0},
            "drops": {"track": {"dropped": 7}, "capture": {}, "generator": {}},
            "stages_ms": {"track": summary, "generator": summary},
            "process_ms": {"track": summary, "generator": {**summary, "p50": 0.1, "p95": 0.2}},
            "steps_ms": {"generator": {"window": {**summary, "p50": 15.0, "p95": 20.0}}},
            "queue_ms": {"track": {**summary, "p50": 12.0, "p95": 30.0}},
            "processes": {"track": {"cpu_percent": 80.0, "peak_rss_mb": 150.0},
                          "capture": {"cpu_percent": 40.0, "peak_rss_mb": 400.0},
                          "supervisor": {"cpu_percent": 2.0, "peak_rss_mb": 400.0}},
            "png": str(png), "onnxruntime_providers": ["CPUExecutionProvider"],
            "timeline": [[i / 20, p95 * (0.7 + 0.3 * (i % 5) / 4)] for i in range(n)],
            "timeline_boxes": [[i / 20, 50.0] for i in range(n)]}


def test_results_markdown_and_comparison_figure(tmp_path: Path) -> None:
    figs = tmp_path / "figures"
    runs = [_latency("normal", 90.0, figs / "latency_normal.png"),
            _latency("overload", 99.0, figs / "latency_overload.png"),
            _latency("rate2x", 130.0, figs / "latency_rate2x.png", n=0)]
    runs[2]["timeline"] = []
    compare = latency_compare(figs, runs)
    img = cv2.imread(str(compare))
    assert img is not None and img.shape[0] == 3 * 430  # one panel row per run
    offline = {"wall_s": 8.0, "clip_s": 10.0, "frames": 300, "ratio_to_realtime": 0.8,
               "speedup_vs_paper": 20.0,
               "paper": {"wall_s": 160.0, "clip_s": 10.0, "hardware": "RTX 4090",
                         "ratio_to_realtime": 16.0}}
    ctx = {"machine": {"cpu": "Test CPU", "cores": 2, "python": "3.11", "memory_gib": 8,
                       "load_average_1min": 1.5},
           "busy_share": 0.9, "own_share": 0.4, "wall_s": 100.0, "date": "today",
           "provider": "auto", "seconds": 30.0}
    log = [{"command": "dancingbox bench latency --label normal", "exit": 0, "wall_s": 35.0}]
    md = write_results(tmp_path / "RESULTS.md", figs, runs, offline, None, "skipped (test)",
                       compare, log, ctx).read_text()
    assert "| glass-to-skeleton p95 <= 100 ms at 30 fps (moonshot <= 66) | 90 ms | met |" in md
    assert "| a 10 s clip offline in <= 10 s | 8.0 s for 10 s | met |" in md
    # overload x1.10 is flat, rate2x has no output: the goal is not met
    assert "overload x1.10" in md and "rate2x no output" in md and "| not met |" in md
    assert "](figures/latency_compare.png)" in md and "](figures/latency_normal.png)" in md
    assert "These figures are pessimistic" in md  # others used 50 % of the CPU
    # the source's own CPU beside each run (the synthetic renderer shares the cores), and
    # each stage's queue apart from its processing
    assert "| source's CPU % of a core | vs normal p95 |" in md and "| 40 | x1.10 |" in md
    assert "| track | 72.0 / 90.0 | 12.0 / 30.0 | 72.0 / 90.0 | 80 | 150 |" in md
    assert "| generator | 72.0 / 90.0 | - / - | 15.0 / 20.0 | - | - |" in md  # its window
    assert "Not measured in this run: skipped (test)." in md
    assert "dancingbox bench latency --label normal    # 35 s, exit 0" in md
    assert "| RTX 4090 | 10 s | 160 s | 16 |" in md


def test_latency_table_names_the_frames_the_rate_cap_left_out(tmp_path: Path) -> None:
    from bench.results_md import latency_table

    run = _latency("overload", 100.0, tmp_path / "o.png")
    run["drops"]["capture"] = {"source_dropped": 2, "source_limited": 600}
    row = latency_table([run])[-1]
    assert "| 7 / 2 (+600 capped) / 0 |" in row
    assert "(+" not in latency_table([_latency("normal", 100.0, tmp_path / "n.png")])[-1]
