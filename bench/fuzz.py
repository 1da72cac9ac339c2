"""``dancingbox bench fuzz``: the long fuzz profile of every decoder and network entry point.

Runs each schema of :mod:`bench.fuzz_schemas` (message decoders multipart and single-part,
msgpack limits, the ZeroMQ inlet, a real stage loop, the control hub, stage reports, the
skeleton API, WebSocket/HTTP control, ``/offer``, the VMC sender and OSC encoder, recording
segments) for ``--cases`` inputs (default 10,000 each) with hypothesis: derandomized (or
``--seed``), no example database, no shrinking while counting; a schema that crashes is run
again with shrinking to report a minimal input. Shows progress, prints a table (schema |
cases run | accepted | rejected | crashes | slowest case ms), writes ``--json`` and exits 1 on
any crash. Log records of the code under test (rejected messages, skipped records) are
counted per logger, not printed.

``tests/rt/test_fuzz.py`` is the quick profile of the same schemas (a few hundred cases).
"""

from __future__ import annotations

import argparse
import json
import logging
import sys
import time
from collections import Counter
from pathlib import Path
from typing import Any

DEFAULT_CASES = 10_000
PROGRESS_S = 5.0  # seconds between progress lines


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--cases", type=int, default=DEFAULT_CASES,
                   help="inputs per schema (hypothesis max_examples)")
    p.add_argument("--schema", action="append", default=None, metavar="NAME",
                   help="run only this schema (repeatable; --list shows the names)")
    p.add_argument("--seed", type=int, default=None,
                   help="hypothesis seed (default: derandomized, the same inputs every run)")
    p.add_argument("--hang-s", type=float, default=None,
                   help="a case running longer than this counts as a crash (hang); "
                   "default bench.fuzz_schemas.HANG_S")
    p.add_argument("--no-shrink", action="store_true",
                   help="report crashing inputs as found, without shrinking them")
    p.add_argument("--list", action="store_true", help="list the schemas and exit")
    p.add_argument("--json", default=None, metavar="OUT", help="write the results here")


class _CountLogs(logging.Handler):
    """Counts the records of the code under test per logger (the first few kept as text)."""

    def __init__(self) -> None:
        super().__init__(logging.DEBUG)
        self.counts: Counter[str] = Counter()
        self.first: dict[str, str] = {}

    def emit(self, record: logging.LogRecord) -> None:
        self.counts[record.name] += 1
        self.first.setdefault(record.name, record.getMessage()[:300])


def _quiet() -> tuple[_CountLogs, list[tuple[logging.Logger, list, bool]]]:
    handler, saved = _CountLogs(), []
    for name in ("rt", "aiohttp", "aioice", "aiortc", "asyncio"):
        lg = logging.getLogger(name)
        saved.append((lg, lg.handlers[:], lg.propagate))
        lg.handlers[:] = [handler]
        lg.propagate = False
    return handler, saved


def _table(rows: list[Any]) -> str:
    head = ("schema", "cases run", "accepted", "rejected", "crashes", "slowest case ms")
    body = [(r.schema, str(r.cases), str(r.accepted), str(r.rejected), str(r.crashes),
             f"{r.slowest_ms:.1f}") for r in rows]
    widths = [max(len(x) for x in col) for col in zip(head, *body, strict=True)]
    lines = [" | ".join(h.ljust(w) for h, w in zip(head, widths, strict=True)),
             "-|-".join("-" * w for w in widths)]
    lines += [" | ".join(c.ljust(w) if i == 0 else c.rjust(w)
                         for i, (c, w) in enumerate(zip(row, widths, strict=True)))
              for row in body]
    return "\n".join(lines)


def run(args: argparse.Namespace) -> int:
    try:
        import hypothesis  # noqa: F401
    except ImportError:
        print("dancingbox bench fuzz: needs hypothesis (pip install 'dancingbox[test]' or "
              "pip install hypothesis)", file=sys.stderr)
        return 2
    from bench import fuzz_schemas as fz

    if args.list:
        for name, what in fz.SCHEMA_HELP.items():
            print(f"{name:20s} {what}")
        return 0
    names = args.schema or list(fz.SCHEMAS)
    unknown = [n for n in names if n not in fz.SCHEMAS]
    if unknown or args.cases < 1:
        print(f"dancingbox bench fuzz: unknown schema(s) {unknown}; expected some of "
              f"{', '.join(fz.SCHEMAS)}" if unknown else "--cases must be >= 1",
              file=sys.stderr)
        return 2
    hang_s = args.hang_s or fz.HANG_S
    handler, saved = _quiet()
    results = []
    t0 = time.monotonic()
    try:
        for i, name in enumerate(names, 1):
            last = [time.monotonic()]

            def progress(res: Any, name: str = name, i: int = i, last: list = last) -> None:
                if time.monotonic() - last[0] >= PROGRESS_S:
                    last[0] = time.monotonic()
                    print(f"  [{i}/{len(names)}] {name}: {res.cases}/{args.cases} cases, "
                          f"{res.crashes} crashes", file=sys.stderr, flush=True)

            res = fz.fuzz(fz.SCHEMAS[name](), args.cases, seed=args.seed, hang_s=hang_s,
                          progress=progress, shrink=not args.no_shrink)
            results.append(res)
            print(f"[{i}/{len(names)}] {name}: {res.cases} cases, {res.accepted} accepted, "
                  f"{res.rejected} rejected, {res.crashes} crashes in {res.seconds:.1f} s",
                  file=sys.stderr, flush=True)
    finally:
        for lg, handlers, propagate in saved:
            lg.handlers[:] = handlers
            lg.propagate = propagate
    wall = time.monotonic() - t0
    print(_table(results))
    print(f"{sum(r.cases for r in results)} cases in {wall:.1f} s (hypothesis "
          f"{'seed ' + str(args.seed) if args.seed is not None else 'derandomized'}); "
          f"{sum(handler.counts.values())} log records of the code under test")
    crashed = [r for r in results if r.crashes]
    for r in crashed:
        print(f"\nCRASH {r.schema}: {r.crashes} inputs; first: {r.examples[0]['error']}\n"
              f"  input: {r.examples[0]['input']}")
        if r.minimal:
            print(f"  minimal: {r.minimal['error']}\n  input: {r.minimal['input']}")
    if args.json:
        out = {"cases_per_schema": args.cases, "seed": args.seed, "hang_s": hang_s,
               "wall_s": round(wall, 1), "schemas": [r.to_json() for r in results],
               "log_records": dict(handler.counts), "first_log_record": handler.first}
        path = Path(args.json)
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(out, indent=1))
        print(f"wrote {path}")
    return 1 if crashed else 0
