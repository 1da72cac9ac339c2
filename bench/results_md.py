"""``bench/RESULTS.md`` from the benchmark JSON files (:mod:`bench.make_results` runs them).

Every figure in the Markdown comes from those files; the prose around them is fixed and says
how the figures are measured, not what they are.
"""

from __future__ import annotations

import math
import os
from pathlib import Path
from typing import Any

GOAL_P95_MS = 100.0
MOONSHOT_P95_MS = 66.0
#: "Flat under overload": p95 at most this many times the normal run's.
FLAT_RATIO = 1.25
#: The runs that feed the graph faster than it processes (bench.make_results.LATENCY_RUNS).
OVERLOAD_RUNS = ("rate2x", "overload")


def _f(v: Any, nd: int = 0) -> str:
    if v is None or (isinstance(v, float) and math.isnan(v)):
        return "-"
    return f"{v:.{nd}f}"


def _rel(path: Path | str, base: Path) -> str:
    return os.path.relpath(Path(path), base)


def _goal(ok: bool | None) -> str:
    return "-" if ok is None else ("met" if ok else "not met")


def _headline(r: dict[str, Any]) -> dict[str, Any]:
    return r.get(f"glass_to_{r['headline']}_ms") or {}


def _capped(drops: dict[str, Any]) -> str:
    """' (+N capped)' for the frames the capture stage's rate cap left out, or ''."""
    n = drops.get("capture", {}).get("source_limited", 0)
    return f" (+{n} capped)" if n else ""


def latency_table(runs: list[dict[str, Any]]) -> list[str]:
    rows = ["| run | source | input fps | output fps | glass-to-output p50 / p95 / p99 / max "
            "ms (n) | glass-to-boxes p50 / p95 ms | frames dropped: track / source / generator "
            "| source's CPU % of a core | vs normal p95 |", "|---|---|---|---|---|---|---|---|---|"]
    base = _headline(runs[0]).get("p95") if runs else None
    for r in runs:
        s, src, d = _headline(r), r["source"], r["drops"]
        b = r.get("glass_to_boxes_ms") or {}
        ratio = s.get("p95") / base if base and s.get("p95") else None
        rows.append(
            f"| {r['label']} | {src['source']} {src.get('width', 640)}x{src.get('height', 480)}"
            f" @ {src.get('fps', 30):g} | {_f(r['fps']['input'], 1)} | {r['headline']} "
            f"{_f(r['fps'].get(r['headline']), 1)} | {_f(s.get('p50'))} / {_f(s.get('p95'))} / "
            f"{_f(s.get('p99'))} / {_f(s.get('max'))} ({s.get('n', 0)}) | "
            f"{_f(b.get('p50'))} / {_f(b.get('p95'))} | "
            f"{d.get('track', {}).get('dropped', 0)} / "
            f"{d.get('capture', {}).get('source_dropped', 0)}{_capped(d)} / "
            f"{d.get('generator', {}).get('dropped_stale', 0)} | "
            f"{_f(r.get('processes', {}).get('capture', {}).get('cpu_percent'))} | "
            f"{'x' + _f(ratio, 2) if ratio else '-'} |")
    return rows


def stage_table(r: dict[str, Any]) -> list[str]:
    rows = ["| stage | latency p50 / p95 ms (queue + work + transport) | queued p50 / p95 ms | "
            "processing p50 / p95 ms (generator: its window) | CPU % of a core | peak RSS MiB |",
            "|---|---|---|---|---|---|"]
    for name, s in r["stages_ms"].items():
        # the live generator works in its tick, one window for what arrived: its window time
        p = (r.get("steps_ms", {}).get(name, {}).get("window")
             or r["process_ms"].get(name, {}))
        q = r.get("queue_ms", {}).get(name, {})
        proc = r["processes"].get(name, {})
        rows.append(f"| {name} | {_f(s['p50'], 1)} / {_f(s['p95'], 1)} | "
                    f"{_f(q.get('p50'), 1)} / {_f(q.get('p95'), 1)} | "
                    f"{_f(p.get('p50'), 1)} / {_f(p.get('p95'), 1)} | "
                    f"{_f(proc.get('cpu_percent'))} | {_f(proc.get('peak_rss_mb'))} |")
    for name in sorted(set(r["processes"]) - set(r["stages_ms"])):
        proc = r["processes"][name]
        rows.append(f"| {name} (process) | - | - | - | {_f(proc['cpu_percent'])} | "
                    f"{_f(proc['peak_rss_mb'])} |")
    return rows


