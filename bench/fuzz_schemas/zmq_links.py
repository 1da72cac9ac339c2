"""The ZeroMQ entry points: multipart frames into :class:`rt.transport.Inlet` (``zmq.inlet``),
the real stage loop running the box stage (``stage.box``), the UI's ROUTER in
:class:`rt.control.ControlHub` (``zmq.control_hub``), and the small msgpack decoders behind
sockets: stage reports (``zmq.report``) and the skeleton API (``zmq.api``).

Named ``zmq_links`` so that it never shadows pyzmq.
"""

from __future__ import annotations

import dataclasses
import math
import shutil
import tempfile
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
from hypothesis import strategies as st

from bench.fuzz_schemas.common import (
    ACCEPTED,
    BYTE_OPS,
    DECLARED_HUGE,
    REJECTED,
    Crash,
    Schema,
    add_field,
    deep,
    mutate,
    short,
    values,
)
from bench.fuzz_schemas.messages import MessageCase, check_message, message_cases
from bench.fuzz_schemas.valid import boxes, ns, skeletons
from rt import messages as m
from rt.messages import MessageError, decode, encode


def _wait(cond: Callable[[], bool], what: str, timeout_s: float = 5.0) -> None:
    deadline = time.monotonic() + timeout_s
    while not cond():
        if time.monotonic() > deadline:
            raise Crash(f"hang: {what} within {timeout_s:g} s")
        time.sleep(0.0002)


def _try_decode(parts: tuple[bytes, ...] | list) -> m.Message | MessageError:
    try:
        return decode(list(parts))
    except MessageError as e:
        return e


class InletSchema(Schema):
    """Multipart frames over real ZeroMQ sockets into :class:`rt.transport.Inlet`."""

    name = "zmq.inlet"
    what = "rt.transport.Inlet.receive on multipart ZeroMQ frames (latest and all)"

    def open(self) -> None:
        import zmq

        from rt.transport import Inlet, open_socket

        self.ctx = zmq.Context()
        self.push: dict[str, Any] = {}
        self.inlets: dict[str, Inlet] = {}
        for policy in ("latest", "all"):
            ep = f"inproc://fuzz-inlet-{policy}"
            self.push[policy] = self.ctx.socket(zmq.PUSH)
            self.push[policy].bind(ep)
            self.inlets[policy] = Inlet(f"fuzz-{policy}", open_socket(
                self.ctx, zmq.PULL, ep, bind=False, hwm=1000), policy)

    def close(self) -> None:
        self.ctx.destroy(linger=0)

    def strategy(self) -> st.SearchStrategy:
        return st.tuples(st.sampled_from(["latest", "all"]),
                         st.lists(message_cases(single=False), min_size=1, max_size=4))

    def check(self, case: tuple[str, list[MessageCase]]) -> str:
        policy, items = case
        inlet = self.inlets[policy]
        base = inlet.received + inlet.dropped + inlet.rejected
        rejected0 = inlet.rejected
        for item in items:
            self.push[policy].send_multipart(list(item.parts))
        got: list[m.Message] = []

        def done() -> bool:
            got.extend(inlet.receive())
            return inlet.received + inlet.dropped + inlet.rejected - base >= len(items)

        _wait(done, "the inlet did not account for every message sent")
        want = [_try_decode(i.parts) for i in items]
        ok = [w for w in want if not isinstance(w, MessageError)]
        if inlet.received + inlet.dropped + inlet.rejected - base != len(items):
            raise Crash("received + dropped + rejected does not match the messages sent")
        if policy == "all":
            if got != ok or inlet.rejected - rejected0 != len(want) - len(ok):
                raise Crash("the inlet delivered or rejected other messages than decode")
        else:
            it = iter(ok)  # newest-wins: what came is a subsequence ending at the newest good
            if not all(any(g == w for w in it) for g in got) or (ok and got[-1:] != ok[-1:]):
                raise Crash("a latest inlet did not deliver the newest decodable message")
        if inlet.rejected > rejected0 and not inlet.last_error:
            raise Crash("rejected without a reason in last_error")
        for msg in got:
            check_message(msg)
        return ACCEPTED if got else REJECTED


