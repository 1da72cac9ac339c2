"""What a session leaves behind: boxes (npz + json), a BVH, a preview video.

* :func:`write_boxes`: ``boxes.npz`` with ``frame_id (T,) int64``, ``capture_ns (T,) int64``,
  ``t_s (T,) float64`` (seconds from the first frame), ``corners (T, K, 8, 3) float32`` world
  metres (NaN where a part is absent from a frame), ``valid (T, K) bool``, ``confidence
  (T, K) float32``, ``part_ids (K,) int64``, ``part_names (K,) str``; ``boxes.json`` the same
  as lists (plus ``fps``).
* :func:`write_skeleton_bvh`: SkeletonFrames -> BVH via :func:`models.bvh.write_bvh`.
* :class:`PreviewWriter`: frames with masks, tracks and projected boxes drawn
  (:mod:`capture.draw`) beside the generated skeleton in 3D (:mod:`rt.skeleton_view`),
  written with ``cv2.VideoWriter`` (mp4v).
"""

from __future__ import annotations

import json
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from rt.messages import BoxFrame, PartMasks, PointTracks, SkeletonFrame


def write_boxes(out_dir: str | Path, frames: Sequence[BoxFrame], fps: float,
                names: Sequence[str] = (), stem: str = "boxes") -> tuple[Path, Path]:
    """Write ``<stem>.npz`` and ``<stem>.json`` into ``out_dir``; returns both paths."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    ids = sorted({int(p) for f in frames for p in f.part_ids})
    col = {p: i for i, p in enumerate(ids)}
    t, k = len(frames), len(ids)
    corners = np.full((t, k, 8, 3), np.nan, np.float32)
    valid = np.zeros((t, k), bool)
    conf = np.zeros((t, k), np.float32)
    for i, f in enumerate(frames):
        for j, p in enumerate(f.part_ids):
            corners[i, col[int(p)]] = f.corners[j]
            valid[i, col[int(p)]] = f.valid[j]
            conf[i, col[int(p)]] = f.confidence[j]
    frame_id = np.array([f.frame_id for f in frames], np.int64)
    capture_ns = np.array([f.capture_ns for f in frames], np.int64)
    t_s = (capture_ns - capture_ns[0]) / 1e9 if t else np.zeros(0)
    part_names = np.array([names[p] if p < len(names) else f"part{p}" for p in ids])
    npz = out / f"{stem}.npz"
    np.savez_compressed(npz, frame_id=frame_id, capture_ns=capture_ns, t_s=t_s,
                        corners=corners, valid=valid, confidence=conf,
                        part_ids=np.array(ids, np.int64), part_names=part_names)
    js = out / f"{stem}.json"
    js.write_text(json.dumps({
        "fps": fps, "part_ids": ids, "part_names": part_names.tolist(),
        "frames": [{"frame_id": int(frame_id[i]), "t_s": round(float(t_s[i]), 6),
                    "corners": np.round(np.nan_to_num(corners[i]), 5).tolist(),
                    "valid": valid[i].tolist(),
                    "confidence": np.round(conf[i], 4).tolist()} for i in range(t)]}))
    return npz, js


def write_skeleton_bvh(path: str | Path, frames: Sequence[SkeletonFrame], fps: float) -> Path:
    """SkeletonFrames (local quaternions, root translation) -> BVH at ``fps``."""
    from models.bvh import write_bvh
    from models.geometry import quat_to_matrix

    if not frames:
        raise ValueError("no skeleton frames to write")
    rot = quat_to_matrix(np.stack([f.rotations for f in frames]).astype(np.float64))
    root = np.stack([f.root_translation for f in frames]).astype(np.float64)
    write_bvh(path, rot, root, fps)
    return Path(path)


class PreviewWriter:
    """Annotated frames -> a video file. camera: (CameraIntrinsics, world_from_camera) used to
    project the boxes (boxes are skipped when it is unknown). ``mode`` (``--preview``):
    ``camera`` (the camera view: masks, tracks, projected boxes), ``skeleton`` (the generated
    skeleton in 3D over the ground grid, :mod:`rt.skeleton_view`) or ``both`` side by side;
    every frame gets a status line under the views (``status``)."""

    def __init__(self, path: str | Path, fps: float, camera=None,  # noqa: ANN001
                 names: Sequence[str] = (), mode: str = "camera") -> None:
        from rt.skeleton_view import PREVIEW_MODES

        if mode not in PREVIEW_MODES:
            raise ValueError(f"preview mode {mode!r}: expected one of {PREVIEW_MODES}")
        self.path = Path(path)
        self.fps = fps
        self.camera = camera
        self.names = list(names)
        self.mode = mode
        self.draw_input_boxes = False  # puppet-scale boxes beside a human-scale skeleton confuse
        self.view = None
        self.writer = None
        self.frames = 0
        self.last: np.ndarray | None = None

    def camera_view(self, image: np.ndarray, masks: PartMasks | None = None,
                    tracks: PointTracks | None = None, boxes: BoxFrame | None = None,
                    caption: str = "") -> np.ndarray:
        """The camera frame with masks, tracked points, projected boxes and ``caption``."""
        import cv2

        from capture.draw import draw_boxes, draw_tracks, overlay_masks

        img = image if image.ndim == 3 and image.shape[2] == 3 else np.repeat(image, 3, axis=2)
        out = overlay_masks(img, masks.labels) if masks is not None else img.copy()
        if tracks is not None:
            draw_tracks(out, tracks.points, tracks.part_ids, tracks.visible)
        intr, wfc = self.camera if self.camera is not None else (None, None)
        if boxes is not None and intr is not None and wfc is not None:
            order = np.argsort(boxes.part_ids)
            names = [self.names[p] if p < len(self.names) else f"part{p}"
                     for p in boxes.part_ids[order]]
            draw_boxes(out, boxes.corners[order].astype(np.float64), boxes.valid[order],
                       intr, wfc, names)
        if caption:
            cv2.putText(out, caption, (8, 20), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (255, 255, 255),
                        1, cv2.LINE_AA)
        return out

    def skeleton_view(self, height: int, skeleton: SkeletonFrame | None,
                      boxes: BoxFrame | None = None, caption: str = "") -> np.ndarray:
        """The generated skeleton in 3D, ``height`` px; ``boxes`` (the generator's input, in
        the puppet's own scale) are drawn too when given."""
        from rt.skeleton_view import SkeletonView

        if self.view is None or self.view.height != height:
            self.view = SkeletonView(height, height)
        pos = None if skeleton is None else skeleton.positions
        if boxes is None:
            return self.view.render(pos, caption=caption)
        return self.view.render(pos, boxes=boxes.corners, box_valid=boxes.valid,
                                box_parts=[int(p) for p in boxes.part_ids], caption=caption)

    def add(self, image: np.ndarray, masks: PartMasks | None = None,
            tracks: PointTracks | None = None, boxes: BoxFrame | None = None,
            caption: str = "", *, skeleton: SkeletonFrame | None = None,
            skeleton_boxes: BoxFrame | None = None, status: str = "",
            repeat: int = 1) -> None:
        """Write one preview frame (``repeat`` times: frames the recording lost are held)."""
        import cv2

        from rt.skeleton_view import side_by_side

        cam = self.camera_view(image, masks, tracks, boxes, caption) \
            if self.mode in ("camera", "both") else None
        skel = self.skeleton_view(image.shape[0], skeleton, skeleton_boxes
                                  if self.draw_input_boxes else None) \
            if self.mode in ("skeleton", "both") else None
        out = side_by_side(cam, skel, status)
        if self.writer is None:
            h, w = out.shape[:2]
            self.path.parent.mkdir(parents=True, exist_ok=True)
            self.writer = cv2.VideoWriter(str(self.path), cv2.VideoWriter_fourcc(*"mp4v"),
                                          self.fps, (w, h))
            if not self.writer.isOpened():
                raise OSError(f"cannot write video {self.path} (no mp4v encoder?)")
        for _ in range(max(1, int(repeat))):
            self.writer.write(out)
            self.frames += 1
        self.last = out

    def close(self) -> None:
        if self.writer is not None:
            self.writer.release()
            self.writer = None
