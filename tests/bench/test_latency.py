"""``dancingbox bench latency``: short runs of the real live graph write the documented JSON
and the PNG; the overload mode counts its drops. No timing is asserted."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import pytest

from bench.latency import dropped_frames
from rt.cli import main
from rt.stages.generator_stage import availability

SUMMARY_KEYS = {"p50", "p95", "p99", "max", "n"}


def _run(tmp_path: Path, *extra: str, seconds: float = 4.0) -> dict:
    out = tmp_path / "lat.json"
    code = main(["bench", "latency", "--seconds", str(seconds), "--quiet", "--json", str(out),
                 *extra])
    assert code == 0
    assert out.with_suffix(".png").is_file()
    return json.loads(out.read_text())


def test_latency_report_schema_and_png(tmp_path: Path) -> None:
    r = _run(tmp_path, "--label", "tiny", "--width", "320", "--height", "240")
    headline = "skeleton" if availability() is None else "boxes"
    assert r["benchmark"] == "latency" and r["label"] == "tiny" and r["headline"] == headline
    assert set(r["glass_to_boxes_cam_ms"]) == SUMMARY_KEYS
    assert r["glass_to_boxes_cam_ms"]["n"] > 0, "the graph produced no boxes"
    assert r["startup_s"] is not None and r["startup_s"] > 0
    if headline == "skeleton":
        g = r["glass_to_skeleton_ms"]
        assert set(g) == SUMMARY_KEYS
        assert r["processes"]["generator"]["processes"] == 1
        # the generator ran: skeleton frames came out, or (on a starved CPU) it refused box
        # frames older than its age limit, and said so
        assert g["n"] > 0 or r["drops"]["generator"].get("dropped_stale", 0) > 0
        if g["n"]:
            assert g["p50"] <= g["p95"] <= g["p99"] <= g["max"]
            assert "generator" in r["stages_ms"]
    else:
        assert r["glass_to_skeleton_ms"] is None and r["skeleton_unavailable"]
    for name in ("capture", "track"):
        assert set(r["stages_ms"][name]) == SUMMARY_KEYS
        p = r["processes"][name]
        assert p["cpu_s"] > 0 and p["peak_rss_mb"] > 10 and p["processes"] == 1
    assert r["fps"]["input"] > 0 and r["fps"]["source"] >= r["fps"]["input"] * 0.5
    assert r["source"]["width"] == 320 and r["provider"] == "auto"
    assert r["onnxruntime_providers"][-1] == "CPUExecutionProvider"
    assert len(r["timeline"]) == r[f"glass_to_{headline}_ms"]["n"]
    img = cv2.imread(r["png"])
    assert img is not None and img.shape[1] >= 1000  # histogram + over-time panels
    assert img.std() > 10  # something was drawn


def test_overload_counts_drops(tmp_path: Path) -> None:
    # --overload's own 1280x720 takes long to set up on a busy machine; a small frame at 240 fps
    # overloads any machine's track stage just as surely (explicit flags override --overload's)
    r = _run(tmp_path, "--overload", "--width", "320", "--height", "240", "--fps", "240")
    assert r["label"] == "overload"
    assert (r["source"]["width"], r["source"]["height"], r["source"]["fps"]) == (320, 240, 240.0)
    assert r["glass_to_boxes_cam_ms"]["n"] > 0
    # faster than the track stage takes frames: they are dropped (newest wins), and counted
    assert dropped_frames(r) > 0
    assert r["drops"]["track"].get("dropped", 0) + r["drops"]["capture"].get(
        "source_dropped", 0) > 0


def test_bad_source_settings_fail_clearly(capsys: pytest.CaptureFixture[str],
                                          tmp_path: Path) -> None:
    assert main(["bench", "latency", "--overload", "--source", "webcam",
                 "--json", str(tmp_path / "x.json")]) == 2
    assert "--overload" in capsys.readouterr().err
    assert main(["bench", "latency", "--source", "file", "--path", str(tmp_path / "none.mp4"),
                 "--json", str(tmp_path / "x.json")]) == 2
    assert "--clicks" in capsys.readouterr().err
    import onnxruntime as ort

    if "CUDAExecutionProvider" not in ort.get_available_providers():  # no GPU needed
        for cmd in ("latency", "offline"):
            assert main(["bench", cmd, "--provider", "cuda", "--json",
                         str(tmp_path / "x.json")]) == 2
            assert "no CUDAExecutionProvider" in capsys.readouterr().err
    assert not (tmp_path / "x.json").exists()


def test_side_by_side_runs_normal_then_overload(tmp_path: Path) -> None:
    out = tmp_path / "sbs.json"
    assert main(["bench", "latency", "--side-by-side", "--seconds", "3", "--quiet",
                 "--width", "320", "--height", "240", "--json", str(out)]) == 0
    doc = json.loads(out.read_text())
    assert doc["benchmark"] == "latency_side_by_side" and Path(doc["png"]).is_file()
    assert doc["normal"]["label"] == "normal" and doc["overload"]["label"] == "overload"
    assert doc["normal"]["source"].get("fps", 30.0) == 30.0
    assert doc["overload"]["source"]["fps"] == 60.0
    assert set(doc["ratio"]) == {"p50", "p95", "p99", "goal_p95", "met"}


def test_side_by_side_ratio() -> None:
    from bench.latency import side_by_side_ratio

    def rep(p95: float, n: int = 10) -> dict:
        return {"headline": "skeleton",
                "glass_to_skeleton_ms": {"p50": p95 / 2, "p95": p95, "p99": p95, "n": n}}

    r = side_by_side_ratio(rep(100.0), rep(120.0))
    assert r["p95"] == 1.2 and r["p50"] == 1.2 and r["met"] is True
    assert side_by_side_ratio(rep(100.0), rep(130.0))["met"] is False
    none = side_by_side_ratio(rep(100.0), rep(float("nan"), n=0))
    assert none["p95"] is None and none["met"] is False
