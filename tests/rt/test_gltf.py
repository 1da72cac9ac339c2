"""glTF export: the file's own node tree and animation, decoded, reproduce the motion."""

from __future__ import annotations

import base64
import json

import numpy as np
import pytest

from models.geometry import make_transform, quat_to_matrix
from rt.gltf import read_glb, write_gltf
from rt.motion_edit import motion_positions
from tests.rt.test_motion_edit import motion


def accessor(doc: dict, data: bytes, i: int) -> np.ndarray:
    acc = doc["accessors"][i]
    view = doc["bufferViews"][acc["bufferView"]]
    width = {"SCALAR": 1, "VEC3": 3, "VEC4": 4, "MAT4": 16}[acc["type"]]
    assert acc["componentType"] == 5126 and view["byteOffset"] % 4 == 0
    raw = data[view["byteOffset"]:view["byteOffset"] + view["byteLength"]]
    return np.frombuffer(raw, "<f4").reshape(acc["count"], width)


def world_positions(doc: dict, data: bytes, frame: int) -> np.ndarray:
    """Walk the node tree with the animation's values at ``frame`` -> (22, 3)."""
    anim = doc["animations"][0]
    trs = {n: {"translation": np.array(node["translation"], float), "rotation": np.eye(3)}
           for n, node in enumerate(doc["nodes"])}
    for ch in anim["channels"]:
        out = accessor(doc, data, anim["samplers"][ch["sampler"]]["output"])[frame]
        node, path = ch["target"]["node"], ch["target"]["path"]
        trs[node][path] = out.astype(float) if path == "translation" else \
            quat_to_matrix(np.array([out[3], out[0], out[1], out[2]], float))
    pos = np.zeros((len(doc["nodes"]), 3))

    def visit(n: int, parent: np.ndarray) -> None:
        world = parent @ make_transform(trs[n]["rotation"], trs[n]["translation"])
        pos[n] = world[:3, 3]
        for c in doc["nodes"][n].get("children", []):
            visit(c, world)

    visit(doc["scenes"][0]["nodes"][0], np.eye(4))
    return pos


@pytest.mark.parametrize("suffix", [".glb", ".gltf"])
def test_gltf_animation_reproduces_the_motion(tmp_path, suffix: str) -> None:
    root, rot = motion(7, 12)
    path = write_gltf(tmp_path / f"take{suffix}", root, rot, 20.0)
    if suffix == ".glb":
        doc, data = read_glb(path)
    else:
        doc = json.loads(path.read_text())
        data = base64.b64decode(doc["buffers"][0]["uri"].split(",", 1)[1])
    assert doc["asset"]["version"] == "2.0" and len(doc["nodes"]) == 22
    assert len(data) == doc["buffers"][0]["byteLength"]
    times = accessor(doc, data, doc["animations"][0]["samplers"][0]["input"])[:, 0]
    np.testing.assert_allclose(times, np.arange(12) / 20.0, atol=1e-6)
    want = motion_positions(root, rot)
    for f in (0, 5, 11):
        np.testing.assert_allclose(world_positions(doc, data, f), want[f], atol=1e-5)
    ibm = accessor(doc, data, doc["skins"][0]["inverseBindMatrices"])
    assert ibm.shape == (22, 16)


def test_bad_input_is_named(tmp_path) -> None:
    root, rot = motion(8, 4)
    with pytest.raises(ValueError, match=".glb or .gltf"):
        write_gltf(tmp_path / "x.fbx", root, rot, 20.0)
    rot[2, 3] = np.nan
    with pytest.raises(ValueError, match="non-finite"):
        write_gltf(tmp_path / "x.glb", root, rot, 20.0)
    (tmp_path / "bad.glb").write_bytes(b"not a glb at all")
    with pytest.raises(ValueError, match="not a glTF 2.0 binary"):
        read_glb(tmp_path / "bad.glb")
