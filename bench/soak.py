"""``dancingbox bench soak``: a long run of the live graph; does latency drift, does memory grow?

Runs the same graph as ``dancingbox bench latency`` (capture -> track -> generator ->
publish, one process each) once for ``--minutes``, counted from the first output, and cuts the
run into ``--bucket-s`` buckets on that clock. Each bucket prints a progress line (elapsed,
the bucket's glass-to-output p50/p95, output fps, drops, the machine's load, current RSS per
process) and is reported with its p50/p95/p99, output and input fps, drops and the 1-minute
load average at its end (input fps and drops come from the stages' counters, which they
report every 0.5 s: exact to about one report per bucket).

* **p95 drift**: the first ``--warmup-s`` seconds warm caches, allocators and onnxruntime, so
  the baseline is the first bucket that starts after the warm-up. Two figures:
  ``simple`` = p95(last bucket) / p95(first bucket after warm-up) - 1, and ``robust`` =
  median p95 of the last 3 buckets / median p95 of the first 3 after warm-up - 1 (k = 3, or
  half the warm buckets when there are fewer than 6). **The verdict uses ``robust``**: on a
  shared 2-core laptop one bucket's p95 swings by 10 % and more when another process wakes up
  for a minute, so the simple figure would pass or fail on one bucket's luck; a real drift
  (a leak, a growing queue) moves every late bucket, so the median of three still shows it,
  while one noisy bucket at either end cannot. For a linear trend over n warm buckets it sees
  (n - k) / (n - 1) of the drift (6/8 for a 10-minute run); the simple one is reported beside.
* **RSS per process** (capture, track, generator, publish, and this command itself, the
  ``supervisor``): the current resident set (``VmRSS``) every ``--rss-every-s`` seconds. Per
  process: first sample after the warm-up, last, max, growth = last - first, and the
  least-squares slope (MB/min) over the samples after the warm-up. MB here are MiB (the
  kernel's kB / 1024), which makes the 50 MB goal a little stricter. The supervisor's RSS
  also holds the run's own records (about 8 bytes per output frame: the soak keeps the
  timelines compact so its own bookkeeping does not look like a leak).
* **restarts** of any stage (must be 0: a crash loop would hide a leak by resetting RSS).

Goals (issue #10): p95 drift <= 10 %, RSS growth <= 50 MB per process, no restart. The exit
code is 0 whether the goals are met or not (this is a measurement); 2 when the graph cannot
start or the flags are wrong, 1 when the run failed (no output frames, or it ended before
two buckets after the warm-up). ``--rate-mult 2`` feeds the synthetic scene at twice the rate
the graph sustains (60 fps instead of 30): latency must stay bounded (newest-wins inputs drop
the backlog) and the drops are counted per bucket. Writes ``--json`` (default
``bench-soak.json``) and a PNG beside it (p95 per bucket and RSS per process over time).

Examples::

    dancingbox bench soak                                   # 10 minutes, 60 s buckets
    dancingbox bench soak --rate-mult 2 --minutes 1 --warmup-s 10 --bucket-s 10
    dancingbox bench soak --minutes 2 --warmup-s 20 --bucket-s 20 --json short.json
"""

from __future__ import annotations

import argparse
import bisect
import math
import os
import sys
import time
from array import array
from typing import Any

import numpy as np

from bench import latency
from bench.soak_stats import (
    GOAL_DRIFT,
    bucket_edges,
    bucket_stats,
    first_warm_bucket,
    p95_drift,
    rss_growth,
    verdicts,
)

# ---------------------------------------------------------------------------- defaults
#: The synthetic scene's default rate (rt.sources) = the rate the graph sustains on 2 cores
#: (bench latency: 30 fps in, skeleton at its 20 fps); --rate-mult multiplies it.
SUSTAINABLE_FPS = 30.0
#: Counters that are frames thrown away (a subset of bench.latency.DROP_KEYS).
FRAME_DROP_KEYS = ("dropped", "source_dropped", "dropped_stale")


