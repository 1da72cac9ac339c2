"""rt.latency: percentiles, per-stage attribution from stamps, counters across restarts."""

from __future__ import annotations

import math

import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from rt.latency import LatencyReport, summarize
from tests.rt.doubles import box_frame

MS = 1_000_000


@settings(max_examples=30, deadline=None)
@given(st.lists(st.floats(0, 1e4, allow_nan=False), min_size=1, max_size=200))
def test_summary_is_ordered_and_matches_numpy(values) -> None:
    s = summarize(values)
    assert s["n"] == len(values)
    assert s["p50"] <= s["p95"] + 0.01 and s["p95"] <= s["p99"] + 0.01
    assert s["p99"] <= s["max"] + 0.01
    assert math.isclose(s["p95"], float(np.percentile(values, 95)), abs_tol=0.01)


def test_empty_summary_is_nan_with_n_zero() -> None:
    s = summarize([])
    assert s["n"] == 0 and math.isnan(s["p50"])


def test_glass_and_stage_latency_from_stamps() -> None:
    rep = LatencyReport()
    base = 10_000 * MS
    msg = box_frame(1, capture_ns=base)
    msg = msg.with_stamp("capture", base + 2 * MS).with_stamp("track", base + 30 * MS)
    rep.observe("boxes_cam", msg, recv_ns=base + 31 * MS)
    out = msg.with_stamp("box", base + 35 * MS)
    rep.observe("boxes", out, recv_ns=base + 40 * MS)
    j = rep.to_json(["boxes"])
    assert j["glass_to_boxes_ms"]["p50"] == 40.0
    st_ = j["stages_ms"]
    # capture and track come from the shorter camera-rate stream, box from 'boxes'
    assert st_["capture"]["p50"] == 2.0 and st_["capture"]["n"] == 1
    assert st_["track"]["p50"] == 28.0 and st_["track"]["n"] == 1
    assert st_["box"]["p50"] == 5.0
    assert st_["delivery_boxes"]["p50"] == 5.0
    assert "boxes_cam" in j["fps"]


def test_a_shorter_stream_replaces_stage_figures_from_a_longer_one() -> None:
    rep = LatencyReport()
    b = 10_000 * MS
    long = box_frame(1, capture_ns=b).with_stamp("capture", b + 50 * MS)
    long = long.with_stamp("box", b + 60 * MS)
    rep.observe("boxes", long, recv_ns=b + 61 * MS)
    short = box_frame(2, capture_ns=b).with_stamp("capture", b + 1 * MS)
    rep.observe("video", short, recv_ns=b + 2 * MS)
    assert rep.to_json([])["stages_ms"]["capture"] == {**rep.stages["capture"].summary()}
    assert rep.stages["capture"].summary()["p50"] == 1.0


def test_counters_survive_a_restart() -> None:
    rep = LatencyReport()
    rep.update_stage("track", {"dropped": 5, "rejected": 1})
    rep.update_stage("track", {"dropped": 7, "rejected": 1})
    rep.update_stage("track", {"dropped": 2, "rejected": 0})  # new process: counts from 0
    assert rep.counter("track", "dropped") == 9
    assert rep.counter("track", "rejected") == 1
    assert rep.drops() == {"track": {"dropped": 9, "rejected": 1}}


def test_unavailable_output_is_reported_as_such() -> None:
    rep = LatencyReport()
    rep.unavailable["skeleton"] = "no model"
    j = rep.to_json(["boxes", "skeleton"])
    assert j["glass_to_skeleton_ms"] is None and j["skeleton_unavailable"] == "no model"
    assert j["glass_to_boxes_ms"]["n"] == 0
    assert "skeleton: unavailable" in rep.status_line(["boxes", "skeleton"])


def test_resampled_boxes_with_the_camera_streams_stamps_do_not_feed_the_stage_figures() -> None:
    # the track stage resamples in its own process: a grid instant 30 ms before its frame
    # carries that frame's capture and track stamps
    rep = LatencyReport()
    b = 10_000 * MS
    frame = box_frame(1, capture_ns=b).with_stamp("capture", b + 2 * MS)
    frame = frame.with_stamp("track", b + 40 * MS)
    rep.observe("boxes_cam", frame, recv_ns=b + 41 * MS)
    grid = box_frame(1, capture_ns=b - 30 * MS)
    for stage, ns in frame.stamps:
        grid = grid.with_stamp(stage, ns)
    rep.observe("boxes", grid, recv_ns=b + 41 * MS)
    j = rep.to_json(["boxes"])
    assert j["stages_ms"]["capture"]["n"] == 1 and j["stages_ms"]["capture"]["p50"] == 2.0
    assert j["stages_ms"]["track"]["n"] == 1 and j["stages_ms"]["track"]["p50"] == 38.0
    assert j["glass_to_boxes_ms"]["p50"] == 71.0  # the user-facing figure keeps the offset
