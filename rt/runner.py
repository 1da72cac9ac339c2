"""One stage as an OS process: sockets around a :class:`rt.worker.Worker`.

``python -m rt.runner`` reads a :class:`StageSpec` as JSON from stdin (the supervisor writes
it; secrets never appear on the command line), or from ``--spec FILE`` for a stage started by
hand on another machine. The process

* binds a PUB socket per output stream and connects a SUB per input stream
  (:mod:`rt.transport`); ``latest`` inputs drain to the newest message and count the drops;
* connects to the supervisor's control stream (every control message, replays filtered by
  ``control_id``) and pushes a report (counters, processing times, the worker's snapshot)
  every ``report_s`` seconds to the supervisor's stats socket;
* stamps every output with its stage name at publish time;
* exits cleanly on SIGTERM / SIGINT, and by itself when its parent (the supervisor) dies
  (``PR_SET_PDEATHSIG`` on Linux, plus a watcher thread polling ``os.getppid()``).

Reports are msgpack maps (no pickle): ``{"t": "report", "stage", "pid", "hello",
"counters": {str: int}, "proc_ms": [float], "cpu_ms": [float], "wait_ms": [float],
"steps_ms": {str: [float]}, "snapshot": map | nil, "error": str}``: ``proc_ms`` is the wall
time of each ``process`` call, ``cpu_ms`` the CPU time the process spent in it (all its
threads; wall minus CPU is time spent waiting for a core), ``wait_ms`` the time each of those
messages waited before its ``process`` call began, from the stage before's publication (its
last stamp; its capture stamp when it has none): transport, the input queue and the previous
message's processing, so a stage's latency is ``wait + proc`` plus its own publishing;
``steps_ms`` the worker's own per-step wall times
(:meth:`rt.worker.Worker.take_steps`, e.g. the track stage's segment / boxes / window).

Threads: :func:`rt.procs.spawn_stage` starts every stage with OpenCV's, OpenMP's and BLAS's
thread pools at one thread (``OPENCV_FOR_THREADS_NUM``, ``OMP_NUM_THREADS``,
``OPENBLAS_NUM_THREADS``, unless the environment sets them): the stages are separate processes
sharing a few cores, and a pool per process as wide as the machine makes them pre-empt one
another inside every parallel loop (measured: the capture chain took 17 % more CPU per frame
with OpenCV's 2 threads than with 1 on this 2-core machine). Stage param ``cv_threads``
overrides OpenCV's for one stage.
"""

from __future__ import annotations

import argparse
import ctypes
import json
import logging
import math
import os
import signal
import sys
import threading
import time
from collections import deque
from collections.abc import Iterable
from dataclasses import asdict, dataclass, field
from typing import Any

import msgpack
import zmq

from rt.messages import ControlMessage, DataMessage
from rt.transport import CurveKeys, Inlet, Outlet, TransportError, open_socket, start_authenticator
from rt.worker import Emit, Worker, WorkerContext, load_worker

log = logging.getLogger(__name__)

MAX_SPEC_BYTES = 1 << 20
MAX_REPORT_BYTES = 256 << 10
#: Processing times kept between two reports (the report sends them all).
MAX_PROC_SAMPLES = 256
#: Steps a worker may report per report (names) -- the track stage has about six.
MAX_STEPS = 32
#: Remembered control ids (replays of older ones are ignored).
MAX_SEEN_CONTROLS = 4096


@dataclass
class StageSpec:
    """Everything a stage process needs; JSON-serialisable."""

    name: str
    kind: str
    params: dict[str, Any] = field(default_factory=dict)
    inputs: dict[str, str] = field(default_factory=dict)  # stream -> endpoint (connect)
    outputs: dict[str, str] = field(default_factory=dict)  # stream -> endpoint (bind)
    control: str | None = None  # supervisor's control PUB (connect)
    stats: str | None = None  # supervisor's report PULL (connect)
    curve: dict[str, str] | None = None  # CurveKeys.to_dict()
    allow_remote: bool = False
    state: dict[str, Any] | None = None  # last snapshot of a previous life
    parent_pid: int | None = None  # exit when this process is gone
    report_s: float = 0.5
    hwm: int = 64  # see rt.transport.DEFAULT_HWM
    out_hwm: dict[str, int] = field(default_factory=dict)  # output stream -> its own HWM

    def to_json(self) -> str:
        return json.dumps(asdict(self))

    @staticmethod
    def from_json(text: str | bytes) -> StageSpec:
        if len(text) > MAX_SPEC_BYTES:
            raise ValueError(f"stage spec is {len(text)} bytes; the limit is {MAX_SPEC_BYTES}")
        data = json.loads(text)
        if not isinstance(data, dict):
            raise ValueError("stage spec: expected a JSON object")
        known = StageSpec.__dataclass_fields__
        unknown = sorted(set(data) - set(known))
        if unknown:
            raise ValueError(f"stage spec: unknown field(s) {unknown}")
        return StageSpec(**data)


