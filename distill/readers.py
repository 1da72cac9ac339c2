"""Mocap readers: BVH (any hierarchy, via :func:`models.bvh.parse_bvh`) and DeepMimic JSON.

Both read from a folder of clips or straight from ``.tar.xz`` / ``.tar.gz`` / ``.tar``
archives, streaming each archive once from start to end (``tarfile`` mode ``r|*``) without
unpacking anything to disk.

Every reader returns a :class:`SourceMotion`: the source's own hierarchy (End Sites appended as
extra joints named ``<parent>_end`` so that a joint map can use them, e.g. a wrist at the end of
a forearm), local rotations about the source's rest pose, the root position and a timestamp
per frame (DeepMimic clips have per-frame durations, so time is explicit everywhere).

DeepMimic's humanoid (``data/characters/humanoid3d.txt`` of xbpeng/DeepMimic) is not stored in
the motion files, so its 15-joint hierarchy is :data:`DEEPMIMIC_SKELETON` here: metres, +Y up,
the rest pose stands with the arms hanging down and faces +X, its right side at +Z. Frame
layout: duration, root position (3), root quaternion (w, x, y, z), then chest, neck, right hip,
right knee (1 angle), right ankle, right shoulder, right elbow (1 angle), left hip, left knee (1),
left ankle, left shoulder, left elbow (1); spherical joints as quaternions, revolute joints
(knees, elbows) as one angle in radians about their local +Z; the wrists are fixed joints.
"""

from __future__ import annotations

import json
import tarfile
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path, PurePosixPath

import numpy as np

from models.bvh import BvhMotion, parse_bvh
from models.geometry import axis_angle_to_matrix, quat_to_matrix
from models.skeleton import Skeleton

ARCHIVE_SUFFIXES = (".tar.xz", ".tar.gz", ".tgz", ".tar")


class ReadError(ValueError):
    """A clip that cannot be read; the message names the clip and what is wrong."""


@dataclass
class SourceMotion:
    """One clip in its source's own skeleton.

    skeleton: J joints (End Sites appended as ``<parent>_end``), offsets in source units;
    local_rot: (T, J, 3, 3) rotations about the source rest pose; root_translation: (T, 3)
    source units, source world frame; joint_offsets: (T, J, 3) per-frame offsets (position
    channels) or None for the rest offsets; times: (T,) seconds, strictly increasing.
    """

    skeleton: Skeleton
    local_rot: np.ndarray
    root_translation: np.ndarray
    times: np.ndarray
    joint_offsets: np.ndarray | None = None

    @property
    def num_frames(self) -> int:
        return int(self.local_rot.shape[0])

    def fk(self) -> tuple[np.ndarray, np.ndarray]:
        """World positions (T, J, 3) and world rotations (T, J, 3, 3), source frame and units."""
        return self.skeleton.fk(self.local_rot, self.root_translation, self.joint_offsets)

    def rest_fk(self) -> tuple[np.ndarray, np.ndarray]:
        """Rest pose (identity local rotations, rest offsets): (J, 3) positions, (J, 3, 3)."""
        eye = np.broadcast_to(np.eye(3), (self.skeleton.num_joints, 3, 3))
        return self.skeleton.fk(eye, np.zeros(3))


def from_bvh(motion: BvhMotion) -> SourceMotion:
    """Wrap a parsed BVH, appending its End Sites as joints ``<parent>_end`` (``_end2``...)."""
    sk = motion.skeleton
    names, parents = list(sk.names), list(sk.parents)
    offsets = [sk.offsets]
    for parent, off in motion.end_sites:
        base = f"{sk.names[parent]}_end"
        name, k = base, 2
        while name in names:
            name, k = f"{base}{k}", k + 1
        names.append(name)
        parents.append(parent)
        offsets.append(np.asarray(off, dtype=np.float64)[None])
    skel = Skeleton(tuple(names), tuple(parents), np.concatenate(offsets))
    t, e = motion.num_frames, len(motion.end_sites)
    local = np.concatenate([motion.local_rot, np.broadcast_to(np.eye(3), (t, e, 3, 3))], axis=1)
    joint_off = np.concatenate(
        [motion.joint_offsets, np.broadcast_to(skel.offsets[sk.num_joints:], (t, e, 3))], axis=1
    )
    times = np.arange(t) * motion.frame_time
    return SourceMotion(skel, local, motion.root_translation, times, joint_off)


# --------------------------------------------------------------------------- DeepMimic

DEEPMIMIC_SKELETON = Skeleton(
    names=("root", "chest", "neck", "right_hip", "right_knee", "right_ankle", "right_shoulder",
           "right_elbow", "right_wrist", "left_hip", "left_knee", "left_ankle", "left_shoulder",
           "left_elbow", "left_wrist"),
    parents=(-1, 0, 1, 0, 3, 4, 1, 6, 7, 0, 9, 10, 1, 12, 13),
    offsets=np.array([
        [0.0, 0.0, 0.0], [0.0, 0.236151, 0.0], [0.0, 0.223894, 0.0],
        [0.0, 0.0, 0.084887], [0.0, -0.421546, 0.0], [0.0, -0.409870, 0.0],
        [-0.02405, 0.24350, 0.18311], [0.0, -0.274788, 0.0], [0.0, -0.258947, 0.0],
        [0.0, 0.0, -0.084887], [0.0, -0.421546, 0.0], [0.0, -0.409870, 0.0],
        [-0.02405, 0.24350, -0.18311], [0.0, -0.274788, 0.0], [0.0, -0.258947, 0.0],
    ]),
)  # fmt: skip
#: Per-frame layout after the duration: (joint index, number of values); 4 = quaternion,
#: 1 = revolute angle about local +Z. The wrists (8, 14) are fixed and not stored.
_DM_LAYOUT = ((1, 4), (2, 4), (3, 4), (4, 1), (5, 4), (6, 4), (7, 1),
              (9, 4), (10, 1), (11, 4), (12, 4), (13, 1))  # fmt: skip