class StageSchema(Schema):
    """The real stage loop (:class:`rt.runner.StageProcess`, a thread here) running the box
    stage; valid BoxFrames with absurd content, other messages and garbage arrive over ipc
    ZeroMQ on its input and control sockets. Every case starts with a Reset (isolation)."""

    name = "stage.box"
    what = "rt.runner stage loop + BoxWorker on absurd BoxFrames, garbage, control messages"

    def open(self) -> None:
        import zmq

        from rt.runner import StageProcess, StageSpec

        self.dir = Path(tempfile.mkdtemp(prefix="dbxf-"))
        ep = {s: f"ipc://{self.dir}/{s}.sock" for s in ("in", "out", "ctl")}
        self.ctx = zmq.Context()
        self.data = self.ctx.socket(zmq.PUB)
        self.data.bind(ep["in"])
        self.ctl = self.ctx.socket(zmq.PUB)
        self.ctl.bind(ep["ctl"])
        self.out = self.ctx.socket(zmq.SUB)
        self.out.setsockopt(zmq.SUBSCRIBE, b"")
        self.out.connect(ep["out"])
        spec = StageSpec(name="box", kind="box", params={"fps": 20.0},
                         inputs={"boxes_cam": ep["in"]}, outputs={"boxes": ep["out"]},
                         control=ep["ctl"], report_s=3600.0, hwm=1000)
        self.stage = StageProcess(spec)
        self.error_texts: list[str] = []  # every worker error the loop counts, in order
        count_error = self.stage._error
        self.stage._error = lambda text: (self.error_texts.append(text), count_error(text))
        self.thread = threading.Thread(target=self.stage.run, name="fuzz-stage", daemon=True)
        self.thread.start()
        self.cid = 0
        self.outputs = 0
        probe = m.Reset(control_id=0)
        _wait(lambda: self.stage.control is not None and "boxes_cam" in self.stage.inlets,
              "the stage opened its sockets")
        inlet = self.stage.inlets["boxes_cam"]

        def joined() -> bool:  # PUB/SUB: resend until the subscriptions have arrived
            self.ctl.send_multipart(encode(dataclasses.replace(probe, control_id=self._cid())))
            self.data.send_multipart(encode(m.BoxFrame(
                frame_id=0, capture_ns=1, corners=np.zeros((0, 8, 3), np.float32),
                part_ids=np.zeros(0, np.uint8), valid=np.zeros(0, bool),
                confidence=np.zeros(0, np.float32))))
            time.sleep(0.01)
            return inlet.received > 0 and self.stage.control.received > 0 and self._drain()

        _wait(joined, "the stage's sockets joined", 10.0)

    def _cid(self) -> int:
        self.cid += 1
        return self.cid

    def _drain(self) -> int:
        import zmq

        n = 0
        while True:
            try:
                parts = self.out.recv_multipart(zmq.NOBLOCK)
            except zmq.Again:
                self.outputs += n
                return n
            msg = decode(parts)  # the stage's own encoding: must decode
            if not isinstance(msg, m.BoxFrame):
                raise Crash(f"the box stage published a {msg.TAG}")
            n += 1

    def close(self) -> None:
        self.stage.stop.set()
        self.thread.join(5.0)
        self.ctx.destroy(linger=0)
        shutil.rmtree(self.dir, ignore_errors=True)

    def strategy(self) -> st.SearchStrategy:
        grid = st.integers(0, 40).map(lambda k: 10**12 + k * 16_666_667)  # 60 fps steps
        item = st.one_of(
            st.tuples(st.just("data"), boxes(capture_ns=grid | ns).map(
                lambda b: tuple(bytes(p) for p in encode(b)))),
            st.tuples(st.just("data"), message_cases(single=False).map(lambda c: c.parts)),
            st.tuples(st.just("control"), message_cases(
                ("click", "text", "reset", "keyframe", "rec_start", "rec_stop"),
                single=False).map(lambda c: c.parts)),
        )
        return st.lists(item, min_size=1, max_size=6)

    def check(self, case: list[tuple[str, tuple[bytes, ...]]]) -> str:
        stage = self.stage
        inlet, ctl = stage.inlets["boxes_cam"], stage.control
        assert ctl is not None
        reset = self._cid()
        self.ctl.send_multipart(encode(m.Reset(control_id=reset)))
        _wait(lambda: reset in stage.seen_set, "the stage applied a Reset")
        seen = (inlet.received + inlet.rejected, ctl.received + ctl.rejected)
        refused0 = inlet.rejected + ctl.rejected
        procs = len(stage.proc_ms)
        sent = {"data": 0, "control": 0}
        processed = 0
        for kind, parts in case:
            msg = _try_decode(parts)
            if kind == "control" and isinstance(msg, m.ControlMessage):
                parts = encode(dataclasses.replace(msg, control_id=self._cid()))  # fresh id
            (self.data if kind == "data" else self.ctl).send_multipart(list(parts))
            sent[kind] += 1
            processed += kind == "data" and isinstance(msg, m.DataMessage)
        _wait(lambda: (inlet.received + inlet.rejected - seen[0] >= sent["data"]
                       and ctl.received + ctl.rejected - seen[1] >= sent["control"]
                       and len(stage.proc_ms) - procs >= processed),
              "the stage received and processed every message")
        if not self.thread.is_alive():
            raise Crash(f"the stage loop stopped ({stage.last_error})")
        errors, self.error_texts[:] = list(self.error_texts), []
        if errors:
            # The one clean worker refusal: an input already at MAX_STAMPS cannot take the
            # stage's stamp (a forwarding loop); anything else is a bug in the stage.
            bugs = [e for e in errors if "MessageError" not in e or ".stamps: has" not in e]
            if bugs:
                raise Crash(f"the stage counted a worker error: {bugs[0]}")
            return REJECTED
        self._drain()
        refused = inlet.rejected + ctl.rejected - refused0
        return ACCEPTED if processed or not refused else REJECTED