def add_arguments(p: argparse.ArgumentParser) -> None:
    latency.add_arguments(p, overload=False)  # source, clicks, provider, png, label, graph
    p.add_argument("--minutes", type=float, default=10.0,
                   help="length of the run, from the first output (default 10)")
    p.add_argument("--warmup-s", type=float, default=30.0,
                   help="seconds after the first output excluded from the drift baseline and "
                   "from RSS growth: caches, allocators and onnxruntime warm up (default 30)")
    p.add_argument("--bucket-s", type=float, default=60.0,
                   help="length of one bucket: p50/p95/p99, fps and drops each (default 60)")
    p.add_argument("--rate-mult", type=float, default=1.0,
                   help="input rate multiplier of the synthetic scene (default 1 = 30 fps, "
                   "or --fps; 2 = the overload run at twice the sustainable rate)")
    p.add_argument("--rss-every-s", type=float, default=5.0,
                   help="seconds between RSS samples of every process (default 5)")
    p.set_defaults(seconds=None, json="bench-soak.json")


def _fail(msg: str, code: int = 2) -> int:
    print(f"dancingbox bench soak: {msg}", file=sys.stderr)
    return code


# ---------------------------------------------------------------------------- the run
class Recorder:
    """Moves the timeline's per-frame samples into compact arrays (t since the first output,
    ms), so the run's own bookkeeping stays ~8 bytes a frame instead of a tuple's ~110."""

    def __init__(self, timeline: Any, origin_s: float) -> None:  # bench.monitor.Timeline
        self.timeline, self.origin_s = timeline, origin_s  # origin: timeline s of 1st output
        self.t: dict[str, array] = {s: array("f") for s in timeline.samples}
        self.ms: dict[str, array] = {s: array("f") for s in timeline.samples}

    def take(self, until_s: float = math.inf) -> None:
        """Move every sample before ``until_s`` (s since the first output); the supervisor
        thread appends meanwhile (list appends and slice deletes are atomic)."""
        for stream, samples in self.timeline.samples.items():
            n = bisect.bisect_left(samples, (self.origin_s + until_s,))
            chunk = samples[:n]
            del samples[:n]
            self.t[stream].extend(t - self.origin_s for t, _ in chunk)
            self.ms[stream].extend(ms for _, ms in chunk)

    def arrays(self, stream: str) -> tuple[np.ndarray, np.ndarray]:
        """(N,) s since the first output and (N,) ms of ``stream``, float64."""
        return (np.frombuffer(self.t[stream], np.float32).astype(np.float64),
                np.frombuffer(self.ms[stream], np.float32).astype(np.float64))


def _counters(sup: Any) -> tuple[int, dict[str, int]]:
    """(input frames published, frames dropped per stage) now: cumulative counters."""
    rep = sup.report
    drops = {s: sum(rep.counter(s, k) for k in FRAME_DROP_KEYS) for s in list(sup.children)}
    return rep.counter("capture", "sent"), drops


def _load() -> float | None:
    """The machine's 1-minute load average (others' work shows up here as our drift)."""
    try:
        return round(os.getloadavg()[0], 2)
    except OSError:
        return None


def _clock(sup: Any, watch: dict[str, Any], args: argparse.Namespace) -> None:
    """The soak's clock thread: from the first output, one bucket after the other (progress
    line; at every edge: ``watch["edges"]``, counters ``["inputs"]``, ``["drops_at"]``, the
    load average ``["load_at"]``), then stop the graph."""
    done: list[float] = []
    inputs: list[int] = []
    drops: list[dict[str, int]] = []
    loads: list[float | None] = []
    watch.update(edges=done, inputs=inputs, drops_at=drops, load_at=loads)
    if not latency.wait_first_output(sup, watch, "soak"):
        return
    headline = sup.outputs[0]
    tl, mon = watch["timeline"], watch["monitor"]
    t_first = min(v[0][0] for v in list(tl.samples.values()) if v)
    origin = tl.t0 + t_first  # time.monotonic() of the first output
    rec = watch["recorder"] = Recorder(tl, t_first)
    watch["origin"] = origin
    edges = bucket_edges(args.minutes * 60.0, args.bucket_s)

    def mark(edge: float) -> None:
        n, d = _counters(sup)
        done.append(round(edge, 3))
        inputs.append(n)
        drops.append(d)
        loads.append(_load())

    mark(0.0)
    for b in edges[1:]:
        stopped = sup.stop_event.wait(max(0.0, origin + b - time.monotonic()))
        now = min(time.monotonic() - origin, b)
        if stopped and now - done[-1] < args.bucket_s / 2:
            break  # stopped early (Ctrl-C, the source ended): a short tail is no bucket
        rec.take(now)
        mark(now)
        t, ms = rec.arrays(headline)
        row = bucket_stats(t, ms, done[-2:], args.warmup_s, inputs[-2:], drops[-2:])[0]
        row["index"] = len(done) - 2
        rss = {name: s[-1][1] for name, s in list(mon.rss.items()) if s}
        print(f"[soak {_mmss(now)} / {_mmss(edges[-1])}] bucket {row['index']}"
              f"{'' if row['warm'] else ' (warm-up)'}: {headline} p50 {row['p50']:.0f} "
              f"p95 {row['p95']:.0f} ms, {row['fps']:.1f} fps (input {row['input_fps']:.1f}), "
              f"drops {row['drops']}, load {loads[-1]}; RSS MB "
              + " ".join(f"{k} {v:.0f}" for k, v in sorted(rss.items())), flush=True)
        if stopped:
            break
    sup.stop_event.set()


