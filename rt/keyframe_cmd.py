"""``dancingbox keyframe``: key poses of the puppet -> in-between boxes -> generated motion.

Examples::

    dancingbox keyframe out/boxes.npz --keys 0,40,80 --inbetween 20 --out kf
    dancingbox keyframe recordings/take1 --inbetween 30,10 --out kf   # the take's key marks

The keys are box frames of a take: ``--keys`` indices into its 20 fps boxes, or, for a
recording, the poses marked live with ``Keyframe`` (the web page's key button, or ``key
LABEL`` on ``live --stdin``). Between keys the boxes follow SE(3) geodesics
(:mod:`rt.keyframes`); ``--inbetween`` frames per segment set the playback speed (a segment
lasts ``(N + 1) / 20`` s); ``--speed`` resamples the generated motion on top. The generator
(onnxruntime) turns the boxes into motion. Writes ``OUT/keyframe.bvh``,
``OUT/keyframe_boxes.npz`` (corners (T, K, 8, 3), valid (T, K), key_frames (N,),
part_names) and ``OUT/keyframe.png`` (the keys and the poses half way between them, boxes
drawn at the generator's human scale).
"""

from __future__ import annotations

import argparse
import sys
from pathlib import Path

import numpy as np


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("source", help="recording folder or boxes .npz holding the key poses")
    p.add_argument("--keys", default=None, metavar="I,J,...",
                   help="box frame indices of the keys (default: the recording's Keyframe "
                   "marks)")
    p.add_argument("--inbetween", default="20", metavar="N[,N...]",
                   help="frames between consecutive keys: one value or one per segment "
                   "(default 20 = 1.05 s per segment at 20 fps)")
    p.add_argument("--speed", type=float, default=1.0,
                   help="resample the generated motion: 2 = twice as fast (0.1 to 10)")
    p.add_argument("--out", required=True, help="output folder")
    p.add_argument("--model-dir", default=None,
                   help="generator model folder (default models/weights/generator)")
    p.add_argument("--text", default=None, help="text prompt for the motion model")
    p.add_argument("--no-render", action="store_true", help="skip keyframe.png")


def render(positions: np.ndarray, corners: np.ndarray, valid: np.ndarray,
           key_frames: np.ndarray, fps: float, title: str) -> np.ndarray:
    """The keys and the frames half way between them, side by side (BGR uint8).
    positions (T, 22, 3); corners (T, K, 8, 3) at the skeleton's scale; valid (T, K)."""
    import cv2

    from distill.render import Camera, draw_panel

    cam = Camera(size=(220, 300), f=300.0, azimuth_deg=30.0, elevation_deg=12.0,
                 distance_m=4.2)
    shown: list[tuple[int, str]] = []
    for i, f in enumerate(key_frames):
        shown.append((int(f), f"key {i + 1}"))
        if i + 1 < len(key_frames):
            shown.append(((int(f) + int(key_frames[i + 1])) // 2, "in-between"))
    last = len(positions) - 1
    panels = [draw_panel(positions[min(f, last)], corners[min(f, last)], valid[min(f, last)],
                         cam, label=f"{name} t={min(f, last) / fps:.2f}s") for f, name in shown]
    img = np.concatenate(panels, axis=1)
    bar = np.full((26, img.shape[1], 3), 255, np.uint8)
    cv2.putText(bar, title, (6, 18), cv2.FONT_HERSHEY_SIMPLEX, 0.45, (0, 0, 0), 1, cv2.LINE_AA)
    return np.concatenate([bar, img], axis=0)


def run(args: argparse.Namespace) -> int:
    import cv2

    from models.bvh import write_bvh
    from models.geometry import quat_to_matrix
    from rt.keyframes import interpolate_keys, keys_at, parse_int_list
    from rt.motion_edit import change_speed, motion_positions
    from rt.stages.generator_stage import availability
    from rt.takes import TakeError, generate_motion, load_take

    out = Path(args.out)
    try:
        inbetween = parse_int_list(args.inbetween, "--inbetween")
        take = load_take(args.source)
        if take.corners is None:
            raise TakeError(f"{args.source}: no boxes to take key poses from")
        if args.keys:
            keys = parse_int_list(args.keys, "--keys")
        elif take.keys:
            keys = [i for i, _ in take.keys]
        else:
            raise TakeError(f"{args.source}: no Keyframe marks; give --keys I,J,...")
        kc, kv = keys_at(take.corners, take.valid, keys)
        corners, valid, key_frames = interpolate_keys(kc, kv, inbetween)
        why = availability(args.model_dir)
        if why:
            raise TakeError(why)
        print(f"keyframe: {len(keys)} keys (box frames {', '.join(map(str, keys))}) -> "
              f"{len(corners)} frames ({len(corners) / take.fps:.2f} s at {take.fps:g} fps)",
              file=sys.stderr)
        g = generate_motion(corners, valid, args.model_dir, args.text)
        root, rot = g.root, g.rotations
        if args.speed != 1.0:
            root, rot = change_speed(root, rot, args.speed)
        out.mkdir(parents=True, exist_ok=True)
        write_bvh(out / "keyframe.bvh", quat_to_matrix(rot), root, take.fps)
        np.savez_compressed(out / "keyframe_boxes.npz", corners=corners, valid=valid,
                            key_frames=key_frames, part_names=np.array(take.part_names))
        if not args.no_render:
            title = (f"keyframe mode: {len(keys)} keys, in-between {args.inbetween} frames, "
                     f"{len(corners)} frames at {take.fps:g} fps")
            n = len(root)
            keys_out = np.round(key_frames * (n - 1) / max(len(corners) - 1, 1)).astype(int)
            img = render(motion_positions(root, rot), _resampled(corners * g.scale, n),
                         _resampled(valid, n), keys_out, take.fps, title)
            if not cv2.imwrite(str(out / "keyframe.png"), img):
                raise OSError(f"cannot write {out / 'keyframe.png'}")
    except (TakeError, ValueError, OSError) as e:
        print(f"dancingbox keyframe: {e}", file=sys.stderr)
        return 2
    print(f"wrote {out / 'keyframe.bvh'} ({len(root)} frames), {out / 'keyframe_boxes.npz'}"
          + ("" if args.no_render else f", {out / 'keyframe.png'}"))
    return 0


def _resampled(a: np.ndarray, n: int) -> np.ndarray:
    """Nearest-frame resampling of a per-frame array to n frames (for drawing)."""
    idx = np.round(np.linspace(0, len(a) - 1, n)).astype(int)
    return a[idx]
