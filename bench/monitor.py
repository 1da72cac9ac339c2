"""What a benchmark run watches besides the latency report: per-process CPU and peak memory
(from ``/proc``, no psutil), the arrival timeline of the measured streams, and the machine.

:class:`ProcMonitor` samples ``/proc/<pid>/stat`` (utime + stime, clock ticks) and
``/proc/<pid>/status`` (``VmHWM``: the process's peak resident set) of every stage process
and the supervisor every ``period_s`` seconds on a thread; a restarted stage's lives are
added up (CPU) or maxed (peak RSS); on request (``rss_every_s``, for ``bench soak``) it also
keeps each process's current RSS (``VmRSS``) over time. :class:`Timeline` wraps a
:class:`rt.latency.LatencyReport` so each glass-to sample also keeps its arrival time (the
report itself keeps only the last few seconds' times), for the latency-over-time plot.
"""

from __future__ import annotations

import os
import platform
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

CLOCK_TICKS = os.sysconf("SC_CLK_TCK") if hasattr(os, "sysconf") else 100


def read_proc(pid: int) -> tuple[float, float] | None:
    """(CPU seconds used, peak RSS in MiB) of ``pid``, or None when it is gone (or no /proc)."""
    try:
        with open(f"/proc/{pid}/stat") as f:
            stat = f.read()
        with open(f"/proc/{pid}/status") as f:
            status = f.read()
    except OSError:
        return None
    fields = stat[stat.rfind(")") + 2:].split()  # after "pid (comm) ": state is field 3
    cpu_s = (int(fields[11]) + int(fields[12])) / CLOCK_TICKS  # utime, stime
    hwm_kb = next((int(line.split()[1]) for line in status.splitlines()
                   if line.startswith("VmHWM:")), 0)
    return cpu_s, hwm_kb / 1024.0


def read_rss_mb(pid: int) -> float | None:
    """Current resident set (``VmRSS``) of ``pid`` in MiB, or None when it is gone."""
    try:
        with open(f"/proc/{pid}/status") as f:
            status = f.read()
    except OSError:
        return None
    return next((int(line.split()[1]) / 1024.0 for line in status.splitlines()
                 if line.startswith("VmRSS:")), 0.0)


def children_of(pid: int) -> list[int]:
    """Direct children of ``pid`` (from /proc/*/stat; no psutil)."""
    out = []
    for entry in os.listdir("/proc"):
        if not entry.isdigit():
            continue
        try:
            stat = Path(f"/proc/{entry}/stat").read_text()
        except OSError:
            continue
        if int(stat.rsplit(")", 1)[1].split()[1]) == pid:
            out.append(int(entry))
    return out


def alive(pid: int) -> bool:
    """True while ``pid`` exists and is not a zombie."""
    try:
        stat = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return False
    return stat.rsplit(")", 1)[1].split()[0] != "Z"


@dataclass
class _Proc:
    pid: int | None = None
    last_cpu_s: float = 0.0  # the current life's CPU seconds at the last sample
    used_s: float = 0.0  # CPU seconds used while monitored, every life together
    peak_rss_mb: float = 0.0
    lives: int = 0


