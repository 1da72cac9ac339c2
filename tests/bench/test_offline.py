"""``dancingbox bench offline`` on a short rendered clip: the clip goes end to end (boxes and,
with a generator model, the BVH) and the report relates wall time to real time and to the
paper's figure. No timing is asserted."""

from __future__ import annotations

import json
from pathlib import Path

from rt.cli import main
from rt.stages.generator_stage import availability


def test_offline_end_to_end(tmp_path: Path) -> None:
    out = tmp_path / "off.json"
    code = main(["bench", "offline", "--seconds", "1.5", "--width", "320", "--height", "240",
                 "--out", str(tmp_path / "run"), "--json", str(out)])
    assert code == 0
    r = json.loads(out.read_text())
    assert r["benchmark"] == "offline" and r["frames"] == 45
    assert abs(r["clip_s"] - 1.5) < 0.05
    assert r["wall_s"] > 0 and abs(r["ratio_to_realtime"] - r["wall_s"] / r["clip_s"]) < 0.01
    assert r["paper"]["wall_s"] == 160.0 and "RTX 4090" in r["paper"]["hardware"]
    assert r["outputs"]["camera_rate_box_frames"] == 45 and r["outputs"]["box_frames"] > 20
    assert Path(r["outputs"]["boxes_npz"]).is_file()
    assert set(r["stages_process_ms"]) >= {"track", "box"}
    if availability() is None:
        assert r["generator"] == "ok" and Path(r["outputs"]["bvh"]).is_file()
        assert r["outputs"]["skeleton_frames"] == r["outputs"]["box_frames"]
    assert r["machine"]["cores"] >= 1


def test_offline_video_needs_clicks(tmp_path: Path) -> None:
    video = tmp_path / "v.mp4"
    video.write_bytes(b"")
    assert main(["bench", "offline", "--video", str(video), "--out", str(tmp_path),
                 "--json", str(tmp_path / "o.json")]) == 2
    assert not (tmp_path / "o.json").exists()
