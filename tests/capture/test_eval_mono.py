"""capture eval's monocular rows: the low-confidence share, the slow scene, the moving camera."""

from __future__ import annotations

import json

import numpy as np


def test_eval_rows_for_slow_motion_and_a_bobbing_camera(tmp_path) -> None:  # noqa: ANN001
    from rt.cli import main

    out = tmp_path / "rows.json"
    assert main(["capture", "eval", "--parts", "1", "--occlusion", "none", "--motions", "slow",
                 "--depth", "mono", "--frames", "12", "--camera", "fixed,height",
                 "--looks", "toy", "--json", str(out)]) == 0
    rows = json.loads(out.read_text())
    assert [(r["motion"], r["camera"]) for r in rows] == [("slow", "fixed"), ("walk", "height")]
    for r in rows:
        assert {"parts", "occlusion", "motion", "depth", "rot_err_deg", "trans_err_cm",
                "mask_iou", "tracked_frac", "ms_per_frame", "low_conf_frac"} <= set(r)
        assert 0.0 <= r["low_conf_frac"] <= 1.0
    assert main(["capture", "eval", "--camera", "tilted"]) == 2


def test_bobbing_camera_moves_only_its_height() -> None:
    from capture.eval import HEIGHT_ERROR_M, HEIGHT_PERIOD_S, _move_camera
    from capture.sources.synthetic import SyntheticScene

    scene = SyntheticScene("box1", width=96, height=72)
    nominal = scene.world_from_camera.copy()
    quarter = int(round(HEIGHT_PERIOD_S * scene.fps / 4))  # the top of the bob
    _move_camera(scene, nominal, quarter)
    moved = scene.world_from_camera
    assert np.allclose(moved[:3, :3], nominal[:3, :3])
    assert np.allclose(moved[:3, 3] - nominal[:3, 3], [0.0, HEIGHT_ERROR_M, 0.0], atol=1e-9)
    frame = scene.render(quarter)
    assert np.allclose(frame.world_from_camera, moved)  # the frame tells the truth ...
    assert frame.gt is not None  # ... and the ground truth stays in the world frame
