"""The quick fuzz profile (every schema of bench.fuzz_schemas, a small budget, zero crashes),
a real stage process fed garbage over ZeroMQ, the size limit of every decoder at its edge, and
the inputs the long profile found crashing, pinned."""

from __future__ import annotations

import asyncio
import json
import math
import os
import signal
import struct
import subprocess
import sys
import threading
import time
import zlib
from pathlib import Path
from typing import Any

import msgpack
import numpy as np
import pytest
import zmq
from hypothesis import strategies as st

from bench import fuzz_schemas as fz
from rt import messages as m
from rt.messages import MessageError, decode, decode_single, encode
from tests.rt.doubles import box_frame

#: Cases per schema in the quick profile (the long one is `dancingbox bench fuzz`, 10,000).
QUICK = 100
#: Schemas whose cases cost more (a stage or HTTP round trip, a WebRTC answer, a VMC
#: timeline, megabyte-sized limit cases).
QUICK_SLOW = {"stage.box": 50, "http.control": 50, "http.websocket": 50, "http.offer": 50,
              "vmc.sender": 50, "recording.segment": 60, "msgpack.limits": 40}


@pytest.mark.parametrize("name", list(fz.SCHEMAS))
def test_quick_fuzz_profile_finds_no_crash(name: str) -> None:
    res = fz.fuzz(fz.SCHEMAS[name](), QUICK_SLOW.get(name, QUICK))
    assert res.cases > 0
    assert res.crashes == 0, (res.minimal or res.examples[0])
    assert res.accepted + res.rejected == res.cases


class _Picky(fz.Schema):
    """Crashes on integers over 100 (exercises the runner, not the project)."""

    name = "test.picky"

    def strategy(self) -> st.SearchStrategy:
        return st.integers(0, 1000)

    def check(self, case: int) -> str:
        if case > 100:
            raise ValueError(f"{case} is too big")
        return fz.ACCEPTED if case % 2 else fz.REJECTED


def test_the_runner_counts_every_outcome_and_shrinks_a_crash() -> None:
    res = fz.fuzz(_Picky(), 200)
    assert res.cases == res.accepted + res.rejected + res.crashes > 0
    assert res.crashes and "too big" in res.examples[0]["error"]
    assert res.minimal is not None and res.minimal["input"] == "101"  # shrunk to the edge
    assert res.minimal["error"].startswith("ValueError: 101 is too big")


def test_a_hang_is_a_crash() -> None:
    class Sleepy(_Picky):
        def check(self, case: int) -> str:
            time.sleep(5)
            return fz.ACCEPTED

    outcome, detail, ms = fz.run_case(Sleepy(), 1, hang_s=0.2)
    assert outcome == fz.CRASH and "hang" in detail and ms < 2000


# ------------------------------------------------------------------ a real stage process


