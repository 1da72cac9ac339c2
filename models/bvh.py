"""BVH (Biovision Hierarchy) reading and writing for any :class:`~models.skeleton.Skeleton`.

Reader: any hierarchy, ``ROOT``/``JOINT``/``End Site``, 3 or 6 channels per joint in any order
(rotation channels compose in the order listed: ``Zrotation Xrotation Yrotation`` means
``R = Rz @ Rx @ Ry``), position channels on any joint (they replace that joint's offset per
frame), any length unit (``scale`` converts, e.g. 0.01 for centimetres).

Writer (export for Blender / Maya / MotionBuilder): root with 6 channels
``Xposition Yposition Zposition Zrotation Xrotation Yrotation``, every other joint 3 rotation
channels in ``ZXY`` order, angles in degrees, lengths in **centimetres** by default
(``units="cm"``: Maya/MotionBuilder's unit; import into Blender with scale 0.01, or write with
``units="m"``). Axes are the project's world frame (+Y up, character facing +Z), which is what
Blender's BVH importer expects with its default "-Z forward, Y up" setting turned to "Z forward".
Leaf joints get an ``End Site`` so the last bones are visible in viewers.
"""

from __future__ import annotations

import io
from dataclasses import dataclass, field
from pathlib import Path
from typing import TextIO

import numpy as np

from models.geometry import euler_to_matrix, matrix_to_euler
from models.skeleton import CANONICAL, Skeleton

_UNITS = {"m": 1.0, "cm": 100.0}
_AXES = {"X": 0, "Y": 1, "Z": 2}


class BvhError(ValueError):
    """A BVH file that cannot be read; the message names the line or the channel."""


@dataclass
class BvhMotion:
    """A motion read from a BVH file.

    skeleton: the hierarchy (offsets scaled by ``scale``); channels: per joint, the channel names
    in file order; frame_time: seconds; local_rot: (T, J, 3, 3); root_translation: (T, 3) (the
    root's position channels, or its offset when it has none); joint_offsets: (T, J, 3) per-frame
    offsets (differs from the skeleton's only for joints with position channels);
    end_sites: (parent joint index, offset (3,)) for every End Site.
    """

    skeleton: Skeleton
    channels: list[list[str]]
    frame_time: float
    local_rot: np.ndarray
    root_translation: np.ndarray
    joint_offsets: np.ndarray
    end_sites: list[tuple[int, np.ndarray]] = field(default_factory=list)

    @property
    def fps(self) -> float:
        return 1.0 / self.frame_time

    @property
    def num_frames(self) -> int:
        return int(self.local_rot.shape[0])

    def positions(self) -> np.ndarray:
        """(T, J, 3) world joint positions by the project's FK."""
        return self.skeleton.fk(self.local_rot, self.root_translation, self.joint_offsets)[0]

    def end_site_positions(self) -> np.ndarray:
        """(T, E, 3) world positions of the End Sites."""
        pos, glob = self.skeleton.fk(self.local_rot, self.root_translation, self.joint_offsets)
        if not self.end_sites:
            return np.zeros((self.num_frames, 0, 3))
        idx = [p for p, _ in self.end_sites]
        off = np.stack([o for _, o in self.end_sites])  # (E, 3)
        return pos[:, idx] + (glob[:, idx] @ off[:, :, None])[..., 0]


