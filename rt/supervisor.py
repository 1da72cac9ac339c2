"""The supervisor: starts the stage graph, watches it, restarts crashed stages, reports latency.

Start-up: a private run dir (0700) for ipc sockets; the supervisor binds the report socket
(PULL, ``stats.sock``), the control hub (:class:`rt.control.ControlHub`: UI ROUTER +
``control.sock`` XPUB to the stages) and connects observers (SUB) to the streams it measures.
Stages are separate processes (:mod:`rt.procs`: ``python -m rt.runner``, own session so a
terminal's Ctrl-C reaches only the supervisor); consumers start first and the sources only
once every consumer has said hello, so frame 0 reaches everyone.

Watching (a 20 ms loop): a stage whose process exits is restarted at once (crash loops back
off: 0, 0, 0.5, 1, 2 ... 5 s) with the last snapshot it reported; a stage that sends no report
for ``hang_timeout_s`` is killed and restarted. Each restart is logged with ``respawn_ms``
(death -> new process), ``ready_ms`` (-> its hello) and ``resume_ms`` (-> the first observed
output that passed through the new process).

Shutdown (Ctrl-C, SIGTERM, ``seconds`` elapsed -- counted from the sources' hello, not from
the start of the process --, or every source ended): SIGTERM to every
stage, SIGKILL to any still alive after 3 s, reap them all, remove the run dir. Stages also
leave by themselves if the supervisor dies (:func:`rt.runner.watch_parent`).
"""

from __future__ import annotations

import os
import queue
import shutil
import socket
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, TextIO

import zmq

from rt.config import ConfigError, GraphConfig, StageConfig
from rt.control import ControlHub
from rt.latency import LatencyReport, Series
from rt.messages import ControlMessage, DataMessage
from rt.procs import spawn_stage, stop_all
from rt.runner import EXIT_CANNOT_START, StageSpec, decode_report
from rt.transport import (
    LATEST_HWM,
    CurveKeys,
    Inlet,
    check_bind,
    ipc_endpoint,
    open_socket,
    tcp_endpoint,
)

TICK_MS = 20
BACKOFF_S = (0.0, 0.5, 1.0, 2.0, 5.0)
QUICK_CRASH_S = 2.0  # a stage that dies this soon after starting counts as crash-looping
DRAIN_S = 1.5  # after every source ended, wait this long for the last outputs


@dataclass
class RestartEvent:
    stage: str
    exit_code: int | None
    reason: str
    died_ns: int
    respawn_ms: float | None = None
    ready_ms: float | None = None
    resume_ms: float | None = None

    def to_json(self) -> dict[str, Any]:
        return {k: v for k, v in self.__dict__.items() if k != "died_ns"}


@dataclass
class _Child:
    cfg: StageConfig
    source: bool
    proc: subprocess.Popen | None = None
    started: float = 0.0
    hello: bool = False
    last_report: float = 0.0
    snapshot: dict[str, Any] | None = None
    quick_crashes: int = 0
    restart_at: float | None = None
    restarts: int = 0
    ended: bool = False
    proc_ms: Series = field(default_factory=Series)
    cpu_ms: Series = field(default_factory=Series)
    wait_ms: Series = field(default_factory=Series)
    steps_ms: dict[str, Series] = field(default_factory=dict)
    pending: RestartEvent | None = None
    error: str = ""  # the last error its reports named


