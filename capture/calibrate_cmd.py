"""``dancingbox capture calibrate DIR``: intrinsics and ground plane from board photos.

Detects the checkerboard in every image of DIR, calibrates the intrinsics over all views
(unless ``--intrinsics`` states them; with fewer than 3 detections the default field of view
is used), and takes the ground from one view with the board lying on the table (a file
named ``ground*`` if there is one, else ``--ground``, else the first detection). Prints the
figures; ``--json OUT`` writes them (keys fx, fy, cx, cy, dist, rms_px, ... and, when a
reference calibration is in DIR (``*intrinsics*.yml``) or given by ``--reference``, the
relative error of each in percent); ``--preview OUT.png`` draws the corners and the world
axes on the ground view.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path


def add_arguments(parser: argparse.ArgumentParser) -> None:
    parser.add_argument("dir", type=Path, help="folder of board photos (png/jpg/...)")
    parser.add_argument("--board", default="9x6",
                        help="inner corners COLSxROWS (default 9x6)")
    parser.add_argument("--square", type=float, default=0.025,
                        help="square edge in metres (default 0.025)")
    parser.add_argument("--detector", choices=("auto", "classic", "sb"), default="auto",
                        help="corner detector: classic = findChessboardCorners + cornerSubPix, "
                             "sb = findChessboardCornersSB, auto = classic then sb (default)")
    parser.add_argument("--free-aspect", action="store_true",
                        help="estimate fx and fy separately (default: square pixels, fx = fy)")
    parser.add_argument("--intrinsics", type=Path,
                        help="JSON with fx, fy, cx, cy, width, height[, dist]: use these "
                             "instead of calibrating")
    parser.add_argument("--hfov", type=float, default=60.0,
                        help="horizontal field of view in degrees assumed when the intrinsics "
                             "can be neither calibrated nor read (default 60)")
    parser.add_argument("--ground", help="file name in DIR of the view with the board on the "
                                         "ground (default: ground* or the first detection)")
    parser.add_argument("--reference", type=Path,
                        help="OpenCV YAML with a reference calibration to compare against")
    parser.add_argument("--json", type=Path, help="write the results to this JSON file")
    parser.add_argument("--preview", type=Path,
                        help="write the ground view with corners and world axes to this image")


def _load_intrinsics(path: Path):  # noqa: ANN202 - CameraIntrinsics, imported lazily
    from capture.types import CameraIntrinsics

    d = json.loads(path.read_text())
    return CameraIntrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                            int(d["width"]), int(d["height"]),
                            tuple(float(v) for v in d.get("dist", [])))


def run(args: argparse.Namespace) -> int:
    import cv2
    import numpy as np

    from capture.board import Checkerboard
    from capture.calibration import (
        MIN_VIEWS,
        CalibrationError,
        calibrate_intrinsics,
        detect_board,
        ground_from_corners,
        read_opencv_intrinsics,
    )
    from capture.sources.image_folder import list_images
    from capture.types import CameraIntrinsics

    def fail(msg: str) -> int:
        print(f"capture calibrate: {msg}", file=sys.stderr)
        return 1

    try:
        board = Checkerboard.parse(args.board, args.square)
    except ValueError as exc:
        return fail(str(exc))
    if not args.dir.is_dir():
        return fail(f"{args.dir}: not a folder")
    files = list_images(args.dir)
    if not files:
        return fail(f"{args.dir}: no images")
    views: dict[str, np.ndarray] = {}
    size: tuple[int, int] | None = None
    images: dict[str, np.ndarray] = {}
    for i, path in enumerate(files):
        img = cv2.imread(str(path), cv2.IMREAD_COLOR)
        if img is None:
            print(f"[{i + 1}/{len(files)}] {path.name}: not a readable image, skipped")
            continue
        if size is None:
            size = (img.shape[1], img.shape[0])
        elif size != (img.shape[1], img.shape[0]):
            print(f"[{i + 1}/{len(files)}] {path.name}: {img.shape[1]}x{img.shape[0]} differs "
                  f"from {size[0]}x{size[1]}, skipped")
            continue
        corners = detect_board(img, board, args.detector)
        print(f"[{i + 1}/{len(files)}] {path.name}: "
              f"{'board found' if corners is not None else 'no board'}")
        if corners is not None:
            views[path.name] = corners
            images[path.name] = img
    if size is None or not views:
        return fail(f"no {board.cols}x{board.rows} board found in {args.dir}")

    result: dict[str, object] = {"board": f"{board.cols}x{board.rows}",
                                 "square_m": board.square, "n_images": len(files),
                                 "n_views": len(views)}
    names = list(views)
    if args.intrinsics is not None:
        try:
            intr = _load_intrinsics(args.intrinsics)
        except (OSError, ValueError, KeyError) as exc:
            return fail(f"{args.intrinsics}: cannot read intrinsics ({exc})")
        source = "given"
    elif len(views) >= MIN_VIEWS:
        try:
            cal = calibrate_intrinsics([views[n] for n in names], size, board,
                                       not args.free_aspect)
        except CalibrationError as exc:
            return fail(str(exc))
        intr, source = cal.intrinsics, "board"
        result["rms_px"] = cal.rms_px
        result["views"] = [{"file": n, "rms_px": float(e)}
                           for n, e in zip(names, cal.per_view_rms_px, strict=True)]
        result["std_px"] = dict(zip(("fx", "fy", "cx", "cy"), map(float, cal.std_fx_fy_cx_cy),
                                    strict=True))
    else:
        intr, source = CameraIntrinsics.from_fov(size[0], size[1], args.hfov), "default fov"
        print(f"only {len(views)} view(s) with a board (< {MIN_VIEWS}): using the default "
              f"{args.hfov:g} degree field of view")
    result.update({"intrinsics_source": source, "fx": intr.fx, "fy": intr.fy, "cx": intr.cx,
                   "cy": intr.cy, "width": intr.width, "height": intr.height,
                   "dist": list(intr.dist)})

    ref_path = args.reference
    if ref_path is None:
        found = sorted(p for ext in ("yml", "yaml") for p in args.dir.glob(f"*intrinsics*.{ext}"))
        ref_path = found[0] if found else None
    if ref_path is not None:
        try:
            ref = read_opencv_intrinsics(ref_path)
        except CalibrationError as exc:
            return fail(str(exc))
        errs = {f"{k}_err_pct": 100.0 * (getattr(intr, k) - getattr(ref, k)) / getattr(ref, k)
                for k in ("fx", "fy", "cx", "cy")}
        result["reference"] = {"path": str(ref_path), "fx": ref.fx, "fy": ref.fy, "cx": ref.cx,
                               "cy": ref.cy, **errs}

    ground_name = args.ground or next((n for n in names if n.lower().startswith("ground")),
                                      names[0])
    if ground_name not in views:
        return fail(f"--ground {ground_name}: no board detected in that file (or not in DIR)")
    g = ground_from_corners(views[ground_name], intr, board)
    result["ground"] = {"view": ground_name, "camera_height_m": g.camera_height_m,
                        "up_camera": g.up_camera.tolist(), "plane_camera": g.plane_camera.tolist(),
                        "world_from_camera": g.world_from_camera.tolist(), "rms_px": g.rms_px}

    print(f"intrinsics ({source}, {len(views)} views): fx={intr.fx:.4f} fy={intr.fy:.4f} "
          f"cx={intr.cx:.4f} cy={intr.cy:.4f}" +
          (f" rms={result['rms_px']:.4f} px" if "rms_px" in result else ""))
    if "reference" in result:
        r = result["reference"]
        assert isinstance(r, dict)
        print(f"vs reference {Path(str(r['path'])).name}: " + " ".join(
            f"{k}={r[f'{k}_err_pct']:+.3f}%" for k in ("fx", "fy", "cx", "cy")))
    print(f"ground from {ground_name}: camera {g.camera_height_m:.4f} m above the board, up in "
          f"camera = ({g.up_camera[0]:+.4f}, {g.up_camera[1]:+.4f}, {g.up_camera[2]:+.4f})")
    if args.json is not None:
        args.json.parent.mkdir(parents=True, exist_ok=True)
        args.json.write_text(json.dumps(result, indent=1))
        print(f"wrote {args.json}")
    if args.preview is not None:
        img = images[ground_name].copy()
        cv2.drawChessboardCorners(img, board.pattern_size, views[ground_name].reshape(-1, 1, 2),
                                  True)
        cam_from_world = np.linalg.inv(g.world_from_camera)
        rvec = cv2.Rodrigues(cam_from_world[:3, :3])[0]
        cv2.drawFrameAxes(img, intr.matrix, intr.dist_coeffs, rvec, cam_from_world[:3, 3],
                          3 * board.square, 2)
        args.preview.parent.mkdir(parents=True, exist_ok=True)
        cv2.imwrite(str(args.preview), img)
        print(f"wrote {args.preview}")
    return 0
