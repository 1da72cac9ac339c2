"""The built-in synthetic puppet scene: rendered frames with full ground truth.

Usage (stable API)::

    from capture.sources.synthetic import SyntheticScene, SyntheticSource, OccluderSpec

    scene = SyntheticScene()                      # 6-part humanoid plush, 640x480, 30 fps
    scene = SyntheticScene("upper4")              # presets: "humanoid6", "upper4", "box1"
    scene = SyntheticScene(occluder=True, noise_std=2.0, seed=3)   # hand passes over parts
    scene = SyntheticScene(BoxMotion(world_from_part, half_extents, fps=30))  # (T,K,4,4),(K,3)
    scene = SyntheticScene(BoxMotion.from_corners(corners, fps=30))           # (T,K,8,3)

    frame = scene.render(frame_id)                # deterministic CapturedFrame for that index
    frame.image        # (H, W, 3) uint8 BGR
    frame.depth        # (H, W) float32 metres along camera Z (every pixel valid)
    frame.intrinsics   # CameraIntrinsics (== scene.intrinsics), no distortion
    frame.world_from_camera   # (4, 4), world +Y up, origin = board corner 0 on the ground
    frame.gt.labels    # (H, W) uint8: 0 background/hand, k + 1 = part k
    frame.gt.world_from_part, frame.gt.half_extents, frame.gt.corners   # (K,4,4), (K,3), (K,8,3)
    frame.gt.visible_frac, frame.gt.visible_px, frame.gt.silhouette_px, frame.gt.occluder_mask
    frame.meta         # {"t_s": time in seconds, "part_names": (...), "source": "synthetic"}

    for frame in SyntheticSource(scene, n_frames=90).frames():   # offline/eval: all, in order
        ...
    src = SyntheticSource(scene)                  # live: reader thread paced at scene.fps
    src.open(); frame = src.read_latest(timeout=1.0); src.close()

Constructor knobs (keywords): width, height, hfov_deg (60) or intrinsics; camera placement by
camera_distance_m (1.0), camera_elevation_deg (30, looking down), camera_azimuth_deg (0 =
camera on the puppet's front, +Z side), target (look-at point) or an explicit
world_from_camera; fps (30; frame i is at t = i / fps); n_frames (None = endless for looping
motions); board (Checkerboard 9x6, 25 mm, corner 0 at the world origin, lying on y = 0);
occluder (False / True / OccluderSpec); noise_std (sensor noise, grey levels); seed (textures
and noise). A BoxMotion with ``loop=False`` ends after its last sample (n_frames follows).
Procedural puppets walk around DEFAULT_STAGE = (0.1, 0, -0.16), just behind the board.
Use ``BoxMotion.scaled_to_stage(0.25)`` to fit a mocap clip's proxy boxes to puppet size.
"""

from __future__ import annotations

import math
import time
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from capture.board import Checkerboard
from capture.scene.puppet import DEFAULT_STAGE, ProceduralPuppet
from capture.scene.render import LIGHT_WORLD, BoxRenderer, draw_hand, render_background
from capture.scene.textures import box_textures, skin_texture
from capture.sources.base import EndOfStream, FrameSource, Grab
from capture.types import CameraIntrinsics, CapturedFrame, GroundTruth
from models.geometry import box_to_corners, invert_transform, look_at

_BACKGROUNDS: dict[tuple[object, ...], tuple[np.ndarray, np.ndarray]] = {}


def _background(intr: CameraIntrinsics, world_from_camera: np.ndarray,
                board: Checkerboard) -> tuple[np.ndarray, np.ndarray]:
    """render_background, cached per camera and board (the background is static; ~1 s)."""
    key = (intr, world_from_camera.round(9).tobytes(), board)
    if key not in _BACKGROUNDS:
        if len(_BACKGROUNDS) >= 8:
            _BACKGROUNDS.pop(next(iter(_BACKGROUNDS)))
        _BACKGROUNDS[key] = render_background(intr, world_from_camera, board)
    img, depth = _BACKGROUNDS[key]
    return img, depth


class Motion(Protocol):
    """What the scene animates: K boxes over time (see :mod:`capture.scene.puppet`)."""

    names: tuple[str, ...]
    half_extents: np.ndarray

    @property
    def duration_s(self) -> float | None: ...

    def pose_at(self, t: float) -> np.ndarray: ...


@dataclass(frozen=True)
class OccluderSpec:
    """A hand sweeping across the stage, in front of the puppet.

    Every ``period_s`` seconds (first at ``start_s``) the palm crosses ``sweep_m`` metres of the
    stage in ``pass_s`` seconds at ``height_m`` above the ground, ``toward_camera_m`` in front
    of the stage centre; passes alternate direction; palm radius ``radius_m``.
    """

    period_s: float = 5.0
    pass_s: float = 2.0
    start_s: float = 1.0
    sweep_m: float = 0.5
    height_m: float = 0.12
    toward_camera_m: float = 0.12
    radius_m: float = 0.04


