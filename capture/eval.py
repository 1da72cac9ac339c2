"""``dancingbox capture eval``: capture accuracy on the synthetic puppet scenes.

For each scenario (part count 1 / 4 / 6 = presets ``box1`` / ``upper4`` / ``humanoid6``;
occluder none / hand; motion; depth RGB-D or monocular) the scene is rendered, the parts are
clicked once in frame 0 (the deepest interior pixel of each ground-truth mask: a user's click)
and :class:`capture.pipeline.CapturePipeline` runs over the frames. Per row:

* ``rot_err_deg``: mean over valid boxes of the angle between the estimated and the true box
  orientation *up to the box's symmetries*: of the 24 frames of the true box (signed axis
  permutations, the same corners reordered) the one whose corners lie closest to the
  estimated corners is compared, so an axis-order/sign ambiguity never counts as error;
* ``rot_motion_err_deg``: the angle between estimated and true rotation *relative to the
  first frame* (R_t R_0^T), i.e. the error of the motion alone (a box re-made from a better
  view mid-clip counts here as an error, not in ``rot_err_deg``);
* ``trans_err_cm``: mean distance between estimated and true box centres (world);
* ``mask_iou``: mean IoU of each part's mask with the truth (frames where the part is visible);
* ``tracked_frac``: share of (frame, part) with a valid box among those where at least 25 % of
  the part's silhouette is visible (not hidden by the hand nor by other parts);
* ``ms_per_frame``: median wall time of the whole chain per frame; ``stage_ms``: median per
  stage;
* ``per_part``: the same figures per part (``name``, ``mask_iou``, ``rot_err_deg``,
  ``trans_err_cm``, ``tracked_frac``, and the sample counts ``iou_frames``, ``box_frames``,
  ``counted_frames`` the row's means pool): which part fails (JSON only).

* ``low_conf_frac``: share of the valid boxes whose pose rested on a guess only (monocular:
  the relief guess before the part turned enough for its structure, or its mask followed
  without tracks; :attr:`capture.fitting.PartFitter.low_confidence`).

Motions: ``walk`` (the preset's motion from t = 0), ``fast`` (1.6x speed), ``late`` (from
t = 6 s: turning and waving), ``slow`` (0.35x speed: the parts turn slowly, the hard case
for structure from motion). Camera (``camera`` key): ``fixed``, or ``height`` -- the camera
bobs up and down by +-5 cm (period 2 s) while the pipeline keeps the calibration of frame 0
(a camera-height error that moves); these rows run for the ``walk`` motion without
occlusion. Prints a table; ``--json OUT`` writes the rows.
"""

from __future__ import annotations

import argparse
import json
import sys
import time
from dataclasses import dataclass

import numpy as np

from capture.onnx_models import add_plugin_arguments

PRESETS = {1: "box1", 4: "upper4", 6: "humanoid6"}
MOTIONS = {"walk": (1.0, 0.0), "fast": (1.6, 0.0), "late": (1.0, 6.0),
           "slow": (0.35, 0.0)}  # (speed, start s)
#: The ``height`` camera: vertical bob amplitude (m) and period (s) of the moving camera.
HEIGHT_ERROR_M, HEIGHT_PERIOD_S = 0.05, 2.0
KEYS = ("parts", "occlusion", "motion", "depth", "rot_err_deg", "trans_err_cm", "mask_iou",
        "tracked_frac", "ms_per_frame")


@dataclass
class Scenario:
    parts: int
    occlusion: str  # "none" | "hand"
    motion: str
    depth: str  # "rgbd" | "mono"
    camera: str = "fixed"  # "fixed" | "height" (module docstring)
    look: str = "toy"  # "toy" (a colour per part) | "plush" (capture.scene.plush)


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("--json", metavar="OUT", default=None,
                        help="write the rows (snake_case keys, units in names) to this JSON file")
    parser.add_argument("--frames", type=int, default=90,
                        help="frames per scenario at 30 fps (default 90 = 3 s)")
    parser.add_argument("--parts", default="1,4,6",
                        help="part counts to run, from 1 (box1), 4 (upper4), 6 (humanoid6)")
    parser.add_argument("--occlusion", default="none,hand",
                        help="occlusion levels: none, hand (a hand passes over the parts)")
    parser.add_argument("--camera", default="fixed,height",
                        help="cameras: fixed, height (bobs +-5 cm while the pipeline keeps "
                             "frame 0's calibration; walk motion, no occlusion only)")
    parser.add_argument("--looks", default="toy,plush",
                        help="scene looks: toy (a distinct colour per part over the table), "
                             "plush (every part the same fur texture, soft edges, a busy moving "
                             "photographic background; capture.scene.plush)")
    parser.add_argument("--motions", default="walk,fast,late,slow",
                        help=f"motions from {', '.join(MOTIONS)}")
    parser.add_argument("--depth", default="rgbd,mono",
                        help="depth modes: rgbd (the scene's depth), mono (no depth: ground "
                             "plane + PnP)")
    parser.add_argument("--live-rate", type=float, default=None, metavar="FPS",
                        help="process only the frames the live track stage processes for a "
                             "box grid at FPS (20: two in three at 30 fps; default: every "
                             "frame)")
    add_plugin_arguments(parser)


