"""glTF 2.0 export of a skeleton motion: a joint hierarchy with a skin and one animation.

glTF's frame is right-handed, metres, +Y up, with an asset's front facing +Z, which is the
canonical skeleton's world frame, so nothing is converted. Layout: one node per canonical
joint (node j = joint j, named as in :data:`models.skeleton.JOINT_NAMES`, ``translation`` = its
rest offset; the pelvis node carries the root translation), a skin over the 22 joints
(inverse bind matrices of the T-pose rest, so importers such as Blender build an armature),
and an animation ``take`` with, at ``fps``, one LINEAR rotation channel per joint (local
rotations, glTF's (x, y, z, w) order) and a translation channel for the pelvis. Written as
``.glb`` (binary, one file) or ``.gltf`` (JSON with the buffer embedded as a data URI).
"""

from __future__ import annotations

import base64
import json
import struct
from pathlib import Path
from typing import Any

import numpy as np

from models.skeleton import CANONICAL, JOINT_NAMES, NUM_JOINTS

_FLOAT = 5126  # componentType FLOAT
_GLB_MAGIC, _JSON_CHUNK, _BIN_CHUNK = 0x46546C67, 0x4E4F534A, 0x004E4942


class _Buffer:
    """Binary payload with one bufferView + accessor per array (4-byte aligned)."""

    def __init__(self) -> None:
        self.data = bytearray()
        self.views: list[dict[str, Any]] = []
        self.accessors: list[dict[str, Any]] = []

    def add(self, array: np.ndarray, kind: str, minmax: bool = False) -> int:
        a = np.ascontiguousarray(array, dtype="<f4")
        self.data += b"\x00" * (-len(self.data) % 4)
        self.views.append({"buffer": 0, "byteOffset": len(self.data), "byteLength": a.nbytes})
        self.data += a.tobytes()
        acc: dict[str, Any] = {"bufferView": len(self.views) - 1, "componentType": _FLOAT,
                               "count": int(a.shape[0]), "type": kind}
        if minmax:
            flat = a.reshape(len(a), -1)
            acc["min"], acc["max"] = flat.min(0).tolist(), flat.max(0).tolist()
        self.accessors.append(acc)
        return len(self.accessors) - 1


def motion_to_gltf(root: np.ndarray, rotations: np.ndarray,
                   fps: float) -> tuple[dict[str, Any], bytes]:
    """(glTF JSON, binary buffer) of a motion: root (T, 3) metres, rotations (T, 22, 4) local
    (w, x, y, z), at ``fps``."""
    root = np.asarray(root, np.float64)
    rot = np.asarray(rotations, np.float64)
    if root.ndim != 2 or rot.shape != (len(root), NUM_JOINTS, 4) or len(root) == 0:
        raise ValueError(f"glTF: root {root.shape}, rotations {rot.shape}; expected (T>=1, 3) "
                         f"and (T, {NUM_JOINTS}, 4)")
    if not (np.isfinite(root).all() and np.isfinite(rot).all()) or fps <= 0:
        raise ValueError("glTF: the motion has non-finite values or fps <= 0")
    buf = _Buffer()
    rest = CANONICAL.rest_positions()  # (22, 3): rest rotations are identity (T-pose)
    inv_bind = np.tile(np.eye(4), (NUM_JOINTS, 1, 1))
    inv_bind[:, :3, 3] = -rest
    ibm = buf.add(np.swapaxes(inv_bind, 1, 2).reshape(NUM_JOINTS, 16), "MAT4")  # column-major
    times = buf.add((np.arange(len(root)) / fps)[:, None], "SCALAR", minmax=True)
    samplers = [{"input": times, "output": buf.add(root, "VEC3"), "interpolation": "LINEAR"}]
    channels = [{"sampler": 0, "target": {"node": 0, "path": "translation"}}]
    q = rot / np.linalg.norm(rot, axis=-1, keepdims=True)
    for j in range(NUM_JOINTS):
        out = buf.add(q[:, j][:, [1, 2, 3, 0]], "VEC4")  # glTF quaternion order (x, y, z, w)
        samplers.append({"input": times, "output": out, "interpolation": "LINEAR"})
        channels.append({"sampler": j + 1, "target": {"node": j, "path": "rotation"}})
    nodes = []
    for j, name in enumerate(JOINT_NAMES):
        node: dict[str, Any] = {"name": name}
        t = root[0] if j == 0 else CANONICAL.offsets[j]
        node["translation"] = [float(v) for v in t]
        kids = CANONICAL.children(j)
        if kids:
            node["children"] = kids
        nodes.append(node)
    doc = {
        "asset": {"version": "2.0", "generator": "dancingbox"},
        "scene": 0, "scenes": [{"name": "dancingbox", "nodes": [0]}], "nodes": nodes,
        "skins": [{"name": "canonical", "joints": list(range(NUM_JOINTS)), "skeleton": 0,
                   "inverseBindMatrices": ibm}],
        "animations": [{"name": "take", "samplers": samplers, "channels": channels}],
        "accessors": buf.accessors, "bufferViews": buf.views,
        "buffers": [{"byteLength": len(buf.data)}],
    }
    return doc, bytes(buf.data)


def write_gltf(path: str | Path, root: np.ndarray, rotations: np.ndarray, fps: float) -> Path:
    """Write ``.glb`` or ``.gltf`` (by the suffix); returns the path."""
    path = Path(path)
    doc, data = motion_to_gltf(root, rotations, fps)
    if path.suffix.lower() == ".gltf":
        doc["buffers"][0]["uri"] = ("data:application/octet-stream;base64,"
                                    + base64.b64encode(data).decode())
        path.write_text(json.dumps(doc))
        return path
    if path.suffix.lower() != ".glb":
        raise ValueError(f"{path}: a glTF file ends in .glb or .gltf")
    js = json.dumps(doc, separators=(",", ":")).encode()
    js += b" " * (-len(js) % 4)
    data += b"\x00" * (-len(data) % 4)
    total = 12 + 8 + len(js) + 8 + len(data)
    path.write_bytes(struct.pack("<III", _GLB_MAGIC, 2, total)
                     + struct.pack("<II", len(js), _JSON_CHUNK) + js
                     + struct.pack("<II", len(data), _BIN_CHUNK) + data)
    return path


def read_glb(path: str | Path) -> tuple[dict[str, Any], bytes]:
    """(JSON, binary chunk) of a ``.glb`` (for checks and tests); ValueError if malformed."""
    raw = Path(path).read_bytes()
    magic, version, total = struct.unpack_from("<III", raw)
    if magic != _GLB_MAGIC or version != 2 or total != len(raw):
        raise ValueError(f"{path}: not a glTF 2.0 binary (magic/version/length)")
    n, kind = struct.unpack_from("<II", raw, 12)
    if kind != _JSON_CHUNK:
        raise ValueError(f"{path}: first chunk is not JSON")
    doc = json.loads(raw[20:20 + n])
    m, kind = struct.unpack_from("<II", raw, 20 + n)
    if kind != _BIN_CHUNK:
        raise ValueError(f"{path}: second chunk is not BIN")
    return doc, raw[28 + n:28 + n + m]