class SyntheticScene:
    """A textured box puppet on a table with a checkerboard, seen by a known camera."""

    def __init__(self, motion: str | Motion = "humanoid6", *, width: int = 640,
                 height: int = 480, hfov_deg: float = 60.0,
                 intrinsics: CameraIntrinsics | None = None, camera_distance_m: float = 1.0,
                 camera_elevation_deg: float = 30.0, camera_azimuth_deg: float = 0.0,
                 target: tuple[float, float, float] | None = None,
                 world_from_camera: np.ndarray | None = None, fps: float = 30.0,
                 n_frames: int | None = None, board: Checkerboard | None = None,
                 occluder: bool | OccluderSpec = False, noise_std: float = 0.0,
                 seed: int = 0) -> None:
        if not fps > 0:
            raise ValueError(f"SyntheticScene: fps must be > 0, got {fps}")
        self.motion: Motion = ProceduralPuppet(motion) if isinstance(motion, str) else motion
        self.fps = float(fps)
        self.intrinsics = intrinsics or CameraIntrinsics.from_fov(width, height, hfov_deg)
        if self.intrinsics.dist and any(self.intrinsics.dist):
            raise ValueError("SyntheticScene: the renderer draws undistorted images only")
        self.board = board or Checkerboard()
        self.stage = np.array(getattr(self.motion, "stage", DEFAULT_STAGE), dtype=np.float64)
        if world_from_camera is None:
            tgt = np.array(target) if target is not None else self.stage + np.array(
                [0.0, 0.09, 0.08])
            el, az = math.radians(camera_elevation_deg), math.radians(camera_azimuth_deg)
            eye = tgt + camera_distance_m * np.array(
                [math.cos(el) * math.sin(az), math.sin(el), math.cos(el) * math.cos(az)])
            world_from_camera = look_at(eye, tgt)
        self.world_from_camera = np.asarray(world_from_camera, dtype=np.float64)
        self.camera_from_world = invert_transform(self.world_from_camera)
        duration = self.motion.duration_s
        self.n_frames = n_frames if n_frames is not None else (
            None if duration is None else max(1, math.ceil(duration * self.fps - 1e-9)))
        if isinstance(occluder, bool):
            occluder = OccluderSpec() if occluder else None
        self.occluder = occluder
        self.noise_std = float(noise_std)
        self.seed = seed
        half = np.asarray(self.motion.half_extents, dtype=np.float64)
        self.background, self.background_depth = _background(
            self.intrinsics, self.world_from_camera, self.board)
        light_cam = self.camera_from_world[:3, :3] @ LIGHT_WORLD
        textures = [box_textures(seed, k, half[k]) for k in range(len(half))]
        self._boxes = BoxRenderer(self.intrinsics, half, textures, light_cam)
        h, w = self.intrinsics.height, self.intrinsics.width
        self._skin = skin_texture(seed, h, w) if occluder is not None else None
        self._noise: list[np.ndarray] = []
        if self.noise_std > 0:
            rng = np.random.default_rng([seed, 7])
            for _ in range(4):
                n = rng.normal(0.0, self.noise_std, size=(h, w, 3))
                self._noise.append(np.clip(n, -127, 127).round().astype(np.int16))

    # ------------------------------------------------------------------ properties

    @property
    def num_parts(self) -> int:
        return len(self.motion.half_extents)

    @property
    def part_names(self) -> tuple[str, ...]:
        return tuple(self.motion.names)

    @property
    def half_extents(self) -> np.ndarray:
        """(K, 3) metres."""
        return np.asarray(self.motion.half_extents, dtype=np.float64)

    def time_of(self, frame_id: int) -> float:
        """Scene time in seconds of frame ``frame_id``."""
        return frame_id / self.fps

    def part_poses(self, frame_id: int) -> np.ndarray:
        """(K, 4, 4) world_from_part of frame ``frame_id``."""
        return self.motion.pose_at(self.time_of(frame_id))

    def palm_world(self, t: float) -> tuple[np.ndarray, int] | None:
        """(3,) world palm centre and pass index at time t, or None when no hand is in view."""
        o = self.occluder
        if o is None or t < o.start_s:
            return None
        n, r = divmod(t - o.start_s, o.period_s)
        if r > o.pass_s:
            return None
        u = r / o.pass_s
        direction = 1.0 if int(n) % 2 else -1.0
        x = self.stage[0] + direction * (u - 0.5) * o.sweep_m
        y = o.height_m + 0.025 * math.sin(math.pi * u)
        return np.array([x, y, self.stage[2] + o.toward_camera_m]), int(n)

    # ------------------------------------------------------------------ rendering

    def render_grab(self, frame_id: int) -> Grab:
        """Render frame ``frame_id`` (image, depth, GT) without stamping it."""
        t = self.time_of(frame_id)
        world_from_part = self.part_poses(frame_id)
        half = self.half_extents
        image = self.background.copy()
        depth = self.background_depth.copy()
        labels = np.zeros(depth.shape, dtype=np.uint8)
        camera_from_part = self.camera_from_world[None] @ world_from_part
        silhouette = self._boxes.draw(image, depth, labels, camera_from_part)
        k = self.num_parts
        x0, y0, x1, y1 = self._boxes.last_bbox  # labels are 0 outside what draw() wrote
        counts = np.bincount(labels[y0:y1, x0:x1].ravel(), minlength=k + 1)[1 : k + 1]
        occ_mask = None
        visible = counts
        palm = self.palm_world(t)
        if self.occluder is not None:
            occ_mask = np.zeros(labels.shape, dtype=bool)
        if palm is not None and self._skin is not None:
            palm_cam = self.camera_from_world[:3, :3] @ palm[0] + self.camera_from_world[:3, 3]
            arm_dir = (1.0, 0.45) if palm[1] % 2 == 0 else (-1.0, 0.45)
            before = labels.copy()
            occ_mask = draw_hand(image, depth, labels, self._skin, self.intrinsics.matrix,
                                 palm_cam, self.occluder.radius_m, arm_dir)
            hidden = np.bincount(before[occ_mask], minlength=k + 1)[1 : k + 1]
            visible = counts - hidden
        frac = np.where(counts > 0, visible / np.maximum(counts, 1), 0.0)
        if self._noise:
            n = self._noise[frame_id % len(self._noise)]
            image = np.clip(image.astype(np.int16) + np.roll(n, frame_id * 37, axis=0), 0,
                            255).astype(np.uint8)
        corners = box_to_corners(world_from_part[:, :3, 3], world_from_part[:, :3, :3], half)
        gt = GroundTruth(labels=labels, world_from_part=world_from_part, half_extents=half,
                         corners=corners, visible_frac=frac, visible_px=visible.astype(np.int64),
                         silhouette_px=silhouette, occluder_mask=occ_mask)
        meta: dict[str, object] = {"t_s": t, "part_names": self.part_names,
                                   "source": "synthetic"}
        return Grab(image=image, depth=depth, world_from_camera=self.world_from_camera.copy(),
                    gt=gt, meta=meta)

    def render(self, frame_id: int, capture_ns: int | None = None) -> CapturedFrame:
        """Frame ``frame_id`` as a CapturedFrame (capture_ns = now unless given)."""
        g = self.render_grab(frame_id)
        stamp = time.monotonic_ns() if capture_ns is None else capture_ns
        return CapturedFrame(frame_id, stamp, g.image, g.depth, self.intrinsics,
                             g.world_from_camera, g.gt, g.meta)