def _mmss(s: float) -> str:
    return f"{int(s // 60)}:{s % 60:04.1f}"


def run(args: argparse.Namespace) -> int:
    if args.seconds is not None:
        return _fail("--seconds: the soak's length is --minutes (and --warmup-s, --bucket-s)")
    for flag in ("minutes", "bucket_s", "rate_mult", "rss_every_s"):
        if not getattr(args, flag) > 0:
            return _fail(f"--{flag.replace('_', '-')} {getattr(args, flag):g}: expected > 0")
    if args.warmup_s < 0:
        return _fail(f"--warmup-s {args.warmup_s:g}: expected >= 0")
    edges = bucket_edges(args.minutes * 60.0, args.bucket_s)
    warm0 = first_warm_bucket(args.warmup_s, args.bucket_s)
    if len(edges) - 1 - warm0 < 2:
        return _fail(f"--minutes {args.minutes:g} gives {len(edges) - 1} buckets of "
                     f"{args.bucket_s:g} s, fewer than 2 after the {args.warmup_s:g} s warm-up: "
                     "make --minutes longer or --bucket-s / --warmup-s shorter")
    if args.rate_mult != 1.0:
        if args.source != "synthetic":
            return _fail("--rate-mult drives the synthetic source; drop --source")
        args.fps = (args.fps or SUSTAINABLE_FPS) * args.rate_mult
    args.label = args.label or f"soak x{args.rate_mult:g}"
    args.seconds = args.minutes * 60.0  # for the report's "seconds"
    t_wall = time.monotonic()
    got = latency.measure(args, lambda sup, watch: _clock(sup, watch, args), command="soak",
                          rss_every_s=args.rss_every_s)
    if isinstance(got, int):
        return got
    from rt.graph import print_summary

    result = soak_report(args, got)
    print_summary(got.report, got.outputs, got.unavailable)
    for line in result["verdicts"]:
        print(line)
    latency.write_outputs(result, args, figure=soak_figure)
    print(f"soak: {time.monotonic() - t_wall:.0f} s wall in all")
    if result["failed"]:
        return _fail(result["failed"], 1)
    return 0


