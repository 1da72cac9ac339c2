"""`dancingbox data build` / `data show` end to end on a tiny archive the test writes."""

from __future__ import annotations

import argparse
import json
from pathlib import Path

import numpy as np
import pytest

from distill import data_build, data_show
from distill.dataset import load_dataset
from models.skeleton import CANONICAL, FOOT_JOINTS, JOINT_NAMES
from rt.cli import main
from tests.distill.fixtures import (
    TEST_NAMES,
    TEST_SKELETON,
    bvh_text,
    canonical_motion,
    deepmimic_json,
    write_archive,
)


def _source(tmp_path: Path, manifest: bool) -> Path:
    src = tmp_path / ("src_m" if manifest else "src")
    src.mkdir()
    files = {}
    for i in range(3):
        loc, root = canonical_motion(t=31 + 10 * i, seed=i)
        files[f"testrig/take_{i}.bvh"] = bvh_text(TEST_SKELETON, loc, root, fps=30.0).encode()
    files["deepmimic/humanoid3d_hop.txt"] = deepmimic_json(t=20)[0].encode()
    files["testrig/LICENSE"] = b"CC0"
    write_archive(src / "clips.tar.xz", files)
    if manifest:
        rows = ["path,source,license,format,joints,fps,frames,seconds,text,split"]
        for i in range(3):
            rows.append(f"testrig/take_{i}.bvh,testrig,CC0,bvh,22,30,0,0,\"wave, happy\","
                        f"{'val' if i == 2 else 'train'}")
        rows.append("deepmimic/humanoid3d_hop.txt,deepmimic,MIT,deepmimic_json,15,30,0,0,hop,"
                    "train")
        rows.append("testrig/missing.bvh,testrig,CC0,bvh,22,30,0,0,gone,train")
        (src / "MANIFEST.csv").write_text("\r\n".join(rows) + "\r\n")
    jm = {"name": "testrig", "correction": "rest", "licence": "CC0",
          "points": dict(zip(JOINT_NAMES, TEST_NAMES, strict=True))}
    (tmp_path / "testrig.json").write_text(json.dumps(jm))
    return src


def test_build_with_manifest_mirror_and_show(tmp_path: Path, capsys) -> None:
    src = _source(tmp_path, manifest=True)
    out, js = tmp_path / "ds", tmp_path / "build.json"
    rc = main(["data", "build", "--source", str(src), "--out", str(out), "--json", str(js),
               "--mirror", "--workers", "1", "--no-progress",
               "--joint-map", str(tmp_path / "testrig.json")])
    text = capsys.readouterr()
    assert rc == 0, text.err
    assert "testrig" in text.out and "build time" in text.out and "retarget testrig" in text.out
    assert "1 manifest clips not found" in text.err
    summary = json.loads(js.read_text())
    assert summary["table"]["testrig"]["train"]["clips"] == 4  # 2 takes + their mirrors
    assert summary["table"]["testrig"]["val"]["clips"] == 2
    assert summary["hours"]["deepmimic"]["train"] > 0
    assert set(summary["retarget_err_cm"]) == {"testrig", "deepmimic"}
    assert 0 < summary["retarget_err_cm"]["testrig"]["mean"] < 10
    train, val = load_dataset(out, "train"), load_dataset(out, "val")
    assert len(train) == 6 and len(val) == 2
    assert {c["name"] for c in val.clips} == {"take_2", "take_2_mirrored"}
    meta = train.clips[train.find("take_0")]
    assert meta["text"] == "wave, happy" and meta["licence"] == "CC0" and meta["fps"] == 20.0
    assert meta["frames"] == 20 and not meta["mirrored"]  # 31 frames at 30 fps = 1.0 s
    c = train.clip("take_0")
    assert c.quat.shape == (20, 22, 4) and c.quat.dtype == np.float32
    assert c.rotations.shape == (20, 22, 3, 3) and c.positions.shape == (20, 22, 3)
    np.testing.assert_allclose(c.positions, CANONICAL.fk(c.rotations, c.root)[0])
    assert c.positions[:, list(FOOT_JOINTS), 1].min() == pytest.approx(0, abs=1e-5)
    m = train.clip("take_0_mirrored")
    np.testing.assert_allclose(m.positions[:, 0], c.positions[:, 0] * [-1, 1, 1], atol=1e-5)
    assert train.num_frames == int(train.index[:, 1].sum())

    prefix = tmp_path / "figs" / "take0"
    rc = main(["data", "show", "take_0", "--data", str(out), "--boxes", "1", "4", "6",
               "--out", str(prefix), "--columns", "3"])
    assert rc == 0
    import cv2

    strip = cv2.imread(f"{prefix}_strip.png")
    assert strip is not None and strip.shape[0] > 3 * 300 and strip.shape[1] == 3 * 240
    cap = cv2.VideoCapture(f"{prefix}.mp4")
    assert cap.isOpened() and int(cap.get(cv2.CAP_PROP_FRAME_COUNT)) == 20
    cap.release()
    assert main(["data", "show", "nope", "--data", str(out)]) == 1


def test_build_without_manifest_is_deterministic_across_workers(tmp_path: Path) -> None:
    src = _source(tmp_path, manifest=False)
    jm = ["--joint-map", str(tmp_path / "testrig.json"), "--no-progress"]
    assert main(["data", "build", "--source", str(src), "--out", str(tmp_path / "a"),
                 "--workers", "1", *jm]) == 0
    assert main(["data", "build", "--source", str(src / "clips.tar.xz"), "--out",
                 str(tmp_path / "b"), "--workers", "2", *jm]) == 0
    for split in ("train", "val"):
        a, b = load_dataset(tmp_path / "a", split), load_dataset(tmp_path / "b", split)
        assert a.clips == b.clips
        np.testing.assert_array_equal(np.asarray(a.quat), np.asarray(b.quat))
        np.testing.assert_array_equal(np.asarray(a.root), np.asarray(b.root))
    every = load_dataset(tmp_path / "a", "train").clips + load_dataset(tmp_path / "a",
                                                                        "val").clips
    assert len(every) == 4
    hop = next(c for c in every if c["name"] == "humanoid3d_hop")
    assert hop["text"] == "hop" and hop["licence"] == "MIT" and hop["source"] == "deepmimic"


def test_unknown_rig_is_reported_and_build_continues(tmp_path: Path, capsys) -> None:
    src = _source(tmp_path, manifest=False)
    rc = main(["data", "build", "--source", str(src), "--out", str(tmp_path / "o"),
               "--workers", "1", "--no-progress"])
    err = capsys.readouterr().err
    assert rc == 0 and "no joint map fits" in err and "take_0.bvh" in err
    assert len(load_dataset(tmp_path / "o", "train")) + len(load_dataset(tmp_path / "o",
                                                                          "val")) == 1


def test_every_flag_has_help() -> None:
    for mod in (data_build, data_show):
        p = argparse.ArgumentParser()
        mod.add_arguments(p)
        for a in p._actions:
            if a.dest != "help":
                assert a.help, (mod.__name__, a.dest)


def test_groupings_figure(tmp_path: Path) -> None:
    assert main(["data", "show", "--groupings", str(tmp_path / "g.png")]) == 0
    import cv2

    img = cv2.imread(str(tmp_path / "g.png"))
    assert img is not None and img.shape[0] >= 3 * 300
