"""The cached motion dataset that ``dancingbox data build`` writes and the generator loads.

Format (a folder; ``N`` frames over all clips of a split, ``C`` clips; all at 20 fps on the
canonical 22-joint skeleton of :mod:`models.skeleton`, world frame of :mod:`models.geometry`):

=========================  ===============  ==============================================
file                       dtype, shape     content
=========================  ===============  ==============================================
``{split}_root.npy``       float32 (N, 3)   root (pelvis) translation, metres
``{split}_quat.npy``       float32 (N,22,4) local rotations about the canonical rest pose,
                                            quaternions (w, x, y, z), w >= 0
``{split}_index.npy``      int64 (C, 2)     per clip: first frame, number of frames
``{split}_clips.json``     list of C dicts  per clip: name, source, licence, text, split,
                                            fps, frames, mirrored, path (in its archive),
                                            retarget_err_cm {mean, max}
``dataset.json``           dict             format, version, fps, joint names, parents, rest
                                            offsets, splits (clips, frames), build summary;
                                            written last: its presence marks a whole build
=========================  ===============  ==============================================

``split`` is ``train`` or ``val`` (never train on val). Every clip is grounded (lowest foot
joint at y = 0), faces +Z at its first frame with its pelvis above the origin, and is scaled to
the canonical skeleton; positions are by canonical FK (:meth:`MotionDataset.positions`).
Arrays are memory-mapped on load, so a training loader opens the dataset once and slices.
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.geometry import quat_to_matrix
from models.skeleton import CANONICAL, JOINT_NAMES, PARENTS, REST_OFFSETS

FORMAT = "dancingbox-motion"
VERSION = 1
SPLITS = ("train", "val")


@dataclass
class ClipData:
    """One clip: meta (its JSON record), quat (T, 22, 4), rotations (T, 22, 3, 3) local,
    root (T, 3) metres, positions (T, 22, 3) world metres by canonical FK."""

    meta: dict
    quat: np.ndarray
    rotations: np.ndarray
    root: np.ndarray
    positions: np.ndarray


class MotionDataset:
    """One split of a built dataset (see the module docstring for the files)."""

    def __init__(self, folder: str | Path, split: str) -> None:
        self.folder = Path(folder)
        info_path = self.folder / "dataset.json"
        if not info_path.exists():
            raise FileNotFoundError(f"{self.folder}: no dataset.json - not a built dataset "
                                    "(run `dancingbox data build`)")
        self.info = json.loads(info_path.read_text())
        if self.info.get("format") != FORMAT:
            raise ValueError(f"{info_path}: format {self.info.get('format')!r}, want {FORMAT!r}")
        if split not in SPLITS:
            raise ValueError(f"split must be one of {SPLITS}, got {split!r}")
        self.split = split
        self.fps = float(self.info["fps"])
        self.root = np.load(self.folder / f"{split}_root.npy", mmap_mode="r")  # (N, 3)
        self.quat = np.load(self.folder / f"{split}_quat.npy", mmap_mode="r")  # (N, 22, 4)
        self.index = np.load(self.folder / f"{split}_index.npy")  # (C, 2)
        self.clips: list[dict] = json.loads((self.folder / f"{split}_clips.json").read_text())
        if len(self.clips) != len(self.index) or len(self.root) != len(self.quat):
            raise ValueError(f"{self.folder}: {split} files disagree in length")
        self._by_name = {c["name"]: i for i, c in enumerate(self.clips)}

    def __len__(self) -> int:
        return len(self.clips)

    @property
    def num_frames(self) -> int:
        return int(len(self.root))

    def find(self, key: int | str) -> int:
        """Clip index from an index, an exact name, or a unique part of a name."""
        if isinstance(key, (int, np.integer)) or (isinstance(key, str) and key.isdigit()):
            i = int(key)
            if not 0 <= i < len(self):
                raise IndexError(f"clip {i} out of range (0..{len(self) - 1})")
            return i
        if key in self._by_name:
            return self._by_name[key]
        hits = [i for i, c in enumerate(self.clips) if key in c["name"]]
        if len(hits) != 1:
            some = ", ".join(self.clips[i]["name"] for i in hits[:5])
            raise KeyError(f"clip {key!r}: {len(hits)} matches in {self.split}"
                           + (f" ({some}...)" if hits else ""))
        return hits[0]

    def _span(self, key: int | str) -> slice:
        start, length = self.index[self.find(key)]
        return slice(int(start), int(start + length))

    def quaternions(self, key: int | str) -> np.ndarray:
        """(T, 22, 4) float32 local rotation quaternions (w, x, y, z)."""
        return np.asarray(self.quat[self._span(key)])

    def rotations(self, key: int | str) -> np.ndarray:
        """(T, 22, 3, 3) local rotation matrices."""
        return quat_to_matrix(self.quaternions(key))

    def root_translation(self, key: int | str) -> np.ndarray:
        """(T, 3) root translation, metres."""
        return np.asarray(self.root[self._span(key)], dtype=np.float64)

    def positions(self, key: int | str) -> np.ndarray:
        """(T, 22, 3) world joint positions, metres, by canonical FK."""
        return CANONICAL.fk(self.rotations(key), self.root_translation(key))[0]

    def clip(self, key: int | str) -> ClipData:
        i = self.find(key)
        q = self.quaternions(i)
        rot = quat_to_matrix(q)
        root = self.root_translation(i)
        return ClipData(self.clips[i], q, rot, root, CANONICAL.fk(rot, root)[0])


def load_dataset(folder: str | Path, split: str) -> MotionDataset:
    """Open one split (``"train"`` or ``"val"``) of a dataset built by ``data build``."""
    return MotionDataset(folder, split)


def write_split(folder: str | Path, split: str, quats: Sequence[np.ndarray],
                roots: Sequence[np.ndarray], metas: Sequence[dict]) -> dict:
    """Write one split: per clip quat (T, 22, 4), root (T, 3), meta dict. Returns its counts."""
    folder = Path(folder)
    folder.mkdir(parents=True, exist_ok=True)
    lengths = np.array([len(q) for q in quats], dtype=np.int64)
    starts = np.cumsum(lengths) - lengths
    quat = np.concatenate(quats).astype(np.float32) if quats else np.zeros((0, 22, 4), np.float32)
    root = np.concatenate(roots).astype(np.float32) if roots else np.zeros((0, 3), np.float32)
    np.save(folder / f"{split}_quat.npy", quat)
    np.save(folder / f"{split}_root.npy", root)
    np.save(folder / f"{split}_index.npy", np.stack([starts, lengths], axis=1).reshape(-1, 2))
    (folder / f"{split}_clips.json").write_text(json.dumps(list(metas), indent=1))
    return {"clips": len(metas), "frames": int(lengths.sum())}


def write_info(folder: str | Path, fps: float, splits: dict, build: dict) -> None:
    """Write ``dataset.json`` (last, after every split)."""
    info = {"format": FORMAT, "version": VERSION, "fps": fps, "joints": list(JOINT_NAMES),
            "parents": list(PARENTS), "rest_offsets_m": np.round(REST_OFFSETS, 6).tolist(),
            "splits": splits, "build": build}
    Path(folder, "dataset.json").write_text(json.dumps(info, indent=1))
