"""The web control JSON: request bodies (valid and type-confused, NaN, 1e400, huge strings,
mangled text, deep nesting, bodies at the size limit), :func:`check_controls` (the invariants
of what :func:`rt.web.protocol.parse_control` returns), and the parser itself as a schema
(``ws.control_json``). The live server's schemas (:mod:`bench.fuzz_schemas.web`) reuse the bodies.
"""

from __future__ import annotations

import json
from dataclasses import dataclass

from hypothesis import strategies as st

from bench.fuzz_schemas.common import (
    ACCEPTED,
    ANY_JSON,
    BYTE_OPS,
    REJECTED,
    Crash,
    Schema,
    around,
    mutate,
)
from bench.fuzz_schemas.messages import check_message
from bench.fuzz_schemas.valid import SHORT_TEXT
from rt import messages as m


@dataclass(frozen=True)
class JsonCase:
    """A control request as sent (bytes; the WebSocket sends it as text)."""

    data: bytes
    has_frame: bool = True
    token: str = "header"  # header | query | wrong | none

    @property
    def text(self) -> str:
        return self.data.decode("utf-8", "replace")


_point = st.fixed_dictionaries(
    {"part": st.integers(0, 7) | st.just("ground") | ANY_JSON, "x": st.floats(0, 700) | ANY_JSON,
     "y": st.floats(0, 500) | ANY_JSON}, optional={"positive": st.booleans() | ANY_JSON})
CONTROL_BODIES = st.one_of(
    st.fixed_dictionaries({"type": st.just("prompt"), "frame_id": st.integers(0, 9) | ANY_JSON,
                           "points": st.lists(_point | ANY_JSON, max_size=4) | ANY_JSON
                           | st.lists(_point, min_size=64, max_size=66)}),
    st.fixed_dictionaries({"type": st.just("text")}, optional={
        "text": SHORT_TEXT | ANY_JSON | st.sampled_from(["x" * 1001, " " * 3000 + "a"])}),
    st.fixed_dictionaries({"type": st.sampled_from(["reset", "keyframe", "record"]) | ANY_JSON},
                          optional={"label": SHORT_TEXT | ANY_JSON, "action": st.sampled_from(
                              ["start", "stop"]) | ANY_JSON, "name": st.from_regex(
                              r"[A-Za-z0-9_.-]{0,130}", fullmatch=True) | ANY_JSON}),
    st.dictionaries(st.text(max_size=8), ANY_JSON, max_size=5),
)
CONTROL_BODIES = st.builds(lambda body, extra: {**body, **extra}, CONTROL_BODIES,
                           st.fixed_dictionaries({}, optional={"id": ANY_JSON}))


@st.composite
def json_cases(draw: st.DrawFn, limit: int) -> JsonCase:
    """Control requests: valid and type-confused bodies (NaN, 1e400, huge strings), mangled
    text, deep nesting, random bytes, bodies at ``limit`` bytes and one over."""
    how = draw(st.sampled_from(["body", "body", "bytes", "nest", "random", "size"]))
    body = draw(CONTROL_BODIES)
    text = json.dumps(body, allow_nan=True).encode()
    if how == "body" and draw(st.booleans()):
        text = text.replace(b"1.0", b"1e400").replace(b"2", b"2" * 500)
    elif how == "bytes":
        text = mutate(text, draw(st.lists(BYTE_OPS, min_size=1, max_size=4)))
    elif how == "nest":
        depth = draw(st.sampled_from([10, 100, 999, 1000, 5000, 20000, limit // 2]))
        text = (b'{"type": "text", "x": ' + b"[" * depth + b"]" * depth + b"}")
    elif how == "random":
        text = draw(st.binary(max_size=64))
    elif how == "size":
        pad = draw(around(limit)) - len(b'{"type": "reset", "pad": ""}')
        fill = draw(st.sampled_from([b"p", "é".encode()]))
        text = b'{"type": "reset", "pad": "' + fill * (pad // len(fill)) + b'"}'
    return JsonCase(text, draw(st.booleans()) if how == "body" else True,
                    draw(st.sampled_from(["header"] * 8 + ["query", "wrong", "none"])))


def check_controls(msgs: list, width: int = 640, height: int = 480) -> None:
    """Invariants of parse_control's output: registered control messages that survive the
    wire, clicks inside the frame, at most MAX_POINTS of them."""
    from rt.web.protocol import MAX_POINTS

    if not msgs or len(msgs) > MAX_POINTS:
        raise Crash(f"{len(msgs)} control messages from one request")
    for msg in msgs:
        if not isinstance(msg, m.ControlMessage):
            raise Crash(f"parse_control returned a {type(msg).__name__}")
        check_message(msg)
        if isinstance(msg, m.Click) and not (0 <= msg.x < width and 0 <= msg.y < height):
            raise Crash(f"click at ({msg.x}, {msg.y}) outside the {width}x{height} frame")


class ParseControlSchema(Schema):
    name = "ws.control_json"
    what = "rt.web.protocol.parse_json + parse_control (WebSocket and HTTP control JSON)"

    def strategy(self) -> st.SearchStrategy:
        from rt.web.protocol import MAX_REQUEST_BYTES

        return json_cases(MAX_REQUEST_BYTES)

    def check(self, case: JsonCase) -> str:
        from rt.web.protocol import RequestError, parse_control, parse_json

        size = (lambda _fid: (640, 480)) if case.has_frame else (lambda _fid: None)
        try:
            for data in (case.data, case.text):
                msgs = parse_control(parse_json(data), size)
        except RequestError as e:
            if not str(e):
                raise Crash("a RequestError without a reason") from None
            return REJECTED
        check_controls(msgs)
        return ACCEPTED
