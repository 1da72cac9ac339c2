"""Explicit joint maps: where each of the 22 canonical joints sits on a source skeleton.

A :class:`JointMap` gives every canonical joint (:data:`models.skeleton.JOINT_NAMES`) a
:class:`Point` on the source: a source joint (``"Hips"``), a point part-way to one of its
children (``Point("Spine", toward="Chest", alpha=0.5)``) or a point fixed in a joint's local
frame (``Point("left_ankle", offset=(0.10, -0.04, 0.0))``, source units). The point's
``joint`` also lends its rotation, which gives the twist of single-child bones and the whole
rotation of leaf joints (head, toes, wrists).

How each source's missing joints are handled (documented here, once):

* **Bandai-Namco** (22 joints): one-to-one except the pelvis (raised 30 % towards Spine: the
  rig's Hips sit at hip height, the canonical pelvis 8 cm above the hips), spine2/spine3 (Chest
  and a point above it) and the head (3.5 cm along the Head bone, whose End Site is empty).
* **ReActIdle** (19-joint Blender rig, no hands, no toes): the pelvis is raised 7 cm in its
  frame (the rig's pelvis sits at hip height); spine1-3 and collars are points along spine,
  spine.001-neck and shoulder-upper_arm; the head is fixed in the face bone; wrists are the
  forearm End Sites (wrist rotation = forearm rotation); toes lie on the foot End Sites.
* **DeepMimic** (15 bodies, no collars, toes, head or spine joints): pelvis 8 cm above the root
  (hip height), spine1 up the root body, spine2/spine3/collars fixed in the chest frame,
  neck/head fixed in the neck (head) body, toes fixed in the ankle (foot) body; wrists are its
  fixed wrist joints. Its head has no own rotation, so the head's local rotation is identity.

``correction`` names how the source's rest pose relates to the canonical T-pose (see
:mod:`distill.retarget`): ``"rest"`` takes it from the rest pose (a T-pose or arms-down pose,
any facing: canonical, DeepMimic); ``"motion"`` estimates it from the motion, for rigs whose
rest pose is no pose (Bandai-Namco: every bone along its parent's X axis) or whose rest twist
disagrees with the anatomical hinge convention (ReActIdle's Blender arms: 45-60 deg off the
elbow-hinge twist, measured; DeepMimic's rest agrees with it to < 1 deg at the knees/elbows).
"""

from __future__ import annotations

import json
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path

from models.skeleton import JOINT_NAMES


class RetargetError(ValueError):
    """A source that cannot be retargeted; the message names the joint or setting."""


@dataclass(frozen=True)
class Point:
    """A canonical joint's place on the source: ``joint``'s position moved ``alpha`` of the way
    to ``toward`` (a descendant joint), plus ``offset`` (3,) in ``joint``'s local frame."""

    joint: str
    toward: str | None = None
    alpha: float = 0.0
    offset: tuple[float, float, float] | None = None

    def names(self) -> list[str]:
        return [self.joint] + ([self.toward] if self.toward else [])


@dataclass(frozen=True)
class JointMap:
    """Canonical joint name -> :class:`Point`, for every one of the 22 canonical joints."""

    name: str
    points: Mapping[str, Point]
    correction: str = "rest"
    licence: str = "unknown"
    required: tuple[str, ...] = field(init=False)

    def __post_init__(self) -> None:
        missing = [j for j in JOINT_NAMES if j not in self.points]
        extra = [j for j in self.points if j not in JOINT_NAMES]
        if missing or extra:
            raise RetargetError(f"joint map {self.name!r}: canonical joints missing {missing}, "
                                f"unknown {extra}")
        if self.correction not in ("rest", "motion"):
            raise RetargetError(f"joint map {self.name!r}: correction must be 'rest' or "
                                f"'motion', got {self.correction!r}")
        req = dict.fromkeys(n for j in JOINT_NAMES for n in self.points[j].names())
        object.__setattr__(self, "required", tuple(req))

    def missing(self, source_names: Sequence[str]) -> list[str]:
        have = set(source_names)
        return [n for n in self.required if n not in have]

    def check(self, source_names: Sequence[str], clip: str = "") -> None:
        """Raise :class:`RetargetError` naming every required source joint that is absent."""
        miss = self.missing(source_names)
        if miss:
            users = {n: [j for j in JOINT_NAMES if n in self.points[j].names()] for n in miss}
            detail = "; ".join(f"{n!r} (for canonical {', '.join(u)})" for n, u in users.items())
            raise RetargetError(f"{clip + ': ' if clip else ''}joint map {self.name!r} needs "
                                f"source joint {detail}, absent from the skeleton "
                                f"({', '.join(source_names)})")


def _sym(left: dict[str, Point], center: dict[str, Point], swap: tuple[str, str]) -> dict:
    """Mirror left-side entries to the right by swapping the name token ``swap``."""
    a, b = swap
    out = dict(center)
    for k, p in left.items():
        out[k] = p
        mirrored = Point(p.joint.replace(a, b), p.toward.replace(a, b) if p.toward else None,
                         p.alpha, p.offset)
        out[k.replace("left_", "right_")] = mirrored
    return out


CANONICAL_MAP = JointMap("canonical", {j: Point(j) for j in JOINT_NAMES}, "rest")

