"""``dancingbox bench latency``: end-to-end latency of the live graph on your own setup.

Runs the full live graph (capture -> track -> generator -> publish, the same stages and
processes as ``dancingbox live``) on a source for ``--seconds`` and reports

* glass-to-skeleton latency (p50/p95/p99/max; glass-to-boxes when no generator model exists),
  and the same for the camera-rate ``boxes_cam`` and the 20 fps ``boxes`` streams;
* per stage: latency (queueing + processing + transport, from the message stamps: see
  :mod:`rt.latency`), processing time alone (``process_ms``: wall time per message) and the
  CPU time of that processing (``process_cpu_ms``; wall minus CPU = waiting for a core), the
  time each message waited before its processing began (``queue_ms``: from the stage
  before's publication, so transport, the input queue and the previous message's work), and
  the track stage's own steps (``steps_ms``: track, segment, lift, boxes, window, total);
* fps: the source's (frames rendered or grabbed), the graph's input (frames the capture
  stage published) and every output stream's;
* drops per stage (stale frames skipped by newest-wins inputs, frames the source dropped
  unread, box frames the generator refused as too old), restarts;
* CPU (% of one core) and peak RSS of every process (from /proc).

``--seconds`` counts from the first output (start-up is reported apart, as ``startup_s``).
The ``supervisor`` process is this command itself (for the synthetic scene it also renders
frame 0 to place the clicks). It writes the JSON report (``--json``, default
``bench-latency.json``) and beside it a PNG (histogram + latency over time).

``--overload`` feeds the synthetic scene at 60 fps and 1280x720, faster than the graph can
process: latency must stay bounded (newest-wins inputs drop the backlog) and the drops are
counted. The live graph sheds that load at its entrance: the capture stage passes on at most
30 frames a second (``--capture-max-fps``; the frames it leaves out are ``source_limited``
drops, and the synthetic scene does not render them; ``--capture-max-fps 0`` feeds all 60 as
before) and the track stage tracks the frames downscaled to 640 px (``--track-max-side``).
``--provider`` picks onnxruntime's execution provider for the generator (auto: CUDA
when available) and the report names it.

Examples::

    dancingbox bench latency --seconds 30
    dancingbox bench latency --overload --json overload.json
    dancingbox bench latency --source webcam --clicks "head:320,120 body:330,260"
"""

from __future__ import annotations

import argparse
import json
import os
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from rt.graph import add_graph_arguments, print_summary

#: --overload: the synthetic scene at this rate and size (2x the normal 30 fps, 3x the pixels).
OVERLOAD = {"fps": 60.0, "width": 1280, "height": 720}
#: Seconds to wait for the first output before giving up (the clock starts at that output).
STARTUP_TIMEOUT_S = 60.0
#: Per-stage counters reported as drops.
DROP_KEYS = ("dropped", "source_dropped", "source_limited", "dropped_stale", "rejected",
             "errors", "restarts")


def add_arguments(p: argparse.ArgumentParser, *, overload: bool = True) -> None:
    """The flags of a benchmark run of the live graph; ``overload``: with ``--overload``
    (``bench soak`` reuses the rest and has its own ``--rate-mult``)."""
    from rt.live import add_source_arguments

    add_source_arguments(p)
    p.add_argument("--clicks", default=None,
                   help="part clicks on frame 0 (needed for webcam/file sources; the synthetic "
                   "scene is clicked from its ground truth like the demo)")
    if overload:
        p.add_argument("--overload", action="store_true",
                       help="synthetic source at 60 fps, 1280x720: faster than the graph "
                       "processes (the capture stage passes on 30 of its frames a second "
                       "unless --capture-max-fps says otherwise)")
        p.add_argument("--side-by-side", action="store_true",
                       help="the normal run and then the --overload run, each --seconds, in "
                       "this one command: both reports and the overload/normal ratio of the "
                       "headline p50/p95/p99 (goal: p95 <= 1.25)")
    p.add_argument("--provider", choices=("auto", "cpu", "cuda"), default="auto",
                   help="onnxruntime execution provider for the generator (auto: CUDA when "
                   "this onnxruntime has it, else CPU)")
    p.add_argument("--png", default=None, help="figure path (default: the JSON's, .png)")
    p.add_argument("--plot-max-ms", type=float, default=None,
                   help="latency axis limit of the figure (default: from the data)")
    p.add_argument("--label", default=None, help="name of this run in the figure and JSON")
    add_graph_arguments(p)
    p.set_defaults(seconds=20.0, json="bench-latency.json")


def _fail(msg: str, command: str = "latency") -> int:
    print(f"dancingbox bench {command}: {msg}", file=sys.stderr)
    return 2