#: Exit status of a stage whose ``open`` failed in a way a restart cannot fix (a missing or
#: wrong-shaped model file, an unusable source setting): the supervisor does not restart it.
EXIT_CANNOT_START = 4
#: The errors that mean "cannot start" (module, class); looked up only where already imported.
PERMANENT_ERRORS = (("capture.onnx_models", "ModelError"), ("models.inference", "ModelFileError"),
                    ("rt.sources", "SourceConfigError"), ("rt.config", "ConfigError"))


def cannot_start(e: BaseException) -> bool:
    """Whether ``e`` (raised by a worker's ``open``) is one a restart cannot fix."""
    for module, name in PERMANENT_ERRORS:
        cls = getattr(sys.modules.get(module), name, None)
        if isinstance(cls, type) and isinstance(e, cls):
            return True
    return False


def encode_report(report: dict[str, Any]) -> bytes:
    return msgpack.packb(report, use_bin_type=True)


def _ms(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < math.inf


def decode_report(data: bytes) -> dict[str, Any]:
    """Bounded decode of a stage report; raises ValueError naming what is wrong."""
    if len(data) > MAX_REPORT_BYTES:
        raise ValueError(f"report is {len(data)} bytes; the limit is {MAX_REPORT_BYTES}")
    try:
        rep = msgpack.unpackb(data, raw=False, max_bin_len=0, max_ext_len=0,
                              max_str_len=64 << 10, max_array_len=4096, max_map_len=256)
    except Exception as e:  # noqa: BLE001 - msgpack raises many types
        raise ValueError(f"malformed report ({type(e).__name__}: {e})") from None
    if not isinstance(rep, dict) or rep.get("t") != "report":
        raise ValueError("not a report")
    if not isinstance(rep.get("stage"), str) or not isinstance(rep.get("pid"), int):
        raise ValueError("report: stage (str) and pid (int) are required")
    counters = rep.get("counters", {})
    if not isinstance(counters, dict) or not all(
            isinstance(k, str) and isinstance(v, int) for k, v in counters.items()):
        raise ValueError("report: counters must map str -> int")
    proc = rep.get("proc_ms", [])
    if not isinstance(proc, list) or not all(
            isinstance(v, int | float) and not isinstance(v, bool) and 0 <= v < math.inf
            for v in proc):
        raise ValueError("report: proc_ms must be a list of finite numbers >= 0")
    for key in ("cpu_ms", "wait_ms"):
        values = rep.get(key, [])
        if not isinstance(values, list) or not all(_ms(v) for v in values):
            raise ValueError(f"report: {key} must be a list of finite numbers >= 0")
    steps = rep.get("steps_ms", {})
    if not isinstance(steps, dict) or len(steps) > MAX_STEPS or not all(
            isinstance(k, str) and isinstance(v, list) and all(_ms(x) for x in v)
            for k, v in steps.items()):
        raise ValueError("report: steps_ms must map str -> list of finite numbers >= 0")
    if rep.get("snapshot") is not None and not isinstance(rep["snapshot"], dict):
        raise ValueError("report: snapshot must be a map or nil")
    return rep


# ------------------------------------------------------------------ parent-death watch


def watch_parent(parent_pid: int | None) -> None:
    """Exit when ``parent_pid`` is no longer our parent (it died; we were re-parented)."""
    if parent_pid is None:
        return
    if sys.platform.startswith("linux"):
        try:  # the kernel sends SIGTERM when the parent thread exits
            ctypes.CDLL(None, use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG
        except (OSError, AttributeError):
            pass
    if os.getppid() != parent_pid:  # it died before prctl took effect
        os._exit(3)

    def poll() -> None:
        while True:
            time.sleep(0.25)
            if os.getppid() != parent_pid:
                os._exit(3)  # no one is left to clean up after: leave at once

    threading.Thread(target=poll, name="parent-watch", daemon=True).start()


# ------------------------------------------------------------------ the stage loop


class StageProcess:
    """The sockets and loop around one worker (module docstring)."""

    def __init__(self, spec: StageSpec, worker: Worker | None = None) -> None:
        self.spec = spec
        self.stop = threading.Event()
        self.worker = worker or load_worker(spec.kind)(**spec.params)
        for stream in spec.inputs:
            if stream not in self.worker.INPUTS:
                raise ValueError(f"stage {spec.name}: input {stream!r} is not one of "
                                 f"{sorted(self.worker.INPUTS)}")
        self.ctx = zmq.Context(io_threads=1)
        self.curve = CurveKeys.from_dict(spec.curve) if spec.curve else None
        self.auth = None
        self.outlets: dict[str, Outlet] = {}
        self.inlets: dict[str, Inlet] = {}
        self.control: Inlet | None = None
        self.stats: zmq.Socket | None = None
        self.seen: deque[int] = deque(maxlen=MAX_SEEN_CONTROLS)
        self.seen_set: set[int] = set()
        self.control_floor = -1  # control ids up to this were applied before a restart
        self.proc_ms: list[float] = []
        self.cpu_ms: list[float] = []
        self.wait_ms: list[float] = []
        self.errors = 0
        self.last_error = ""

    # --------------------------------------------------------------- setup

    def _open_sockets(self) -> None:
        spec = self.spec
        if self.curve is not None and spec.outputs:
            self.auth = start_authenticator(self.ctx, self.curve)
        for stream, ep in spec.outputs.items():
            self.outlets[stream] = Outlet(stream, open_socket(  # XPUB: see Outlet
                self.ctx, zmq.XPUB, ep, bind=True, curve=self.curve,
                allow_remote=spec.allow_remote, hwm=int(spec.out_hwm.get(stream, spec.hwm))))
        for stream, ep in spec.inputs.items():
            self.inlets[stream] = Inlet(stream, open_socket(
                self.ctx, zmq.SUB, ep, bind=False, curve=self.curve, hwm=spec.hwm),
                self.worker.INPUTS[stream].policy)
        if spec.control:
            self.control = Inlet("control", open_socket(
                self.ctx, zmq.SUB, spec.control, bind=False, curve=self.curve, hwm=1000), "all")
        if spec.stats:
            self.stats = open_socket(self.ctx, zmq.PUSH, spec.stats, bind=False,
                                     curve=self.curve, hwm=16)

    def close(self, report_linger_ms: int = 0) -> None:
        """Close every socket at once; ``report_linger_ms``: let the last report leave."""
        for sock in [*(o.sock for o in self.outlets.values()),
                     *(i.sock for i in self.inlets.values()),
                     *([self.control.sock] if self.control else [])]:
            sock.close(0)
        if self.stats is not None:
            self.stats.close(report_linger_ms)
        if self.auth is not None:
            self.auth.stop()
        self.ctx.term()

    # --------------------------------------------------------------- reporting

    def counters(self) -> dict[str, int]:
        c = {"dropped": sum(i.dropped for i in self.inlets.values()),
             "rejected": sum(i.rejected for i in self.inlets.values())
             + (self.control.rejected if self.control else 0),
             "received": sum(i.received for i in self.inlets.values()),
             "sent": sum(o.sent for o in self.outlets.values()),
             "unsubscribed": sum(o.unsubscribed for o in self.outlets.values()),
             "errors": self.errors}
        for k, v in self.worker.counters().items():
            c[k] = int(v)
        return c

    def report(self, hello: bool = False) -> None:
        if self.stats is None:
            return
        try:
            snap = self.worker.snapshot()
        except Exception as e:  # noqa: BLE001 - a broken snapshot must not stop the stage
            snap = None
            self._error(f"snapshot: {type(e).__name__}: {e}")
        if snap is not None:  # the state includes every control applied so far
            snap = {**snap, "_control_floor": max(self.seen, default=self.control_floor)}
        rep = {"t": "report", "stage": self.spec.name, "pid": os.getpid(), "hello": hello,
               "counters": self.counters(), "proc_ms": self.proc_ms[-MAX_PROC_SAMPLES:],
               "cpu_ms": self.cpu_ms[-MAX_PROC_SAMPLES:],
               "wait_ms": self.wait_ms[-MAX_PROC_SAMPLES:], "steps_ms": self._steps(),
               "snapshot": snap, "error": self.last_error}
        self.proc_ms = []
        self.cpu_ms = []
        self.wait_ms = []
        try:
            self.stats.send(encode_report(rep), zmq.NOBLOCK)
        except zmq.Again:
            pass  # the supervisor is busy or gone; the next report carries the counters

    def _steps(self) -> dict[str, list[float]]:
        try:
            steps = self.worker.take_steps()
        except Exception as e:  # noqa: BLE001 - a broken step timer must not stop the stage
            self._error(f"take_steps: {type(e).__name__}: {e}")
            return {}
        return {str(k): [float(x) for x in v[-MAX_PROC_SAMPLES:]]
                for k, v in list(steps.items())[:MAX_STEPS]}

    def _error(self, text: str) -> None:
        self.errors += 1
        self.last_error = text[:500]
        if self.errors <= 5 or self.errors % 100 == 0:
            log.error("stage %s: %s (error #%d)", self.spec.name, text, self.errors)

    # --------------------------------------------------------------- loop

    def publish(self, outs: Iterable[Emit] | None) -> None:
        for stream, msg in outs or ():
            outlet = self.outlets.get(stream)
            if outlet is None:
                if stream not in self.worker.OUTPUTS:
                    self._error(f"worker emitted undeclared stream {stream!r}")
                continue  # declared but not wired in this graph
            outlet.send(msg.with_stamp(self.spec.name))

    def _control(self, msg: ControlMessage) -> None:
        cid = msg.control_id
        if cid <= self.control_floor or cid in self.seen_set:
            return  # a replay of something this worker (or its previous life) already has
        if len(self.seen) == self.seen.maxlen:
            self.seen_set.discard(self.seen[0])
        self.seen.append(cid)
        self.seen_set.add(cid)
        self._guard(lambda: self.worker.on_control(msg), f"control {msg.TAG}")

    def _guard(self, fn, what: str) -> None:  # noqa: ANN001 - a callable
        try:
            self.publish(fn())
        except Exception as e:  # noqa: BLE001 - bad input must not kill the stage
            self._error(f"{what}: {type(e).__name__}: {e}")

    def run(self) -> int:
        spec = self.spec
        _lower_priority(spec.params.get("nice"), spec.name)
        if spec.params.get("cv_threads") is not None:
            _cv_threads(spec.params["cv_threads"], spec.name)
        self._open_sockets()
        ctx = WorkerContext(spec.name, dict(spec.params))
        try:
            self.worker.open(ctx)
        except Exception as e:
            permanent = cannot_start(e)
            log.error("stage %s: open failed: %s: %s%s", spec.name, type(e).__name__, e,
                      " (not retried: fix it and start again)" if permanent else "")
            self.last_error = f"{type(e).__name__}: {e}"[:500]
            self.report()  # the supervisor learns why before it sees the exit
            self.close(report_linger_ms=500)
            return EXIT_CANNOT_START if permanent else 1
        try:
            if spec.state:
                self.control_floor = int(spec.state.get("_control_floor", -1))
                self.worker.restore(spec.state)
            self.report(hello=True)
            self._loop()
            self._drain(float(spec.params.get("drain_s") or 0.0))
        finally:
            try:
                self.worker.close()
            finally:
                self.report()
                self.close()
        return 0

    def _drain(self, seconds: float) -> None:
        """Stage param ``drain_s``: on stop, process what already waits in the inputs (for at
        most ``seconds``, until they are empty) before closing. The recorder runs at a lower
        priority, so at the end of a busy session its inputs still hold the last frames; the
        other stages stop first, which leaves it the CPU to write them."""
        if seconds <= 0:
            return
        poller = zmq.Poller()
        by_sock = {i.sock: i for i in self.inlets.values()}
        for sock in by_sock:
            poller.register(sock, zmq.POLLIN)
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline:
            ready = dict(poller.poll(100))
            if not ready:
                return
            for sock, inlet in by_sock.items():
                if sock not in ready:
                    continue
                for msg in inlet.receive():
                    if isinstance(msg, DataMessage):
                        self._guard(lambda m=msg, s=inlet.name: self.worker.process(s, m),
                                    f"process {inlet.name}")

    def _loop(self) -> None:
        poller = zmq.Poller()
        by_sock = {i.sock: i for i in self.inlets.values()}
        for sock in by_sock:
            poller.register(sock, zmq.POLLIN)
        if self.control is not None:
            poller.register(self.control.sock, zmq.POLLIN)
        next_report = time.monotonic() + self.spec.report_s
        source = self.worker.SOURCE
        while not self.stop.is_set():
            if source and not self.worker.ended:
                self._guard(lambda: self.worker.produce(0.02), "produce")
                ready = dict(poller.poll(0))
            else:
                ready = dict(poller.poll(50))
            if self.control is not None and self.control.sock in ready:
                for msg in self.control.receive():
                    if isinstance(msg, ControlMessage):
                        self._control(msg)
            for sock, inlet in by_sock.items():
                if sock not in ready:
                    continue
                for msg in inlet.receive():
                    if self.stop.is_set():
                        break  # stopping: the rest of a drained batch is not worth the wait
                    if not isinstance(msg, DataMessage):
                        continue
                    self.wait_ms.append(waited_ms(msg))
                    t0, c0 = time.perf_counter(), time.process_time()
                    self._guard(lambda m=msg, s=inlet.name: self.worker.process(s, m),
                                f"process {inlet.name}")
                    self.proc_ms.append((time.perf_counter() - t0) * 1e3)
                    self.cpu_ms.append((time.process_time() - c0) * 1e3)
            self._guard(self.worker.tick, "tick")
            if time.monotonic() >= next_report:
                next_report = time.monotonic() + self.spec.report_s
                self.report()


def waited_ms(msg: DataMessage, now_ns: int | None = None) -> float:
    """How long ``msg`` has waited since the stage before published it (its last stamp; its
    capture stamp when it carries none), in ms, never negative (the report's ``wait_ms``)."""
    sent = msg.stamps[-1][1] if msg.stamps else msg.capture_ns
    now = time.monotonic_ns() if now_ns is None else now_ns
    return max(0.0, (now - sent) / 1e6)


def _cv_threads(n: Any, stage: str) -> None:
    """Stage param ``cv_threads``: OpenCV's thread pool size in this process (module
    docstring; 0: every loop in the calling thread)."""
    try:
        import cv2
    except ImportError:
        log.warning("stage %s: cv_threads given but OpenCV is not installed", stage)
        return
    try:
        cv2.setNumThreads(max(int(n), 0))
    except (TypeError, ValueError) as e:
        log.warning("stage %s: cv_threads %r not applied: %s", stage, n, e)


def _lower_priority(nice: Any, stage: str) -> None:
    """Stage param ``nice`` (1-19): run this stage at a lower CPU priority, so that on a
    small machine it takes only the time the latency path leaves (the recorder: its JPEG
    encoding and disk writes must not delay the frames on their way to the skeleton).

    Every stage runs in its own session (:mod:`rt.procs`), and with the kernel's scheduler
    autogroups (``/proc/sys/kernel/sched_autogroup_enabled``, on by default in many
    distributions) a session's processes share one group whose weight comes from the
    group's own nice value, not from the processes': ``os.nice`` alone would change
    nothing against the other stages, so the stage's autogroup gets the same value."""
    if not nice:
        return
    try:
        n = int(nice)
        if not 0 < n < 20:
            raise ValueError(f"expected 1 to 19, got {n}")
        os.nice(n)
    except (ValueError, TypeError, OSError) as e:
        log.warning("stage %s: nice %r not applied: %s", stage, nice, e)
        return
    try:
        with open("/proc/self/autogroup", "w") as f:
            f.write(str(n))
    except OSError:
        pass  # no autogroups here (other kernels, other systems): os.nice is what counts


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description="Run one dancingbox stage (normally started "
                                     "by the supervisor, which writes the spec to stdin).")
    parser.add_argument("--spec", help="read the stage spec (JSON) from this file instead of "
                        "stdin: for a stage started by hand on another machine")
    args = parser.parse_args(argv)
    logging.basicConfig(level=logging.INFO, stream=sys.stderr,
                        format="%(asctime)s %(levelname)s %(name)s: %(message)s")
    try:
        text = open(args.spec).read() if args.spec else sys.stdin.read(MAX_SPEC_BYTES + 1)
        spec = StageSpec.from_json(text)
    except (OSError, ValueError, TypeError) as e:
        print(f"rt.runner: bad stage spec: {e}", file=sys.stderr)
        return 2
    watch_parent(spec.parent_pid)
    try:
        stage = StageProcess(spec)
    except (ValueError, TransportError, ImportError) as e:
        print(f"rt.runner: stage {spec.name}: {e}", file=sys.stderr)
        return 2

    def on_signal(_sig: int, _frame: object) -> None:
        stage.stop.set()

    signal.signal(signal.SIGTERM, on_signal)
    signal.signal(signal.SIGINT, on_signal)
    try:
        return stage.run()
    except TransportError as e:
        print(f"rt.runner: stage {spec.name}: {e}", file=sys.stderr)
        return 2


if __name__ == "__main__":  # pragma: no cover
    sys.exit(main())
