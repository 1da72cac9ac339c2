"""Ground and intrinsic calibration from a checkerboard (synthetic renders; real photos if any)."""

from __future__ import annotations

import json
from pathlib import Path

import cv2
import numpy as np
import pytest

from capture.board import Checkerboard
from capture.calibration import (
    CalibrationError,
    calibrate_intrinsics,
    detect_board,
    ground_from_corners,
    intrinsics_for,
    read_opencv_intrinsics,
)
from capture.scene.render import render_board_view
from capture.sources.synthetic import SyntheticScene
from capture.types import CameraIntrinsics
from models.geometry import axis_angle_to_matrix, make_transform, project_points, transform_points
from rt.cli import main

REAL = Path(__file__).resolve().parents[3] / "shared" / "data" / "calib"
BOARD = Checkerboard(9, 6, 0.025)
TRUE = CameraIntrinsics(560.0, 560.0, 322.0, 236.0, 640, 480)


def _views(n: int, seed: int = 0) -> list[tuple[np.ndarray, np.ndarray]]:
    """n renders of the board at varied poses: (image (H, W, 3), camera_from_board (4, 4))."""
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(n):
        r = axis_angle_to_matrix(np.array([rng.uniform(-0.6, 0.6), rng.uniform(-0.6, 0.6),
                                           rng.uniform(-0.3, 0.3)]))
        centre = np.array([rng.uniform(-0.04, 0.04), rng.uniform(-0.03, 0.03),
                           rng.uniform(0.35, 0.6)])  # board centre in the camera frame
        cfb = make_transform(r, centre - r @ np.array([0.1, 0.0625, 0.0]))
        out.append((render_board_view(TRUE, cfb, BOARD), cfb))
    return out


@pytest.fixture(scope="module")
def views() -> list[tuple[np.ndarray, np.ndarray]]:
    return _views(7)


def test_detected_corners_are_accurate_and_canonical(views) -> None:
    for img, cfb in views:
        want = project_points(TRUE.matrix, transform_points(cfb, BOARD.object_points() * 1.0))
        for det in ("classic", "sb"):
            got = detect_board(img, BOARD, det)
            assert got is not None
            err = np.linalg.norm(got - want, axis=1)  # same order: corner 0 is corner 0
            assert err.mean() < 0.2, (det, err.mean())


def test_upside_down_view_keeps_corner_zero(views) -> None:
    img, cfb = views[0]
    flipped = img[::-1, ::-1].copy()  # the camera rolled by 180 degrees
    got = detect_board(flipped, BOARD)
    want = project_points(TRUE.matrix, transform_points(cfb, BOARD.object_points() * 1.0))
    want = np.array([TRUE.width - 1, TRUE.height - 1]) - want
    assert np.linalg.norm(got - want, axis=1).max() < 0.5


def test_intrinsics_from_synthetic_views(views) -> None:
    cal = calibrate_intrinsics([detect_board(v, BOARD) for v, _ in views], (640, 480), BOARD)
    k = cal.intrinsics
    for got, want in ((k.fx, TRUE.fx), (k.fy, TRUE.fy), (k.cx, TRUE.cx), (k.cy, TRUE.cy)):
        assert abs(got - want) / want < 0.005
    assert k.fx == k.fy and cal.rms_px < 0.2 and len(cal.per_view_rms_px) == len(views)
    with pytest.raises(CalibrationError, match="at least 3 views"):
        calibrate_intrinsics([detect_board(views[0][0], BOARD)], (640, 480), BOARD)


@pytest.mark.parametrize("camera", [{}, {"camera_azimuth_deg": 40.0},
                                    {"camera_elevation_deg": 50.0, "camera_distance_m": 0.8}])
def test_ground_plane_on_the_synthetic_scene(camera: dict) -> None:
    scene = SyntheticScene(**camera)
    frame = scene.render(0)
    corners = detect_board(frame.image, scene.board)
    assert corners is not None
    g = ground_from_corners(corners, scene.intrinsics, scene.board)
    up_true = scene.camera_from_world[:3, 1]
    assert np.degrees(np.arccos(np.clip(g.up_camera @ up_true, -1, 1))) < 1.0
    assert abs(g.camera_height_m - scene.world_from_camera[1, 3]) < 0.01
    # same world frame as the scene: origin at corner 0, X along the first row
    np.testing.assert_allclose(g.world_from_camera[:3, 3], scene.world_from_camera[:3, 3],
                               atol=0.01)
    assert g.world_from_camera[:3, 0] @ scene.world_from_camera[:3, 0] > 0.999
    # the plane equation holds for ground pixels of the rendered depth
    ys, xs = np.nonzero(frame.gt.labels == 0)
    pick = np.random.default_rng(0).choice(len(xs), 200, replace=False)
    rays = np.stack([xs[pick], ys[pick], np.ones(200)], -1) @ np.linalg.inv(
        scene.intrinsics.matrix).T
    pts = rays * frame.depth[ys[pick], xs[pick], None]
    on_ground = transform_points(frame.world_from_camera, pts)[:, 1] < 1e-4
    resid = pts[on_ground] @ g.plane_camera[:3] + g.plane_camera[3]
    assert np.abs(resid).max() < 0.01
    assert g.rms_px < 0.5


