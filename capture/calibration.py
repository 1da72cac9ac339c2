"""Camera intrinsics and the ground plane from a checkerboard.

* :func:`detect_board`: inner corners of a checkerboard in an image, in a canonical order.
  Detector ``"classic"`` is OpenCV's calibration sample pipeline (``findChessboardCorners`` +
  ``cornerSubPix``, here with the refinement window sized to the detected squares); ``"sb"``
  is ``findChessboardCornersSB`` (sector-based, robust to blur and small squares); ``"auto"``
  (default) tries classic first and falls back to SB.
* :func:`calibrate_intrinsics`: ``cv2.calibrateCamera`` over several views (fixed aspect
  ratio by default, 5 distortion coefficients).
* :func:`ground_from_corners`: with the board lying on the ground, ``solvePnP`` gives
  world_from_camera with world +Y up (the board's normal towards the camera), origin at
  the board's corner 0, X along the board's first row, the board plane at y = 0
  (:mod:`models.geometry` conventions; see :mod:`capture.board`).
* :func:`intrinsics_for` : stated intrinsics, else a calibration from >= 3 views, else the
  default 60 degree field of view (:meth:`CameraIntrinsics.from_fov`).
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from capture.board import Checkerboard
from capture.types import CameraIntrinsics
from models.geometry import invert_transform, make_transform

DETECTORS = ("auto", "classic", "sb")
#: Fewest views for which an intrinsic calibration is trusted (else the default fov).
MIN_VIEWS = 3
_SUBPIX_CRITERIA = (cv2.TERM_CRITERIA_EPS + cv2.TERM_CRITERIA_COUNT, 30, 0.01)


class CalibrationError(ValueError):
    """Calibration could not be done; the message says what was missing."""


def _grey(image: np.ndarray) -> np.ndarray:
    return image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)


def _min_spacing(corners: np.ndarray, board: Checkerboard) -> float:
    """Smallest distance in pixels between neighbouring corners. corners: (N, 2)."""
    g = corners.reshape(board.rows, board.cols, 2)
    return float(min(np.linalg.norm(np.diff(g, axis=0), axis=-1).min(),
                     np.linalg.norm(np.diff(g, axis=1), axis=-1).min()))


def _canonical_order(grey: np.ndarray, corners: np.ndarray, board: Checkerboard) -> np.ndarray:
    """Reverse the corner order when the outer square diagonal from corner 0 is the lighter of
    the two end squares (the board convention makes it black; needs cols + rows odd)."""
    if (board.cols + board.rows) % 2 == 0:
        return corners  # the two ends look alike: a half turn cannot be told apart

    def outer(i: int, j: int) -> float:
        c = corners[i] + 0.5 * (corners[i] - corners[j])
        patch = cv2.getRectSubPix(grey, (3, 3), (float(c[0]), float(c[1])))
        return float(patch.mean())

    n = len(corners)
    if outer(0, board.cols + 1) > outer(n - 1, n - board.cols - 2):
        return corners[::-1].copy()
    return corners


def detect_board(image: np.ndarray, board: Checkerboard,
                 detector: str = "auto") -> np.ndarray | None:
    """Inner corners (N, 2) float32 pixels in canonical detection order, or None if not found.

    image: (H, W) or (H, W, 3) uint8; detector: ``"auto"``, ``"classic"`` or ``"sb"``.
    """
    if detector not in DETECTORS:
        raise ValueError(f"detector {detector!r}: choose from {DETECTORS}")
    grey = _grey(image)
    corners = None
    if detector in ("auto", "classic"):
        flags = cv2.CALIB_CB_ADAPTIVE_THRESH | cv2.CALIB_CB_NORMALIZE_IMAGE
        ok, found = cv2.findChessboardCorners(grey, board.pattern_size, flags=flags)
        if ok:
            found = found.reshape(-1, 2).astype(np.float32)
            # refinement window: half-size up to half the corner spacing, at most 11 px
            half = int(np.clip(0.5 * _min_spacing(found, board), 2, 11))
            corners = cv2.cornerSubPix(grey, found.reshape(-1, 1, 2), (half, half), (-1, -1),
                                       _SUBPIX_CRITERIA).reshape(-1, 2)
    if corners is None and detector in ("auto", "sb"):
        flags = cv2.CALIB_CB_NORMALIZE_IMAGE | cv2.CALIB_CB_EXHAUSTIVE | cv2.CALIB_CB_ACCURACY
        ok, found = cv2.findChessboardCornersSB(grey, board.pattern_size, flags=flags)
        if ok:
            corners = found.reshape(-1, 2).astype(np.float32)
    if corners is None:
        return None
    return _canonical_order(grey, corners, board)


@dataclass(frozen=True)
class IntrinsicCalibration:
    """Result of :func:`calibrate_intrinsics`: intrinsics (with distortion), overall RMS
    reprojection error in pixels, per-view RMS (V,) and the standard deviations of
    (fx, fy, cx, cy) in pixels that OpenCV estimates."""

    intrinsics: CameraIntrinsics
    rms_px: float
    per_view_rms_px: np.ndarray
    std_fx_fy_cx_cy: np.ndarray


def calibrate_intrinsics(views: list[np.ndarray], image_size: tuple[int, int],
                         board: Checkerboard, fix_aspect_ratio: bool = True
                         ) -> IntrinsicCalibration:
    """cv2.calibrateCamera over views. views: V arrays (N, 2) of corners from
    :func:`detect_board`; image_size: (width, height); fix_aspect_ratio: fx = fy (square
    pixels, OpenCV's CALIB_FIX_ASPECT_RATIO with ratio 1)."""
    if len(views) < MIN_VIEWS:
        raise CalibrationError(f"need board detections in at least {MIN_VIEWS} views, got "
                               f"{len(views)}")
    obj = [board.object_points().reshape(-1, 1, 3) for _ in views]
    img = [v.reshape(-1, 1, 2).astype(np.float32) for v in views]
    flags = cv2.CALIB_FIX_ASPECT_RATIO if fix_aspect_ratio else 0
    rms, k, dist, _, _, std_in, _, per_view = cv2.calibrateCameraExtended(
        obj, img, tuple(image_size), np.eye(3), None, flags=flags)
    w, h = image_size
    intr = CameraIntrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                            int(w), int(h), tuple(float(d) for d in dist.ravel()[:5]))
    return IntrinsicCalibration(intr, float(rms), per_view.ravel().astype(np.float64),
                                std_in.ravel()[:4].astype(np.float64))


