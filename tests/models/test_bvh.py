"""BVH writer/reader: round trip through our reader and through an independent one (bvhio)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest

from models import bvh
from models import geometry as g
from models import skeleton as sk


def _random_motion(t: int = 6, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    # moderate angles keep Euler decomposition away from gimbal lock for every joint
    aa = rng.normal(scale=0.6, size=(t, 22, 3))
    return g.axis_angle_to_matrix(aa), rng.normal(size=(t, 3)) + np.array([0, 1, 0])


@pytest.mark.parametrize("units", ["cm", "m"])
def test_round_trip_own_reader(tmp_path: Path, units: str) -> None:
    rot, root = _random_motion()
    f = tmp_path / "take.bvh"
    bvh.write_bvh(f, rot, root, fps=20.0, units=units)
    m = bvh.read_bvh(f, scale=0.01 if units == "cm" else 1.0)
    assert m.num_frames == len(rot) and np.isclose(m.fps, 20.0)
    idx = [m.skeleton.names.index(n) for n in sk.JOINT_NAMES]
    ref = sk.CANONICAL.fk(rot, root)[0]
    assert np.abs(m.positions()[:, idx] - ref).max() < 1e-4
    assert np.allclose(m.local_rot[:, idx], rot, atol=1e-5)


def test_round_trip_against_bvhio(tmp_path: Path) -> None:
    import bvhio
    rot, root = _random_motion(t=5, seed=3)
    f = tmp_path / "take.bvh"
    bvh.write_bvh(f, rot, root, fps=30.0, units="m")
    ref = sk.CANONICAL.fk(rot, root)[0]
    hierarchy = bvhio.readAsHierarchy(str(f))
    joints = {j.Name: j for j, _, _ in hierarchy.layout()}
    assert set(sk.JOINT_NAMES) <= set(joints)
    for frame in range(len(rot)):
        hierarchy.loadPose(frame)
        got = np.array([list(joints[n].PositionWorld) for n in sk.JOINT_NAMES])
        assert np.abs(got - ref[frame]).max() < 1e-4, frame


def test_reader_handles_any_channel_order_and_position_channels() -> None:
    text = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Yrotation Xrotation Zrotation
  JOINT Leg
  {
    OFFSET 0 -10 0
    CHANNELS 6 Xposition Yposition Zposition Xrotation Yrotation Zrotation
    End Site
    {
      OFFSET 0 -5 0
    }
  }
}
MOTION
Frames: 2
Frame Time: 0.0333333
1 2 3 90 0 0 0 -10 0 0 0 0
1 2 3 0 0 0 0 -20 0 90 0 0
"""
    m = bvh.parse_bvh(text, scale=0.01)
    assert m.skeleton.names == ("Hips", "Leg")
    assert np.allclose(m.root_translation, [[0.01, 0.02, 0.03]] * 2)
    p = m.positions()
    # frame 0: root yawed 90 deg about Y: leg offset (0,-0.1,0) unchanged
    assert np.allclose(p[0, 1], [0.01, -0.08, 0.03])
    # frame 1: position channel replaces the offset (0,-0.2,0)
    assert np.allclose(p[1, 1], [0.01, -0.18, 0.03])
    end = m.end_site_positions()
    # leg rotated 90 deg about X: end offset (0,-0.05,0) -> (0,0,-0.05)
    assert np.allclose(end[1, 0], [0.01, -0.18, -0.02])


@pytest.mark.parametrize(
    ("text", "match"),
    [
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0\n}\nMOTION\nFrames: 0\nFrame Time: 0.1\n", "OFFSET"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 1 Wrotation\n}\nMOTION\n", "channel"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\n", "MOTION"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
         "MOTION\nFrames: 2\nFrame Time: 0.1\n1 2 3\n", "expected 2 x 3"),
        ("HIERARCHY\nROOT a\n{\nOFFSET 0 0 0\nCHANNELS 3 Xrotation Yrotation Zrotation\n}\n"
         "MOTION\nFrames: 1\nFrame Time: 0.1\n1 nan 3\n", "NaN"),
    ],
)
def test_reader_errors_name_the_problem(text: str, match: str) -> None:
    with pytest.raises(bvh.BvhError, match=match):
        bvh.parse_bvh(text)


def test_writer_rejects_bad_shapes(tmp_path: Path) -> None:
    with pytest.raises(ValueError, match="joints"):
        bvh.write_bvh(tmp_path / "x.bvh", np.zeros((3, 21, 3, 3)), np.zeros((3, 3)), 20.0)