def _clicks(labels: np.ndarray, names: tuple[str, ...]):  # noqa: ANN202
    """One click per part at the deepest interior pixel of its true mask."""
    import cv2

    from capture.prompts import PartPrompt, Prompts

    parts = []
    for k, name in enumerate(names):
        m = (labels == k + 1).astype(np.uint8)
        if not m.any():
            continue
        d = cv2.distanceTransform(m, cv2.DIST_L2, 3)
        y, x = np.unravel_index(int(np.argmax(d)), d.shape)
        parts.append(PartPrompt(name, np.array([[float(x), float(y)]])))
    return Prompts(tuple(parts))


def _rot_deg(a: np.ndarray, b: np.ndarray) -> float:
    """Angle between rotations a, b (3, 3) in degrees."""
    c = (np.trace(a.T @ b) - 1) / 2
    return float(np.degrees(np.arccos(np.clip(c, -1.0, 1.0))))


def box_rot_err_deg(corners_est: np.ndarray, world_from_part: np.ndarray,
                    half: np.ndarray) -> float:
    """Orientation error (deg) of an estimated box (corners (8, 3), BOX_CORNER_SIGNS order)
    against the true box (world_from_part (4, 4), half (3,)) up to the box's symmetries: the
    true box frame whose corners best match the estimated ones is compared."""
    from models.geometry import box_symmetries, box_to_corners, corners_to_box

    _, axes_est, _ = corners_to_box(corners_est)
    r_gt, c_gt = world_from_part[:3, :3], world_from_part[:3, 3]
    best, err = np.inf, 0.0
    for s in box_symmetries():
        cand = box_to_corners(c_gt, r_gt @ s, np.abs(s.T @ half))
        d = float(np.sum(np.linalg.norm(cand - corners_est, axis=1)))
        if d < best:
            best, err = d, _rot_deg(axes_est, r_gt @ s)
    return err


def _move_camera(scene, nominal: np.ndarray, frame_id: int) -> None:  # noqa: ANN001
    """Put the scene's camera HEIGHT_ERROR_M * sin(2 pi t / HEIGHT_PERIOD_S) above its nominal
    pose ``nominal`` (4, 4) world_from_camera for frame ``frame_id`` (background re-rendered
    without supersampling: about 0.1 s a frame)."""
    from capture.scene.render import render_background
    from models.geometry import invert_transform

    t = frame_id / scene.fps
    wfc = nominal.copy()
    wfc[1, 3] += HEIGHT_ERROR_M * np.sin(2 * np.pi * t / HEIGHT_PERIOD_S)
    scene.world_from_camera = wfc
    scene.camera_from_world = invert_transform(wfc)
    scene.background, scene.background_depth = render_background(scene.intrinsics, wfc,
                                                                  scene.board, ss=1)


