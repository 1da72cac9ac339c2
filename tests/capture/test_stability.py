"""The masks' stability report (no ground truth): lost frames, area ratios, leaks, overlap."""

from __future__ import annotations

import numpy as np

from capture.stability import StabilityReport, format_report
from tests.capture.scenes import texture


def _frames(n: int, leak_at: int | None = None, lose: tuple[int, int] | None = None,
            steal_at: int | None = None):  # noqa: ANN202 - (frame id, image, labels) tuples
    rng = np.random.default_rng(0)
    img = texture(rng, 120, 160, (90, 120, 150))
    out = []
    for t in range(n):
        lab = np.zeros((120, 160), np.uint8)
        lab[30:70, 20:60] = 1  # part a
        lab[30:70, 60:100] = 2  # part b, its neighbour
        if leak_at is not None and t >= leak_at:
            lab[70:110, 20:60] = 1  # a doubles in one frame: a leak
        if lose is not None and lose[0] <= t <= lose[1]:
            lab[lab == 2] = 0
        if steal_at is not None and t == steal_at:
            lab[30:70, 60:80] = 1  # a takes half of b in one frame
        out.append((t, img, lab))
    return out


def _report(frames) -> dict:  # noqa: ANN001
    rep = StabilityReport(["a", "b"])
    for fid, img, lab in frames:
        rep.add(fid, img, lab)
    return rep.to_json(12.5)


def test_a_steady_pair_is_stable() -> None:
    r = _report(_frames(20))
    assert r["frames"] == 20 and r["ms_per_frame"] == 12.5
    for p in r["parts"]:
        assert p["tracked_frac"] == 1.0 and p["lost_frames"] == 0
        assert p["area_ratio_min"] == p["area_ratio_max"] == 1.0
        assert p["leak_frac"] == 0.0
        assert p["max_overlap"] < 0.02
    assert "tracked" in format_report(r)


def test_a_leak_a_loss_and_a_stolen_half_are_reported() -> None:
    a, b = _report(_frames(20, leak_at=10, lose=(4, 7)))["parts"]
    assert a["area_ratio_max"] == 2.0
    assert a["leak_frac"] == 5 / 20  # it doubled at 10: frames 10-14 grew 2x within 5 frames
    assert b["lost_frames"] == 4 and b["lost_spans"] == [[4, 7]]
    assert b["tracked_frac"] == 16 / 20
    b = _report(_frames(20, steal_at=9))["parts"][1]
    assert 0.4 < b["max_overlap"] < 0.6  # half of b's carried mask went to a
