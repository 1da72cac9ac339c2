"""Drawing skeletons and proxy boxes with OpenCV: panels, PNG strips, MP4s, the groupings chart.

A simple pinhole camera (:class:`Camera`) looks at a target from an azimuth / elevation /
distance; world frame of :mod:`models.geometry` (+Y up), camera frame OpenCV's. Bones are blue
on the left side, red on the right, grey in the middle; each box slot has its own colour.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from models.geometry import BOX_EDGES
from models.skeleton import CANONICAL, JOINT_NAMES, PARENTS, REST_PELVIS_HEIGHT

BOX_COLORS = ((0, 165, 255), (60, 180, 75), (200, 130, 0), (180, 30, 145), (0, 200, 200),
              (128, 128, 0), (75, 25, 230), (40, 110, 170))  # BGR, one per slot
_SIDE = tuple((200, 90, 30) if n.startswith("left") else (40, 40, 220) if n.startswith("right")
              else (90, 90, 90) for n in JOINT_NAMES)


@dataclass(frozen=True)
class Camera:
    """Pinhole camera: image size (w, h) px, focal length f px, looking at ``target`` (3,) from
    ``azimuth_deg`` (0 = from +Z, i.e. in front of a character facing +Z), ``elevation_deg``,
    ``distance_m``."""

    size: tuple[int, int] = (240, 320)
    f: float = 330.0
    azimuth_deg: float = 25.0
    elevation_deg: float = 12.0
    distance_m: float = 4.2

    def cam_from_world(self, target: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """(R (3, 3), t (3,)) with p_cam = R @ p_world + t."""
        az, el = np.radians(self.azimuth_deg), np.radians(self.elevation_deg)
        eye = np.asarray(target, float) + self.distance_m * np.array(
            [np.sin(az) * np.cos(el), np.sin(el), np.cos(az) * np.cos(el)])
        z = np.asarray(target, float) - eye
        z /= np.linalg.norm(z)
        x = np.cross(z, [0.0, 1.0, 0.0])
        x /= np.linalg.norm(x)
        r = np.stack([x, np.cross(z, x), z])  # rows: camera axes in world
        return r, -r @ eye

    def project(self, points: np.ndarray, target: np.ndarray) -> np.ndarray:
        """Pixels (..., 2) of world points (..., 3); points behind the camera go far away."""
        r, t = self.cam_from_world(target)
        pc = np.asarray(points, float) @ r.T + t
        z = np.where(pc[..., 2] > 0.05, pc[..., 2], np.nan)
        w, h = self.size
        uv = np.stack([self.f * pc[..., 0] / z + w / 2, self.f * pc[..., 1] / z + h * 0.55], -1)
        return np.nan_to_num(uv, nan=-1e4)


def _pt(p: np.ndarray) -> tuple[int, int]:
    return int(np.clip(round(p[0]), -10000, 10000)), int(np.clip(round(p[1]), -10000, 10000))


def draw_panel(positions: np.ndarray, corners: np.ndarray | None = None,
               valid: np.ndarray | None = None, camera: Camera = Camera(),
               target: np.ndarray | None = None, label: str = "") -> np.ndarray:
    """One frame: positions (22, 3); corners (K, 8, 3) and valid (K,) optional.
    Returns a BGR uint8 image (h, w, 3)."""
    import cv2

    w, h = camera.size
    img = np.full((h, w, 3), 250, np.uint8)
    pos = np.asarray(positions, float)
    tgt = np.array([pos[0, 0], 0.9, pos[0, 2]]) if target is None else np.asarray(target)
    g = np.arange(-3.0, 3.01, 0.5)
    cx, cz = np.round(tgt[0] * 2) / 2, np.round(tgt[2] * 2) / 2
    for a in g:  # ground grid, 0.5 m
        for line in (([cx + a, 0, cz - 3], [cx + a, 0, cz + 3]),
                     ([cx - 3, 0, cz + a], [cx + 3, 0, cz + a])):
            uv = camera.project(np.array(line), tgt)
            cv2.line(img, _pt(uv[0]), _pt(uv[1]), (215, 215, 215), 1, cv2.LINE_AA)
    uv = camera.project(pos, tgt)
    for j in range(1, len(PARENTS)):
        cv2.line(img, _pt(uv[PARENTS[j]]), _pt(uv[j]), _SIDE[j], 3, cv2.LINE_AA)
    for j in range(len(PARENTS)):
        cv2.circle(img, _pt(uv[j]), 3, (30, 30, 30), -1, cv2.LINE_AA)
    if corners is not None:
        cuv = camera.project(np.asarray(corners, float), tgt)  # (K, 8, 2)
        for k in range(len(cuv)):
            if valid is not None and not valid[k]:
                continue
            col = BOX_COLORS[k % len(BOX_COLORS)]
            for a, b in BOX_EDGES:
                cv2.line(img, _pt(cuv[k, a]), _pt(cuv[k, b]), col, 2, cv2.LINE_AA)
    if label:
        cv2.putText(img, label, (6, 16), cv2.FONT_HERSHEY_SIMPLEX, 0.42, (20, 20, 20), 1,
                    cv2.LINE_AA)
    return img


def render_strip(positions: np.ndarray, rows: Sequence[tuple[str, np.ndarray, np.ndarray]],
                 fps: float, columns: int = 6, camera: Camera = Camera(),
                 title: str = "") -> np.ndarray:
    """A PNG strip: one row per (label, corners (T, K, 8, 3), valid (T, K)), ``columns``
    evenly spaced frames of the clip. positions: (T, 22, 3). Returns BGR uint8."""
    import cv2

    t = len(positions)
    frames = np.linspace(0, t - 1, min(columns, t)).round().astype(int)
    out_rows = []
    for label, corners, valid in rows:
        panels = [draw_panel(positions[f], corners[f], valid[f], camera,
                             label=f"{label}  t={f / fps:.1f}s") for f in frames]
        out_rows.append(np.concatenate(panels, axis=1))
    img = np.concatenate(out_rows, axis=0)
    if title:
        bar = np.full((26, img.shape[1], 3), 255, np.uint8)
        cv2.putText(bar, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.5, (0, 0, 0), 1,
                    cv2.LINE_AA)
        img = np.concatenate([bar, img], axis=0)
    return img


def write_video(path: str | Path, positions: np.ndarray,
                rows: Sequence[tuple[str, np.ndarray, np.ndarray]], fps: float,
                camera: Camera = Camera()) -> int:
    """MP4 ('mp4v') with the panels of every row side by side; returns frames written."""
    import cv2

    w, h = camera.size
    size = (w * len(rows), h)
    vw = cv2.VideoWriter(str(path), cv2.VideoWriter_fourcc(*"mp4v"), float(fps), size)
    if not vw.isOpened():
        raise OSError(f"cannot open a video writer for {path}")
    try:
        for f in range(len(positions)):
            panels = [draw_panel(positions[f], c[f], v[f], camera, label=f"{lab} {f / fps:.1f}s")
                      for lab, c, v in rows]
            vw.write(np.ascontiguousarray(np.concatenate(panels, axis=1)))
    finally:
        vw.release()
    return len(positions)


def render_groupings(groupings: dict[str, tuple], columns: int = 4) -> np.ndarray:
    """Every grouping's boxes on the canonical rest pose (front view). Returns BGR uint8."""
    from distill.proxy_boxes import fit_boxes

    pos = CANONICAL.rest_positions() + np.array([0.0, REST_PELVIS_HEIGHT, 0.0])
    rot = np.broadcast_to(np.eye(3), (1, 22, 3, 3))
    cam = Camera(size=(260, 300), f=300.0, azimuth_deg=20.0, elevation_deg=8.0, distance_m=4.4)
    panels = []
    for name, boxes in groupings.items():
        corners = fit_boxes(pos[None], boxes, rotations=rot)[0]
        panels.append(draw_panel(pos, corners, None, cam,
                                 label=f"{name}: {len(boxes)} box{'es' * (len(boxes) > 1)}"))
    while len(panels) % columns:
        panels.append(np.full_like(panels[0], 255))
    rows = [np.concatenate(panels[i:i + columns], axis=1) for i in range(0, len(panels), columns)]
    return np.concatenate(rows, axis=0)