def test_intrinsics_fallbacks(views) -> None:
    one = [detect_board(views[0][0], BOARD)]
    intr, src = intrinsics_for(one, (640, 480), BOARD)
    assert src == "default fov" and intr == CameraIntrinsics.from_fov(640, 480, 60.0)
    intr, src = intrinsics_for(one, (640, 480), BOARD, given=TRUE)
    assert (intr, src) == (TRUE, "given")
    many = [detect_board(v, BOARD) for v, _ in views[:4]]
    assert intrinsics_for(many, (640, 480), BOARD)[1] == "board"
    assert detect_board(np.full((480, 640, 3), 128, np.uint8), BOARD) is None


def _write_reference(path: Path, intr: CameraIntrinsics) -> None:
    fs = cv2.FileStorage(str(path), cv2.FILE_STORAGE_WRITE)
    fs.write("image_width", intr.width)
    fs.write("image_height", intr.height)
    fs.write("camera_matrix", intr.matrix)
    fs.write("distortion_coefficients", np.zeros((5, 1)))
    fs.release()


def test_cli_on_synthetic_photos(tmp_path: Path, views, capsys) -> None:
    for i, (img, _) in enumerate(views):
        cv2.imwrite(str(tmp_path / f"view{i}.png"), img)
    scene = SyntheticScene(intrinsics=TRUE)
    cv2.imwrite(str(tmp_path / "ground.png"), scene.render(0).image)
    _write_reference(tmp_path / "ref_intrinsics.yml", TRUE)
    out = tmp_path / "out" / "calib.json"
    preview = tmp_path / "out" / "preview.png"
    assert main(["capture", "calibrate", str(tmp_path), "--board", "9x6", "--square", "0.025",
                 "--json", str(out), "--preview", str(preview)]) == 0
    res = json.loads(out.read_text())
    for key in ("fx", "fy", "cx", "cy", "dist", "rms_px"):
        assert key in res
    assert res["n_views"] == len(views) + 1
    for k in ("fx", "fy", "cx", "cy"):
        assert abs(res["reference"][f"{k}_err_pct"]) < 0.5
    assert res["ground"]["view"] == "ground.png"
    assert abs(res["ground"]["camera_height_m"] - scene.world_from_camera[1, 3]) < 0.01
    assert cv2.imread(str(preview)) is not None
    assert "vs reference" in capsys.readouterr().out


def test_cli_errors(tmp_path: Path, capsys) -> None:
    assert main(["capture", "calibrate", str(tmp_path / "missing")]) == 1
    assert "not a folder" in capsys.readouterr().err
    cv2.imwrite(str(tmp_path / "blank.png"), np.zeros((48, 64, 3), np.uint8))
    assert main(["capture", "calibrate", str(tmp_path)]) == 1
    assert "no 9x6 board found" in capsys.readouterr().err
    assert main(["capture", "calibrate", str(tmp_path), "--board", "nine"]) == 1
    assert "COLSxROWS" in capsys.readouterr().err


def test_reference_yaml_reader(tmp_path: Path) -> None:
    _write_reference(tmp_path / "r.yml", TRUE)
    assert read_opencv_intrinsics(tmp_path / "r.yml").fx == TRUE.fx
    (tmp_path / "bad.yml").write_text("%YAML:1.0\n---\nfoo: 1\n")
    with pytest.raises(CalibrationError, match="camera_matrix"):
        read_opencv_intrinsics(tmp_path / "bad.yml")


@pytest.mark.skipif(not REAL.is_dir(), reason="needs ../shared/data/calib (real photos)")
def test_real_photos_match_the_opencv_reference(tmp_path: Path) -> None:
    out = tmp_path / "real.json"
    assert main(["capture", "calibrate", str(REAL), "--board", "9x6", "--square", "0.025",
                 "--json", str(out)]) == 0
    res = json.loads(out.read_text())
    assert res["n_views"] == 13
    for k in ("fx", "fy", "cx", "cy"):
        assert abs(res["reference"][f"{k}_err_pct"]) < 0.5, (k, res["reference"])


def test_camera_file_from_calibrate_json_and_scaling(tmp_path) -> None:  # noqa: ANN001
    import json

    import pytest

    from capture.calibration import CalibrationError, fit_to_size, read_camera_file

    wfc = np.eye(4)
    wfc[1, 3] = 0.5
    p = tmp_path / "cam.json"
    p.write_text(json.dumps({"fx": 800.0, "fy": 800.0, "cx": 640.0, "cy": 360.0,
                             "width": 1280, "height": 720, "dist": [0.1, 0.0, 0.0, 0.0, 0.0],
                             "ground": {"world_from_camera": wfc.tolist()}}))
    intr, ground = read_camera_file(p)
    assert intr.fx == 800.0 and intr.dist[0] == 0.1
    assert ground is not None and ground[1, 3] == 0.5
    half = fit_to_size(intr, 640, 360)
    assert (half.fx, half.cx, half.cy, half.width) == (400.0, 320.0, 180.0, 640)
    assert fit_to_size(intr, 1280, 720) is intr
    bad = tmp_path / "bad.json"
    bad.write_text("{\"fx\": 1}")
    with pytest.raises(CalibrationError, match="bad.json"):
        read_camera_file(bad)
    with pytest.raises(CalibrationError, match="no such file"):
        read_camera_file(tmp_path / "missing.json")