class Supervisor:
    """Runs one graph (module docstring). ``outputs``: the streams whose glass-to latency is
    the headline; ``unavailable``: output -> why it cannot be measured (e.g. no generator)."""

    def __init__(self, cfg: GraphConfig, *, outputs: list[str] | None = None,
                 unavailable: dict[str, str] | None = None, status: bool = True,
                 status_stream: TextIO | None = None,
                 initial_controls: list[ControlMessage] | None = None) -> None:
        self.cfg = cfg
        self.initial_controls = list(initial_controls or [])
        self.inbox: queue.Queue[ControlMessage] = queue.Queue()  # thread-safe submit
        self.outputs = outputs or ["skeleton"]
        self.report = LatencyReport()
        self.report.unavailable.update(unavailable or {})
        self.status = status
        self.err = status_stream or sys.stderr
        self.stop_event = threading.Event()
        self.events: list[RestartEvent] = []
        self.ctx: zmq.Context | None = None
        self.children: dict[str, _Child] = {}
        self.endpoints: dict[str, str] = {}
        self.connect_endpoints: dict[str, str] = {}
        self._own_run_dir = False
        self.run_dir = Path()
        self.curve: CurveKeys | None = None
        self.producer, self.inputs = cfg.wiring()
        self._last_status = 0.0
        self._tty = hasattr(self.err, "isatty") and self.err.isatty()

    # ------------------------------------------------------------------ endpoints

    def _free_port(self) -> int:
        with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
            s.bind((self.cfg.host if self.cfg.host != "*" else "127.0.0.1", 0))
            return s.getsockname()[1]

    def _endpoint(self, stream: str, host: str | None = None) -> str:
        if self.cfg.transport == "ipc":
            return ipc_endpoint(self.run_dir, stream)
        port = self.cfg.ports.get(stream) or self._free_port()
        return tcp_endpoint(host or self.cfg.host, port)

    def _plan(self) -> None:
        cfg = self.cfg
        if cfg.run_dir:
            self.run_dir = Path(cfg.run_dir)
            self.run_dir.mkdir(mode=0o700, parents=True, exist_ok=True)
        else:
            self.run_dir = Path(tempfile.mkdtemp(prefix="dbx-"))
            self._own_run_dir = True
        if cfg.curve_keys:
            self.curve = CurveKeys.load_or_create(cfg.curve_keys)
        for stream, stage in self.producer.items():
            sc = cfg.stage(stage)
            self.endpoints[stream] = self._endpoint(stream)
            if sc is not None and sc.remote and cfg.transport != "tcp":
                raise ConfigError(f"stages.{stage}.remote needs graph.transport = 'tcp'")
        for name in ("stats", "control"):
            self.endpoints[f"_{name}"] = self._endpoint(f"_{name}")
        self.endpoints["_control_in"] = cfg.control or self._endpoint("control-in")
        for ep in self.endpoints.values():
            check_bind(ep, cfg.allow_remote, curve=self.curve is not None)

    def spec_for(self, name: str) -> StageSpec:
        child = self.children[name]
        cls = child.cfg.worker_class()
        return StageSpec(
            name=name, kind=child.cfg.kind, params=dict(child.cfg.params),
            inputs={s: self.endpoints[s] for s in self.inputs[name]},
            outputs={s: self.endpoints[s] for s in cls.OUTPUTS if s in self.endpoints},
            control=self.endpoints["_control"], stats=self.endpoints["_stats"],
            curve=self.curve.to_dict() if self.curve else None,
            allow_remote=self.cfg.allow_remote, state=child.snapshot,
            parent_pid=None if child.cfg.remote else os.getpid(),
            out_hwm={s: LATEST_HWM for s in cls.OUTPUTS if self._latest_only(s)})

    def _latest_only(self, stream: str) -> bool:
        """Is ``stream`` read newest-wins by every stage that reads it (and not observed by
        this supervisor, which counts every message)? Its publisher then queues only
        :data:`rt.transport.LATEST_HWM` messages per consumer."""
        if stream in self.cfg.observe or stream not in self.endpoints:
            return False
        policies = [self.children[n].cfg.worker_class().INPUTS[stream].policy
                    for n, streams in self.inputs.items() if stream in streams]
        return bool(policies) and all(p == "latest" for p in policies)

    # ------------------------------------------------------------------ start / stop

    def start(self) -> None:
        self._plan()
        self.ctx = zmq.Context()
        self.stats = open_socket(self.ctx, zmq.PULL, self.endpoints["_stats"], bind=True,
                                 curve=self.curve, allow_remote=self.cfg.allow_remote, hwm=1000)
        self.hub = ControlHub(self.ctx, self.endpoints["_control_in"],
                              self.endpoints["_control"], allow_remote=self.cfg.allow_remote,
                              curve=self.curve)
        self.observers: dict[zmq.Socket, Inlet] = {}
        for stream in self.cfg.observe:
            if stream in self.endpoints:
                sock = open_socket(self.ctx, zmq.SUB, self.endpoints[stream], bind=False,
                                   curve=self.curve, hwm=1000)
                self.observers[sock] = Inlet(stream, sock, "all")
        self.poller = zmq.Poller()
        for sock in (self.stats, *self.hub.sockets, *self.observers):
            self.poller.register(sock, zmq.POLLIN)
        for sc in self.cfg.stages:
            self.children[sc.name] = _Child(sc, sc.worker_class().SOURCE)
        for child in self.children.values():
            if child.cfg.remote:
                path = self.run_dir / f"{child.cfg.name}.spec.json"
                path.touch(mode=0o600)
                path.write_text(self.spec_for(child.cfg.name).to_json())
                self._say(f"stage {child.cfg.name} runs elsewhere: start it with "
                          f"`python -m rt.runner --spec {path}` (copy the file there)")
        consumers = [c for c in self.children.values() if not c.source and not c.cfg.remote]
        for child in consumers:
            self._spawn(child)
        deadline = time.monotonic() + self.cfg.startup_timeout_s
        def waiting(c: _Child) -> bool:  # crashed or cannot start: don't wait for it
            return not c.hello and not c.restarts and c.proc is not None

        while (any(waiting(c) for c in consumers)
               and time.monotonic() < deadline and not self.stop_event.is_set()):
            self.step()
        late = [c.cfg.name for c in consumers if waiting(c)]
        if late:
            self._say(f"stages {late} not ready after {self.cfg.startup_timeout_s:g} s; "
                      "starting the sources anyway")
        for msg in self.initial_controls:  # e.g. scripted clicks: in before frame 0
            self.hub.submit(msg)
        for child in self.children.values():
            if child.source and not child.cfg.remote:
                self._spawn(child)

    def _spawn(self, child: _Child) -> None:
        child.proc = spawn_stage(self.spec_for(child.cfg.name).to_json())
        child.started = time.monotonic()
        child.last_report = child.started
        child.hello = False
        child.restart_at = None
        if child.pending is not None:
            child.pending.respawn_ms = (time.monotonic_ns() - child.pending.died_ns) / 1e6

    def shutdown(self) -> None:
        """Stop every stage (SIGTERM, then SIGKILL after a grace period) and reap them.
        Idempotent."""
        self.stop_event.set()
        stop_all([c.proc for c in self.children.values() if c.proc is not None])
        if self.ctx is not None:
            self.ctx.destroy(linger=0)  # closes the supervisor's sockets, whatever exists
            self.ctx = None
        if self._own_run_dir:
            shutil.rmtree(self.run_dir, ignore_errors=True)

    # ------------------------------------------------------------------ the loop

    def pids(self) -> dict[str, int]:
        return {n: c.proc.pid for n, c in self.children.items()
                if c.proc is not None and c.proc.poll() is None}

    def submit(self, msg: ControlMessage) -> None:
        """Send a control message to every stage (as the UI endpoint would); thread-safe."""
        self.inbox.put(msg)

    def run(self, seconds: float | None = None) -> dict[str, Any]:
        """Start (if needed), run until ``seconds`` / stop / all sources ended, shut down;
        returns the JSON report."""
        if self.ctx is None:
            self.start()
        limit = seconds if seconds is not None else (self.cfg.seconds or None)
        if limit is not None:
            self._await_sources()
        t_end = None if limit is None else time.monotonic() + limit
        ended_at = None
        try:
            while not self.stop_event.is_set():
                self.step()
                now = time.monotonic()
                if t_end is not None and now >= t_end:
                    break
                sources = [c for c in self.children.values() if c.source]
                if sources and all(c.ended for c in sources):
                    ended_at = ended_at or now
                    if now - ended_at > DRAIN_S:
                        break
        finally:
            self.shutdown()
        if self.status and self._tty:
            self.err.write("\n")
        return self.final_report()

    def _await_sources(self) -> None:
        """Step until every local source stage has said hello (its source is open: a camera
        found, the synthetic scene's background rendered), has failed, or the start-up timeout
        passed: a run of ``seconds`` counts from there, so on a busy machine a short run is
        not spent importing the source's modules (at load 7 that took a 3 s run's first
        second or two)."""
        deadline = time.monotonic() + self.cfg.startup_timeout_s

        def waiting(c: _Child) -> bool:
            return (c.source and not c.cfg.remote and not c.hello and not c.restarts
                    and c.proc is not None and c.proc.poll() is None)

        while (any(waiting(c) for c in self.children.values())
               and time.monotonic() < deadline and not self.stop_event.is_set()):
            self.step()

    def step(self, timeout_ms: int = TICK_MS) -> None:
        ready = dict(self.poller.poll(timeout_ms))
        now_ns = time.monotonic_ns()
        if self.stats in ready:
            self._reports()
        if any(s in ready for s in self.hub.sockets):
            self.hub.poll_in()
        while not self.inbox.empty():
            self.hub.submit(self.inbox.get_nowait())
        for sock, inlet in self.observers.items():
            if sock in ready:
                for msg in inlet.receive():
                    if isinstance(msg, DataMessage):
                        self.report.observe(inlet.name, msg, now_ns)
                        self._resumed(inlet.name, msg, now_ns)
        self._watch()
        self._status()

    def _reports(self) -> None:
        while True:
            try:
                data = self.stats.recv(zmq.NOBLOCK)
            except zmq.Again:
                return
            try:
                rep = decode_report(data)
            except ValueError as e:
                self._say(f"ignored a bad stage report: {e}")
                continue
            child = self.children.get(rep["stage"])
            if child is None or (not child.cfg.remote and (
                    child.proc is None or rep["pid"] != child.proc.pid)):
                continue  # a report from a previous life, still in flight
            now = time.monotonic()
            child.last_report = now
            if isinstance(rep.get("error"), str) and rep["error"]:
                child.error = rep["error"]
            if rep.get("hello") and not child.hello:
                child.hello = True
                if child.pending is not None:
                    child.pending.ready_ms = (time.monotonic_ns() - child.pending.died_ns) / 1e6
            counters = dict(rep["counters"])
            counters["restarts"] = child.restarts
            self.report.update_stage(child.cfg.name, counters)
            child.ended = bool(counters.get("ended", 0))
            for ms in rep["proc_ms"]:
                child.proc_ms.add(float(ms), now, self.report.t0)
            for ms in rep.get("cpu_ms", []):
                child.cpu_ms.add(float(ms), now, self.report.t0)
            for ms in rep.get("wait_ms", []):
                child.wait_ms.add(float(ms), now, self.report.t0)
            for step, values in rep.get("steps_ms", {}).items():
                series = child.steps_ms.setdefault(step, Series())
                for ms in values:
                    series.add(float(ms), now, self.report.t0)
            if rep.get("snapshot") is not None:
                child.snapshot = rep["snapshot"]

    def _resumed(self, stream: str, msg: DataMessage, now_ns: int) -> None:
        for child in self.children.values():
            ev = child.pending
            if ev is None or not child.hello:
                continue
            if any(stage == ev.stage and ns > ev.died_ns for stage, ns in msg.stamps):
                ev.resume_ms = (now_ns - ev.died_ns) / 1e6
                child.pending = None
                self._say(f"stage {ev.stage} restarted: process in {ev.respawn_ms:.0f} ms, "
                          f"ready in {ev.ready_ms:.0f} ms, output resumed in "
                          f"{ev.resume_ms:.0f} ms")

    def _watch(self) -> None:
        now = time.monotonic()
        for child in self.children.values():
            if child.cfg.remote or child.proc is None:
                continue
            code = child.proc.poll()
            reason = None
            if code is None:
                limit = self.cfg.hang_timeout_s if child.hello else self.cfg.startup_timeout_s
                if now - child.last_report > limit:
                    reason = f"no report for {now - child.last_report:.1f} s (hung); killed"
                    child.proc.kill()
                    child.proc.wait()
                    code = child.proc.returncode
            elif child.restart_at is None:
                reason = f"exited with status {code}"
            if reason is not None and child.restart_at is None:
                self._died(child, code, reason, now)
            if child.restart_at is not None and now >= child.restart_at:
                self._spawn(child)

    def _died(self, child: _Child, code: int | None, reason: str, now: float) -> None:
        if self.stop_event.is_set():
            return
        ev = RestartEvent(child.cfg.name, code, reason, time.monotonic_ns())
        child.pending = ev  # (a previous event whose output never resumed keeps None)
        self.events.append(ev)
        quick = now - child.started < QUICK_CRASH_S
        child.quick_crashes = child.quick_crashes + 1 if quick else 0
        if child.quick_crashes >= 3:
            child.snapshot = None  # maybe the state is what kills it: start fresh
        if not child.cfg.restart:
            self._say(f"stage {child.cfg.name} {reason}; not restarting (restart = false)")
            child.proc = None
            return
        if code == EXIT_CANNOT_START:
            self._reports()  # its last report names the reason
            self._say(f"stage {child.cfg.name} cannot start: {child.error or 'see its log'}; "
                      "not restarting (fix it and start again); the other stages keep running")
            child.proc = None
            return
        delay = BACKOFF_S[min(max(child.quick_crashes - 1, 0), len(BACKOFF_S) - 1)]
        child.restart_at = now + delay
        child.restarts += 1
        self._say(f"stage {child.cfg.name} {reason}; restarting"
                  + (f" in {delay:g} s" if delay else ""))

    # ------------------------------------------------------------------ reporting

    def _say(self, text: str) -> None:
        self.err.write(("\n" if self._tty and self.status else "") + f"supervisor: {text}\n")
        self.err.flush()

    def _status(self) -> None:
        if not self.status:
            return
        now = time.monotonic()
        period = 1.0 if self._tty else 5.0
        if now - self._last_status < period:
            return
        self._last_status = now
        shown = self.outputs + [o for o in self.report.unavailable if o not in self.outputs]
        line = self.report.status_line(shown)
        self.err.write(f"\r{line:<110}" if self._tty else line + "\n")
        self.err.flush()

    def final_report(self) -> dict[str, Any]:
        rep = self.report.to_json(self.outputs + [o for o in self.report.unavailable
                                                  if o not in self.outputs])
        rep["proc_ms"] = {n: c.proc_ms.summary() for n, c in self.children.items()
                          if c.proc_ms.values}
        rep["cpu_ms"] = {n: c.cpu_ms.summary() for n, c in self.children.items()
                         if c.cpu_ms.values}
        rep["wait_ms"] = {n: c.wait_ms.summary() for n, c in self.children.items()
                          if c.wait_ms.values}
        rep["steps_ms"] = {n: {k: v.summary() for k, v in c.steps_ms.items()}
                           for n, c in self.children.items() if c.steps_ms}
        rep["skipped"] = {n: self.report.counter(n, "skipped") for n in self.children
                          if self.report.counter(n, "skipped")}
        rep["restarts"] = [e.to_json() for e in self.events]
        return rep
