"""Running a schema: :func:`run_case` (one input, classified, with a hang alarm) and
:func:`fuzz` (a case budget under hypothesis, derandomized unless seeded, then shrinking the
first crash), which count into a :class:`Result`.
"""

from __future__ import annotations

import dataclasses
import signal
import threading
import time
import traceback
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from bench.fuzz_schemas.common import ACCEPTED, CRASH, HANG_S, REJECTED, Crash, Hang, Schema, short


@dataclass
class Result:
    """What one schema's run found."""

    schema: str
    cases: int = 0
    accepted: int = 0
    rejected: int = 0
    crashes: int = 0
    slowest_ms: float = 0.0
    slowest_input: str = ""
    seconds: float = 0.0
    examples: list[dict[str, str]] = field(default_factory=list)  # the first crashes
    minimal: dict[str, str] | None = None  # the shrunk crash, when asked for

    def to_json(self) -> dict[str, Any]:
        return dataclasses.asdict(self)


class _alarm:
    """SIGALRM after ``seconds`` raises :class:`Hang` (main thread only; else a no-op)."""

    def __init__(self, seconds: float) -> None:
        self.seconds = seconds
        self.armed = threading.current_thread() is threading.main_thread()

    def __enter__(self) -> None:
        if self.armed:
            self.old = signal.signal(signal.SIGALRM, self._fire)
            signal.setitimer(signal.ITIMER_REAL, self.seconds)

    def _fire(self, _sig: int, _frame: Any) -> None:
        raise Hang(f"hang: over {self.seconds:g} s")

    def __exit__(self, *exc: object) -> None:
        if self.armed:
            signal.setitimer(signal.ITIMER_REAL, 0)
            signal.signal(signal.SIGALRM, self.old)


def run_case(schema: Schema, case: Any, hang_s: float = HANG_S) -> tuple[str, str, float]:
    """(outcome, detail, milliseconds) of one input."""
    t0 = time.perf_counter()
    try:
        with _alarm(hang_s):
            outcome, detail = schema.check(case), ""
        if outcome not in (ACCEPTED, REJECTED):
            outcome, detail = CRASH, f"check returned {outcome!r}"
    except (Crash, Hang) as e:
        outcome, detail = CRASH, str(e)
    except Exception as e:  # noqa: BLE001 - any other exception is what we hunt
        tb = traceback.extract_tb(e.__traceback__)[-1]
        outcome = CRASH
        detail = f"{type(e).__name__}: {e} (at {Path(tb.filename).name}:{tb.lineno})"
    return outcome, detail, (time.perf_counter() - t0) * 1e3


def _settings(cases: int, seed: int | None, shrink: bool) -> Any:
    from hypothesis import HealthCheck, Phase, Verbosity, settings

    phases = [Phase.explicit, Phase.generate, *([Phase.shrink] if shrink else [])]
    return settings(max_examples=cases, derandomize=seed is None, database=None, deadline=None,
                    phases=phases, suppress_health_check=list(HealthCheck),
                    report_multiple_bugs=False, print_blob=False, verbosity=Verbosity.quiet)


class _Found(Exception):
    pass


def fuzz(schema: Schema, cases: int, *, seed: int | None = None, hang_s: float = HANG_S,
         progress: Callable[[Result], None] | None = None, shrink: bool = True,
         keep_examples: int = 5) -> Result:
    """Run ``cases`` inputs of ``schema`` (opened and closed here). Deterministic without a
    ``seed`` (derandomized). No shrinking while counting; when a crash was found and
    ``shrink``, a second run shrinks it to ``Result.minimal``."""
    from hypothesis import given
    from hypothesis import seed as with_seed

    res = Result(schema.name)
    shrinking: dict[str, str] = {}  # set while shrinking: the last crash seen

    def body(case: Any) -> None:
        outcome, detail, ms = run_case(schema, case, hang_s)
        if "on" in shrinking:
            if outcome == CRASH:
                shrinking.update(error=detail, input=short(case, 2000))
                raise _Found(detail)
            return
        res.cases += 1
        key = "crashes" if outcome == CRASH else outcome
        setattr(res, key, getattr(res, key) + 1)
        if ms > res.slowest_ms:
            res.slowest_ms, res.slowest_input = ms, short(case, 300)
        if outcome == CRASH and len(res.examples) < keep_examples:
            res.examples.append({"error": detail, "input": short(case)})
        if progress is not None:
            progress(res)

    def run(shrink_now: bool) -> None:
        # Both passes wrap the same function: derandomized inputs are derived from it, so the
        # shrinking pass meets the counting pass's first crash at the same point.
        test = _settings(cases, seed, shrink=shrink_now)(given(schema.strategy())(body))
        (with_seed(seed)(test) if seed is not None else test)()

    t0 = time.perf_counter()
    schema.open()
    try:
        run(False)
        if res.crashes and shrink:
            shrinking["on"] = "1"
            try:
                run(True)
                res.minimal = {"error": "not reproduced while shrinking (a flaky crash)",
                               "input": ""}
            except _Found:
                res.minimal = {"error": shrinking["error"], "input": shrinking["input"]}
            except Exception as e:  # noqa: BLE001 - report, do not lose the counts
                res.minimal = {"error": f"shrinking failed ({type(e).__name__}: {e})",
                               "input": ""}
    finally:
        schema.close()
        res.seconds = time.perf_counter() - t0
    return res