class ControlHubSchema(Schema):
    """Raw frames from a DEALER into :class:`rt.control.ControlHub`'s ROUTER (the UI
    endpoint); every request must get ``ok N`` or ``error: reason``."""

    name = "zmq.control_hub"
    what = "rt.control.ControlHub ROUTER: control requests with odd envelopes and parts"

    def open(self) -> None:
        import zmq

        from rt.control import ControlHub

        self.ctx = zmq.Context()
        self.hub = ControlHub(self.ctx, "inproc://fuzz-control-in", "inproc://fuzz-control")
        self.client = self.ctx.socket(zmq.DEALER)
        self.client.connect("inproc://fuzz-control-in")

    def close(self) -> None:
        self.ctx.destroy(linger=0)

    def strategy(self) -> st.SearchStrategy:
        return st.tuples(st.sampled_from(["delimiter", "none", "double"]),
                         message_cases(single=False))

    def check(self, case: tuple[str, MessageCase]) -> str:
        import zmq

        envelope, item = case
        parts = list(item.parts)
        head = {"delimiter": [b""], "none": [], "double": [b"", b""]}[envelope]
        if not head and not parts[0]:
            parts = parts[1:] or [b"x"]  # an empty first part would be taken as the delimiter
        accepted0, rejected0 = len(self.hub.accepted), self.hub.rejected
        self.client.send_multipart(head + parts)
        reply: list[bytes] = []

        def answered() -> bool:
            self.hub.poll_in()
            try:
                reply.extend(self.client.recv_multipart(zmq.NOBLOCK))
            except zmq.Again:
                return False
            return True

        _wait(answered, "the control hub replied")
        text = reply[-1].decode("utf-8", "replace")
        if text.startswith("ok "):
            if len(self.hub.accepted) != accepted0 + 1 or text != (
                    f"ok {self.hub.accepted[-1].control_id}"):
                raise Crash(f"reply {text!r} without the message in the hub's log")
            check_message(self.hub.accepted[-1])
            return ACCEPTED
        if text.startswith("error: ") and self.hub.rejected == rejected0 + 1:
            return REJECTED
        raise Crash(f"the control hub replied {short(text)}")


