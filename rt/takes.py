"""Takes: what a session left behind, loaded for export and keyframing, and generation offline.

A take comes from a recording folder (:mod:`rt.recording`: its ``skeleton`` and 20 fps
``boxes`` streams and the ``Keyframe`` marks of its ``control`` stream), a ``boxes.npz``
(:func:`rt.outputs.write_boxes`) or a BVH of the canonical skeleton (:mod:`models.bvh`).
:func:`generate_motion` runs the generator (:class:`models.inference.StreamingGenerator`,
onnxruntime, torch-free) over a box sequence, frame by frame as the live stage does.

Motions are ``root`` (T, 3) world metres and ``rotations`` (T, 22, 4) local unit quaternions
(w, x, y, z) at ``fps``; boxes ``corners`` (T, K, 8, 3) world metres at puppet scale with
``valid`` (T, K) (NaN corners are invalid).
"""

from __future__ import annotations

import sys
from collections.abc import Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from models.geometry import matrix_to_quat
from models.skeleton import CANONICAL, JOINT_NAMES
from rt.messages import BoxFrame, Keyframe, SkeletonFrame

BOX_FPS = 20.0


class TakeError(ValueError):
    """A take that cannot be read or has nothing usable; the message says what and where."""


@dataclass
class Take:
    """root/rotations: the take's skeleton motion (None when it has none); corners/valid/
    box_ns (T,): its 20 fps boxes (None when none); keys: (box frame index, label) of the
    recording's Keyframe marks."""

    source: str
    fps: float = BOX_FPS
    root: np.ndarray | None = None
    rotations: np.ndarray | None = None
    corners: np.ndarray | None = None
    valid: np.ndarray | None = None
    box_ns: np.ndarray | None = None
    part_names: list[str] = field(default_factory=list)
    keys: list[tuple[int, str]] = field(default_factory=list)