def run_scenario(sc: Scenario, frames: int, segmenter: str | None = None,
                 tracker: str | None = None, live_rate: float | None = None) -> dict:
    """Render, prompt, track and score one scenario -> a row dict (module docstring).
    live_rate: process (and score) only the frames the live track stage processes for a box
    grid at this rate (:func:`rt.resample.live_frames`), else every frame."""
    from capture.pipeline import CapturePipeline, PipelineConfig
    from capture.scene.puppet import ProceduralPuppet
    from capture.sources.synthetic import SyntheticScene

    speed, start_s = MOTIONS[sc.motion]
    from capture.scene.plush import PlushScene  # same-texture parts, moving busy background

    scene = (PlushScene if sc.look == "plush" else SyntheticScene)(
        ProceduralPuppet(PRESETS[sc.parts], speed=speed), occluder=sc.occlusion == "hand",
        seed=sc.parts)
    first = int(round(start_s * scene.fps))
    nominal = scene.world_from_camera.copy()
    pipe = CapturePipeline(PipelineConfig(segmenter_model=segmenter, tracker_model=tracker,
                                          use_depth=sc.depth == "rgbd",
                                          world_from_camera=nominal))
    gts, ious, stage, totals = {}, [], {}, []
    part_iou: dict[int, list[float]] = {}  # per pipeline part j (prompt order)
    boxes = []
    low: dict[int, list[bool]] = {}  # frame id -> per pipeline part: pose rested on a guess

    def render(i: int):  # noqa: ANN202 - a CapturedFrame
        if sc.camera == "height":
            _move_camera(scene, nominal, i)
        return scene.render(i)

    def note_low(frame_id: int) -> None:
        if pipe.fitter is not None:
            low[frame_id] = list(pipe.fitter.low_confidence)

    f0 = render(first)
    gts[f0.frame_id] = f0.gt
    prompts = _clicks(f0.gt.labels, scene.part_names)
    order = [scene.part_names.index(p.name) for p in prompts.parts]
    res = pipe.prompt(prompts, f0)
    if res.boxes is not None:
        boxes.append(res.boxes)
    keep = [True] * (first + frames)
    if live_rate:
        from rt.resample import live_frames

        times = [round(i * 1e9 / scene.fps) for i in range(first, first + frames)]
        keep[first:] = live_frames(times, fps=live_rate)
    for i in range(first + 1, first + frames):
        if not keep[i]:
            continue
        f = render(i)
        gts[f.frame_id] = f.gt
        res = pipe.process(f)
        note_low(f.frame_id)
        totals.append(res.stage_ms["total"])
        for k, v in res.stage_ms.items():
            stage.setdefault(k, []).append(v)
        for j, k in enumerate(order):
            truth = f.gt.labels == k + 1
            if truth.any():
                est = res.labels == j + 1
                ious.append(np.logical_and(est, truth).sum() / np.logical_or(est, truth).sum())
                part_iou.setdefault(j, []).append(ious[-1])
        if res.boxes is not None:
            boxes.append(res.boxes)
    boxes += pipe.flush()
    rot, motion, trans, valid, counted, n_low = [], [], [], 0, 0, 0
    part_rot: dict[int, list[float]] = {}
    part_trans: dict[int, list[float]] = {}
    part_seen: dict[int, list[bool]] = {}  # visible enough to count: was its box valid
    ref = boxes[0]
    g_ref = gts[ref.frame_id]
    for b in boxes:
        g = gts[b.frame_id]
        for j, k in enumerate(order):
            if g.visible_px[k] >= 0.25 * max(int(g.silhouette_px[k]), 1):
                counted += 1
                valid += bool(b.valid[j])
                part_seen.setdefault(j, []).append(bool(b.valid[j]))
            if not b.valid[j]:
                continue
            flags = low.get(b.frame_id, [])
            n_low += bool(flags[j]) if j < len(flags) else 0
            rot.append(box_rot_err_deg(b.corners[j], g.world_from_part[k], g.half_extents[k]))
            trans.append(100 * np.linalg.norm(b.world_from_box[j, :3, 3]
                                              - g.world_from_part[k, :3, 3]))
            part_rot.setdefault(j, []).append(rot[-1])
            part_trans.setdefault(j, []).append(trans[-1])
            if ref.valid[j]:
                r_est = b.world_from_box[j, :3, :3] @ ref.world_from_box[j, :3, :3].T
                r_gt = g.world_from_part[k, :3, :3] @ g_ref.world_from_part[k, :3, :3].T
                motion.append(_rot_deg(r_est, r_gt))
    return {
        "parts": sc.parts, "occlusion": sc.occlusion, "motion": sc.motion, "depth": sc.depth,
        "camera": sc.camera, "look": sc.look,
        "rot_err_deg": float(np.mean(rot)) if rot else float("nan"),
        "rot_err_p95_deg": float(np.percentile(rot, 95)) if rot else float("nan"),
        "rot_motion_err_deg": float(np.mean(motion)) if motion else float("nan"),
        "trans_err_cm": float(np.mean(trans)) if trans else float("nan"),
        "mask_iou": float(np.mean(ious)) if ious else float("nan"),
        "tracked_frac": valid / max(counted, 1),
        "low_conf_frac": n_low / max(len(rot), 1),
        "ms_per_frame": float(np.median(totals)),
        "stage_ms": {k: float(np.median(v)) for k, v in stage.items()},
        "frames": frames, "live_rate": live_rate,
        "per_part": [_part_row(prompts.parts[j].name, part_iou.get(j, []), part_rot.get(j, []),
                               part_trans.get(j, []), part_seen.get(j, []))
                     for j in range(len(order))],
    }