@dataclass(frozen=True)
class GroundCalibration:
    """The ground from a board lying on it.

    world_from_camera: (4, 4) (world +Y up, origin at board corner 0, y = 0 on the board);
    up_camera: (3,) world +Y in camera coordinates; plane_camera: (4,) (n, d) with
    n . X + d = 0 for camera-frame points X on the ground (n = up_camera); camera_height_m:
    height of the camera centre above the ground; rms_px: reprojection RMS of the corners.
    """

    world_from_camera: np.ndarray
    up_camera: np.ndarray
    plane_camera: np.ndarray
    camera_height_m: float
    rms_px: float


def ground_from_corners(corners: np.ndarray, intrinsics: CameraIntrinsics,
                        board: Checkerboard) -> GroundCalibration:
    """Pose of the ground from one view. corners: (N, 2) from :func:`detect_board`."""
    obj = board.object_points().astype(np.float64)
    img = corners.reshape(-1, 2).astype(np.float64)
    k, dist = intrinsics.matrix, intrinsics.dist_coeffs
    ok, rvec, tvec = cv2.solvePnP(obj, img, k, dist, flags=cv2.SOLVEPNP_IPPE)
    if not ok:
        raise CalibrationError("solvePnP found no board pose")
    rvec, tvec = cv2.solvePnPRefineLM(obj, img, k, dist, rvec, tvec)
    r_cb = cv2.Rodrigues(rvec)[0]
    t_cb = tvec.ravel()
    proj = cv2.projectPoints(obj, rvec, tvec, k, dist)[0].reshape(-1, 2)
    rms = float(np.sqrt(np.mean(np.sum((proj - img) ** 2, axis=1))))
    x_c = r_cb[:, 0]
    up = r_cb[:, 2] if float(r_cb[:, 2] @ -t_cb) > 0 else -r_cb[:, 2]  # normal towards camera
    z_c = np.cross(x_c, up)
    camera_from_world = make_transform(np.stack([x_c, up, z_c], axis=-1), t_cb)
    world_from_camera = invert_transform(camera_from_world)
    plane = np.concatenate([up, [-float(up @ t_cb)]])
    return GroundCalibration(world_from_camera, up, plane, float(world_from_camera[1, 3]), rms)


