"""The benchmark helpers: /proc sampling, counter rates, the OpenCV plots, and the
execution-provider choice (no GPU needed: CUDA is only checked for absence or presence)."""

from __future__ import annotations

import os
import subprocess
import sys
import time

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from bench.monitor import ProcMonitor, Timeline, read_proc
from bench.plots import latency_figure, nice_ticks


def test_read_proc_self_and_gone() -> None:
    cpu, rss = read_proc(os.getpid())
    assert cpu > 0 and rss > 10  # this interpreter holds numpy: > 10 MiB
    p = subprocess.Popen([sys.executable, "-c", "pass"])
    p.wait()
    assert read_proc(p.pid) is None


def test_monitor_counts_a_busy_child_and_counter_rates() -> None:
    # the child burns 0.5 s of CPU time (not of wall time: the cores may be shared)
    busy = subprocess.Popen([sys.executable, "-c",
                             "import time\nwhile time.process_time() < 0.5: pass"])
    t0 = time.monotonic()

    def counters() -> dict[str, int]:
        return {"ms": int(1000 * (time.monotonic() - t0))}  # 1000 per second

    mon = ProcMonitor(lambda: {"busy": busy.pid}, counters, period_s=0.05).start()
    while busy.poll() is None:
        time.sleep(0.02)
    mon.stop()
    rep = mon.to_json()["busy"]
    # sampled every 50 ms while it lived: all but its last sampling interval is counted
    assert rep["cpu_s"] > 0.2 and rep["processes"] == 1 and rep["peak_rss_mb"] > 1
    assert 800 < mon.rate("ms") < 1200
    assert mon.rate("missing") == 0.0


def test_timeline_keeps_arrival_times() -> None:
    class Report:
        def __init__(self) -> None:
            self.seen: list[str] = []

        def observe(self, stream, msg, recv_ns=None):  # noqa: ANN001, ANN201
            self.seen.append(stream)

    class Msg:
        capture_ns = time.monotonic_ns() - 50_000_000

    rep = Report()
    tl = Timeline(rep, ["skeleton"])
    rep.observe("skeleton", Msg())
    rep.observe("boxes", Msg())
    assert rep.seen == ["skeleton", "boxes"]  # the report still gets everything
    (t, ms), = tl.samples["skeleton"]
    assert 0 <= t < 1 and 49 < ms < 1000


@given(st.floats(0, 1e4), st.floats(1e-3, 1e4))
def test_nice_ticks_inside_range(lo: float, span: float) -> None:
    ticks = nice_ticks(lo, lo + span)
    assert 2 <= len(ticks) <= 12
    assert all(lo - 1e-6 * span <= t <= lo + span * (1 + 1e-6) for t in ticks)


def test_latency_figure_draws_and_handles_empty() -> None:
    rng = np.random.default_rng(0)
    img = latency_figure([(i / 20, 80 + 10 * rng.standard_normal()) for i in range(100)], "t")
    assert img.shape == (430, 1200, 3) and (img < 250).mean() > 0.02
    empty = latency_figure([], "nothing")
    assert empty.shape == img.shape


def test_session_providers() -> None:
    import onnxruntime as ort

    from models.inference import session_providers

    assert session_providers("cpu") == ["CPUExecutionProvider"]
    with pytest.raises(ValueError, match="expected one of"):
        session_providers("tpu")
    if "CUDAExecutionProvider" in ort.get_available_providers():
        assert session_providers("auto")[0] == "CUDAExecutionProvider"
    else:
        assert session_providers("auto") == ["CPUExecutionProvider"]
        with pytest.raises(ValueError, match="no CUDAExecutionProvider"):
            session_providers("cuda")