_DM_WIDTH = 1 + 3 + 4 + sum(n for _, n in _DM_LAYOUT)  # 44


def read_deepmimic(text: str, name: str = "<deepmimic>") -> SourceMotion:
    """Parse a DeepMimic motion JSON ``{"Loop": ..., "Frames": [[dt, ...44 values], ...]}``.

    Frame k's time is the sum of the durations of frames 0..k-1; frames whose time does not
    advance (a zero duration) are dropped. ``Loop`` is ignored (clips are used as recorded).
    """
    try:
        doc = json.loads(text)
        frames = np.asarray(doc["Frames"], dtype=np.float64)
    except (ValueError, KeyError, TypeError) as e:
        raise ReadError(f"{name}: not a DeepMimic motion (JSON with 'Frames'): {e}") from None
    if frames.ndim != 2 or frames.shape[1] != _DM_WIDTH or len(frames) < 2:
        raise ReadError(f"{name}: DeepMimic frames must be (T>=2, {_DM_WIDTH}), got "
                        f"{frames.shape}")
    if not np.all(np.isfinite(frames)) or np.any(frames[:, 0] < 0):
        raise ReadError(f"{name}: DeepMimic frames hold NaN/inf or negative durations")
    times = np.concatenate([[0.0], np.cumsum(frames[:-1, 0])])
    keep = np.concatenate([[True], np.diff(times) > 1e-9])
    frames, times = frames[keep], times[keep]
    t, j = len(frames), DEEPMIMIC_SKELETON.num_joints
    local = np.broadcast_to(np.eye(3), (t, j, 3, 3)).copy()
    local[:, 0] = quat_to_matrix(frames[:, 4:8])
    col = 8
    for joint, n in _DM_LAYOUT:
        if n == 4:
            local[:, joint] = quat_to_matrix(frames[:, col:col + 4])
        else:
            axis = np.zeros((t, 3))
            axis[:, 2] = frames[:, col]
            local[:, joint] = axis_angle_to_matrix(axis)
        col += n
    return SourceMotion(DEEPMIMIC_SKELETON, local, frames[:, 1:4].copy(), times)


# --------------------------------------------------------------------------- clips on disk


@dataclass(frozen=True)
class RawClip:
    """A clip file's bytes. path: POSIX path inside its archive (``bandai_namco_1/data/x.bvh``,
    as the manifest writes it) or relative to the source folder for loose files."""

    path: str
    data: bytes

    @property
    def stem(self) -> str:
        return PurePosixPath(self.path).stem


def clip_format(path: str, data: bytes) -> str | None:
    """``"bvh"``, ``"deepmimic_json"`` or None (not a clip: licences, sidecars, READMEs)."""
    low = path.lower()
    head = data[:64].lstrip()
    if low.endswith(".bvh") or head[:9].upper() == b"HIERARCHY":
        return "bvh"
    if (low.endswith(".txt") or low.endswith(".json")) and head[:1] == b"{" and b'"Frames"' in data:
        return "deepmimic_json"
    return None


def _is_archive(p: Path) -> bool:
    return p.is_file() and p.name.lower().endswith(ARCHIVE_SUFFIXES)


def iter_raw_clips(source: str | Path, wanted: set[str] | None = None) -> Iterator[RawClip]:
    """Every clip under ``source``: a folder (archives and/or loose files, recursively) or one
    archive. Archives are streamed once each, in name order; ``wanted`` (manifest paths) skips
    everything else without decoding it."""
    root = Path(source)
    if not root.exists():
        raise ReadError(f"source {root} does not exist")
    seen: set[str] = set()  # a folder holding an archive and its unpacked copy yields once
    archives = [root] if _is_archive(root) else sorted(p for p in root.rglob("*") if _is_archive(p))
    for arc in archives:
        try:
            with tarfile.open(arc, mode="r|*") as tf:
                for m in tf:
                    name = m.name.removeprefix("./")
                    if not m.isfile() or name in seen or (wanted is not None
                                                          and name not in wanted):
                        continue
                    f = tf.extractfile(m)
                    data = f.read() if f is not None else b""
                    if clip_format(name, data):
                        seen.add(name)
                        yield RawClip(name, data)
        except (tarfile.TarError, OSError, EOFError) as e:
            raise ReadError(f"archive {arc}: {e}") from None
    if root.is_dir():
        for p in sorted(root.rglob("*")):
            if not p.is_file() or _is_archive(p) or p.suffix.lower() not in (".bvh", ".txt",
                                                                            ".json"):
                continue
            rel = p.relative_to(root).as_posix()
            if rel in seen or (wanted is not None and rel not in wanted):
                continue
            data = p.read_bytes()
            if clip_format(rel, data):
                yield RawClip(rel, data)


def read_clip(raw: RawClip) -> SourceMotion:
    """Parse a raw clip by its format (BVH in any units, DeepMimic JSON)."""
    fmt = clip_format(raw.path, raw.data)
    text = raw.data.decode("utf-8", errors="replace")
    if fmt == "bvh":
        try:
            return from_bvh(parse_bvh(text))
        except ValueError as e:
            raise ReadError(f"{raw.path}: {e}") from None
    if fmt == "deepmimic_json":
        return read_deepmimic(text, raw.path)
    raise ReadError(f"{raw.path}: neither BVH nor DeepMimic JSON")
