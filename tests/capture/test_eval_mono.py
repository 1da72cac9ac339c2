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


def _mono_box1_errors(fit) -> list[float]:  # noqa: ANN001 - a FitConfig or None
    """Per-frame orientation error (deg) of the monocular box of the box1 scene (30 frames)."""
    from capture.eval import _clicks, box_rot_err_deg
    from capture.pipeline import CapturePipeline, PipelineConfig
    from capture.sources.synthetic import SyntheticScene
    from models.geometry import box_to_corners

    scene = SyntheticScene("box1", seed=1)
    pipe = CapturePipeline(PipelineConfig(use_depth=False, fit=fit,
                                          world_from_camera=scene.world_from_camera.copy()))
    f = scene.render(0)
    pipe.prompt(_clicks(f.gt.labels, scene.part_names), f)
    errs = []
    for i in range(30):
        if i:
            f = scene.render(i)
            pipe.process(f)
        b = pipe.parts[0]
        centre = b.world_from_part[:3, :3] @ ((b.lo + b.hi) / 2) + b.world_from_part[:3, 3]
        corners = box_to_corners(centre, b.world_from_part[:3, :3], b.half)
        errs.append(box_rot_err_deg(corners, f.gt.world_from_part[0], f.gt.half_extents[0]))
    return errs


def test_monocular_box_starts_from_its_outline_and_holds_it() -> None:
    """Without depth the default fit starts the box from its outline and locks it there
    (within 10 deg all along the first second); the mid-plane guess it replaced (outline start
    and lock off) is tens of degrees off."""
    from capture.fitting import FitConfig

    errs = _mono_box1_errors(FitConfig())
    assert errs[0] < 10.0 and max(errs) < 10.0
    old = _mono_box1_errors(FitConfig(outline_init=None, silhouette=None))
    assert old[0] > 20.0 and np.mean(old) > 2 * np.mean(errs)


def _mono_upper4_error(fit) -> float:  # noqa: ANN001 - a FitConfig
    """Mean orientation error (deg) of the four monocular boxes of the upper4 scene over its
    first 45 frames."""
    from capture.eval import _clicks, box_rot_err_deg
    from capture.pipeline import CapturePipeline, PipelineConfig
    from capture.scene.puppet import ProceduralPuppet
    from capture.sources.synthetic import SyntheticScene
    from models.geometry import box_to_corners

    scene = SyntheticScene(ProceduralPuppet("upper4"), seed=4)
    pipe = CapturePipeline(PipelineConfig(use_depth=False, fit=fit,
                                          world_from_camera=scene.world_from_camera.copy()))
    f = scene.render(0)
    prompts = _clicks(f.gt.labels, scene.part_names)
    order = [scene.part_names.index(p.name) for p in prompts.parts]
    pipe.prompt(prompts, f)
    errs = []
    for i in range(1, 45):
        f = scene.render(i)
        pipe.process(f)
        for j, k in enumerate(order):
            b = pipe.parts[j]
            centre = b.world_from_part[:3, :3] @ ((b.lo + b.hi) / 2) + b.world_from_part[:3, 3]
            corners = box_to_corners(centre, b.world_from_part[:3, :3], b.half)
            errs.append(box_rot_err_deg(corners, f.gt.world_from_part[k], f.gt.half_extents[k]))
    return float(np.mean(errs))


def test_puppet_model_turns_touching_parts_right() -> None:
    """Four touching parts without depth: with the puppet model (upright body turned to its
    outline, limbs turned with it and swung to their masks) the boxes come far closer to the
    truth than each part on its own (mid-plane box and PnP)."""
    from capture.fitting import FitConfig

    model = _mono_upper4_error(FitConfig())
    alone = _mono_upper4_error(FitConfig(articulate=False))
    assert model < 20.0 and model < 0.7 * alone