@dataclass
class Measured:
    """One finished run of the live graph: the supervisor's report and what watched it."""

    report: dict[str, Any]
    watch: dict[str, Any]  # sup, timeline, monitor, startup_s (and what the clock added)
    src: dict[str, Any]
    providers: list[str]
    outputs: list[str]
    unavailable: dict[str, str]


def run(args: argparse.Namespace) -> int:
    if getattr(args, "side_by_side", False):
        return run_side_by_side(args)
    result = _measured(args)
    if isinstance(result, int):
        return result
    write_outputs(result, args)
    return 0


def _measured(args: argparse.Namespace) -> dict[str, Any] | int:
    """One run of the graph the flags describe: its summary printed, its report returned."""
    got = measure(args, lambda sup, watch: _stop_after(sup, watch, args.seconds))
    if isinstance(got, int):
        return got
    result = bench_report(args, got.report, got.watch, got.src, got.providers, got.outputs,
                          got.unavailable)
    print_summary(got.report, got.outputs, got.unavailable)
    _print_extra(result)
    return result


#: The goal for the overload run's p95 against the normal run's (issue 18).
OVERLOAD_GOAL = 1.25


def side_by_side_ratio(normal: dict[str, Any], overload: dict[str, Any]) -> dict[str, Any]:
    """overload / normal of the headline's p50, p95 and p99 (None where either has none)."""
    key = f"glass_to_{normal['headline']}_ms"
    a, b = normal.get(key) or {}, overload.get(key) or {}
    out: dict[str, Any] = {}
    for q in ("p50", "p95", "p99"):
        x, y = a.get(q), b.get(q)
        ok = a.get("n") and b.get("n") and x and x == x and y == y
        out[q] = round(y / x, 3) if ok else None
    out["goal_p95"] = OVERLOAD_GOAL
    out["met"] = out["p95"] is not None and out["p95"] <= OVERLOAD_GOAL
    return out


def run_side_by_side(args: argparse.Namespace) -> int:
    """``--side-by-side``: the normal run, then the overload run (the same flags otherwise),
    one after the other on the same machine; ``--json`` gets both reports and their ratio,
    the PNG both figures on one latency axis."""
    import copy

    from bench.plots import save_png, stack

    if args.source != "synthetic":
        return _fail("--side-by-side drives the synthetic source; drop --source")
    results = []
    for label, overload in (("normal", False), ("overload", True)):
        a = copy.copy(args)
        a.overload, a.side_by_side = overload, False
        a.label = label if args.label is None else f"{args.label} {label}"
        print(f"--- {a.label} ({args.seconds:g} s)", flush=True)
        got = _measured(a)
        if isinstance(got, int):
            return got
        results.append(got)
    ratio = side_by_side_ratio(*results)
    fmt = {q: "-" if ratio[q] is None else f"x{ratio[q]:.2f}" for q in ("p50", "p95", "p99")}
    print(f"overload vs normal, glass-to-{results[0]['headline']}: p50 {fmt['p50']}, "
          f"p95 {fmt['p95']}, p99 {fmt['p99']} (goal p95 <= x{OVERLOAD_GOAL:g}: "
          f"{'met' if ratio['met'] else 'not met'})")
    out = Path(args.json)
    png = Path(args.png) if args.png else out.with_suffix(".png")
    doc = {"benchmark": "latency_side_by_side", "ratio": ratio, "png": str(png),
           "normal": results[0], "overload": results[1]}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(doc, indent=1))
    top = args.plot_max_ms or max(
        (ms for r in results for _, ms in r["timeline"] if ms == ms), default=100.0)
    save_png(stack([run_figure(r, top) for r in results]), png)
    print(f"wrote {out} and {png}")
    return 0