def _part_row(name: str, iou: list[float], rot: list[float], trans: list[float],
              seen: list[bool]) -> dict:
    """One part's figures of a row (``per_part``); NaN where it has no sample."""
    def mean(v: list) -> float:
        return float(np.mean(v)) if v else float("nan")

    return {"name": name, "mask_iou": mean(iou), "rot_err_deg": mean(rot),
            "trans_err_cm": mean(trans), "tracked_frac": mean(seen),
            "iou_frames": len(iou), "box_frames": len(rot), "counted_frames": len(seen)}


def format_table(rows: list[dict]) -> str:
    head = ("parts", "occl", "motion", "depth", "camera", "look", "rot°", "rot p95°", "motion°",
            "trans cm", "IoU", "tracked", "low conf", "ms/frame")
    lines = ["  ".join(f"{h:>8}" for h in head)]
    for r in rows:
        cells = (r["parts"], r["occlusion"], r["motion"], r["depth"], r.get("camera", "fixed"),
                 r.get("look", "toy"),
                 f"{r['rot_err_deg']:.2f}",
                 f"{r['rot_err_p95_deg']:.2f}", f"{r['rot_motion_err_deg']:.2f}",
                 f"{r['trans_err_cm']:.2f}",
                 f"{r['mask_iou']:.3f}", f"{r['tracked_frac']:.3f}",
                 f"{r.get('low_conf_frac', float('nan')):.3f}", f"{r['ms_per_frame']:.1f}")
        lines.append("  ".join(f"{c:>8}" for c in cells))
    return "\n".join(lines)


def _split(text: str, allowed: set, what: str, cast=str) -> list:  # noqa: ANN001
    out = []
    for t in (x.strip() for x in text.split(",") if x.strip()):
        try:
            v = cast(t)
        except ValueError:
            v = None
        if v not in allowed:
            raise ValueError(f"unknown {what} {t!r}; choose from {sorted(allowed)}")
        out.append(v)
    return out


def run(args: argparse.Namespace) -> int:
    try:
        parts = _split(args.parts, set(PRESETS), "part count", int)
        occl = _split(args.occlusion, {"none", "hand"}, "occlusion level")
        motions = _split(args.motions, set(MOTIONS), "motion")
        depths = _split(args.depth, {"rgbd", "mono"}, "depth mode")
        cameras = _split(args.camera, {"fixed", "height"}, "camera")
        looks = _split(args.looks, {"toy", "plush"}, "look")
    except ValueError as exc:
        print(f"capture eval: {exc}", file=sys.stderr)
        return 2
    if args.frames < 10:
        print("capture eval: --frames must be at least 10", file=sys.stderr)
        return 2
    scenarios = [Scenario(p, o, m, d, "fixed", look) for look in looks for d in depths
                 for p in parts for o in occl for m in motions if "fixed" in cameras]
    if "height" in cameras:
        scenarios += [Scenario(p, "none", "walk", d, "height") for d in depths for p in parts
                      if "toy" in looks]
    rows = []
    t0 = time.perf_counter()
    for i, sc in enumerate(scenarios):
        row = run_scenario(sc, args.frames, args.segmenter, args.tracker, args.live_rate)
        rows.append(row)
        print(f"[{i + 1}/{len(scenarios)}] parts={sc.parts} occlusion={sc.occlusion} "
              f"motion={sc.motion} depth={sc.depth} camera={sc.camera} look={sc.look}: "
              f"rot {row['rot_err_deg']:.2f} deg, "
              f"trans {row['trans_err_cm']:.2f} cm, IoU {row['mask_iou']:.3f} "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr, flush=True)
    print(format_table(rows))
    if args.json:
        with open(args.json, "w") as f:
            json.dump(rows, f, indent=1)
        print(f"wrote {args.json}")
    return 0