def test_a_stage_process_fed_garbage_keeps_running_counts_and_logs_it(run_dir: Path,
                                                                       tmp_path: Path) -> None:
    """The real box stage (python -m rt.runner, as the supervisor starts it) gets undecodable
    messages on its input: it keeps publishing, reports them as rejected and logs why."""
    from rt.runner import StageSpec, decode_report

    ep = {s: f"ipc://{run_dir}/{s}.sock" for s in ("in", "out", "stats")}
    ctx = zmq.Context()
    pub, sub, stats = ctx.socket(zmq.PUB), ctx.socket(zmq.SUB), ctx.socket(zmq.PULL)
    pub.bind(ep["in"])
    stats.bind(ep["stats"])
    sub.setsockopt(zmq.SUBSCRIBE, b"")
    sub.connect(ep["out"])
    spec = StageSpec(name="box", kind="box", inputs={"boxes_cam": ep["in"]},
                     outputs={"boxes": ep["out"]}, stats=ep["stats"], report_s=0.1,
                     parent_pid=os.getpid())
    log = (tmp_path / "stage.log").open("w")
    proc = subprocess.Popen([sys.executable, "-m", "rt.runner"], stdin=subprocess.PIPE,
                            stderr=log, text=True)
    proc.stdin.write(spec.to_json())
    proc.stdin.close()
    garbage = [[b"\xc1"], [b"\x80"], [b"not msgpack", b"x", b"y"],
               [msgpack.packb({"v": 1, "t": "boxes", "frame_id": -1})], [b"a", b"b", b"c", b"d"]]

    def report() -> dict[str, Any]:
        return decode_report(stats.recv()) if stats.poll(3000) else {}

    def outputs() -> int:
        n = 0
        while sub.poll(0):
            assert isinstance(decode(sub.recv_multipart()), m.BoxFrame)
            n += 1
        return n

    try:
        assert report().get("hello")
        deadline, out, t = time.monotonic() + 15, 0, 0
        while out == 0:  # PUB/SUB: until the subscriptions are through
            assert time.monotonic() < deadline, "the stage never published"
            t += 1
            pub.send_multipart(encode(box_frame(t, capture_ns=t * 10**9)))
            time.sleep(0.05)
            out += outputs()
        for parts in garbage * 4:
            pub.send_multipart(parts)
        for _ in range(3):
            t += 1
            pub.send_multipart(encode(box_frame(t, capture_ns=t * 10**9)))
        deadline, rep = time.monotonic() + 10, {}
        while rep.get("counters", {}).get("rejected", 0) < len(garbage) * 4:
            assert time.monotonic() < deadline, f"rejects never reported: {rep}"
            rep = report()
        time.sleep(0.3)
        assert outputs() >= 1 and proc.poll() is None  # still running, still publishing
        assert rep["counters"]["errors"] == 0
    finally:
        proc.send_signal(signal.SIGTERM)
        proc.wait(timeout=10)
        log.close()
        ctx.destroy(linger=0)
    err = (tmp_path / "stage.log").read_text()
    assert proc.returncode == 0, err
    assert "input boxes_cam: rejected message #1 (header: malformed msgpack" in err
    assert "rejected message #2 (" in err and "rejected message #6 (" not in err  # rate-limited


# ------------------------------------------------------------------ size limits, at the edge


def _sized(base: dict, n: int, key: str = "pad", fill: bytes | str = b"\0") -> bytes:
    """msgpack of ``base`` plus ``key`` padded with ``fill`` to exactly ``n`` bytes."""
    empty = len(msgpack.packb({**base, key: fill[:0]}, use_bin_type=True))
    for k in range(n - empty, n - empty - 6, -1):  # the length prefix grows with the pad
        data = msgpack.packb({**base, key: fill * k}, use_bin_type=True)
        if len(data) == n:
            return data
    raise AssertionError(n)


def _header_of_size(n: int) -> bytes:
    """A text message's header plus a padding bin: exactly n bytes."""
    return _sized({"v": 1, "t": "text", "control_id": 1, "sent_ns": 1, "text": ""}, n)


def test_message_part_sizes_at_the_limits() -> None:
    with pytest.raises(MessageError, match="unexpected field"):  # at the limit: read, then
        decode([_header_of_size(m.MAX_HEADER_BYTES)])  # refused for its content
    with pytest.raises(MessageError, match=f"is {m.MAX_HEADER_BYTES + 1} bytes; the limit is "
                       f"{m.MAX_HEADER_BYTES}"):
        decode([_header_of_size(m.MAX_HEADER_BYTES + 1)])
    over = memoryview(bytearray(m.MAX_SINGLE_BYTES + 1))
    with pytest.raises(MessageError, match=f"the limit is {m.MAX_SINGLE_BYTES}"):
        decode_single(over)
    parts = [bytes(p) for p in encode(box_frame(1))]
    with pytest.raises(MessageError, match=f"expected 1 to {m.MAX_PARTS} parts, got 4"):
        decode(parts + [b""] * (m.MAX_PARTS + 1 - len(parts)))


