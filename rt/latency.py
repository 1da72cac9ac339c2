"""Latency accounting from message stamps: per stage, glass-to-output, fps and drops.

Every data message carries ``capture_ns`` (when its photons hit the glass, on the shared
monotonic clock) and one ``(stage, ns)`` stamp per stage that published it
(:meth:`rt.messages.DataMessage.with_stamp`). An observer that receives a message at
``recv_ns`` on stream ``S`` records

* ``glass_to_S`` = ``recv_ns - capture_ns`` (e.g. ``glass_to_skeleton``, ``glass_to_boxes``);
* per stage ``X``: ``stamp_X - previous stamp`` (``- capture_ns`` for the first stage): the
  stage's queueing + processing + transport. A stage's figure comes from the observed stream
  with the fewest stamps that contains it (the camera-rate stream for upstream stages);
* ``delivery``: ``recv_ns - last stamp``.

Resampled streams (the box stage's 20 fps output) carry the *depicted* instant as
``capture_ns``, so their glass-to figure also holds the resampling offset (up to one camera
frame interval): this is the latency a user sees. The live box stage predicts the instants
up to 25 ms after the newest frame (:mod:`rt.resample`, ``lead_ms``) instead of waiting for
the next one, so such an instant's figure is lower by up to that lead than its frame's.

A resampled stream's first stamp is its camera frame's, not its depicted instant's, so it feeds
a stage's figure only where no camera-rate stream has that stage (:data:`RESAMPLED_STREAMS`):
since the track stage resamples in its own process, ``boxes`` and ``boxes_cam`` carry the same
stamps, and ``boxes`` would otherwise add its resampling offset to the capture stage's figure.

Figures are milliseconds; summaries are ``{"p50", "p95", "p99", "max", "n"}``.
"""

from __future__ import annotations

import math
import time
from array import array
from collections import deque
from dataclasses import dataclass, field

import numpy as np

from rt.messages import DataMessage

#: Streams whose ``capture_ns`` is a depicted grid instant (rt.resample), not a camera frame's.
RESAMPLED_STREAMS = frozenset({"boxes"})
#: ... they rank behind every camera-rate stream as the source of a stage's figure.
RESAMPLED_RANK = 1000
#: Seconds of history behind the live status line's percentiles and fps.
LIVE_WINDOW_S = 5.0
#: Bucket length of the flatness check (``p95_per_minute``).
BUCKET_S = 60.0


def summarize(values: np.ndarray | list[float]) -> dict[str, float | int]:
    """p50/p95/p99/max (ms, rounded to 0.01) and the sample count n; NaNs when empty."""
    v = np.asarray(values, dtype=np.float64)
    if v.size == 0:
        return {"p50": math.nan, "p95": math.nan, "p99": math.nan, "max": math.nan, "n": 0}
    p50, p95, p99 = np.percentile(v, [50, 95, 99])
    return {"p50": round(float(p50), 2), "p95": round(float(p95), 2),
            "p99": round(float(p99), 2), "max": round(float(v.max()), 2), "n": int(v.size)}


