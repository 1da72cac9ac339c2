"""``dancingbox export bvh``: recorded, generated and re-timed takes, checked with bvhio."""

from __future__ import annotations

import warnings

import numpy as np
import pytest

from models.geometry import quat_normalize, quat_to_matrix
from models.skeleton import CANONICAL, JOINT_NAMES, REST_PELVIS_HEIGHT
from rt.messages import Keyframe, SkeletonFrame
from rt.recording import RecordingWriter
from rt.takes import TakeError, load_take
from tests.rt.doubles import box_frame
from tests.rt.test_keyframes import run_cli, write_boxes_npz


def walk(n: int = 30) -> list[SkeletonFrame]:
    """A take's skeleton frames: the root walking forward, the left knee bending."""
    out = []
    for i in range(n):
        q = np.tile([1.0, 0, 0, 0], (22, 1))
        q[4] = [np.cos(0.4 * np.sin(i / 3)), np.sin(0.4 * np.sin(i / 3)), 0, 0]
        q = quat_normalize(q)
        root = np.array([0.0, REST_PELVIS_HEIGHT, 0.03 * i])
        out.append(SkeletonFrame(
            frame_id=i, capture_ns=10**9 + i * 50_000_000,
            positions=CANONICAL.fk(quat_to_matrix(q), root)[0].astype(np.float32),
            rotations=q.astype(np.float32), root_translation=root.astype(np.float32),
            foot_contacts=np.zeros(4, bool)))
    return out


def record(tmp_path, skeleton: bool = True) -> str:  # noqa: ANN001
    w = RecordingWriter(tmp_path / "rec", "take1", {"part_names": ["body"]})
    frames = walk()
    for i, f in enumerate(frames):
        w.write("boxes", box_frame(i, f.capture_ns, x=0.01 * i))
        if skeleton:
            w.write("skeleton", f)
    w.write("control", Keyframe(control_id=1, sent_ns=frames[12].capture_ns + 1000, label="k"))
    w.close()
    return str(tmp_path / "rec" / "take1")


def bvh_positions(path: str, frame: int) -> np.ndarray:
    """(22, 3) world positions (cm) of a BVH frame by bvhio's own FK, in canonical order."""
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")
        import bvhio

        h = bvhio.readAsHierarchy(path)
    h.loadPose(frame)
    world = {j.Name: np.array(j.PositionWorld) for j, _, _ in h.layout()}
    return np.stack([world[n] for n in JOINT_NAMES])


def test_recorded_skeleton_exports_and_bvhio_reads_it_back(tmp_path) -> None:
    import bvhio

    rec = record(tmp_path)
    out = tmp_path / "take.bvh"
    r = run_cli("export", "bvh", rec, "--out", str(out))
    assert r.returncode == 0, r.stderr
    assert "30 frames at 20 fps" in r.stdout
    bvh = bvhio.readAsBvh(str(out))
    assert bvh.FrameCount == 30 and bvh.FrameTime == pytest.approx(0.05)
    frames = walk()
    for f in (0, 7, 29):
        np.testing.assert_allclose(bvh_positions(str(out), f), 100 * frames[f].positions,
                                   atol=0.05)  # centimetres


def test_speed_and_edit(tmp_path) -> None:
    rec = record(tmp_path)
    fast, edited = tmp_path / "fast.bvh", tmp_path / "edited.bvh"
    assert run_cli("export", "bvh", rec, "--speed", "2", "--out", str(fast)).returncode == 0
    take = load_take(fast)
    assert len(take.root) == 15  # floor(29 / 2) + 1: frame i shows the take at 2 i
    np.testing.assert_allclose(take.root[1], walk()[2].root_translation, atol=1e-4)
    r = run_cli("export", "bvh", rec, "--edit", "left_elbow@0.5=0,0,-60", "--out", str(edited))
    assert r.returncode == 0, r.stderr
    wrist = JOINT_NAMES.index("left_wrist")
    moved = bvh_positions(str(edited), 10) - 100 * walk()[10].positions
    assert np.linalg.norm(moved[wrist]) > 5.0  # cm
    assert np.abs(np.delete(moved, wrist, axis=0)).max() < 0.05


def test_take_without_skeleton_is_generated_from_its_boxes(tmp_path) -> None:
    import bvhio

    rec = record(tmp_path, skeleton=False)
    take = load_take(rec)
    assert take.root is None and take.corners.shape == (30, 1, 8, 3)
    assert take.keys == [(12, "k")] and take.part_names == ["body"]
    out = tmp_path / "gen.bvh"
    r = run_cli("export", "bvh", rec, "--out", str(out))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "generated from 30 box frames" in r.stdout
    assert bvhio.readAsBvh(str(out)).FrameCount == 30
    r = run_cli("export", "bvh", str(write_boxes_npz(tmp_path / "b.npz", 8)), "--out",
                str(tmp_path / "b.bvh"))
    assert r.returncode == 0, r.stderr[-2000:]


def test_bad_sources_are_named(tmp_path) -> None:
    with pytest.raises(TakeError, match="no such recording"):
        load_take(tmp_path / "missing")
    (tmp_path / "x.txt").write_text("hello")
    with pytest.raises(TakeError, match="expected a recording folder"):
        load_take(tmp_path / "x.txt")
    (tmp_path / "empty").mkdir()
    with pytest.raises(TakeError, match="no segment"):
        load_take(tmp_path / "empty")
    r = run_cli("export", "bvh", str(tmp_path / "missing"), "--out", str(tmp_path / "o.bvh"))
    assert r.returncode == 2 and "no such recording folder" in r.stderr
    r = run_cli("export", "bvh", record(tmp_path), "--speed", "50", "--out",
                str(tmp_path / "o.bvh"))
    assert r.returncode == 2 and "speed 50" in r.stderr


def test_keyframe_cli_uses_the_recordings_keyframe_marks(tmp_path) -> None:
    import bvhio

    rec = record(tmp_path, skeleton=False)  # one mark, at box frame 12: add a second
    w = RecordingWriter(tmp_path / "rec", "take1")  # continues the take in a new segment
    w.write("control", Keyframe(control_id=2, sent_ns=10**9 + 25 * 50_000_000, label="k2"))
    w.close()
    assert [i for i, _ in load_take(rec).keys] == [12, 25]
    r = run_cli("keyframe", rec, "--inbetween", "9", "--no-render", "--out", str(tmp_path / "kf"))
    assert r.returncode == 0, r.stderr[-2000:]
    assert "box frames 12, 25" in r.stderr
    assert bvhio.readAsBvh(str(tmp_path / "kf" / "keyframe.bvh")).FrameCount == 11


def test_export_gltf(tmp_path) -> None:
    from rt.gltf import read_glb

    out = tmp_path / "take.glb"
    r = run_cli("export", "gltf", record(tmp_path), "--speed", "2", "--out", str(out))
    assert r.returncode == 0, r.stderr
    doc, _ = read_glb(out)
    assert doc["accessors"][doc["animations"][0]["samplers"][0]["input"]]["count"] == 15