@pytest.mark.parametrize(("key", "value", "limit"), [
    ("stamps", list(range(m._MAX_ARRAY_LEN + 1)), f"max_array_len({m._MAX_ARRAY_LEN})"),
    ("text", "s" * (m._MAX_STR_BYTES + 1), f"max_str_len({m._MAX_STR_BYTES})"),
    ("pad", {f"k{i}": i for i in range(m._MAX_MAP_LEN + 1)}, f"max_map_len({m._MAX_MAP_LEN})"),
])
def test_msgpack_containers_just_over_the_limits(key: str, value: object, limit: str) -> None:
    base = {"v": 1, "t": "text", "control_id": 1, "sent_ns": 1, "text": ""}
    at = value[:-1] if not isinstance(value, dict) else dict(list(value.items())[:-1])
    with pytest.raises(MessageError) as exc:  # at the limit msgpack reads it; the field
        decode([msgpack.packb({**base, key: at})])  # validators refuse it
    assert "malformed msgpack" not in str(exc.value)
    with pytest.raises(MessageError, match=limit.replace("(", r"\(").replace(")", r"\)")):
        decode([msgpack.packb({**base, key: value})])


def test_msgpack_nesting_just_over_the_limit() -> None:
    """msgpack's own bound (the C unpacker's stack of 1024 containers) is the nesting limit."""
    header = msgpack.packb({"v": 1, "t": "reset", "control_id": 1, "sent_ns": 1})
    with pytest.raises(MessageError, match="unexpected field"):
        decode([fz.add_field(header, "zz", fz.deep(1023))])
    with pytest.raises(MessageError, match="malformed msgpack .StackError"):
        decode([fz.add_field(header, "zz", fz.deep(1024))])


def test_stamps_just_over_the_limit() -> None:
    ok = box_frame(1)
    stamps = tuple((f"s{i}", i) for i in range(m.MAX_STAMPS))
    m.BoxFrame(**{**_fields(ok), "stamps": stamps})
    with pytest.raises(MessageError, match=f"has {m.MAX_STAMPS + 1} stamps; the limit is "
                       f"{m.MAX_STAMPS}"):
        m.BoxFrame(**{**_fields(ok), "stamps": (*stamps, ("x", 1))})


def _fields(msg: Any) -> dict[str, Any]:
    import dataclasses

    return {f.name: getattr(msg, f.name) for f in dataclasses.fields(msg)}


def test_control_json_size_counts_bytes_not_characters() -> None:
    from rt.web.protocol import MAX_REQUEST_BYTES, RequestError, parse_json

    def body(n_bytes: int, fill: str) -> str:
        head = '{"type": "reset", "pad": "'
        n = (n_bytes - len(head) - 2) // len(fill.encode())
        return head + fill * n + '"}'

    assert parse_json(body(MAX_REQUEST_BYTES, "p"))["type"] == "reset"
    for data in (body(MAX_REQUEST_BYTES + 1, "p"), body(MAX_REQUEST_BYTES + 1, "p").encode()):
        with pytest.raises(RequestError, match=f"the limit is {MAX_REQUEST_BYTES}"):
            parse_json(data)
    wide = body(MAX_REQUEST_BYTES + 2, "é")  # 2 bytes a character: under the limit in chars
    assert len(wide) < MAX_REQUEST_BYTES < len(wide.encode())
    with pytest.raises(RequestError, match=f"is {len(wide.encode())} bytes; the limit is"):
        parse_json(wide)


@pytest.fixture(scope="module")
def web() -> Any:
    w = fz._Web()
    yield w
    w.close()


