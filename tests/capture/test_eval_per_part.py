"""capture eval's per-part figures: which part of a row fails, pooling back to the row."""

from __future__ import annotations

import math

import numpy as np
import pytest

from capture.eval import PRESETS, Scenario, run_scenario


@pytest.mark.parametrize("look", ["toy", "plush"])
def test_per_part_rows_pool_back_to_the_row(look: str) -> None:
    from capture.sources.synthetic import SyntheticScene

    row = run_scenario(Scenario(4, "none", "walk", "rgbd", look=look), frames=12)
    parts = row["per_part"]
    assert sorted(p["name"] for p in parts) == sorted(SyntheticScene(PRESETS[4]).part_names)
    for key, n in (("mask_iou", "iou_frames"), ("rot_err_deg", "box_frames"),
                   ("trans_err_cm", "box_frames"), ("tracked_frac", "counted_frames")):
        have = [p for p in parts if p[n]]
        assert have, key
        pooled = sum(p[key] * p[n] for p in have) / sum(p[n] for p in have)
        assert pooled == pytest.approx(row[key], rel=1e-9, abs=1e-12), key
    for p in parts:
        assert all(math.isnan(p[k]) for k in ("rot_err_deg", "trans_err_cm")) or p["box_frames"]
        assert 0.0 <= p["mask_iou"] <= 1.0 and 0.0 <= p["tracked_frac"] <= 1.0
    assert np.isfinite(row["mask_iou"])
