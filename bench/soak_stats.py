"""The soak's figures (:mod:`bench.soak`): buckets of a latency series, the p95 drift and the
RSS growth of a process, and the verdicts against the issue's goals. Pure functions of
arrays, so they are tested on series whose answer is known."""

from __future__ import annotations

import math
from collections.abc import Sequence
from typing import Any

import numpy as np

#: The issue's goals: p95 drift at most +10 %, RSS growth at most 50 MB per process.
GOAL_DRIFT = 0.10
GOAL_RSS_MB = 50.0
#: Buckets on each side of the robust drift: 3 = one noisy bucket at either end is outvoted.
ROBUST_K = 3


def bucket_edges(duration_s: float, bucket_s: float) -> list[float]:
    """Bucket boundaries (s since the first output): every ``bucket_s``; a trailing part of at
    least half a bucket is a last, shorter bucket, a shorter one belongs to no bucket."""
    n = int(math.floor(duration_s / bucket_s + 1e-9))
    edges = [round(i * bucket_s, 6) for i in range(n + 1)]
    if duration_s - edges[-1] >= bucket_s / 2 - 1e-9:
        edges.append(round(duration_s, 6))
    return edges


def first_warm_bucket(warmup_s: float, bucket_s: float) -> int:
    """Index of the first bucket that starts at or after the warm-up."""
    return int(math.ceil(warmup_s / bucket_s - 1e-9))


def bucket_stats(t: np.ndarray, ms: np.ndarray, edges: Sequence[float], warmup_s: float,
                 inputs: Sequence[int] | None = None,
                 drops: Sequence[dict[str, int]] | None = None) -> list[dict[str, Any]]:
    """One row per bucket [edges[i], edges[i+1]): ``t`` (N,) s since the first output (sorted)
    and ``ms`` (N,) the glass-to-output latency of each output frame. ``inputs``: the input
    frame counter at every edge; ``drops``: the per-stage dropped-frame counters at every edge
    (cumulative; a bucket reports its differences)."""
    from rt.latency import summarize

    rows = []
    for i, (a, b) in enumerate(zip(edges[:-1], edges[1:], strict=True)):
        lo, hi = np.searchsorted(t, [a, b], side="left")
        s = summarize(ms[lo:hi])
        row: dict[str, Any] = {"index": i, "t0_s": round(a, 3), "t1_s": round(b, 3),
                               "warm": bool(a >= warmup_s - 1e-9), "n": s["n"],
                               **{k: s[k] for k in ("p50", "p95", "p99", "max")},
                               "fps": round(s["n"] / (b - a), 2)}
        if inputs is not None:
            row["input_fps"] = round((inputs[i + 1] - inputs[i]) / (b - a), 2)
        if drops is not None:
            by = {k: drops[i + 1].get(k, 0) - drops[i].get(k, 0) for k in drops[i + 1]}
            row["drops"] = sum(by.values())
            row["drops_by_stage"] = {k: v for k, v in by.items() if v}
        rows.append(row)
    return rows


def p95_drift(p95s: Sequence[float], k: int = ROBUST_K) -> dict[str, Any]:
    """Drift of the per-bucket p95 (ms) over the buckets after the warm-up (time order):
    ``simple`` = last / first - 1, ``robust`` = median of the last k / median of the first k
    - 1 with k = min(``k``, n // 2). NaN when a bucket used had no frames; ValueError for
    fewer than 2 buckets."""
    v = np.asarray(p95s, np.float64)
    if v.size < 2:
        raise ValueError(f"p95 drift needs 2 buckets after the warm-up, got {v.size}")
    k = max(1, min(k, v.size // 2))
    simple = v[-1] / v[0] - 1.0
    robust = np.median(v[-k:]) / np.median(v[:k]) - 1.0  # NaN propagates: a stalled bucket
    return {"simple": round(float(simple), 4), "robust": round(float(robust), 4), "k": k,
            "buckets": int(v.size), "verdict_uses": "robust"}


def rss_growth(series: Sequence[tuple[float, float]], warmup_s: float) -> dict[str, Any] | None:
    """RSS of one process: ``series`` = [(s since the first output, MiB), ...] in time order;
    first sample at or after ``warmup_s``, last, max, growth = last - first, the least-squares
    slope in MB/min over those samples, n. None when no sample is after the warm-up."""
    warm = np.array([(t, mb) for t, mb in series if t >= warmup_s - 1e-9], np.float64)
    if warm.size == 0:
        return None
    t_min, mb = warm[:, 0] / 60.0, warm[:, 1]  # (n,) minutes, (n,) MiB
    slope = float(np.polyfit(t_min, mb, 1)[0]) if np.ptp(t_min) > 0 else 0.0
    return {"first_mb": round(float(mb[0]), 1), "last_mb": round(float(mb[-1]), 1),
            "max_mb": round(float(mb.max()), 1), "growth_mb": round(float(mb[-1] - mb[0]), 1),
            "slope_mb_per_min": round(slope, 2), "n": int(mb.size)}


def verdicts(drift: dict[str, Any] | None, rss: dict[str, dict[str, Any] | None],
             restarts: int) -> tuple[dict[str, Any], list[str]]:
    """The goals (met or not, with their figures) and one verdict line each."""
    value = drift["robust"] if drift else math.nan
    d_met = bool(math.isfinite(value) and value <= GOAL_DRIFT)
    if drift is None:
        d_why = "not measured: fewer than 2 buckets after the warm-up"
    elif not math.isfinite(value):
        d_why = "a bucket after the warm-up had no output frames"
    else:
        d_why = (f"{100 * value:+.1f} %, median of the last {drift['k']} vs the first "
                 f"{drift['k']} buckets after the warm-up; last vs first: "
                 f"{100 * drift['simple']:+.1f} %")
    grown = {n: r["growth_mb"] for n, r in rss.items() if r is not None}
    worst = max(grown, key=lambda n: grown[n]) if grown else None
    r_met = bool(worst is not None and grown[worst] <= GOAL_RSS_MB)
    r_why = f"worst: {worst}, {grown[worst]:+.1f} MB" if worst else "no RSS samples"
    goals = {"p95_drift": {"goal": GOAL_DRIFT, "value": None if drift is None else value,
                           "met": d_met},
             "rss_growth": {"goal_mb": GOAL_RSS_MB, "worst": worst,
                            "worst_mb": grown.get(worst) if worst else None, "met": r_met},
             "restarts": {"goal": 0, "value": restarts, "met": restarts == 0}}
    met = {True: "met", False: "not met"}
    lines = [f"p95 drift ≤ {100 * GOAL_DRIFT:g} %: {met[d_met]} ({d_why})",
             f"RSS growth ≤ {GOAL_RSS_MB:g} MB per process: {met[r_met]} ({r_why})",
             f"restarts = 0: {met[restarts == 0]} ({restarts})"]
    return goals, lines