def test_http_bodies_at_the_limit(web: Any) -> None:
    from rt.web.protocol import MAX_REQUEST_BYTES

    pad = MAX_REQUEST_BYTES - len(b'{"type": "reset", "pad": ""}')
    at = b'{"type": "reset", "pad": "' + b"p" * pad + b'"}'
    status, body = web.call(web.post("/api/control", at, "header"))
    assert status == 200 and body["ok"], body
    status, body = web.call(web.post("/api/control", at + b" ", "header"))
    assert status == 413 and f"{MAX_REQUEST_BYTES}-byte limit" in body["error"]
    status, body = web.call(web.post("/offer", at + b" ", "header"))
    assert status == 413


def test_websocket_messages_at_the_limit(web: Any) -> None:
    """Regression: aiohttp refuses a message of exactly max_msg_size bytes, so a request the
    size MAX_REQUEST_BYTES (which parse_json takes) closed the WebSocket with 1009."""
    from aiohttp import WSCloseCode, WSMsgType

    from rt.web.protocol import MAX_REQUEST_BYTES

    async def send(text: str) -> tuple[Any, Any]:
        ws = await web.client.ws_connect("/ws", headers={"X-Dancingbox-Token": fz.TOKEN})
        try:
            assert (await ws.receive_json(timeout=5))["type"] == "hello"
            await ws.send_str(text)
            while True:
                msg = await ws.receive(timeout=5)
                if msg.type != WSMsgType.TEXT:
                    return msg.type, msg.data
                if json.loads(msg.data)["type"] == "reply":
                    return "reply", json.loads(msg.data)
        finally:
            await ws.close()

    pad = MAX_REQUEST_BYTES - len('{"type": "reset", "pad": ""}')
    at = '{"type": "reset", "pad": "' + "p" * pad + '"}'
    kind, reply = web.call(send(at))
    assert kind == "reply" and reply["ok"], reply
    kind, code = web.call(send(at + " "))
    assert kind == WSMsgType.CLOSE and code == WSCloseCode.MESSAGE_TOO_BIG


def test_offer_sdp_just_over_the_limit() -> None:
    from rt.web.camera import CameraRelay
    from rt.web.protocol import MAX_REQUEST_BYTES, RequestError

    async def go() -> None:
        relay = CameraRelay("inproc://fuzz-offer-limit", ctx=zmq.Context.instance())
        try:
            sdp = "v=0\r\n" + "x" * (MAX_REQUEST_BYTES - 4)
            with pytest.raises(RequestError, match=f"sdp: {MAX_REQUEST_BYTES + 1} characters; "
                               f"the limit is {MAX_REQUEST_BYTES}"):
                await relay.offer({"sdp": sdp, "type": "offer"})
            assert not relay.pcs
        finally:
            await relay.close()

    asyncio.run(go())


def test_a_new_offer_does_not_stall_the_event_loop(web: Any) -> None:
    """Regression: the track callback joined the previous relay threads on the event loop;
    those threads wait for that loop, so every accepted offer stalled the server ~0.4 s."""
    relay = web.relay
    where: list[bool] = []
    done = threading.Event()
    real = relay.attach

    def attach(track: Any, loop: Any) -> None:
        try:
            asyncio.get_running_loop()
            where.append(True)  # on the loop: the bug
        except RuntimeError:
            where.append(False)
        real(track, loop)
        done.set()

    relay.attach = attach
    try:
        body = json.dumps({"sdp": fz.SDP_OFFER, "type": "offer"}).encode()
        status, answer = web.call(web.post("/offer", body, "header"))
        assert status == 200 and answer["type"] == "answer"
        assert done.wait(5) and where == [False]
    finally:
        relay.attach = real


def _jpeg(w: int = 16, h: int = 8) -> bytes:
    import cv2

    return cv2.imencode(".jpg", np.full((h, w, 3), 90, np.uint8))[1].tobytes()


def _segment(tmp_path: Path, *records: list) -> Path:
    from rt.recording import HEADER, MAGIC

    blob = bytearray(MAGIC)
    for rec in records:
        payload = msgpack.packb(rec, use_bin_type=True)
        blob += HEADER.pack(len(payload), zlib.crc32(payload)) + payload
    path = tmp_path / "segment-000001.dbrec"
    path.write_bytes(blob)
    return path