@dataclass
class Series:
    """All samples of one figure (ms), plus the recent ones for the live view."""

    values: array = field(default_factory=lambda: array("f"))
    recent: deque = field(default_factory=deque)  # (t_s, ms)
    buckets: dict[int, array] = field(default_factory=dict)  # minute -> samples

    def add(self, ms: float, t_s: float, t0_s: float) -> None:
        self.values.append(ms)
        self.recent.append((t_s, ms))
        while self.recent and self.recent[0][0] < t_s - LIVE_WINDOW_S:
            self.recent.popleft()
        self.buckets.setdefault(int((t_s - t0_s) // BUCKET_S), array("f")).append(ms)

    def summary(self) -> dict[str, float | int]:
        return summarize(np.frombuffer(self.values, dtype=np.float32))

    def live(self) -> dict[str, float | int]:
        return summarize([ms for _, ms in self.recent])

    def p95_per_bucket(self) -> list[float]:
        return [summarize(np.frombuffer(b, dtype=np.float32))["p95"]
                for _, b in sorted(self.buckets.items())]


class LatencyReport:
    """Collects what an observer receives and what stages report (drops, rejects)."""

    def __init__(self, clock=time.monotonic) -> None:  # noqa: ANN001 - a callable
        self.clock = clock
        self.t0 = clock()
        self.glass: dict[str, Series] = {}
        self.stages: dict[str, Series] = {}
        self._stage_source: dict[str, int] = {}  # stage -> stamp count of the stream feeding it
        self.counts: dict[str, int] = {}
        self.first_last: dict[str, tuple[float, float]] = {}  # stream -> first, last arrival
        self.arrivals: dict[str, deque] = {}
        self.stage_counters: dict[str, dict[str, int]] = {}
        self.unavailable: dict[str, str] = {}  # output -> why its latency cannot be measured

    # ------------------------------------------------------------------ input

    def observe(self, stream: str, msg: DataMessage, recv_ns: int | None = None) -> None:
        """Record one message received on ``stream`` at ``recv_ns`` (default: now)."""
        recv = time.monotonic_ns() if recv_ns is None else recv_ns
        t = self.clock()
        self.glass.setdefault(stream, Series()).add((recv - msg.capture_ns) / 1e6, t, self.t0)
        n = len(msg.stamps) + (RESAMPLED_RANK if stream in RESAMPLED_STREAMS else 0)
        prev = msg.capture_ns
        for stage, ns in msg.stamps:
            src = self._stage_source.get(stage)
            if src is None or n <= src:
                if src is None or n < src:
                    self._stage_source[stage] = n
                    self.stages[stage] = Series()  # a shorter stream replaces a longer one
                self.stages[stage].add((ns - prev) / 1e6, t, self.t0)
            prev = ns
        if msg.stamps:
            self.stages.setdefault(f"delivery_{stream}", Series()).add(
                (recv - msg.stamps[-1][1]) / 1e6, t, self.t0)
        self.counts[stream] = self.counts.get(stream, 0) + 1
        self.first_last[stream] = (self.first_last.get(stream, (t, t))[0], t)
        arr = self.arrivals.setdefault(stream, deque())
        arr.append(t)
        while arr and arr[0] < t - LIVE_WINDOW_S:
            arr.popleft()

    def update_stage(self, stage: str, counters: dict[str, int]) -> None:
        """Latest cumulative counters of a stage (``dropped``, ``rejected``, ...). Counters of
        a restarted stage start again from zero: the report adds the previous life's."""
        old = self.stage_counters.get(stage, {})
        base = self.stage_counters.setdefault(f"{stage}#base", {})
        for k, v in counters.items():
            if v < old.get(k, 0):  # the stage restarted: keep what its last life counted
                base[k] = base.get(k, 0) + old[k]
        self.stage_counters[stage] = dict(counters)

    def counter(self, stage: str, key: str) -> int:
        return (self.stage_counters.get(stage, {}).get(key, 0)
                + self.stage_counters.get(f"{stage}#base", {}).get(key, 0))

    # ------------------------------------------------------------------ output

    def fps(self, stream: str, live: bool = False) -> float:
        if live:
            arr = self.arrivals.get(stream)
            if not arr or len(arr) < 2:
                return 0.0
            return (len(arr) - 1) / max(arr[-1] - arr[0], 1e-9)
        first, last = self.first_last.get(stream, (0.0, 0.0))
        n = self.counts.get(stream, 0)
        return (n - 1) / (last - first) if n > 1 and last > first else 0.0

    def drops(self) -> dict[str, dict[str, int]]:
        stages = sorted(s for s in self.stage_counters if not s.endswith("#base"))
        keys = ("dropped", "rejected", "errors", "restarts", "source_dropped")
        return {s: {k: self.counter(s, k) for k in keys if self.counter(s, k)} for s in stages}

    def headline(self, final: str) -> str:
        """The summary line of output ``final`` (e.g. 'skeleton'), or why it is unavailable."""
        s = self.glass.get(final, Series()).summary()
        return (f"glass-to-{final} ms: p50 {s['p50']:.1f} p95 {s['p95']:.1f} "
                f"p99 {s['p99']:.1f} max {s['max']:.1f} (n={s['n']})")

    def status_line(self, outputs: list[str]) -> str:
        """One live line: elapsed, per output fps and recent p50/p95, drops."""
        bits = [f"[{self.clock() - self.t0:6.1f}s]"]
        for out in outputs:
            if out in self.unavailable:
                bits.append(f"{out}: unavailable")
                continue
            live = self.glass.get(out, Series()).live()
            if not live["n"]:
                bits.append(f"{out}: waiting")
                continue
            bits.append(f"{out} {self.fps(out, live=True):4.1f} fps, glass-to-{out} p50 "
                        f"{live['p50']:.0f} p95 {live['p95']:.0f} ms")
        drops = sum(self.counter(s, "dropped") for s in self.stage_counters
                    if not s.endswith("#base"))
        rejected = sum(self.counter(s, "rejected") for s in self.stage_counters
                       if not s.endswith("#base"))
        bits.append(f"drops {drops}")
        if rejected:
            bits.append(f"rejected {rejected}")
        return " | ".join(bits)

    def to_json(self, outputs: list[str]) -> dict[str, object]:
        """Snake-case report: ``glass_to_<out>_ms``, ``stages_ms``, ``fps`` (per stream, first
        to last arrival), ``drops``."""
        out: dict[str, object] = {"duration_s": round(self.clock() - self.t0, 3)}
        for name in outputs:
            key = f"glass_to_{name}_ms"
            if name in self.unavailable:
                out[key] = None
                out[f"{name}_unavailable"] = self.unavailable[name]
            else:
                series = self.glass.get(name, Series())
                out[key] = series.summary()
                out[f"glass_to_{name}_p95_per_minute_ms"] = series.p95_per_bucket()
        out["stages_ms"] = {k: v.summary() for k, v in sorted(self.stages.items())}
        out["fps"] = {k: round(self.fps(k), 2) for k in sorted(self.counts)}
        out["drops"] = self.drops()
        return out