class SyntheticSource(FrameSource):
    """The synthetic scene as a frame source.

    scene: a SyntheticScene (default: the 6-part humanoid); realtime: pace the reader thread at
    the scene's fps with read-latest semantics (False: as fast as possible, lossless);
    n_frames: stop after this many frames (default: the scene's, endless for looping motions).
    ``frames()`` renders frames 0, 1, 2, ... deterministically without a thread.
    """

    def __init__(self, scene: SyntheticScene | None = None, *, realtime: bool = True,
                 n_frames: int | None = None, **kwargs: object) -> None:
        self.scene = scene or SyntheticScene()
        super().__init__("synthetic", lossless=not realtime,
                         pace_fps=self.scene.fps if realtime else None, **kwargs)  # type: ignore[arg-type]
        self.n_frames = n_frames if n_frames is not None else self.scene.n_frames
        self._index = 0

    @property
    def intrinsics(self) -> CameraIntrinsics:
        return self.scene.intrinsics

    def _open_backend(self) -> None:
        self._index = 0

    def _read(self) -> Grab:
        if self.n_frames is not None and self._index >= self.n_frames:
            raise EndOfStream
        grab = self.scene.render_grab(self._index)
        self._index += 1
        return grab

    def _skip(self) -> bool:
        """The rate cap leaves frame ``_index`` out: not rendered (a camera's sensor costs the
        host nothing for a frame nobody reads; rendering is this source's whole cost)."""
        if self.n_frames is not None and self._index >= self.n_frames:
            return False  # let _read end the stream
        self._index += 1
        return True

    def _close_backend(self) -> None:
        pass