def measure(args: argparse.Namespace, clock: Callable[[Any, dict[str, Any]], None], *,
            command: str = "latency", rss_every_s: float = 0.0) -> Measured | int:
    """Run the live graph the flags describe until ``clock(sup, watch)`` (run on a thread
    once the graph started; it must set ``sup.stop_event``) ends it; the exit code 2 (with
    the reason on stderr, naming ``bench <command>``) when it cannot run.
    ``rss_every_s``: the process monitor also keeps a current-RSS series (see
    :class:`bench.monitor.ProcMonitor`)."""
    from capture.prompts import PromptError, parse_clicks
    from models.inference import PROVIDER_ENV, session_providers
    from rt.config import ConfigError
    from rt.control import CommandError, clicks_to_messages
    from rt.demo import scripted_clicks
    from rt.graph import graph_config, standard_stages
    from rt.live import generator_status, run_graph, source_params
    from rt.sources import SourceConfigError, build_source, known_camera, synthetic_scene
    from rt.transport import TransportError

    if getattr(args, "overload", False):
        if args.source != "synthetic":
            return _fail("--overload drives the synthetic source; drop --source", command)
        for key, value in OVERLOAD.items():
            setattr(args, key, getattr(args, key) or value)
    src = source_params(args)
    try:
        providers = session_providers(args.provider)
        clicks = args.clicks
        if clicks is None:
            if args.source != "synthetic":
                raise CommandError(f"--source {args.source} needs --clicks 'name:x,y ...'")
            clicks = scripted_clicks(synthetic_scene(src))
        names = parse_clicks(clicks).names
        initial = clicks_to_messages(clicks, 0)
        camera = known_camera(src)
        if args.source != "synthetic":
            build_source(src)  # a bad path fails now, not in a crash loop
    except (ValueError, PromptError, CommandError, SourceConfigError) as e:
        return _fail(str(e), command)
    os.environ[PROVIDER_ENV] = args.provider  # the stage processes inherit it
    why = generator_status(args.model_dir)
    stages = standard_stages(src, camera=camera, part_names=names, generator=why is None,
                             model_dir=args.model_dir, depth=not args.no_depth,
                             window_delay=args.window_delay,
                             every_frame=args.track_every_frame,
                             max_side=getattr(args, "track_max_side", None),
                             max_fps=getattr(args, "capture_max_fps", None))
    outputs = ["skeleton"] if why is None else ["boxes"]
    unavailable = {} if why is None else {"skeleton": why}
    watch: dict[str, Any] = {}

    def on_start(sup) -> None:  # noqa: ANN001 - rt.supervisor.Supervisor
        from bench.monitor import ProcMonitor, Timeline

        watch["sup"] = sup
        watch["timeline"] = Timeline(sup.report, list(sup.cfg.observe))
        watch["monitor"] = ProcMonitor(
            lambda: {**sup.pids(), "supervisor": os.getpid()},
            lambda: {"input": sup.report.counter("capture", "sent"),
                     "source": sup.report.counter("capture", "captured")
                     + sup.report.counter("capture", "source_skipped")
                     + sup.report.counter("capture", "source_dropped")},
            rss_every_s=rss_every_s).start()
        threading.Thread(target=clock, args=(sup, watch), name="bench-clock",
                         daemon=True).start()

    try:
        cfg = graph_config(args, stages)
        cfg.seconds = 0.0  # the bench's clock (_stop_after) starts at the first output
        report = run_graph(cfg, outputs, unavailable, initial=initial, quiet=args.quiet,
                           on_start=on_start)
    except (ConfigError, TransportError) as e:
        return _fail(str(e), command)
    finally:
        if "monitor" in watch:
            watch["monitor"].stop()
    if "sup" not in watch:
        return _fail("the graph did not start", command)
    return Measured(report, watch, src, providers, outputs, unavailable)


def _stop_after(sup, watch: dict[str, Any], seconds: float) -> None:  # noqa: ANN001
    """Stop the graph ``seconds`` after its first measured output (the camera-rate boxes)
    arrived -- start-up (the stage processes' imports, the scene, the first prompt) is not
    part of the measurement -- or after :data:`STARTUP_TIMEOUT_S` without one."""
    if wait_first_output(sup, watch):
        sup.stop_event.wait(seconds)
        sup.stop_event.set()


def wait_first_output(sup, watch: dict[str, Any], command: str = "latency") -> bool:  # noqa: ANN001
    """Wait for the first measured output of the graph; sets ``watch["startup_s"]`` and
    returns True, or False when the graph was stopped first or (stopping it) when no output
    came within :data:`STARTUP_TIMEOUT_S`."""
    t0 = time.monotonic()
    while not any(watch["timeline"].samples.values()):
        if sup.stop_event.wait(0.05):
            return False
        if time.monotonic() - t0 > STARTUP_TIMEOUT_S:
            print(f"bench {command}: no output after {STARTUP_TIMEOUT_S:g} s; stopping",
                  file=sys.stderr)
            sup.stop_event.set()
            return False
    watch["startup_s"] = round(time.monotonic() - t0, 2)
    return True