def generator_table(rows_in: list[dict[str, Any]]) -> list[str]:
    rows = ["| model | steps | backend | median ms / window | p95 ms | speed-up vs teacher | "
            "MPJPE cm | coverage % |", "|---|---|---|---|---|---|---|---|"]
    for r in rows_in:
        rows.append(f"| {r['model']} | {r['steps']} | {r['backend']} | {_f(r['median_ms'], 1)} "
                    f"| {_f(r['p95_ms'], 1)} | x{_f(r.get('speedup_vs_teacher'), 1)} | "
                    f"{_f(100 * r.get('mpjpe_m', math.nan), 1)} | "
                    f"{_f(100 * r.get('coverage', math.nan), 1)} |")
    return rows


def write_results(path: Path, out: Path, runs: list[dict[str, Any]],
                  offline: dict[str, Any] | None, generator: list[dict[str, Any]] | None,
                  gen_note: str | None, compare: Path | None, log: list[dict[str, Any]],
                  ctx: dict[str, Any]) -> Path:
    base = path.parent
    m = ctx["machine"]
    other = max(ctx["busy_share"] - ctx["own_share"], 0.0)
    by = {r["label"]: r for r in runs}
    normal = by.get("normal")
    p95 = _headline(normal).get("p95") if normal else None
    over = [r for r in runs if r["label"] in OVERLOAD_RUNS]
    flat = [(_headline(r).get("p95") or math.inf) / p95 <= FLAT_RATIO for r in over] \
        if p95 else []
    L = [f"# Benchmark results ({m['cores']} cores, {ctx['provider']} provider)", "",
         f"Generated by `python -m bench.make_results` on {ctx['date']} in {ctx['wall_s']:g} s; "
         "do not edit by hand (run the script again). Every figure below was measured in that "
         "one run, on this machine, with the commands listed at the end.", "",
         f"**Machine**: {m['cpu']}, {m['cores']} cores, {m.get('memory_gib', '?')} GiB, "
         f"Python {m['python']}, onnxruntime provider `{ctx['provider']}` -> "
         f"{(runs[0]['onnxruntime_providers'][0] if runs else '?')}, no GPU used unless that "
         "says CUDA.", "",
         f"**Load**: the whole machine was {100 * ctx['busy_share']:.0f} % busy during the run, "
         f"{100 * ctx['own_share']:.0f} % of it these benchmarks; other processes used "
         f"{100 * other:.0f} % of the CPU (1-minute load average {m.get('load_average_1min')} "
         "before the start)."]
    if other > 0.10:
        L += ["", f"> **These figures are pessimistic**: other work (e.g. a model-training job) "
              f"took {100 * other:.0f} % of the CPU while they were measured, and the stages "
              "compete with it for the same cores. Re-run the script on an idle machine for "
              "the figures a user would see."]
    L += ["", "## Goals", "", "| goal | measured | |", "|---|---|---|"]
    if normal:
        L.append(f"| glass-to-skeleton p95 <= {GOAL_P95_MS:g} ms at 30 fps (moonshot "
                 f"<= {MOONSHOT_P95_MS:g}) | {_f(p95)} ms | "
                 f"{_goal(p95 <= GOAL_P95_MS if p95 else None)} |")
    if offline:
        L.append(f"| a 10 s clip offline in <= 10 s | {offline['wall_s']:.1f} s for "
                 f"{offline['clip_s']:g} s | {_goal(offline['wall_s'] <= offline['clip_s'])} |")
    if flat:
        L.append(f"| latency flat under 2x overload (p95 <= {FLAT_RATIO:g} x normal) | "
                 + ", ".join(f"{r['label']} " + (f"x{_headline(r)['p95'] / p95:.2f}"
                                                 if _headline(r).get("n") else "no output")
                             for r in over) + f" | {_goal(all(flat))} |")
    L += ["", "## Live latency (`dancingbox bench latency`)", "",
          f"Each run measures {ctx['seconds']:g} s from the graph's first output (start-up "
          "apart); glass-to-output is from the source's capture stamp to the supervisor "
          "receiving the skeleton frame (see rt/latency.py). Drops: frames the track stage "
          "skipped (newest wins), frames the source rendered but nobody read (in brackets: "
          "frames the capture stage's 30 fps rate cap left out, `--capture-max-fps`, which "
          "the synthetic scene does not render), box frames the "
          "generator refused after waiting more than 250 ms in its own queue (counted from "
          "the track stage's publication, not from the glass: a late frame from a slow track "
          "stage is still generated, so glass-to-skeleton is not censored by its age; when "
          "the output fps is far below 20, the glass-to-boxes column says why). The source's "
          "CPU is the capture stage process's: for the synthetic scene that is mostly its "
          "renderer, which shares the cores with the stages (a webcam's reader costs far "
          "less), so a faster or larger synthetic source also takes CPU from them.", "",
          *latency_table(runs)]
    if compare:
        L += ["", f"![latency, normal vs overload]({_rel(compare, base)})"]
    if normal:
        L += ["", "### Where the latency goes (normal run)", "",
              "A stage's latency is the time from the previous stamp to its own: waiting for "
              "the CPU and for its input, its work, and the transport; the queued column is "
              "the first part alone, per message from the previous stage's publication to "
              "the start of this stage's processing (the input queue, the previous message's "
              "work, the transport). The box window "
              "(capture/window.py) is causal by default, so the track stage's figure is its "
              "queue and work alone; with `--window-delay N` it also holds the look-ahead (the "
              "boxes of frame t leave when frame t + N has been processed, so each frame of "
              "delay costs one *processed*-frame interval, more than 33 ms once frames are "
              "dropped); the glass-to-skeleton figure also holds the 20 fps resampling offset "
              "(up to one camera frame).", "", *stage_table(normal)]
    for r in runs:
        L += ["", f"![{r['label']}]({_rel(r['png'], base)})"]
    L += ["", "## Offline (`dancingbox bench offline`)", ""]
    if offline:
        pw = offline["paper"]
        L += ["| pipeline | hardware | clip | wall time | x real time |", "|---|---|---|---|---|",
              f"| dancingbox process (monocular video -> boxes -> BVH) | {m['cpu']}, "
              f"{m['cores']} cores, CPU only | {offline['clip_s']:g} s ({offline['frames']} "
              f"frames) | {offline['wall_s']:.1f} s | {offline['ratio_to_realtime']:.2f} |",
              f"| paper (offline) | {pw['hardware']} | {pw['clip_s']:g} s | {pw['wall_s']:g} s "
              f"| {pw['ratio_to_realtime']:.0f} |", "",
              "Different hardware and method: the paper runs learned vision models and a "
              "1000-step diffusion model on a desktop GPU; this runs classical OpenCV tracking "
              "and the few-step streaming generator on the CPU cores above, so the ratio "
              f"(x{offline['speedup_vs_paper']:g} faster here) compares the two systems, not "
              "the chips."]
    else:
        L.append("bench offline did not complete (see the commands).")
    L += ["", "## Generator (`dancingbox bench generator`)", ""]
    if generator:
        L += [*generator_table(generator), "", f"![generator]({_rel(out / 'generator.png', base)})"]
    else:
        L.append(f"Not measured in this run: {gen_note}.")
    L += ["", "## Commands", "", "Run from the repository root, in this order:", "", "```"]
    L += [f"{c['command']}    # {c['wall_s']:g} s, exit {c['exit']}" for c in log] + ["```", ""]
    L += ["Regenerate all of it: `python -m bench.make_results` (add `--data DIR` for the "
          "generator's quality figures). On a CUDA machine (onnxruntime-gpu): `python -m "
          "bench.make_results --provider cuda --out bench/figures-cuda --results "
          "bench/RESULTS-cuda.md`, reported separately from these CPU figures.", ""]
    path.write_text("\n".join(L))
    return path