def _frame_record(**over: Any) -> list:
    rec = {"frame_id": 1, "capture_ns": 5, "stamps": [["capture", 6]], "gray": False,
           "jpeg": _jpeg(), "depth_png": None, **over}
    return ["video", "jpeg", 7, rec]


def _read(path: Path) -> tuple[list, Any]:
    from rt.recording import ReadReport, read_segment

    report = ReadReport()
    return list(read_segment(path, report)), report


def _sof_patched(jpeg: bytes, w: int, h: int) -> bytes:
    i = jpeg.index(b"\xff\xc0") + 5
    return jpeg[:i] + struct.pack(">HH", h, w) + jpeg[i + 4:]


def test_recording_images_at_the_size_limit(tmp_path: Path, monkeypatch) -> None:
    """Image headers are checked before decoding: a JPEG or PNG claiming more than
    MAX_WIDTH x MAX_HEIGHT is skipped with the limit named, and never reaches cv2.imdecode."""
    import cv2

    big = cv2.imencode(".jpg", np.zeros((8, m.MAX_WIDTH, 3), np.uint8))[1].tobytes()
    got, report = _read(_segment(tmp_path, _frame_record(jpeg=big)))
    assert got[0].message.width == m.MAX_WIDTH and not report.skipped
    png = cv2.imencode(".png", np.zeros((8, 16), np.uint16))[1].tobytes()
    over_png = png[:16] + struct.pack(">I", m.MAX_WIDTH + 1) + png[20:]
    decoded: list[int] = []
    real = cv2.imdecode
    monkeypatch.setattr(cv2, "imdecode", lambda *a: decoded.append(1) or real(*a))
    for rec in (_frame_record(jpeg=_sof_patched(_jpeg(), m.MAX_WIDTH + 1, 8)),
                _frame_record(jpeg=_sof_patched(_jpeg(), 16, m.MAX_HEIGHT + 1)),
                _frame_record(depth_png=over_png)):
        decoded.clear()
        got, report = _read(_segment(tmp_path, rec))
        assert got == [] and report.skipped == 1
        assert f"the limit is {m.MAX_WIDTH}x{m.MAX_HEIGHT}" in report.skip_reasons[0]
        assert len(decoded) <= 1  # the depth case decodes the (valid) JPEG, not the PNG


def test_recording_stream_names_just_over_the_limit(tmp_path: Path) -> None:
    from rt.recording import MAX_STREAM_CHARS

    reset = m.encode_single(m.Reset(control_id=1))
    got, report = _read(_segment(tmp_path, ["s" * MAX_STREAM_CHARS, "msg", 1, reset],
                                 ["s" * (MAX_STREAM_CHARS + 1), "msg", 1, reset]))
    assert len(got) == 1 and report.skipped == 1
    assert f"the limit is {MAX_STREAM_CHARS}" in report.skip_reasons[0]


def test_osc_messages_just_over_the_limit() -> None:
    from rt.publishers.osc import MAX_MESSAGE_BYTES, OscError, encode_message

    def msg(n: int) -> bytes:  # "/a\0\0" + ",s\0\0" + the padded string: n bytes in all
        return encode_message("/a", ["s" * (n - 8 - 4)])

    assert len(msg(MAX_MESSAGE_BYTES - 1)) <= MAX_MESSAGE_BYTES
    with pytest.raises(OscError, match=f"the limit is {MAX_MESSAGE_BYTES}"):
        msg(MAX_MESSAGE_BYTES + 4)
    with pytest.raises(OscError, match=f"over the {MAX_MESSAGE_BYTES}-byte limit"):
        encode_message("/a", ["s" * (MAX_MESSAGE_BYTES + 1)])  # refused before encoding