def parse_bvh(text: str, scale: float = 1.0) -> BvhMotion:
    """Parse BVH text. ``scale`` multiplies every length (offsets and positions)."""
    lines = text.splitlines()
    names: list[str] = []
    parents: list[int] = []
    offsets: list[np.ndarray] = []
    channels: list[list[str]] = []
    end_sites: list[tuple[int, np.ndarray]] = []
    stack: list[int] = []  # joint indices; -2 marks an End Site block
    pending: str | None = None  # "joint" or "end" awaiting "{"
    i = 0
    while i < len(lines):
        toks = lines[i].split()
        i += 1
        if not toks:
            continue
        key = toks[0].upper()
        try:
            if key == "HIERARCHY":
                continue
            if key in ("ROOT", "JOINT"):
                if (key == "ROOT") != (not stack):
                    raise BvhError(f"line {i}: {key} in the wrong place")
                if len(toks) < 2:
                    raise BvhError(f"line {i}: {key} without a name")
                names.append(" ".join(toks[1:]))
                parents.append(stack[-1] if stack else -1)
                offsets.append(np.zeros(3))
                channels.append([])
                pending = "joint"
            elif key == "END":
                if not stack:
                    raise BvhError(f"line {i}: End Site outside a joint")
                pending = "end"
                end_sites.append((stack[-1], np.zeros(3)))
            elif key == "{":
                if pending is None:
                    raise BvhError(f"line {i}: unexpected '{{'")
                stack.append(len(names) - 1 if pending == "joint" else -2)
                pending = None
            elif key == "}":
                if not stack:
                    raise BvhError(f"line {i}: unbalanced '}}'")
                stack.pop()
            elif key == "OFFSET":
                vals = np.array([float(v) for v in toks[1:4]]) * scale
                if len(vals) != 3:
                    raise BvhError(f"line {i}: OFFSET needs 3 numbers")
                if stack and stack[-1] == -2:
                    end_sites[-1] = (end_sites[-1][0], vals)
                elif stack:
                    offsets[stack[-1]] = vals
                else:
                    raise BvhError(f"line {i}: OFFSET outside a joint")
            elif key == "CHANNELS":
                n = int(toks[1])
                chans = toks[2:2 + n]
                if len(chans) != n or not stack or stack[-1] < 0:
                    raise BvhError(f"line {i}: CHANNELS {n} lists {len(chans)} names")
                for c in chans:
                    if c[0].upper() not in _AXES or c[1:].lower() not in ("position", "rotation"):
                        raise BvhError(f"line {i}: unknown channel {c!r}")
                channels[stack[-1]] = chans
            elif key == "MOTION":
                break
            else:
                raise BvhError(f"line {i}: unexpected {toks[0]!r}")
        except (ValueError, IndexError) as e:
            if isinstance(e, BvhError):
                raise
            raise BvhError(f"line {i}: cannot parse {lines[i - 1].strip()!r}: {e}") from None
    else:
        raise BvhError("no MOTION section")
    if stack or not names:
        raise BvhError("hierarchy is empty or its braces do not balance")

    n_frames, frame_time = None, None
    while i < len(lines) and (n_frames is None or frame_time is None):
        s = lines[i].strip()
        i += 1
        if s.lower().startswith("frames:"):
            n_frames = int(s.split(":", 1)[1])
        elif s.lower().startswith("frame time:"):
            frame_time = float(s.split(":", 1)[1])
    if n_frames is None or frame_time is None or frame_time <= 0:
        raise BvhError("MOTION section lacks 'Frames:' or a positive 'Frame Time:'")
    n_chan = sum(len(c) for c in channels)
    try:
        data = np.array(" ".join(lines[i:]).split(), dtype=np.float64)
    except ValueError as e:
        raise BvhError(f"motion data is not numeric: {e}") from None
    if data.size < n_frames * n_chan:
        raise BvhError(f"motion data has {data.size} values, expected {n_frames} x {n_chan}")
    data = data[: n_frames * n_chan].reshape(n_frames, n_chan)
    if not np.all(np.isfinite(data)):
        raise BvhError("motion data holds NaN or infinite values")

    skel = Skeleton(tuple(names), tuple(parents), np.stack(offsets))
    j_count = len(names)
    local = np.broadcast_to(np.eye(3), (n_frames, j_count, 3, 3)).copy()
    joint_off = np.broadcast_to(skel.offsets, (n_frames, j_count, 3)).copy()
    col = 0
    for j, chans in enumerate(channels):
        rot_order = "".join(c[0].upper() for c in chans if c[1:].lower() == "rotation")
        rot_cols = [col + k for k, c in enumerate(chans) if c[1:].lower() == "rotation"]
        for k, c in enumerate(chans):
            if c[1:].lower() == "position":
                joint_off[:, j, _AXES[c[0].upper()]] = data[:, col + k] * scale
        if rot_order:
            local[:, j] = euler_to_matrix(data[:, rot_cols], rot_order)
        col += len(chans)
    root_translation = joint_off[:, 0].copy()
    return BvhMotion(skel, channels, frame_time, local, root_translation, joint_off, end_sites)


