"""Regenerate ``bench/RESULTS.md`` and its figures: every benchmark in one run, side by side.

    python -m bench.make_results [--seconds 30] [--data data_cache/mocap20]
    python -m bench.make_results --provider cuda --out bench/figures-cuda \\
        --results bench/RESULTS-cuda.md          # on a CUDA machine: reported separately

Runs, one after the other on this machine, with the exact commands written into the report:
``dancingbox bench latency`` normal (synthetic 640x480 at 30 fps), the same with
``--window-delay 2`` (the former default), at twice the rate (60 fps) and ``--overload``
(60 fps at 1280x720);
``dancingbox bench offline`` (a 10 s clip); and ``dancingbox bench generator`` with modest
settings (skipped with a note when the dataset or torch is missing). JSON and PNGs go to
``--out`` (committed under bench/figures/), plus ``latency_compare.png`` (the latency runs on
one latency axis); the Markdown tables are built from those JSON files only
(:mod:`bench.results_md`).
"""

from __future__ import annotations

import argparse
import importlib.util
import json
import os
import shlex
import subprocess
import sys
import time
from pathlib import Path
from typing import Any

#: The latency runs: name, extra flags. normal: synthetic 640x480 at 30 fps; delay2: the same
#: with two frames of box-window look-ahead instead of the default one; rate2x: 60 fps (2x
#: overload); overload: --overload, 60 fps at 1280x720.
LATENCY_RUNS = (
    ("normal", []),
    ("delay2", ["--window-delay", "2"]),
    ("rate2x", ["--fps", "60"]),
    ("overload", ["--overload"]),
)
#: bench generator, modest: a few timed calls, one teacher call at 100 steps (1000 take ~20 s
#: per window on onnxruntime and minutes on torch on 2 busy cores), 4 val windows for quality.
GENERATOR_FLAGS = ["--reps", "5", "--teacher-reps", "1", "--teacher-steps", "100",
                   "--windows", "4"]


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seconds", type=float, default=30.0,
                   help="seconds measured per latency run (after the first output)")
    p.add_argument("--provider", choices=("auto", "cpu", "cuda"), default="auto",
                   help="onnxruntime execution provider for every run")
    p.add_argument("--data", default="data_cache/mocap20",
                   help="dataset with a val split for bench generator's quality figures")
    p.add_argument("--skip-generator", action="store_true", help="do not run bench generator")
    p.add_argument("--out", default="bench/figures", help="folder for the JSON and PNGs")
    p.add_argument("--results", default="bench/RESULTS.md", help="the Markdown report")


def machine_load() -> dict[str, float]:
    """CPU time of the whole machine since boot (jiffies: busy, total) from /proc/stat."""
    with open("/proc/stat") as f:
        vals = [int(v) for v in f.readline().split()[1:]]
    idle = vals[3] + (vals[4] if len(vals) > 4 else 0)
    return {"busy": float(sum(vals) - idle), "total": float(sum(vals))}


def own_cpu_s() -> float:
    """CPU seconds used by this process's finished children (the benchmark commands)."""
    t = os.times()
    return t.children_user + t.children_system


def run_cmd(words: list[str], log: list[dict[str, Any]]) -> int:
    """Run ``dancingbox WORDS`` (as ``python -m rt.cli``), record the command and its time."""
    shown = "dancingbox " + shlex.join(words)
    print(f"\n$ {shown}", flush=True)
    t0 = time.perf_counter()
    code = subprocess.call([sys.executable, "-m", "rt.cli", *words])
    log.append({"command": shown, "exit": code, "wall_s": round(time.perf_counter() - t0, 1)})
    if code:
        print(f"make_results: `{shown}` exited with status {code}", file=sys.stderr)
    return code


def latency_compare(out: Path, runs: list[dict[str, Any]]) -> Path:
    """The latency runs' figures stacked on one latency axis."""
    from bench.latency import run_figure
    from bench.plots import save_png, stack, tick_step

    slowest = max((ms for r in runs for key in ("timeline", "timeline_boxes")
                   for _, ms in r.get(key, [])), default=100.0)
    step = tick_step(0.0, slowest)
    top = step * (int(slowest * 1.02 / step) + 1)
    return save_png(stack([run_figure(r, top) for r in runs]), out / "latency_compare.png")


def run(args: argparse.Namespace) -> int:
    from bench.monitor import machine
    from bench.results_md import write_results

    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    log: list[dict[str, Any]] = []
    before = {"machine": machine(), "load": machine_load(), "own": own_cpu_s(),
              "t": time.time()}
    runs = []
    for name, flags in LATENCY_RUNS:
        js = out / f"latency_{name}.json"
        if run_cmd(["bench", "latency", "--label", name, "--seconds", f"{args.seconds:g}",
                    "--provider", args.provider, "--quiet", "--json", str(js), *flags],
                   log) == 0:
            runs.append(json.loads(js.read_text()))
    compare = latency_compare(out, runs) if runs else None
    offline = None
    off_js = out / "offline.json"
    if run_cmd(["bench", "offline", "--provider", args.provider, "--out",
                str(Path(os.environ.get("TMPDIR", "/tmp")) / "dancingbox-bench-offline"),
                "--json", str(off_js)], log) == 0:
        offline = json.loads(off_js.read_text())
    generator, gen_note = None, None
    gen_js = out / "generator.json"
    if args.skip_generator:
        gen_note = "skipped (--skip-generator)"
    elif importlib.util.find_spec("torch") is None:
        gen_note = "skipped: torch is not installed (bench generator needs the train extra)"
    elif not (Path(args.data) / "val_index.npy").exists():
        gen_note = f"skipped: no dataset with a val split at {args.data} (give --data)"
    elif run_cmd(["bench", "generator", "--data", args.data, *GENERATOR_FLAGS,
                  "--json", str(gen_js)], log) == 0:
        generator = json.loads(gen_js.read_text())
    else:
        gen_note = "failed (see the command's output)"
    after = machine_load()
    busy = (after["busy"] - before["load"]["busy"]) / max(after["total"]
                                                         - before["load"]["total"], 1.0)
    ncpu = os.cpu_count() or 1
    wall = time.time() - before["t"]
    ours = (own_cpu_s() - before["own"]) / max(wall * ncpu, 1e-9)
    context = {"machine": before["machine"], "busy_share": round(busy, 3),
               "own_share": round(ours, 3), "wall_s": round(wall, 1),
               "date": time.strftime("%Y-%m-%d %H:%M UTC", time.gmtime()),
               "provider": args.provider, "seconds": args.seconds}
    (out / "context.json").write_text(json.dumps({**context, "commands": log}, indent=1))
    path = write_results(Path(args.results), out, runs, offline, generator, gen_note,
                         compare, log, context)
    print(f"\nwrote {path} (figures in {out})")
    return 0 if all(c["exit"] == 0 for c in log) else 1


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    add_arguments(p)
    return run(p.parse_args(argv))


if __name__ == "__main__":
    raise SystemExit(main())