def test_api_and_report_bodies_just_over_the_limit() -> None:
    from rt.publishers.zmq_api import MAX_API_BYTES, TOPIC, decode_api
    from rt.runner import MAX_REPORT_BYTES, decode_report

    api = {"v": 1, "type": "skeleton"}
    assert decode_api([TOPIC, _sized(api, MAX_API_BYTES, fill="p")])["v"] == 1
    with pytest.raises(ValueError, match=f"the limit is {MAX_API_BYTES}"):
        decode_api([TOPIC, _sized(api, MAX_API_BYTES + 1, fill="p")])
    # strings are at most 64 KiB in a report: fill the snapshot, then pad the error text
    rep = {"t": "report", "stage": "s", "pid": 1,
           "snapshot": {k: "x" * 60000 for k in "abcd"}}
    assert decode_report(_sized(rep, MAX_REPORT_BYTES, "error", "e"))["stage"] == "s"
    with pytest.raises(ValueError, match=f"the limit is {MAX_REPORT_BYTES}"):
        decode_report(_sized(rep, MAX_REPORT_BYTES + 1, "error", "e"))


# ------------------------------------------------------------------ pinned crashes


def test_deeply_nested_json_is_a_request_error() -> None:
    """Regression: parse_json let RecursionError escape (the WebSocket handler only catches
    RequestError, so the connection died with a 500 in the log)."""
    from rt.web.protocol import RequestError, parse_json

    for data in ("[" * 30000, '{"a":' * 10000 + "1" + "}" * 10000):
        with pytest.raises(RequestError, match="nested too deeply"):
            parse_json(data)


def test_a_huge_integer_coordinate_is_a_request_error() -> None:
    """Regression: a JSON integer beyond float range (1e400 written out) made np.isfinite
    raise TypeError inside parse_control."""
    from rt.web.protocol import RequestError, parse_control, parse_json

    body = parse_json('{"type": "prompt", "frame_id": 0, "points": [{"part": 0, "x": 1'
                      + "0" * 400 + ', "y": 1}]}')
    with pytest.raises(RequestError, match=r"points\[0\].x: expected a finite number"):
        parse_control(body, lambda _fid: (640, 480))


@pytest.mark.parametrize(("record", "why"), [
    (["video", "msg", math.inf, m.encode_single(m.Reset(control_id=1))], "record.recv_ns"),
    (["video", "msg", -5, m.encode_single(m.Reset(control_id=1))], "record.recv_ns"),
    (["video", "msg", 1, "not bytes"], "record.data"),
    (["video", "odd", 1, b""], "record.kind"),
    ({"a": 1, "b": 2, "c": 3, "d": 4}, "expected [stream, kind, recv_ns, data]"),
    (_frame_record(jpeg=b""), "not a JPEG"),
    (_frame_record(jpeg=_jpeg()[:40]), "video.pixels"),
    (_frame_record(jpeg=_sof_patched(_jpeg(), 30000, 30000)), "30000x30000"),
    (_frame_record(gray=[1]), "video.gray"),
    (_frame_record(stamps="ab"), "video.stamps"),
    (["video", "jpeg", 1, [1, 2]], "expected a map"),
])
def test_bad_records_are_skipped_with_their_reason(tmp_path: Path, record: Any,
                                                   why: str) -> None:
    """Regression: recv_ns inf raised OverflowError out of the reader, an empty JPEG raised
    cv2.error, and a 30000x30000 JPEG header made cv2 allocate 2.7 GB."""
    reset = ["video", "msg", 2, m.encode_single(m.Reset(control_id=9))]
    got, report = _read(_segment(tmp_path, record, reset))
    assert [r.message.control_id for r in got] == [9]  # the good record after it is read
    assert report.skipped == 1 and why in report.skip_reasons[0], report.skip_reasons


LONE_SURROGATE = '{"type": "text", "text": "a\\ud882b"}'  # valid JSON, not valid Unicode


