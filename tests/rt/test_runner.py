"""rt.runner: spec and report codecs, control de-duplication, error containment."""

from __future__ import annotations

from typing import ClassVar

import pytest

from rt.messages import Click, Reset
from rt.runner import StageProcess, StageSpec, decode_report, encode_report
from rt.worker import Input, Worker, load_worker


class Recorder(Worker):
    INPUTS: ClassVar[dict[str, Input]] = {"boxes": Input("latest")}
    OUTPUTS: ClassVar[tuple[str, ...]] = ("out",)

    def __init__(self, **params):  # noqa: ANN003
        super().__init__(**params)
        self.seen: list[int] = []

    def on_control(self, msg):  # noqa: ANN001, ANN201
        self.seen.append(msg.control_id)
        if isinstance(msg, Reset):
            raise RuntimeError("boom")
        return ()


def test_spec_round_trip_and_unknown_fields() -> None:
    spec = StageSpec(name="a", kind="box", params={"fps": 20}, inputs={"x": "ipc:///tmp/x"})
    assert StageSpec.from_json(spec.to_json()) == spec
    with pytest.raises(ValueError, match="unknown field"):
        StageSpec.from_json('{"name": "a", "kind": "b", "evil": 1}')
    with pytest.raises(ValueError, match="limit"):
        StageSpec.from_json("x" * (2 << 20))


def test_report_codec_validates() -> None:
    rep = {"t": "report", "stage": "a", "pid": 1, "counters": {"dropped": 2}, "proc_ms": [1.5],
           "snapshot": None}
    assert decode_report(encode_report(rep))["counters"] == {"dropped": 2}
    timed = {**rep, "cpu_ms": [0.5], "wait_ms": [3.0], "steps_ms": {"segment": [1.0, 2.0]}}
    assert decode_report(encode_report(timed))["steps_ms"] == {"segment": [1.0, 2.0]}
    assert decode_report(encode_report(timed))["wait_ms"] == [3.0]
    for bad in ({"t": "x"}, {**rep, "counters": {"a": "b"}}, {**rep, "proc_ms": "no"},
                {**rep, "snapshot": [1]}, {**rep, "pid": "1"}, {**rep, "cpu_ms": [-1.0]},
                {**rep, "wait_ms": [float("inf")]}, {**rep, "wait_ms": "no"},
                {**rep, "steps_ms": {"a": [float("nan")]}}, {**rep, "steps_ms": [1.0]},
                {**rep, "steps_ms": {f"s{i}": [1.0] for i in range(40)}}):
        with pytest.raises(ValueError):
            decode_report(encode_report(bad))
    with pytest.raises(ValueError, match="malformed"):
        decode_report(b"\xc1")


def test_controls_are_applied_once_and_worker_errors_are_contained() -> None:
    w = Recorder()
    stage = StageProcess(StageSpec(name="r", kind="x"), worker=w)
    try:
        stage.control_floor = 2  # ids <= 2 were applied by a previous life (snapshot)
        for cid in (1, 2, 3, 3, 4):
            stage._control(Click(control_id=cid, x=1, y=1, part=0, frame_id=0))
        stage._control(Reset(control_id=5))  # the worker raises: counted, not fatal
        assert w.seen == [3, 4, 5]
        assert stage.errors == 1 and "boom" in stage.last_error
    finally:
        stage.close()


def test_snapshots_carry_the_control_floor() -> None:
    class Snap(Recorder):
        def snapshot(self):  # noqa: ANN201
            return {"x": 1}

    stage = StageProcess(StageSpec(name="r", kind="x"), worker=Snap())
    sent: list[bytes] = []
    stage.stats = type("S", (), {"send": lambda self, data, flags=0: sent.append(data)})()
    try:
        for cid in (4, 9, 7):
            stage._control(Click(control_id=cid, x=1, y=1, part=0, frame_id=0))
        stage.report()
        assert decode_report(sent[-1])["snapshot"] == {"x": 1, "_control_floor": 9}
    finally:
        stage.stats = None
        stage.close()


def test_reports_carry_cpu_time_and_the_workers_steps() -> None:
    class Steps(Recorder):
        def take_steps(self):  # noqa: ANN201
            return {"segment": [3.0, 4.0], "fit": [1.0]}

    stage = StageProcess(StageSpec(name="r", kind="x"), worker=Steps())
    sent: list[bytes] = []
    stage.stats = type("S", (), {"send": lambda self, data, flags=0: sent.append(data)})()
    try:
        stage.cpu_ms = [2.5]
        stage.report()
        rep = decode_report(sent[-1])
        assert rep["cpu_ms"] == [2.5] and rep["steps_ms"] == {"segment": [3.0, 4.0],
                                                               "fit": [1.0]}
        assert stage.cpu_ms == []
    finally:
        stage.stats = None
        stage.close()


def test_undeclared_inputs_are_refused() -> None:
    with pytest.raises(ValueError, match="not one of"):
        StageProcess(StageSpec(name="r", kind="x", inputs={"video": "ipc:///tmp/v"}),
                     worker=Recorder())


def test_load_worker_names() -> None:
    assert load_worker("box").__name__ == "BoxWorker"
    with pytest.raises(ValueError, match="not a Worker"):
        load_worker("rt.messages:BoxFrame")


def test_the_wait_before_processing_counts_from_the_last_stamp() -> None:
    from rt.runner import waited_ms
    from tests.rt.doubles import box_frame

    m = box_frame(1, capture_ns=1_000_000_000)
    assert waited_ms(m, now_ns=1_050_000_000) == pytest.approx(50.0)  # no stamps: from capture
    stamped = m.with_stamp("capture")
    sent = stamped.stamps[-1][1]
    assert waited_ms(stamped, now_ns=sent + 7_000_000) == pytest.approx(7.0)
    assert waited_ms(stamped, now_ns=sent - 1) == 0.0  # clocks of two machines: never < 0
