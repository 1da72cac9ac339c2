"""The generated skeleton drawn in 3D over the ground grid, with OpenCV (no GL, no matplotlib).

:class:`SkeletonView` renders one frame: a perspective view from a virtual camera that
follows the character (its pelvis, smoothed, so the walk is seen moving over the grid), the
ground grid (1 m lines, 0.25 m minor lines, fixed in the world), the skeleton's shadow on the
ground, the 20 fps boxes the generator was given (thin, in the part colours of the camera
view), and the bones: the character's left side blue, its right side red, the spine and head
white. Frames are in the canonical world frame (metres, +Y up, the character faces +Z): the
virtual camera looks at the character's front-left from ``azimuth_deg`` (0 = straight at its
front) and ``elevation_deg`` above the ground.

:func:`side_by_side` puts the camera view and the skeleton view next to each other (same
height) with one status line under both; :data:`PREVIEW_MODES` are the ``--preview`` choices.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

from models.geometry import BOX_EDGES
from models.skeleton import JOINT_NAMES, PARENTS

PREVIEW_MODES = ("camera", "skeleton", "both")

BACKGROUND = (46, 40, 36)  # BGR, a dark blue-grey
GRID_MINOR = (72, 66, 60)
GRID_MAJOR = (110, 102, 94)
SHADOW = (30, 26, 24)
LEFT = (235, 150, 60)  # the character's left side: blue (BGR)
RIGHT = (70, 80, 235)  # its right side: red
CENTRE = (235, 235, 235)
TEXT = (235, 235, 235)
FONT = cv2.FONT_HERSHEY_SIMPLEX


def _side(name: str) -> tuple[int, int, int]:
    return LEFT if name.startswith("left_") else RIGHT if name.startswith("right_") else CENTRE


BONE_COLOURS: tuple[tuple[int, int, int], ...] = tuple(_side(n) for n in JOINT_NAMES)


class SkeletonView:
    """A follow camera over the ground grid (module docstring). ``width`` x ``height`` px."""

    def __init__(self, width: int = 480, height: int = 480, *, azimuth_deg: float = 35.0,
                 elevation_deg: float = 18.0, distance_m: float = 3.6, fov_deg: float = 50.0,
                 follow: float = 0.15) -> None:
        if width < 64 or height < 64:
            raise ValueError(f"skeleton view {width}x{height}: at least 64x64 px")
        self.width, self.height = int(width), int(height)
        self.az, self.el = math.radians(azimuth_deg), math.radians(elevation_deg)
        self.distance = float(distance_m)
        self.focal = 0.5 * self.height / math.tan(math.radians(fov_deg) / 2)
        self.follow = float(follow)
        self.target: np.ndarray | None = None  # the point looked at (smoothed pelvis, y 0.9)

    # ------------------------------------------------------------------ camera

    def _look(self, pelvis: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """(camera_from_world rotation (3, 3), eye (3,)) for this frame."""
        if pelvis is not None and np.all(np.isfinite(pelvis)):
            goal = np.array([pelvis[0], 0.9, pelvis[2]])
            self.target = goal if self.target is None else \
                self.target + self.follow * (goal - self.target)
        target = self.target if self.target is not None else np.array([0.0, 0.9, 0.0])
        offset = np.array([math.sin(self.az) * math.cos(self.el), math.sin(self.el),
                           math.cos(self.az) * math.cos(self.el)]) * self.distance
        eye = target + offset
        fwd = (target - eye) / np.linalg.norm(target - eye)  # camera +Z
        right = np.cross(fwd, [0.0, 1.0, 0.0])
        right /= np.linalg.norm(right)  # camera +X (image right)
        down = np.cross(fwd, right)  # camera +Y (image down)
        return np.stack([right, down, fwd]), eye

    def project(self, points: np.ndarray, rot: np.ndarray, eye: np.ndarray
                ) -> tuple[np.ndarray, np.ndarray]:
        """World points (N, 3) -> pixels (N, 2) float and in-front mask (N,)."""
        cam = (np.asarray(points, np.float64) - eye) @ rot.T
        z = cam[:, 2]
        front = z > 0.05
        zs = np.where(front, z, 1.0)
        px = np.stack([self.width / 2 + self.focal * cam[:, 0] / zs,
                       self.height / 2 + self.focal * cam[:, 1] / zs], axis=1)
        return px, front

    # ------------------------------------------------------------------ drawing

    def _line(self, img: np.ndarray, a: np.ndarray, b: np.ndarray, rot: np.ndarray,
              eye: np.ndarray, colour: tuple[int, int, int], thickness: int = 1) -> None:
        px, front = self.project(np.stack([a, b]), rot, eye)
        if front.all() and np.all(np.abs(px) < 1e5):
            cv2.line(img, tuple(np.round(px[0]).astype(int)), tuple(np.round(px[1]).astype(int)),
                     colour, thickness, cv2.LINE_AA)

    def _grid(self, img: np.ndarray, rot: np.ndarray, eye: np.ndarray) -> None:
        centre = self.target if self.target is not None else np.zeros(3)
        half, step = 4.0, 0.25
        x0 = math.floor((centre[0] - half) / step) * step
        z0 = math.floor((centre[2] - half) / step) * step
        n = int(round(2 * half / step)) + 1
        for i in range(n):
            for axis in (0, 2):
                v = (x0 if axis == 0 else z0) + i * step
                major = abs(v - round(v)) < 1e-6
                if axis == 0:
                    a, b = np.array([v, 0, z0]), np.array([v, 0, z0 + 2 * half])
                else:
                    a, b = np.array([x0, 0, v]), np.array([x0 + 2 * half, 0, v])
                # clip the far part in front of the camera by splitting into pieces
                pieces = np.linspace(0, 1, 9)
                for s, t in zip(pieces[:-1], pieces[1:], strict=True):
                    self._line(img, a + s * (b - a), a + t * (b - a), rot, eye,
                               GRID_MAJOR if major else GRID_MINOR)

    def render(self, positions: np.ndarray | None, *, boxes: np.ndarray | None = None,
               box_valid: np.ndarray | None = None, box_parts: Sequence[int] = (),
               caption: str = "") -> np.ndarray:
        """One frame (H, W, 3) uint8 BGR: positions (22, 3) world metres (None: no skeleton
        yet, the grid alone and a note), boxes (K, 8, 3) world metres with ``box_valid`` (K,)
        and ``box_parts`` (K,) part indices for the colours."""
        from capture.draw import PALETTE

        img = np.empty((self.height, self.width, 3), np.uint8)
        img[:] = BACKGROUND
        pos = None if positions is None else np.asarray(positions, np.float64)
        if pos is not None and not np.all(np.isfinite(pos)):
            pos = None
        rot, eye = self._look(None if pos is None else pos[0])
        self._grid(img, rot, eye)
        if boxes is not None:
            for k, corners in enumerate(np.asarray(boxes, np.float64)):
                if box_valid is not None and not box_valid[k]:
                    continue
                if not np.all(np.isfinite(corners)):
                    continue
                part = int(box_parts[k]) if k < len(box_parts) else k
                colour = tuple(int(0.6 * c) for c in PALETTE[part % len(PALETTE)])
                for i, j in BOX_EDGES:
                    self._line(img, corners[i], corners[j], rot, eye, colour, 1)
        if pos is not None:
            shadow = pos * np.array([1.0, 0.0, 1.0])
            for j, p in enumerate(PARENTS):
                if p >= 0:
                    self._line(img, shadow[j], shadow[p], rot, eye, SHADOW, 3)
            # far bones first, so the near ones are drawn over them
            cam_z = ((pos - eye) @ rot.T)[:, 2]
            order = sorted((j for j, p in enumerate(PARENTS) if p >= 0),
                           key=lambda j: -(cam_z[j] + cam_z[PARENTS[j]]))
            thick = max(2, round(self.height / 160))
            for j in order:
                self._line(img, pos[j], pos[PARENTS[j]], rot, eye, BONE_COLOURS[j], thick)
            px, front = self.project(pos, rot, eye)
            for j in range(len(pos)):
                if front[j] and np.all(np.abs(px[j]) < 1e5):
                    cv2.circle(img, tuple(np.round(px[j]).astype(int)), thick + 1,
                               BONE_COLOURS[j], -1, cv2.LINE_AA)
            head = px[JOINT_NAMES.index("head")]
            if front[JOINT_NAMES.index("head")] and np.all(np.abs(head) < 1e5):
                cv2.circle(img, tuple(np.round(head).astype(int)), 3 * thick, CENTRE, thick,
                           cv2.LINE_AA)
        else:
            cv2.putText(img, "no skeleton yet", (12, self.height // 2), FONT, 0.6, TEXT, 1,
                        cv2.LINE_AA)
        cv2.putText(img, "generated skeleton", (8, 20), FONT, 0.5, TEXT, 1, cv2.LINE_AA)
        if caption:
            cv2.putText(img, caption, (8, 40), FONT, 0.45, TEXT, 1, cv2.LINE_AA)
        return img


def side_by_side(left: np.ndarray | None, right: np.ndarray | None, status: str = ""
                 ) -> np.ndarray:
    """The two views next to each other (the right one scaled to the left's height) above a
    status line; either may be None (one view only)."""
    views = [v for v in (left, right) if v is not None]
    if not views:
        raise ValueError("side_by_side: no view to draw")
    h = views[0].shape[0]
    scaled = [v if v.shape[0] == h else
              cv2.resize(v, (max(1, round(v.shape[1] * h / v.shape[0])), h)) for v in views]
    row = np.concatenate(scaled, axis=1)
    if not status:
        return row
    band = np.zeros((26, row.shape[1], 3), np.uint8)
    cv2.putText(band, status, (8, 18), FONT, 0.5, TEXT, 1, cv2.LINE_AA)
    return np.concatenate([row, band], axis=0)