def test_a_lone_surrogate_is_refused_by_every_string_field() -> None:
    """Regression: JSON may escape a lone surrogate; the validators took it and msgpack then
    failed to encode it (UnicodeEncodeError: HTTP 500, a broken WebSocket)."""
    from rt.web.protocol import RequestError, parse_control, parse_json

    with pytest.raises(RequestError, match="text.text: is not valid Unicode"):
        parse_control(parse_json(LONE_SURROGATE), lambda _fid: (640, 480))
    for make in (lambda s: m.TextPrompt(control_id=1, text=s),
                 lambda s: m.Keyframe(control_id=1, label=s),
                 lambda s: box_frame(1).with_stamp(s, 1)):
        with pytest.raises(MessageError, match="not valid Unicode"):
            make("x\udc00")
        make("é\U0001f600")  # any real character is fine


def test_lone_surrogates_over_http_and_websocket_are_refused_cleanly(web: Any) -> None:
    status, body = web.call(web.post("/api/control", LONE_SURROGATE.encode(), "header"))
    assert status == 400 and "not valid Unicode" in body["error"]

    async def go() -> list[dict]:
        ws = await web.client.ws_connect("/ws", headers={"X-Dancingbox-Token": fz.TOKEN})
        replies = []
        try:
            await ws.receive_json(timeout=5)  # hello
            for text in (LONE_SURROGATE, '{"type": "reset", "id": 2}'):
                await ws.send_str(text)
                while (msg := await ws.receive_json(timeout=5))["type"] != "reply":
                    pass
                replies.append(msg)
        finally:
            await ws.close()
        return replies

    bad, ok = web.call(go())
    assert bad["ok"] is False and "not valid Unicode" in bad["error"]
    assert ok == {"type": "reply", "id": 2, "ok": True, "control_ids": ok["control_ids"]}


def test_a_bug_behind_the_websocket_is_answered_not_fatal(web: Any, monkeypatch) -> None:
    """A failure the middleware cannot turn into a 500 (the socket is upgraded) is answered
    on the socket, and the page keeps its connection."""

    def broken(msgs: Any) -> None:
        raise RuntimeError("planted")

    monkeypatch.setattr(web.ctx.hub, "on_control", broken)

    async def go() -> tuple[dict, bool]:
        ws = await web.client.ws_connect("/ws", headers={"X-Dancingbox-Token": fz.TOKEN})
        try:
            await ws.receive_json(timeout=5)
            await ws.send_str('{"type": "reset"}')
            while (msg := await ws.receive_json(timeout=5))["type"] != "reply":
                pass
            return msg, ws.closed
        finally:
            await ws.close()

    reply, closed = web.call(go())
    assert reply["ok"] is False and "internal error: RuntimeError: planted" in reply["error"]
    assert not closed


def test_a_float_beyond_float32_is_an_osc_error() -> None:
    """Regression: encode_message let struct's OverflowError escape for 1e308 (finite)."""
    from rt.publishers.osc import OscError, encode_message

    for v in (1e308, np.float64(-4.875e52)):
        with pytest.raises(OscError, match="does not fit float32"):
            encode_message("/a", [v])


def test_vmc_normalises_any_finite_quaternion() -> None:
    """Regression: rotations of 1e200 overflowed np.linalg.norm and went out as the zero
    quaternion; an all-zero one is refused with the joint named."""
    from rt.publishers.osc import pack_bundles
    from rt.publishers.vmc import pose_to_vmc

    for v in (1e200, 1e-200, 5e-324):
        assert fz.check_vmc(pack_bundles(pose_to_vmc(np.zeros(3), np.full((22, 4), v), 0.0)))
    rot = np.ones((22, 4))
    rot[3] = 0
    with pytest.raises(ValueError, match="spine1 rotation is the zero quaternion"):
        pose_to_vmc(np.zeros(3), rot, 0.0)