BANDAI_NAMCO_MAP = JointMap("bandai_namco", _sym(
    {"left_hip": Point("UpperLeg_L"), "left_knee": Point("LowerLeg_L"),
     "left_ankle": Point("Foot_L"), "left_foot": Point("Toes_L"),
     "left_collar": Point("Shoulder_L"), "left_shoulder": Point("UpperArm_L"),
     "left_elbow": Point("LowerArm_L"), "left_wrist": Point("Hand_L")},
    {"pelvis": Point("Hips", toward="Spine", alpha=0.3), "spine1": Point("Spine"),
     "spine2": Point("Chest"), "spine3": Point("Chest", toward="Neck", alpha=0.2),
     "neck": Point("Neck"), "head": Point("Head", offset=(3.5, 0.0, 0.0))},
    ("_L", "_R")), correction="motion", licence="CC BY-NC 4.0")

REACTIDLE_MAP = JointMap("reactidle", _sym(
    {"left_hip": Point("thigh.L"), "left_knee": Point("shin.L"), "left_ankle": Point("foot.L"),
     "left_foot": Point("foot.L", toward="foot.L_end", alpha=0.8),
     "left_collar": Point("shoulder.L", toward="upper_arm.L", alpha=0.45),
     "left_shoulder": Point("upper_arm.L"), "left_elbow": Point("forearm.L"),
     "left_wrist": Point("forearm.L_end")},
    {"pelvis": Point("pelvis", offset=(0.0, 0.07, 0.0)),
     "spine1": Point("spine", toward="spine.001", alpha=0.7),
     "spine2": Point("spine.001", toward="neck", alpha=0.22),
     "spine3": Point("spine.001", toward="neck", alpha=0.43),
     "neck": Point("neck"), "head": Point("face", offset=(0.0, -0.084, 0.0))},
    (".L", ".R")), correction="motion", licence="MIT")

# DeepMimic rest frame: faces +X, left side at -Z; offsets below are metres in that frame.
_DM_LEFT = {"left_hip": Point("left_hip"), "left_knee": Point("left_knee"),
            "left_ankle": Point("left_ankle"),
            "left_foot": Point("left_ankle", offset=(0.10, -0.04, 0.0)),
            "left_collar": Point("chest", offset=(-0.02, 0.22, -0.08)),
            "left_shoulder": Point("left_shoulder"), "left_elbow": Point("left_elbow"),
            "left_wrist": Point("left_wrist")}
_DM = _sym(_DM_LEFT, {
    "pelvis": Point("root", offset=(0.0, 0.08, 0.0)),
    "spine1": Point("root", toward="chest", alpha=0.8),
    "spine2": Point("chest", offset=(0.0, 0.085, 0.0)),
    "spine3": Point("chest", offset=(0.0, 0.14, 0.0)),
    "neck": Point("neck", offset=(0.0, 0.08, 0.0)), "head": Point("neck", offset=(0.0, 0.18, 0.0)),
}, ("left_", "right_"))
for _k in ("right_foot", "right_collar"):  # the mirror of a -Z offset is +Z
    _p = _DM[_k]
    _DM[_k] = Point(_p.joint, _p.toward, _p.alpha, (_p.offset[0], _p.offset[1], -_p.offset[2]))
DEEPMIMIC_MAP = JointMap("deepmimic", _DM, correction="rest", licence="MIT")

#: Known joint maps, tried in this order when a clip's source is not known by name.
JOINT_MAPS: dict[str, JointMap] = {m.name: m for m in (BANDAI_NAMCO_MAP, REACTIDLE_MAP,
                                                        DEEPMIMIC_MAP, CANONICAL_MAP)}


def joint_map_for(source: str, source_names: Sequence[str],
                  maps: Mapping[str, JointMap] | None = None) -> JointMap:
    """The joint map for a clip: by source name (``bandai_namco_2`` -> ``bandai_namco``), else
    the first known map whose joints the skeleton has; a clear error otherwise."""
    maps = JOINT_MAPS if maps is None else maps
    for name, m in maps.items():
        if source == name or source.startswith(name):
            return m
    for m in maps.values():
        if not m.missing(source_names):
            return m
    best = min(maps.values(), key=lambda m: len(m.missing(source_names)))
    raise RetargetError(f"source {source!r}: no joint map fits its skeleton "
                        f"({', '.join(source_names)}); closest is {best.name!r}, which lacks "
                        f"{best.missing(source_names)} (pass a map with --joint-map FILE.json)")


def load_joint_map(path: str | Path) -> JointMap:
    """Read a joint map from JSON: ``{"name", "correction", "licence", "points": {canonical:
    "Joint" | {"joint", "toward", "alpha", "offset"}}}``."""
    try:
        doc = json.loads(Path(path).read_text())
        pts = {}
        for k, v in doc["points"].items():
            if isinstance(v, str):
                pts[k] = Point(v)
            else:
                off = v.get("offset")
                pts[k] = Point(v["joint"], v.get("toward"), float(v.get("alpha", 0.0)),
                               tuple(float(x) for x in off) if off is not None else None)
        return JointMap(str(doc.get("name", Path(path).stem)), pts,
                        str(doc.get("correction", "rest")), str(doc.get("licence", "unknown")))
    except (OSError, ValueError, KeyError, TypeError, AttributeError) as e:
        if isinstance(e, RetargetError):
            raise
        raise RetargetError(f"joint map {path}: {e}") from None