def stack_boxes(frames: Sequence[BoxFrame]) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BoxFrames -> capture_ns (T,), corners (T, K, 8, 3) (NaN where absent), valid (T, K),
    one column per part id seen (sorted)."""
    ids = sorted({int(p) for f in frames for p in f.part_ids})
    col = {p: i for i, p in enumerate(ids)}
    corners = np.full((len(frames), len(ids), 8, 3), np.nan, np.float32)
    valid = np.zeros((len(frames), len(ids)), bool)
    for i, f in enumerate(frames):
        for j, p in enumerate(f.part_ids):
            corners[i, col[int(p)]] = f.corners[j]
            valid[i, col[int(p)]] = f.valid[j]
    return np.array([f.capture_ns for f in frames], np.int64), corners, valid


def load_take(path: str | Path) -> Take:
    """A recording folder, a ``boxes.npz`` or a ``.bvh`` -> :class:`Take` (TakeError if none)."""
    p = Path(path)
    if p.is_dir():
        return _load_recording(p)
    if not p.is_file():
        raise TakeError(f"{p}: no such recording folder or file")
    if p.suffix == ".npz":
        try:
            d = np.load(p, allow_pickle=False)
            take = Take(str(p), corners=d["corners"].astype(np.float32), valid=d["valid"],
                        box_ns=d["capture_ns"], part_names=[str(n) for n in d["part_names"]])
        except (KeyError, ValueError, OSError) as e:
            raise TakeError(f"{p}: not a boxes.npz ({type(e).__name__}: {e})") from None
        if take.corners.ndim != 4 or take.corners.shape[2:] != (8, 3):
            raise TakeError(f"{p}: corners {take.corners.shape}, expected (T, K, 8, 3)")
        take.valid = take.valid & np.isfinite(take.corners).all(axis=(2, 3))
        return take
    if p.suffix.lower() == ".bvh":
        from models.bvh import BvhError, read_bvh

        try:
            m = read_bvh(p)
        except (BvhError, OSError) as e:
            raise TakeError(f"{p}: {e}") from None
        names = m.skeleton.names
        if sorted(names) != sorted(JOINT_NAMES):
            raise TakeError(f"{p}: joints {', '.join(names[:4])}, ...; expected the canonical "
                            "22 (a BVH written by dancingbox)")
        order = [names.index(n) for n in JOINT_NAMES]  # the file lists joints depth-first
        ratio = m.skeleton.bone_lengths().sum() / CANONICAL.bone_lengths().sum()
        unit = 0.01 if ratio > 10 else 1.0  # written in centimetres (the default) or metres
        return Take(str(p), m.fps, m.root_translation * unit,
                    matrix_to_quat(m.local_rot[:, order]))
    raise TakeError(f"{p}: expected a recording folder, a boxes .npz or a .bvh")


def _load_recording(p: Path) -> Take:
    from rt.recording import ReadReport, RecordingError, read_recording

    skel: list[SkeletonFrame] = []
    boxes: list[BoxFrame] = []
    marks: list[tuple[int, str]] = []
    report = ReadReport()
    try:
        for rec in read_recording(p, report):
            m = rec.message
            if rec.stream == "skeleton" and isinstance(m, SkeletonFrame):
                skel.append(m)
            elif rec.stream == "boxes" and isinstance(m, BoxFrame):
                boxes.append(m)
            elif isinstance(m, Keyframe):
                marks.append((m.sent_ns, m.label))
    except RecordingError as e:
        raise TakeError(str(e)) from None
    if report.torn:
        print(f"{p}: stopped at a torn tail ({report.torn[0]})", file=sys.stderr)
    take = Take(str(p))
    if skel:
        skel.sort(key=lambda f: f.capture_ns)
        take.root = np.stack([f.root_translation for f in skel]).astype(np.float64)
        take.rotations = np.stack([f.rotations for f in skel]).astype(np.float64)
    if boxes:
        boxes.sort(key=lambda f: f.capture_ns)
        take.box_ns, take.corners, take.valid = stack_boxes(boxes)
        names = _session_names(p)
        ids = sorted({int(q) for f in boxes for q in f.part_ids})
        take.part_names = [names[i] if i < len(names) else f"part{i}" for i in ids]
        take.keys = [(int(np.argmin(np.abs(take.box_ns - ns))), label) for ns, label in marks]
    return take


def _session_names(p: Path) -> list[str]:
    from rt.recording import read_session

    names = read_session(p).get("part_names", [])
    return [str(n) for n in names] if isinstance(names, list) else []


@dataclass
class Generated:
    """root (T, 3), rotations (T, 22, 4), positions (T, 22, 3) world metres at human scale;
    scale: the generator's puppet-to-human factor (multiply box corners by it to overlay)."""

    root: np.ndarray
    rotations: np.ndarray
    positions: np.ndarray
    scale: float


def generate_motion(corners: np.ndarray, valid: np.ndarray, model_dir: str | Path | None = None,
                    text: str | None = None, progress: bool = True) -> Generated:
    """Run the streaming generator over a 20 fps box sequence (one frame pushed per box frame,
    like the live stage). corners (T, K, 8, 3), valid (T, K)."""
    from tqdm import tqdm

    from models.inference import StreamingGenerator
    from rt.stages.generator_stage import default_model_dir

    corners = np.asarray(corners, np.float32)
    valid = np.asarray(valid, bool) & np.isfinite(corners).all(axis=(2, 3))
    if corners.ndim != 4 or corners.shape[2:] != (8, 3) or valid.shape != corners.shape[:2]:
        raise ValueError(f"boxes: corners {corners.shape}, valid {valid.shape}; expected "
                         "(T, K, 8, 3) and (T, K)")
    if not valid.any():
        raise ValueError("boxes: no valid box in any frame")
    gen = StreamingGenerator.load(model_dir or default_model_dir())
    if text:
        from models.text_encoder import TextEncoder

        gen.set_text(np.asarray(TextEncoder.load().encode([text])[0], np.float32))
    outs = []
    for i in tqdm(range(len(corners)), desc="generating", unit="frame", disable=not progress,
                  mininterval=1.0, file=sys.stderr):
        outs += gen.push(i, i * 50_000_000, np.nan_to_num(corners[i]), valid[i])
    if not outs:
        raise ValueError("the generator published no frames")
    return Generated(np.stack([o.root for o in outs]).astype(np.float64),
                     np.stack([o.rotations for o in outs]).astype(np.float64),
                     np.stack([o.positions for o in outs]).astype(np.float64),
                     float(gen.scale or 1.0))
