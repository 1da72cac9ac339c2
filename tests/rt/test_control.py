"""rt.control: the UI endpoint (REQ/ROUTER), renumbering, replay to new subscribers, commands."""

from __future__ import annotations

import time

import pytest
import zmq

from rt.control import CommandError, ControlClient, ControlHub, clicks_to_messages, parse_command
from rt.messages import (
    GROUND_PART,
    Click,
    RecordStart,
    RecordStop,
    Reset,
    TextPrompt,
    decode,
    encode,
)
from rt.transport import ipc_endpoint, open_socket
from tests.rt.doubles import box_frame


@pytest.fixture
def hub(run_dir):
    ctx = zmq.Context()
    h = ControlHub(ctx, ipc_endpoint(run_dir, "in"), ipc_endpoint(run_dir, "out"))
    yield ctx, h, run_dir
    ctx.destroy(linger=0)


def _serve(h: ControlHub, client: ControlClient, msg) -> str:
    import threading

    reply: list[str] = []
    t = threading.Thread(target=lambda: reply.append(client.send(msg)))
    t.start()
    deadline = time.monotonic() + 2
    while t.is_alive() and time.monotonic() < deadline:
        h.poll_in()
        time.sleep(0.005)
    t.join(1)
    return reply[0]


def _subscriber(ctx, run_dir):
    sub = open_socket(ctx, zmq.SUB, ipc_endpoint(run_dir, "out"), bind=False, hwm=1000)
    return sub


def _drain(h, sub, wait=0.3):
    got = []
    deadline = time.monotonic() + wait
    while time.monotonic() < deadline:
        h.poll_in()
        try:
            got.append(decode(sub.recv_multipart(zmq.NOBLOCK)))
        except zmq.Again:
            time.sleep(0.005)
    return got


def test_accepts_renumbers_and_publishes(hub) -> None:
    ctx, h, run_dir = hub
    sub = _subscriber(ctx, run_dir)
    _drain(h, sub)
    client = ControlClient(ipc_endpoint(run_dir, "in"), ctx=ctx)
    assert _serve(h, client, Click(control_id=99, x=1, y=2, part=0, frame_id=0)) == "ok 1"
    assert _serve(h, client, TextPrompt(control_id=99, text="walk")) == "ok 2"
    got = _drain(h, sub)
    assert [type(m) for m in got] == [Click, TextPrompt]
    assert [m.control_id for m in got] == [1, 2]
    client.close(), sub.close(0)


def test_refuses_data_messages_and_garbage_with_the_reason(hub) -> None:
    ctx, h, run_dir = hub
    client = ControlClient(ipc_endpoint(run_dir, "in"), ctx=ctx)
    assert "data message" in _serve(h, client, encode(box_frame(1)))
    assert _serve(h, client, [b"\x93garbage"]).startswith("error: ")
    assert h.rejected == 2 and h.accepted == []
    client.close()


def test_a_new_subscriber_gets_the_state_since_the_last_reset(hub) -> None:
    ctx, h, run_dir = hub
    h.submit(Click(control_id=0, x=1, y=1, part=0, frame_id=0))
    h.submit(Reset(control_id=0))
    h.submit(Click(control_id=0, x=5, y=5, part=1, frame_id=3))
    h.submit(TextPrompt(control_id=0, text="a"))
    h.submit(TextPrompt(control_id=0, text="b"))
    h.submit(RecordStart(control_id=0, name="take"))
    sub = _subscriber(ctx, run_dir)
    got = _drain(h, sub)
    assert [(type(m).__name__, m.control_id) for m in got] == [
        ("Click", 3), ("TextPrompt", 5), ("RecordStart", 6)]
    assert got[1].text == "b"
    h.submit(RecordStop(control_id=0))
    assert all(not isinstance(m, RecordStart) for m in h.history())
    sub.close(0)


def test_parse_command() -> None:
    assert parse_command("quit") is None
    assert parse_command("   ") == []
    [c] = parse_command("click 2 10.5 20 7 neg")
    assert (c.part, c.x, c.y, c.frame_id, c.positive) == (2, 10.5, 20.0, 7, False)
    [g] = parse_command("click ground 3 4")
    assert g.part == GROUND_PART
    assert parse_command("text a person waves")[0].text == "a person waves"
    assert isinstance(parse_command("reset")[0], Reset)
    assert parse_command("key jump")[0].label == "jump"
    assert parse_command("record take_2")[0].name == "take_2"
    assert isinstance(parse_command("record stop")[0], RecordStop)
    clicks = parse_command("clicks head:1,2 body:3,4;5,6 ground:7,8")
    assert [(c.part, c.x) for c in clicks] == [(0, 1), (1, 3), (1, 5), (GROUND_PART, 7)]


@pytest.mark.parametrize("line,why", [
    ("dance", "unknown command"), ("click 0 1", "usage"), ("record ../x", "record"),
    ("click 9 1 1", "click"), ("clicks head", "head"), ("click a b c", "click")])
def test_bad_commands_say_why(line: str, why: str) -> None:
    with pytest.raises(CommandError, match=why):
        parse_command(line)


def test_clicks_to_messages_numbers_parts_in_order() -> None:
    msgs = clicks_to_messages("b:1,1 a:2,2;3,3", frame_id=4)
    assert [(m.part, m.frame_id) for m in msgs] == [(0, 4), (1, 4), (1, 4)]
