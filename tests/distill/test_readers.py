"""Readers: BVH of any hierarchy (cm, other channel order), DeepMimic JSON, archives, folders."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from distill.readers import (
    DEEPMIMIC_SKELETON,
    RawClip,
    ReadError,
    iter_raw_clips,
    read_clip,
    read_deepmimic,
)
from models import geometry as g
from tests.distill.fixtures import (
    TEST_SKELETON,
    bvh_text,
    canonical_motion,
    deepmimic_json,
    write_archive,
)


def test_bvh_test_skeleton_positions_in_cm() -> None:
    loc, root = canonical_motion(t=8)
    text = bvh_text(TEST_SKELETON, loc, root, fps=30.0, order="YXZ")
    assert "Yrotation Xrotation Zrotation" in text and "J_LeftKnee" in text
    m = read_clip(RawClip("rig/take.bvh", text.encode()))
    assert m.num_frames == 8 and np.allclose(np.diff(m.times), 1 / 30, atol=1e-6)
    pos, _ = m.fk()
    want = TEST_SKELETON.fk(loc, root)[0] * 100.0  # the file is in centimetres
    idx = [m.skeleton.index(n) for n in TEST_SKELETON.names]
    np.testing.assert_allclose(pos[:, idx], want, atol=1e-3)
    ends = [n for n in m.skeleton.names if n.endswith("_end")]
    assert sorted(ends) == sorted(f"{TEST_SKELETON.names[j]}_end" for j in (10, 11, 15, 20, 21))


def test_deepmimic_reader_rotations_and_times() -> None:
    text, dur = deepmimic_json(t=6)
    m = read_deepmimic(text, "dm.txt")
    assert m.skeleton is DEEPMIMIC_SKELETON and m.num_frames == 6
    np.testing.assert_allclose(m.times, np.concatenate([[0], np.cumsum(dur[:-1])]))
    import json

    row = np.array(json.loads(text)["Frames"][2])
    np.testing.assert_allclose(m.root_translation[2], row[1:4])
    np.testing.assert_allclose(m.local_rot[2, 0], g.quat_to_matrix(row[4:8]), atol=1e-12)
    knee = g.axis_angle_to_matrix(np.array([0.0, 0.0, row[20]]))  # right knee: revolute, +Z
    np.testing.assert_allclose(m.local_rot[2, 4], knee, atol=1e-12)
    np.testing.assert_allclose(m.local_rot[:, 8], np.eye(3)[None].repeat(6, 0))  # fixed wrist
    # negative knee angles bend the shin backwards: the humanoid faces +X
    pos, _ = m.fk()
    shin = pos[:, 5] - pos[:, 4]
    thigh_frame = m.fk()[1][:, 3]
    assert np.all(np.einsum("tji,tj->ti", thigh_frame, shin)[:, 0] < 0)


@pytest.mark.parametrize("bad", ['{"Frames": [[0.1, 1, 2]]}', "not json", '{"Loop": "wrap"}'])
def test_deepmimic_reader_rejects_bad_input(bad: str) -> None:
    with pytest.raises(ReadError, match="dm.txt"):
        read_deepmimic(bad, "dm.txt")


def test_archive_and_folder_stream_the_same_clips(tmp_path: Path) -> None:
    loc, root = canonical_motion(t=5)
    files = {
        "rig/README.md": b"# not a clip",
        "rig/data/a.bvh": bvh_text(TEST_SKELETON, loc, root).encode(),
        "rig/data/a.json": b'{"content": 6, "style": 11}',  # Bandai-style sidecar: skipped
        "dm/humanoid3d_test.txt": deepmimic_json(t=4)[0].encode(),
    }
    write_archive(tmp_path / "clips.tar.xz", files)
    got = [(c.path, c.data) for c in iter_raw_clips(tmp_path)]
    assert [p for p, _ in got] == ["rig/data/a.bvh", "dm/humanoid3d_test.txt"]
    assert got[0][1] == files["rig/data/a.bvh"]
    folder = tmp_path / "unpacked"
    for name, data in files.items():
        (folder / name).parent.mkdir(parents=True, exist_ok=True)
        (folder / name).write_bytes(data)
    loose = sorted((c.path, c.data) for c in iter_raw_clips(folder))
    assert loose == sorted(got)
    only = list(iter_raw_clips(tmp_path / "clips.tar.xz", wanted={"dm/humanoid3d_test.txt"}))
    assert [c.path for c in only] == ["dm/humanoid3d_test.txt"]
    assert read_clip(only[0]).num_frames == 4


def test_broken_archive_and_bvh_name_the_file(tmp_path: Path) -> None:
    (tmp_path / "bad.tar.xz").write_bytes(b"definitely not xz")
    with pytest.raises(ReadError, match="bad.tar.xz"):
        list(iter_raw_clips(tmp_path))
    with pytest.raises(ReadError, match="x.bvh"):
        read_clip(RawClip("x.bvh", b"HIERARCHY\nROOT a\n{\n OFFSET 0 0\n}\n"))