@dataclass
class ProcMonitor:
    """Samples the processes ``pids()`` names (``{name: pid}``) until :meth:`stop`; also the
    rates of the cumulative counters ``counters()`` returns (e.g. frames sent), first to last
    change while monitored. With ``rss_every_s`` > 0 it also keeps every process's current
    RSS at most that often: ``rss[name]`` = [(time.monotonic() s, MiB), ...]."""

    pids: Callable[[], dict[str, int]]
    counters: Callable[[], dict[str, int]] = dict
    period_s: float = 0.5
    procs: dict[str, _Proc] = field(default_factory=dict)
    rss_every_s: float = 0.0
    rss: dict[str, list[tuple[float, float]]] = field(default_factory=dict)

    def __post_init__(self) -> None:
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._loop, name="proc-monitor", daemon=True)
        self._t0 = self._t_last = time.monotonic()
        self._rates: dict[str, list[tuple[float, int]]] = {}  # key -> [first, last]
        self._rss_last = -float("inf")

    def start(self) -> ProcMonitor:
        self._t0 = time.monotonic()
        self.sample()
        self._thread.start()
        return self

    def sample(self) -> None:
        now = time.monotonic()
        pids = self.pids()
        for name, pid in pids.items():
            p = self.procs.setdefault(name, _Proc())
            got = read_proc(pid)
            if got is None:
                continue
            self._t_last = now
            if p.pid != pid:  # a new life: a restart during the run counts from its start
                p.used_s += got[0] if p.pid is not None else 0.0
                p.pid, p.lives = pid, p.lives + 1
            else:
                p.used_s += got[0] - p.last_cpu_s
            p.last_cpu_s = got[0]
            p.peak_rss_mb = max(p.peak_rss_mb, got[1])
        due = self.rss_every_s - self.period_s / 2  # the ticks jitter: sample on the nearest
        if self.rss_every_s > 0 and now - self._rss_last >= due:
            self._rss_last = now
            for name, pid in pids.items():
                mb = read_rss_mb(pid)
                if mb is not None:
                    self.rss.setdefault(name, []).append((now, mb))
        for key, value in self.counters().items():
            if value <= 0:
                continue
            if key not in self._rates:
                self._rates[key] = [(now, value), (now, value)]
            elif value != self._rates[key][1][1]:
                self._rates[key][1] = (now, value)

    def _loop(self) -> None:
        while not self._stop.wait(self.period_s):
            self.sample()

    def stop(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2.0)

    def rate(self, key: str) -> float:
        """Per-second rate of counter ``key`` between its first and last change (0 if none)."""
        (t0, v0), (t1, v1) = self._rates.get(key, [(0.0, 0), (0.0, 0)])
        return (v1 - v0) / (t1 - t0) if t1 > t0 else 0.0

    def to_json(self) -> dict[str, dict[str, float | int]]:
        """Per process: ``cpu_s`` and ``cpu_percent`` (of one core) while monitored, peak RSS
        (MiB), and how many processes (lives) it had."""
        wall = max(self._t_last - self._t0, 1e-9)
        return {n: {"cpu_s": round(p.used_s, 2), "cpu_percent": round(100 * p.used_s / wall, 1),
                    "peak_rss_mb": round(p.peak_rss_mb, 1), "processes": p.lives}
                for n, p in sorted(self.procs.items())}


class Timeline:
    """Arrival times of every glass-to sample of ``streams``: ``samples[stream]`` is a list of
    ``(seconds since start, glass-to ms)``. Installed on a live supervisor's report."""

    def __init__(self, report: Any, streams: list[str]) -> None:  # rt.latency.LatencyReport
        self.samples: dict[str, list[tuple[float, float]]] = {s: [] for s in streams}
        self.t0 = time.monotonic()
        inner = report.observe

        def observe(stream: str, msg: Any, recv_ns: int | None = None) -> None:
            inner(stream, msg, recv_ns)
            if stream in self.samples:
                recv = time.monotonic_ns() if recv_ns is None else recv_ns
                self.samples[stream].append((recv / 1e9 - self.t0,
                                             (recv - msg.capture_ns) / 1e6))

        report.observe = observe  # the supervisor calls report.observe for every message


def machine() -> dict[str, Any]:
    """The machine a figure was measured on: CPU model, cores, load, memory."""
    model = platform.processor() or platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            model = next((ln.split(":", 1)[1].strip() for ln in f
                          if ln.startswith("model name")), model)
    except OSError:
        pass
    info: dict[str, Any] = {"cpu": model, "cores": os.cpu_count(),
                            "python": platform.python_version()}
    try:
        info["load_average_1min"] = round(os.getloadavg()[0], 2)
    except OSError:
        pass
    try:
        with open("/proc/meminfo") as f:
            kb = int(f.readline().split()[1])
        info["memory_gib"] = round(kb / 2**20, 1)
    except (OSError, ValueError, IndexError):
        pass
    return info