# ===================================================================== small decoders


def _report_dicts() -> st.SearchStrategy:
    return st.fixed_dictionaries(
        {"t": st.just("report"), "stage": st.text(max_size=10), "pid": st.integers(0, 2**31),
         "hello": st.booleans(),
         "counters": st.dictionaries(st.text(max_size=8), st.integers(0, 2**63), max_size=6),
         "proc_ms": st.lists(st.floats(0, 1e4), max_size=8),
         "snapshot": st.none() | st.dictionaries(st.text(max_size=6), values(False), max_size=3),
         "error": st.text(max_size=20)})


@st.composite
def mangled_msgpack(draw: st.DrawFn, valid: st.SearchStrategy) -> bytes:
    """msgpack of a valid map, then edited, byte-mangled, nested, declared huge, or random."""
    obj = draw(valid)
    how = draw(st.sampled_from(["valid", "fields", "bytes", "nest", "declared", "random"]))
    if how == "fields":
        for _ in range(draw(st.integers(1, 3))):
            key = draw(st.sampled_from(sorted(obj) + ["zz"]))
            obj[key] = draw(values())
    data = msgpack.packb(obj, use_bin_type=True)
    if how == "bytes":
        data = mutate(data, draw(st.lists(BYTE_OPS, min_size=1, max_size=4)))
    elif how == "nest":
        data = add_field(data, "zz", deep(draw(st.sampled_from([100, 512, 2000]))))
    elif how == "declared":
        data = add_field(data, "zz", draw(st.sampled_from(DECLARED_HUGE)))
    elif how == "random":
        data = draw(st.binary(max_size=64))
    return data


class ReportSchema(Schema):
    name = "zmq.report"
    what = "rt.runner.decode_report: stage reports on the supervisor's stats socket"

    def strategy(self) -> st.SearchStrategy:
        from rt.runner import MAX_REPORT_BYTES

        big = st.just(msgpack.packb({"t": "report", "stage": "s", "pid": 1,
                                     "error": "e" * (MAX_REPORT_BYTES - 40)}))
        return mangled_msgpack(_report_dicts()) | big

    def check(self, data: bytes) -> str:
        from rt.runner import MAX_REPORT_BYTES, decode_report, encode_report

        try:
            rep = decode_report(data)
        except ValueError:
            return REJECTED
        if len(data) > MAX_REPORT_BYTES:
            raise Crash(f"a {len(data)}-byte report was accepted")
        if not all(math.isfinite(v) and v >= 0 for v in rep.get("proc_ms", [])):
            raise Crash(f"proc_ms {rep['proc_ms']} accepted")
        if encode_report(decode_report(encode_report(rep))) != encode_report(rep):  # NaN-safe
            raise Crash("a report does not survive re-encoding")
        return ACCEPTED


class ApiSchema(Schema):
    name = "zmq.api"
    what = "rt.publishers.zmq_api.decode_api: the skeleton API a client reads"

    def strategy(self) -> st.SearchStrategy:
        from rt.publishers.zmq_api import MAX_API_BYTES, TOPIC, skeleton_to_api

        valid = skeletons().map(lambda f: skeleton_to_api(f, 0))
        big = st.just(msgpack.packb({"v": 1, "pad": "p" * MAX_API_BYTES}))
        body = mangled_msgpack(valid) | big
        return st.tuples(st.sampled_from([TOPIC, b"", b"skeletonx"]) | st.binary(max_size=9),
                         body).map(list)

    def check(self, frames: list[bytes]) -> str:
        from rt.publishers.zmq_api import API_VERSION, MAX_API_BYTES, decode_api

        try:
            body = decode_api(frames)
        except ValueError:
            return REJECTED
        if not isinstance(body, dict) or body.get("v") != API_VERSION or len(
                frames[1]) > MAX_API_BYTES:
            raise Crash(f"accepted {short(body)}")
        return ACCEPTED
