"""bench demo-motion: the jerk of a BVH file, in metres whatever unit it was written in."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from bench.demo_motion import bvh_jerk, main
from models.bvh import write_bvh
from models.metrics import jitter
from models.skeleton import CANONICAL, NUM_JOINTS


def _motion(t: int = 60, fps: float = 20.0) -> tuple[np.ndarray, np.ndarray]:
    """Rest pose carried along x by 0.1 sin(2 pi f): jerk 0.1 (2 pi f)^3 |cos| per joint."""
    s = np.arange(t) / fps
    root = np.stack([0.1 * np.sin(2 * np.pi * s), np.full(t, 0.9), np.zeros(t)], -1)
    return np.tile(np.eye(3), (t, NUM_JOINTS, 1, 1)), root


@pytest.mark.parametrize("units", ["cm", "m"])
def test_jerk_of_a_bvh_is_the_motions_in_metres(tmp_path: Path, units: str) -> None:
    rot, root = _motion()
    path = tmp_path / "take.bvh"
    write_bvh(path, rot, root, 20.0, units=units)
    got = bvh_jerk(path)
    want = jitter(CANONICAL.fk(rot, root)[0], 20.0)
    assert got["frames"] == 60 and got["fps"] == pytest.approx(20.0)
    assert got["jerk_m_s3"] == pytest.approx(want, rel=1e-3)
    assert 1.0 < want < 0.1 * (2 * np.pi) ** 3  # a moving take, below the sine's peak jerk


def test_the_command_measures_given_files_and_writes_json(tmp_path: Path,
                                                         capsys: pytest.CaptureFixture) -> None:
    rot, root = _motion()
    write_bvh(tmp_path / "a.bvh", rot, root, 20.0)
    assert main(["--bvh", str(tmp_path / "a.bvh"), "--json", str(tmp_path / "o.json")]) == 0
    assert "mean joint jerk" in capsys.readouterr().out
    assert (tmp_path / "o.json").read_text().count("jerk_m_s3") == 1