def read_bvh(source: str | Path | TextIO, scale: float = 1.0) -> BvhMotion:
    """Read a BVH file from a path or an open text stream (e.g. a member of a tar archive)."""
    if isinstance(source, (str, Path)):
        text = Path(source).read_text(encoding="utf-8", errors="replace")
    else:
        text = source.read()
    return parse_bvh(text, scale)


def _dfs_order(skeleton: Skeleton) -> list[int]:
    """Joint indices in depth-first (file) order, children in index order."""
    out: list[int] = []

    def visit(j: int) -> None:
        out.append(j)
        for c in skeleton.children(j):
            visit(c)

    visit(0)
    return out


def _default_end_sites(skeleton: Skeleton) -> dict[int, np.ndarray]:
    """End Site offsets for the leaves: the parent bone's direction, 0.4 of its length (>= 5 cm)."""
    out = {}
    for j in range(skeleton.num_joints):
        if not skeleton.children(j):
            off = skeleton.offsets[j]
            n = float(np.linalg.norm(off))
            out[j] = off / n * max(0.4 * n, 0.05) if n > 1e-9 else np.array([0.0, 0.05, 0.0])
    if skeleton is CANONICAL:
        out[15] = np.array([0.0, 0.15, 0.0])  # head top
    return out


def write_bvh(
    dest: str | Path | TextIO,
    local_rot: np.ndarray,
    root_translation: np.ndarray,
    fps: float,
    skeleton: Skeleton = CANONICAL,
    units: str = "cm",
    order: str = "ZXY",
) -> None:
    """Write a motion as BVH.

    local_rot: (T, J, 3, 3) local rotations about the skeleton's rest pose; root_translation:
    (T, 3) metres in the world frame; fps: frames per second; units: "cm" or "m"; order: Euler
    order of every joint's rotation channels.
    """
    if units not in _UNITS:
        raise ValueError(f"units must be one of {sorted(_UNITS)}, got {units!r}")
    local_rot = np.asarray(local_rot, dtype=np.float64)
    root_translation = np.asarray(root_translation, dtype=np.float64)
    t, j = local_rot.shape[:2]
    if local_rot.shape != (t, skeleton.num_joints, 3, 3) or root_translation.shape != (t, 3):
        raise ValueError(f"write_bvh: local_rot {local_rot.shape} / root {root_translation.shape} "
                         f"do not fit {skeleton.num_joints} joints")
    k = _UNITS[units]
    rot_ch = " ".join(f"{a}rotation" for a in order)
    ends = _default_end_sites(skeleton)
    out = io.StringIO()
    out.write("HIERARCHY\n")

    def emit(jj: int, depth: int) -> None:
        pad = "\t" * depth
        kind = "ROOT" if jj == 0 else "JOINT"
        o = skeleton.offsets[jj] * k
        out.write(f"{pad}{kind} {skeleton.names[jj]}\n{pad}{{\n")
        out.write(f"{pad}\tOFFSET {o[0]:.6f} {o[1]:.6f} {o[2]:.6f}\n")
        if jj == 0:
            out.write(f"{pad}\tCHANNELS 6 Xposition Yposition Zposition {rot_ch}\n")
        else:
            out.write(f"{pad}\tCHANNELS 3 {rot_ch}\n")
        for c in skeleton.children(jj):
            emit(c, depth + 1)
        if jj in ends:
            e = ends[jj] * k
            out.write(f"{pad}\tEnd Site\n{pad}\t{{\n{pad}\t\tOFFSET {e[0]:.6f} {e[1]:.6f} "
                      f"{e[2]:.6f}\n{pad}\t}}\n")
        out.write(f"{pad}}}\n")

    emit(0, 0)
    euler = matrix_to_euler(local_rot, order)  # (T, J, 3) degrees
    out.write(f"MOTION\nFrames: {t}\nFrame Time: {1.0 / fps:.8f}\n")
    dfs = _dfs_order(skeleton)  # the file's channel order follows the hierarchy's nesting
    rows = np.concatenate([root_translation * k, euler[:, dfs].reshape(t, -1)], axis=1)
    np.savetxt(out, rows, fmt="%.6f")
    text = out.getvalue()
    if isinstance(dest, (str, Path)):
        Path(dest).write_text(text, encoding="utf-8")
    else:
        dest.write(text)