def bench_report(args: argparse.Namespace, report: dict[str, Any], watch: dict[str, Any],
                 src: dict[str, Any], providers: list[str], outputs: list[str],
                 unavailable: dict[str, str]) -> dict[str, Any]:
    """The JSON document: the supervisor's report reshaped, plus fps, drops, processes."""
    from bench.monitor import machine
    from rt.latency import summarize

    sup, mon, timeline = watch["sup"], watch["monitor"], watch["timeline"]
    glass = {f"glass_to_{s}_ms": summarize([ms for _, ms in v])
             for s, v in timeline.samples.items()}
    if unavailable:
        glass["glass_to_skeleton_ms"] = None
    fps = {"source": round(mon.rate("source"), 2), "input": round(mon.rate("input"), 2),
           **report["fps"]}
    drops = {stage: {k: sup.report.counter(stage, k) for k in DROP_KEYS
                     if sup.report.counter(stage, k)} for stage in sup.children}
    return {
        "benchmark": "latency",
        "label": args.label or ("overload" if getattr(args, "overload", False)
                                else "normal"),
        "source": src, "seconds": args.seconds, "startup_s": watch.get("startup_s"),
        "duration_s": report["duration_s"],
        "provider": args.provider, "onnxruntime_providers": providers,
        "headline": outputs[0], **({"skeleton_unavailable": unavailable["skeleton"]}
                                   if unavailable else {}),
        **glass,
        "stages_ms": report["stages_ms"], "process_ms": report.get("proc_ms", {}),
        "process_cpu_ms": report.get("cpu_ms", {}), "queue_ms": report.get("wait_ms", {}),
        "steps_ms": report.get("steps_ms", {}),
        "skipped": report.get("skipped", {}),
        "fps": fps, "drops": drops, "processes": mon.to_json(),
        "restarts": report.get("restarts", []), "machine": machine(),
        # (s since start, glass-to-output ms) per frame: the headline, and the 20 fps boxes
        "timeline": _rounded(timeline.samples.get(outputs[0], [])),
        "timeline_boxes": _rounded(timeline.samples.get("boxes", [])),
    }


def _rounded(samples: list[tuple[float, float]]) -> list[list[float]]:
    return [[round(t, 3), round(ms, 2)] for t, ms in samples]


def _print_extra(r: dict[str, Any]) -> None:
    f = r["fps"]
    print(f"fps: source {f['source']:.1f}, graph input {f['input']:.1f}, "
          + ", ".join(f"{k} {v:.1f}" for k, v in f.items() if k not in ("source", "input")))
    print("processes (CPU % of one core / peak RSS MiB): " + ", ".join(
        f"{n} {p['cpu_percent']:.0f}%/{p['peak_rss_mb']:.0f}" for n, p in r["processes"].items()))
    print(f"onnxruntime provider: {r['provider']} -> {r['onnxruntime_providers'][0]}")


def dropped_frames(result: dict[str, Any]) -> int:
    """Frames dropped anywhere in the graph (stale inputs, unread source frames, old boxes)."""
    return sum(d.get(k, 0) for d in result["drops"].values()
               for k in ("dropped", "source_dropped", "dropped_stale"))


def figure_title(result: dict[str, Any]) -> str:
    """The figure's title line: source, fps in and out, the headline figures, drops."""
    s = result.get(f"glass_to_{result['headline']}_ms") or {}
    src, fps, out = result["source"], result["fps"], result["headline"]
    size = f" {src.get('width', 640)}x{src.get('height', 480)}" \
        if src["source"] == "synthetic" else ""
    figs = " ".join(f"{k} {s[k]:.0f}" for k in ("p50", "p95", "p99", "max")) \
        if s.get("n") else "(no frames)"
    return (f"{result['label']}: {src['source']}{size}, input {fps['input']:.1f} fps -> {out} "
            f"{fps.get(out, 0):.1f} fps; glass-to-{out} {figs} ms; "
            f"frames dropped {dropped_frames(result)}")


def run_figure(result: dict[str, Any], x_max_ms: float | None = None):  # noqa: ANN201
    """The run's PNG image: headline histogram, and headline + boxes latency over time."""
    from bench.plots import latency_figure

    second = ("glass-to-boxes", result.get("timeline_boxes", [])) \
        if result["headline"] != "boxes" else None
    return latency_figure(result["timeline"], figure_title(result),
                          what=f"glass-to-{result['headline']}", x_max_ms=x_max_ms,
                          second=second)


def write_outputs(result: dict[str, Any], args: argparse.Namespace,
                  figure: Callable[[dict[str, Any], float | None], Any] | None = None) -> None:
    """Write ``--json`` and the PNG beside it (or ``--png``): ``figure(result, y_max)``, the
    latency figure by default."""
    from bench.plots import save_png

    out = Path(args.json)
    png = Path(args.png) if args.png else out.with_suffix(".png")
    result["png"] = str(png)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(result, indent=1))
    save_png((figure or run_figure)(result, args.plot_max_ms), png)
    print(f"wrote {out} and {png}")