def intrinsics_for(views: list[np.ndarray], image_size: tuple[int, int], board: Checkerboard,
                   given: CameraIntrinsics | None = None, hfov_deg: float = 60.0,
                   fix_aspect_ratio: bool = True) -> tuple[CameraIntrinsics, str]:
    """Intrinsics to use and where they came from (``"given"``, ``"board"``, ``"default
    fov"``): stated ones win, else a board calibration over >= MIN_VIEWS views, else the
    default field of view."""
    if given is not None:
        return given, "given"
    if len(views) >= MIN_VIEWS:
        return calibrate_intrinsics(views, image_size, board, fix_aspect_ratio).intrinsics, "board"
    w, h = image_size
    return CameraIntrinsics.from_fov(w, h, hfov_deg), "default fov"


def read_opencv_intrinsics(path: str | Path) -> CameraIntrinsics:
    """Intrinsics from an OpenCV calibration YAML/XML (camera_matrix, distortion_coefficients,
    image_width, image_height); CalibrationError naming the file when malformed."""
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_READ)
    try:
        if not fs.isOpened():
            raise CalibrationError(f"{path}: cannot be read as an OpenCV YAML/XML file")
        k = fs.getNode("camera_matrix").mat()
        if k is None or k.shape != (3, 3):
            raise CalibrationError(f"{path}: no 3x3 camera_matrix")
        d = fs.getNode("distortion_coefficients").mat()
        w = int(fs.getNode("image_width").real() or 0)
        h = int(fs.getNode("image_height").real() or 0)
    finally:
        fs.release()
    dist = () if d is None else tuple(float(v) for v in d.ravel()[:5])
    return CameraIntrinsics(float(k[0, 0]), float(k[1, 1]), float(k[0, 2]), float(k[1, 2]),
                            w, h, dist)


#: Horizontal field of view (degrees) assumed by every command without ``--intrinsics``.
DEFAULT_HFOV_DEG = 60.0


def read_camera_file(path: str | Path) -> tuple[CameraIntrinsics, np.ndarray | None]:
    """The camera of ``--intrinsics FILE``: the JSON that ``dancingbox capture calibrate
    --json`` writes (fx, fy, cx, cy, width, height[, dist][, ground.world_from_camera]) or an
    OpenCV calibration YAML/XML. Returns (intrinsics, world_from_camera (4, 4) or None when
    the file has no ground). CalibrationError naming the file when it cannot be used."""
    import json

    p = Path(path)
    if not p.is_file():
        raise CalibrationError(f"--intrinsics {p}: no such file")
    if p.suffix.lower() != ".json":
        return read_opencv_intrinsics(p), None
    try:
        d = json.loads(p.read_text())
        intr = CameraIntrinsics(float(d["fx"]), float(d["fy"]), float(d["cx"]), float(d["cy"]),
                                int(d["width"]), int(d["height"]),
                                tuple(float(v) for v in d.get("dist", [])))
        ground = d.get("ground") or {}
        wfc = ground.get("world_from_camera") if isinstance(ground, dict) else None
        wfc = None if wfc is None else np.asarray(wfc, dtype=np.float64).reshape(4, 4)
    except (ValueError, KeyError, TypeError) as e:
        raise CalibrationError(f"--intrinsics {p}: {type(e).__name__}: {e} (expected the JSON "
                               "of `dancingbox capture calibrate --json`)") from None
    if not (intr.fx > 0 and intr.fy > 0 and intr.width > 0 and intr.height > 0):
        raise CalibrationError(f"--intrinsics {p}: fx, fy, width and height must be > 0")
    return intr, wfc


def fit_to_size(intr: CameraIntrinsics, width: int, height: int) -> CameraIntrinsics:
    """Intrinsics calibrated at one resolution used at another (same field of view: the
    camera scaled its image): focal lengths and principal point scale with the image."""
    if intr.width in (0, width) and intr.height in (0, height):
        return intr
    sx, sy = width / intr.width, height / intr.height
    return CameraIntrinsics(intr.fx * sx, intr.fy * sy, intr.cx * sx, intr.cy * sy, width,
                            height, intr.dist)


def add_intrinsics_argument(parser) -> None:  # noqa: ANN001 - argparse
    """``--intrinsics FILE`` shared by live, process and capture show."""
    parser.add_argument("--intrinsics", default=None, metavar="FILE",
                        help="camera calibration: the JSON of `dancingbox capture calibrate "
                             "--json` (intrinsics, and the ground when it has one) or an "
                             "OpenCV YAML; without it a "
                             f"{DEFAULT_HFOV_DEG:g} degree horizontal field of view is assumed")


def default_fov_note() -> str:
    """The line printed when no intrinsics are given."""
    return (f"no --intrinsics: assuming a {DEFAULT_HFOV_DEG:g} degree horizontal field of view, "
            "square pixels, principal point at the image centre")
