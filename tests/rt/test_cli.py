"""The three commands end to end: demo (live graph, scripted), process (offline), live errors."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from rt.cli import COMMANDS, main
from rt.stages.generator_stage import availability

ROOT = Path(__file__).resolve().parents[2]
HAVE_GENERATOR = availability() is None


def dancingbox(*args: str, timeout: float = 90) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-c", "import sys; from rt.cli import main; "
                           "sys.exit(main(sys.argv[1:]))", *args], cwd=ROOT,
                          capture_output=True, text=True, timeout=timeout)


def test_commands_are_wired() -> None:
    mods = {c.words: c.module for c in COMMANDS}
    assert mods[("demo",)] == "rt.demo" and mods[("live",)] == "rt.live"
    assert mods[("process",)] == "rt.process"


@pytest.fixture(scope="module")
def demo_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("demo")
    r = dancingbox("demo", "--seconds", "5", "--out", str(out), "--json", str(out / "r.json"),
                   "--quiet")
    return r, out


def test_demo_prints_the_latency_summary_and_writes_its_outputs(demo_run) -> None:
    r, out = demo_run
    assert r.returncode == 0, r.stderr[-3000:]
    line = "glass-to-skeleton ms: p50" if HAVE_GENERATOR else "glass-to-boxes ms: p50"
    assert line in r.stdout
    if not HAVE_GENERATOR:
        assert "glass-to-skeleton latency: unavailable (no generator model" in r.stdout
        assert "BVH: not written" in r.stdout
    rep = json.loads((out / "r.json").read_text())
    key = "glass_to_skeleton_ms" if HAVE_GENERATOR else "glass_to_boxes_ms"
    # counts, not rates: a loaded machine makes fewer frames in 3 s, never none
    assert set(rep[key]) >= {"p50", "p95", "p99", "max"} and rep[key]["n"] >= 2
    assert rep["fps"]["boxes"] > 0 and "drops" in rep and "stages_ms" in rep
    # where the track stage's time goes: its steps, and wall against CPU per message
    steps = rep["steps_ms"]["track"]
    assert {"segment", "boxes", "window", "total"} <= set(steps) and steps["total"]["n"] >= 2
    assert rep["cpu_ms"]["track"]["n"] == rep["proc_ms"]["track"]["n"]
    # ...and how long each frame waited for it (from the capture stage's publication): part
    # of the track stage's latency, never more of it than the latency itself
    assert rep["wait_ms"]["track"]["n"] == rep["proc_ms"]["track"]["n"]
    assert 0 <= rep["wait_ms"]["track"]["p50"] <= rep["stages_ms"]["track"]["p50"]
    assert "track steps ms (p50/p95): track " in r.stdout
    assert rep["outputs"]["preview_frames"] >= 2
    import cv2

    cap = cv2.VideoCapture(str(out / "preview.mp4"))
    assert cap.read()[0]
    boxes = np.load(out / "boxes.npz")
    assert boxes["corners"].shape[1:] == (6, 8, 3) and len(boxes["t_s"]) >= 2
    assert abs(np.median(np.diff(boxes["t_s"])) - 0.05) < 1e-3  # the 20 fps grid


def test_process_replays_the_demo_recording(demo_run, tmp_path) -> None:
    r, out = demo_run
    [rec] = list((out / "recordings").iterdir())
    res = dancingbox("process", str(rec), "--out", str(tmp_path), "--json",
                     str(tmp_path / "p.json"))
    assert res.returncode == 0, res.stderr[-3000:]
    rep = json.loads((tmp_path / "p.json").read_text())
    assert rep["frames"] > 20 and rep["fps"] > 0
    assert rep["outputs"]["box_frames"] > 10 and (tmp_path / "preview.mp4").exists()
    assert set(rep["proc_ms"]) >= {"track", "box"}


def test_process_a_video_file_with_clicks(tmp_path) -> None:
    import cv2

    from rt.demo import scripted_clicks
    from rt.sources import synthetic_scene

    scene = synthetic_scene({"source": "synthetic"})
    path = tmp_path / "clip.mp4"
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), 30, (640, 480))
    for i in range(24):
        vw.write(scene.render(i).image)
    vw.release()
    clicks = scripted_clicks(scene)
    code = main(["process", str(path), "--clicks", clicks, "--out", str(tmp_path / "o"),
                 "--json", str(tmp_path / "o.json")])
    assert code == 0
    rep = json.loads((tmp_path / "o.json").read_text())
    assert rep["frames"] == 24
    boxes = np.load(tmp_path / "o" / "boxes.npz")
    # 24 frames at 30 fps span 0.767 s: 16 instants on the 20 fps grid
    assert len(boxes["t_s"]) == 16 and boxes["valid"].any()
    assert list(boxes["part_names"]) == list(scene.part_names)
    assert (tmp_path / "o" / "skeleton.bvh").exists() == HAVE_GENERATOR


def test_process_errors_are_clear(tmp_path, capsys) -> None:
    assert main(["process", str(tmp_path / "nope.mp4")]) == 2
    assert "does not exist" in capsys.readouterr().err
    (tmp_path / "v.mp4").write_bytes(b"")
    assert main(["process", str(tmp_path / "v.mp4")]) == 2
    assert "no clicks" in capsys.readouterr().err
    assert main(["process", str(tmp_path / "v.mp4"), "--clicks", "head"]) == 2
    assert "head" in capsys.readouterr().err
    assert main(["process", str(tmp_path / "v.mp4"), "--clicks", "head:1,1"]) == 2
    assert "v.mp4: the file is empty (0 bytes)" in capsys.readouterr().err


def test_live_refuses_what_it_cannot_open(capsys) -> None:
    assert main(["live", "--source", "webrtc"]) == 2
    assert "web" in capsys.readouterr().err
    assert main(["live", "--source", "file", "--path", "/nonexistent.mp4"]) == 2
    assert "does not exist" in capsys.readouterr().err
    assert main(["live", "--source", "file"]) == 2
    assert "--path" in capsys.readouterr().err
    assert main(["live", "--clicks", "bad", "--seconds", "1"]) == 2


def test_live_refuses_a_public_control_endpoint_without_allow_remote(capsys) -> None:
    assert main(["live", "--control", "tcp://0.0.0.0:5999", "--seconds", "1", "--quiet"]) == 2
    assert "refusing to bind tcp://0.0.0.0:5999" in capsys.readouterr().err


def test_a_missing_extra_is_one_line_and_status_2(monkeypatch, capsys) -> None:
    """The plain install (no extras): a command needing torch says so in one line (#18)."""
    import argparse

    import rt.cli as cli

    def needs_torch(_args: argparse.Namespace) -> int:
        raise ModuleNotFoundError("No module named 'torch'", name="torch")

    def parser(_argv):  # noqa: ANN001, ANN202
        p = argparse.ArgumentParser()
        p.set_defaults(func=needs_torch, command="train")
        return p

    monkeypatch.setattr(cli, "build_parser", parser)
    assert cli.main([]) == 2
    err = capsys.readouterr().err.strip().splitlines()
    assert err == ["dancingbox train: needs torch, which the plain install leaves out: "
                   "pip install -e '.[train]'"]

    def needs_other(_args: argparse.Namespace) -> int:
        raise ModuleNotFoundError("No module named 'nosuchmodule'", name="nosuchmodule")

    monkeypatch.setattr(cli, "build_parser", lambda _a: _with(needs_other))
    with pytest.raises(ModuleNotFoundError):  # a real bug is not hidden behind the message
        cli.main([])


def _with(func):  # noqa: ANN001, ANN202
    import argparse

    p = argparse.ArgumentParser()
    p.set_defaults(func=func, command="demo")
    return p


def test_commands_get_their_flags_only(monkeypatch) -> None:
    """``func`` is not left in the namespace (commands write ``vars(args)`` as JSON)."""
    import argparse

    import rt.cli as cli

    seen = {}

    def run(args: argparse.Namespace) -> int:
        seen.update(vars(args))
        return 0

    monkeypatch.setattr(cli, "build_parser", lambda _a: _with(run))
    assert cli.main([]) == 0
    assert "func" not in seen and json.dumps(seen)
