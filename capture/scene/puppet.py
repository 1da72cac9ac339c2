"""Box motions for the synthetic scene: a given box motion, or a procedural plush puppet.

A *motion* is anything with ``names`` (K part names), ``half_extents`` ((K, 3) metres, the box of
each part in its own frame), ``duration_s`` (None = endless) and ``pose_at(t) -> (K, 4, 4)``
world_from_part at time ``t`` seconds. World frame: +Y up, ground at y = 0
(:mod:`models.geometry`). A part's box is centred on its frame's origin, aligned with its axes.

* :class:`BoxMotion`: sampled poses ``world_from_part (T, K, 4, 4)`` (or box corners
  ``(T, K, 8, 3)``) at ``fps``; between samples centres move linearly, rotations slerp.
* :class:`ProceduralPuppet`: the built-in default, a ~25 cm humanoid plush (``"humanoid6"``:
  torso, head, two arms, two legs) walking a figure-eight, turning, and waving every few
  seconds; presets ``"upper4"`` (torso, head, arms sitting on the table, turning and waving) and
  ``"box1"`` (one block hopping and tumbling along the path).
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from models.geometry import (
    axis_angle_to_matrix,
    box_to_corners,
    corners_to_box,
    make_transform,
    matrix_to_quat,
    quat_slerp,
    quat_to_matrix,
)

#: The motion model's box encoder takes at most this many parts.
MAX_PARTS = 8
#: Where the procedural puppets walk: just behind the default checkerboard (world metres).
DEFAULT_STAGE = (0.1, 0.0, -0.16)
PRESETS = ("humanoid6", "upper4", "box1")


@dataclass(frozen=True)
class BoxMotion:
    """Sampled rigid box motion.

    world_from_part: (T, K, 4, 4); half_extents: (K, 3) metres; fps: samples per second;
    names: K part names; loop: repeat after the last sample (else hold the last pose).
    """

    world_from_part: np.ndarray
    half_extents: np.ndarray
    fps: float
    names: tuple[str, ...] = ()
    loop: bool = True

    def __post_init__(self) -> None:
        w = np.asarray(self.world_from_part, dtype=np.float64)
        h = np.asarray(self.half_extents, dtype=np.float64)
        if w.ndim != 4 or w.shape[2:] != (4, 4) or w.shape[0] < 1:
            raise ValueError(f"BoxMotion: world_from_part must be (T>=1, K, 4, 4), got {w.shape}")
        k = w.shape[1]
        if not 1 <= k <= MAX_PARTS:
            raise ValueError(f"BoxMotion: 1..{MAX_PARTS} parts supported, got {k}")
        if h.shape != (k, 3) or not np.all(h > 0):
            raise ValueError(f"BoxMotion: half_extents must be (K={k}, 3) and > 0, got {h.shape}")
        det = np.linalg.det(w[..., :3, :3])
        if not np.all(np.isfinite(w)) or np.max(np.abs(det - 1.0)) > 1e-3:
            raise ValueError("BoxMotion: world_from_part must hold finite proper rotations")
        if not self.fps > 0:
            raise ValueError(f"BoxMotion: fps must be > 0, got {self.fps}")
        names = tuple(self.names) or tuple(f"part{i}" for i in range(k))
        if len(names) != k:
            raise ValueError(f"BoxMotion: {len(names)} names for {k} parts")
        object.__setattr__(self, "world_from_part", w)
        object.__setattr__(self, "half_extents", h)
        object.__setattr__(self, "names", names)

    @staticmethod
    def from_corners(corners: np.ndarray, fps: float, names: tuple[str, ...] = (),
                     loop: bool = True) -> BoxMotion:
        """From box corners (T, K, 8, 3) world metres in BOX_CORNER_SIGNS order; the half extents
        are the per-part median over time (boxes are rigid here)."""
        c = np.asarray(corners, dtype=np.float64)
        if c.ndim != 4 or c.shape[2:] != (8, 3):
            raise ValueError(f"BoxMotion.from_corners: corners must be (T, K, 8, 3), got {c.shape}")
        center, axes, half = corners_to_box(c)
        return BoxMotion(make_transform(axes, center), np.median(half, axis=0), fps, names, loop)

    @property
    def num_frames(self) -> int:
        return int(self.world_from_part.shape[0])

    @property
    def duration_s(self) -> float | None:
        return None if self.loop else self.num_frames / self.fps

    def pose_at(self, t: float) -> np.ndarray:
        """(K, 4, 4) world_from_part at ``t`` seconds (linear centres, slerped rotations)."""
        n = self.num_frames
        f = t * self.fps
        f = f % n if self.loop else min(max(f, 0.0), n - 1.0)
        i0 = int(np.floor(f))
        i1 = (i0 + 1) % n if self.loop else min(i0 + 1, n - 1)
        a = f - i0
        w0, w1 = self.world_from_part[i0], self.world_from_part[i1]
        if a < 1e-9 or i0 == i1:
            return w0.copy()
        # box centres move on straight lines, orientations slerp (not a screw motion: the
        # centre path must not bulge between samples of fast-spinning parts)
        q = quat_slerp(matrix_to_quat(w0[:, :3, :3]), matrix_to_quat(w1[:, :3, :3]), a)
        return make_transform(quat_to_matrix(q), (1 - a) * w0[:, :3, 3] + a * w1[:, :3, 3])

    def scaled_to_stage(self, height_m: float = 0.25,
                        stage: tuple[float, float, float] = DEFAULT_STAGE) -> BoxMotion:
        """The same motion scaled to puppet size (e.g. mocap proxy boxes -> a 25 cm puppet).

        Uniform scale so the first frame's vertical extent is ``height_m``; then shifted so the
        lowest corner over the clip touches y = 0 and the first frame is centred over ``stage``.
        """
        w0 = self.world_from_part
        corners = box_to_corners(w0[..., :3, 3], w0[..., :3, :3], self.half_extents)  # (T,K,8,3)
        extent = np.ptp(corners[0, ..., 1])
        s = height_m / max(float(extent), 1e-9)
        w = self.world_from_part.copy()
        w[..., :3, 3] *= s
        shift = np.array([stage[0], 0.0, stage[2]]) - s * corners[0].reshape(-1, 3).mean(0)
        shift[1] = -s * corners[..., 1].min()
        w[..., :3, 3] += shift
        return BoxMotion(w, self.half_extents * s, self.fps, self.names, self.loop)


def _rot(x: float = 0.0, y: float = 0.0, z: float = 0.0) -> np.ndarray:
    """(3, 3) rotation: about X by x, then Y by y, then Z by z (applied right to left as Z@Y@X)."""
    return (axis_angle_to_matrix(np.array([0.0, 0.0, z])) @ axis_angle_to_matrix(
        np.array([0.0, y, 0.0])) @ axis_angle_to_matrix(np.array([x, 0.0, 0.0])))


def _joint(parent: np.ndarray, offset: tuple[float, float, float], rot: np.ndarray,
           center: tuple[float, float, float]) -> np.ndarray:
    """world_from_child (4, 4): joint at ``offset`` in the parent frame, rotated by ``rot``,
    box centre at ``center`` in the child frame."""
    return parent @ make_transform(rot, np.array(offset)) @ make_transform(np.eye(3),
                                                                           np.array(center))


def _smooth_window(t: float, period: float, start: float, length: float) -> float:
    """0..1 envelope: on for ``length`` seconds every ``period`` from ``start``, smooth edges."""
    u = ((t - start) % period) / length
    if u >= 1.0:
        return 0.0
    return float(np.sin(np.pi * u))


@dataclass
class ProceduralPuppet:
    """A lively procedural plush puppet (deterministic function of time).

    preset: ``"humanoid6"`` (default), ``"upper4"`` or ``"box1"``; stage: (3,) world point the
    puppet moves around (on the ground); speed: time scale of the whole motion.
    """

    preset: str = "humanoid6"
    stage: tuple[float, float, float] = DEFAULT_STAGE
    speed: float = 1.0
    names: tuple[str, ...] = field(init=False)
    half_extents: np.ndarray = field(init=False)

    # Part sizes (half extents, metres) of the ~25 cm plush: legs 9 cm, torso 10 cm, head 6.4 cm.
    _SIZES = {
        "torso": (0.045, 0.05, 0.03),
        "head": (0.035, 0.032, 0.032),
        "arm_l": (0.015, 0.04, 0.017),
        "arm_r": (0.015, 0.04, 0.017),
        "leg_l": (0.018, 0.045, 0.02),
        "leg_r": (0.018, 0.045, 0.02),
        "block": (0.035, 0.06, 0.022),
    }
    _PARTS = {
        "humanoid6": ("torso", "head", "arm_l", "arm_r", "leg_l", "leg_r"),
        "upper4": ("torso", "head", "arm_l", "arm_r"),
        "box1": ("block",),
    }

    def __post_init__(self) -> None:
        if self.preset not in self._PARTS:
            raise ValueError(f"unknown puppet preset {self.preset!r}; choose from {PRESETS}")
        self.names = self._PARTS[self.preset]
        self.half_extents = np.array([self._SIZES[n] for n in self.names])

    @property
    def duration_s(self) -> float | None:
        return None

    def _path(self, t: float) -> tuple[np.ndarray, float, float]:
        """Figure-eight walk around the stage: position (3,), heading yaw (rad), speed (m/s)."""
        w = 2 * np.pi / 14.0
        rx, rz = 0.11, 0.05
        p = np.array([rx * np.sin(w * t), 0.0, rz * np.sin(2 * w * t)])
        v = np.array([rx * w * np.cos(w * t), 0.0, 2 * rz * w * np.cos(2 * w * t)])
        return p + np.array(self.stage), float(np.arctan2(v[0], v[2])), float(np.linalg.norm(v))

    def pose_at(self, t: float) -> np.ndarray:
        """(K, 4, 4) world_from_part at ``t`` seconds."""
        t = t * self.speed
        if self.preset == "box1":
            return self._box1(t)
        sz = self._SIZES
        wave = _smooth_window(t, 8.0, 2.0, 3.5)
        if self.preset == "humanoid6":
            pos, yaw, _ = self._path(t)
            step = 2 * np.pi * 1.4 * t
            swing = 0.5 * np.sin(step)
            leg_len = 2 * sz["leg_l"][1]
            hip_y = leg_len * np.cos(swing) + 0.004 * abs(np.sin(step))
            root = make_transform(_rot(y=yaw) @ _rot(x=0.08, z=0.06 * np.sin(step)),
                                  pos + np.array([0.0, hip_y + sz["torso"][1], 0.0]))
        else:  # upper4: sits on the table, sways sideways and turns toward the camera and away
            swing = 0.0
            step = 2 * np.pi * 0.5 * t
            pos = np.array(self.stage) + np.array([0.07 * np.sin(2 * np.pi * t / 9.0), 0.0, 0.0])
            yaw = 0.9 * np.sin(2 * np.pi * t / 7.0)
            root = make_transform(_rot(y=yaw) @ _rot(z=0.1 * np.sin(step)),
                                  pos + np.array([0.0, sz["torso"][1] + 0.002, 0.0]))
        th = sz["torso"]
        out = {"torso": root}
        out["head"] = _joint(root, (0.0, th[1], 0.0),
                             _rot(x=0.15 * np.sin(0.9 * t), y=0.5 * np.sin(0.6 * t + 1.0)),
                             (0.0, sz["head"][1] + 0.003, 0.0))
        for side, sgn in (("l", 1.0), ("r", -1.0)):
            arm_swing = -swing * sgn * 0.8
            lift = 0.15
            wave_roll = 0.0
            if side == "r":
                wave_roll = wave * (2.4 + 0.45 * np.sin(2 * np.pi * 2.2 * t))
                arm_swing *= 1.0 - wave
            roll = sgn * (lift + wave_roll)
            shoulder = (sgn * (th[0] + sz["arm_l"][0] + 0.002), th[1] - 0.012, 0.0)
            out[f"arm_{side}"] = _joint(root, shoulder, _rot(x=arm_swing, z=roll),
                                        (0.0, -sz["arm_l"][1] + 0.01, 0.0))
            if self.preset == "humanoid6":
                leg_swing = swing * sgn
                out[f"leg_{side}"] = _joint(root, (sgn * 0.022, -th[1], 0.0), _rot(x=leg_swing),
                                            (0.0, -sz["leg_l"][1], 0.0))
        return np.stack([out[n] for n in self.names])

    def _box1(self, t: float) -> np.ndarray:
        pos, yaw, _ = self._path(t)
        hop = 0.035 * abs(np.sin(2 * np.pi * 0.7 * t))
        tilt = 0.35 * np.sin(2 * np.pi * 0.35 * t)
        spin = 0.6 * np.sin(2 * np.pi * 0.2 * t)
        r = _rot(y=yaw + spin) @ _rot(z=tilt, x=0.2 * np.sin(2 * np.pi * 0.5 * t))
        h = self._SIZES["block"]
        # lowest point of the tilted block touches y = hop: offset by its vertical half-size.
        half_height = float(np.abs(r[1, :]) @ np.array(h))
        return make_transform(r, pos + np.array([0.0, half_height + hop, 0.0]))[None]

    def to_box_motion(self, seconds: float, fps: float) -> BoxMotion:
        """Sample ``seconds`` of this motion at ``fps`` into a (looping) :class:`BoxMotion`."""
        n = max(1, int(round(seconds * fps)))
        poses = np.stack([self.pose_at(i / fps) for i in range(n)])
        return BoxMotion(poses, self.half_extents, fps, self.names)