def soak_report(args: argparse.Namespace, got: latency.Measured) -> dict[str, Any]:
    """The JSON document: bench latency's report (whole-run stage figures, fps, processes,
    machine) without its per-frame timelines, plus buckets, drift, RSS and the verdicts."""
    watch, headline = got.watch, got.outputs[0]
    rec: Recorder | None = watch.get("recorder")
    result = latency.bench_report(args, got.report, watch, got.src, got.providers,
                                  got.outputs, got.unavailable)
    result.pop("timeline", None)
    result.pop("timeline_boxes", None)
    result.update(benchmark="soak", rate_mult=args.rate_mult, minutes=args.minutes,
                  warmup_s=args.warmup_s, bucket_s=args.bucket_s, rss_every_s=args.rss_every_s)
    buckets: list[dict[str, Any]] = []
    edges = watch.get("edges") or [0.0]
    if rec is not None:
        rec.take(edges[-1])
        from rt.latency import summarize

        for stream in rec.t:
            t, ms = rec.arrays(stream)
            result[f"glass_to_{stream}_ms"] = summarize(ms[t >= args.warmup_s])
        if got.unavailable:
            result["glass_to_skeleton_ms"] = None
        t, ms = rec.arrays(headline)
        buckets = bucket_stats(t, ms, edges, args.warmup_s, watch["inputs"],
                               watch["drops_at"])
        for row, load in zip(buckets, watch["load_at"][1:], strict=True):
            row["load_1min"] = load  # at the bucket's end
    warm = [b["p95"] for b in buckets if b["warm"]]
    drift = p95_drift(warm) if len(warm) >= 2 else None
    origin = watch.get("origin", 0.0)
    series = {n: [(t - origin, mb) for t, mb in s] for n, s in watch["monitor"].rss.items()}
    rss = {n: rss_growth(s, args.warmup_s) for n, s in sorted(series.items())}
    restarts = len(result["restarts"])
    goals, lines = verdicts(drift, rss, restarts)
    failed = ""
    if not buckets or not sum(b["n"] for b in buckets):
        failed = f"no {headline} frames were measured"
    elif drift is None:
        failed = f"the run ended after {edges[-1]:.0f} s, before 2 buckets after the warm-up"
    result.update(
        glass_note=f"glass_to_*_ms: every frame after the {args.warmup_s:g} s warm-up",
        buckets=buckets, p95_drift=drift, rss=rss,
        rss_series={n: [[round(t, 1), round(mb, 1)] for t, mb in s]
                    for n, s in sorted(series.items())},
        goals=goals, verdicts=lines, failed=failed)
    return result


# ---------------------------------------------------------------------------- outputs
def soak_figure(result: dict[str, Any], y_max_ms: float | None = None) -> np.ndarray:
    """Two panels, one above the other: p50/p95/p99 per bucket over time (the red line: +10 %
    over the p95 of the first bucket after the warm-up) and RSS per process over time."""
    from bench.plots import lines_figure, stack

    b = result["buckets"]
    mid = [(r["t0_s"] + r["t1_s"]) / 120.0 for r in b]  # bucket middles, minutes
    d, out = result["p95_drift"], result["headline"]
    drift = f"p95 drift {100 * d['robust']:+.1f} % (robust), {100 * d['simple']:+.1f} % " \
        "(simple)" if d else "p95 drift not measured"
    warm = [r for r in b if r["warm"]]
    ref = (warm[0]["p95"] * (1 + GOAL_DRIFT), f"+{100 * GOAL_DRIFT:g} %") \
        if warm and math.isfinite(warm[0]["p95"]) else None
    rss_t = [t / 60.0 for s in result["rss_series"].values() for t, _ in s]
    end = (b[-1]["t1_s"] if b else result["minutes"] * 60.0) / 60.0
    xlim = (min([0.0, *rss_t]), max([end, *rss_t]))  # both panels: start-up to the end
    warmup = (result["warmup_s"] / 60.0, "warm-up")
    lat = lines_figure([(k, list(zip(mid, [r[k] for r in b], strict=True)))
                        for k in ("p50", "p95", "p99")],
                       f"{result['label']}: {result['source']['source']} at "
                       f"{result['fps']['input']:.1f} fps in, glass-to-{out} per "
                       f"{result['bucket_s']:g} s bucket; {drift}; first "
                       f"{result['warmup_s']:g} s = warm-up",
                       xlabel="minutes since the first output", ylabel="ms", hline=ref,
                       vline=warmup, xlim=xlim, markers=True,
                       ylim=(0.0, y_max_ms) if y_max_ms else None)
    g = result["goals"]["rss_growth"]
    worst = f"worst growth {g['worst']} {g['worst_mb']:+.1f} MB" if g["worst"] else ""
    mem = lines_figure([(n, [(t / 60.0, mb) for t, mb in s])
                        for n, s in result["rss_series"].items()],
                       f"RSS per process (MB) every {result['rss_every_s']:g} s; {worst}",
                       xlabel="minutes since the first output", ylabel="MB", vline=warmup,
                       xlim=xlim)
    return stack([lat, mem])
